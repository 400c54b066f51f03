"""`homeostat run` outputs read back by independent readers: the VTK snapshots with meshio (the
`.vtu` files ParaView opens), the `.pvd` collection with the standard library's XML parser, the
time series with the csv module."""

import csv
import json
import os
import subprocess
import xml.etree.ElementTree as ET
from collections import defaultdict

import meshio
import numpy as np
import pytest

BIN = os.environ.get("HOMEOSTAT_BIN", "target/release/homeostat")

SCENE = """
description = "outputs test"
[rve]
edge_length = 40.0
concentration = 1.5
seed = 2
[effects.drag]
viscosity = 6.9e-4
[protocol]
kind = "uniaxial_strain"
axis = 3
strain = 0.01
duration = 2.0
[solver]
time_step = 1.0
[output]
vtk_every = 1
"""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    scene = d / "scene.toml"
    scene.write_text(SCENE)
    out = d / "out"
    r = subprocess.run([BIN, "run", str(scene), "-o", str(out), "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


def series(out):
    with open(out / "series.csv") as f:
        return list(csv.DictReader(f))


def test_pvd_lists_every_snapshot_at_its_time(run_dir):
    root = ET.parse(run_dir / "rve.pvd").getroot()
    sets = root.findall("./Collection/DataSet")
    rows = series(run_dir)
    assert [float(s.get("timestep")) for s in sets] == [float(r["time_s"]) for r in rows] == [0.0, 1.0, 2.0]
    for s in sets:
        mesh = meshio.read(run_dir / s.get("file"))
        assert float(np.asarray(mesh.field_data["TIME"]).ravel()[0]) == float(s.get("timestep"))


def test_snapshots_hold_every_fiber_with_finite_forces(run_dir):
    net = json.loads((run_dir / "network.json").read_text())
    last = meshio.read(run_dir / "vtk" / "rve_000002.vtu")
    (block,) = last.cells
    assert block.type == "line3"  # VTK_QUADRATIC_EDGE: one 3-node element per fiber
    assert len(block.data) == len(net["fibers"])
    force = np.asarray(last.cell_data["axial_force_pN"][0])
    assert np.all(np.isfinite(force)) and np.abs(force).max() > 0.0
    # F in the field data is the F of the series at that time.
    f_vtk = np.asarray(last.field_data["deformation_gradient"]).ravel()
    row = series(run_dir)[-1]
    f_csv = [float(row[f"F{i}{j}"]) for i in (1, 2, 3) for j in (1, 2, 3)]
    assert np.array_equal(f_vtk, f_csv)


def test_displacements_are_consistent_between_copies_of_a_node(run_dir):
    first = meshio.read(run_dir / "vtk" / "rve_000000.vtu")
    assert np.abs(first.point_data["displacement_um"]).max() == 0.0  # the reference state
    last = meshio.read(run_dir / "vtk" / "rve_000002.vtu")
    u = np.asarray(last.point_data["displacement_um"])
    x = np.asarray(last.points)
    reference = x - u
    node = np.asarray(last.point_data["node"]).astype(int).ravel()
    groups = defaultdict(list)
    for k, (n, xr) in enumerate(zip(node, reference)):
        groups[(n, tuple(np.round(xr, 6)))].append(k)
    assert any(len(g) > 1 for g in groups.values())
    for g in groups.values():
        assert np.allclose(u[g], u[g[0]], rtol=0, atol=1e-12)
    # Stretched along z: displacements grow with the reference height on average.
    slope = np.polyfit(reference[:, 2], u[:, 2], 1)[0]
    assert 0.0 < slope
