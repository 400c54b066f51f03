"""FE² (examples/fe2): the macroscopic scikit-fem solver with Homeostat FMU material points.

Runs in its own pytest process (scripts/test-python.sh): fe2 installs a custom FMI logger, and
fmpy's global logger proxy crashes a process that mixes logger styles. The MPI tests start
`mpirun ... python -m mpi4py -m fe2` (Debian's Open MPI, installed by scripts/python-env.sh).
"""
import json
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from helpers import LAMBDA, MU, RVE_F, RVE_PARAMS

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "examples" / "fe2"))

from fe2 import fe  # noqa: E402
from fe2.distributed import SerialPoints, partition  # noqa: E402
from fe2.points import F_NAMES, P_NAMES, callbacks  # noqa: E402
from fe2.problems import beam_bending, one_point_element  # noqa: E402

NEO = {"model": "neo-hookean", "neo_hookean.mu": MU, "neo_hookean.lambda": LAMBDA}
SAMPLE_F = np.array([[1.08, 0.04, -0.03], [0.02, 0.97, 0.05], [-0.01, 0.03, 1.12]])


def _direct_slave(md, unzipdir, vr, params):
    from fmpy.fmi2 import FMU2Slave

    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="direct")
    s.instantiate(callbacks=callbacks())
    types = {v.name: v.type for v in md.modelVariables}
    for name, value in params.items():
        setter = {"String": s.setString, "Integer": s.setInteger, "Boolean": s.setBoolean}.get(types[name], s.setReal)
        setter([vr[name]], [value if types[name] != "Real" else float(value)])
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    return s


@pytest.mark.rve_switch
def test_one_element_one_point_equals_a_direct_fmu_call(fmu_path, model_description, unzipdir, vr, model):
    """One hexahedron, one quadrature point, every node on the affine motion x = F(λ) X: the FE²
    solver's P and A = dP/dF at the point are bitwise those of one FMU instance driven directly
    with the same F step after step (two steps), and the face x = 1 carries the force P_i1
    (unit area)."""
    params = dict(RVE_PARAMS) if model == "rve" else dict(NEO)
    F_final, h = (RVE_F, 1.0) if model == "rve" else (SAMPLE_F, 0.5)
    times = [0.0, h, 2 * h]  # the second step starts from a deformed (for the RVE: moving) state
    problem = one_point_element(F_final, times)
    assert problem.n_points == 1
    pts = SerialPoints(fmu_path, 1, params)
    model_ = fe.FmuModel(problem, pts)
    seen = []
    fe.run(problem, model_, fe.Settings(dt=h, print_iterations=False), log=lambda m: None,
           on_step=lambda step, t, u, rec, m: seen.append((t, problem.deformation_gradients(u)[0], m.last_P.copy(),
                                                            m.last_A.copy(), rec)) if rec else None)
    stats = pts.stats()[0]
    pts.close()
    assert [t for t, *_ in seen] == times[1:]
    # no free dofs: one evaluation per step, restored from the converged state each time
    assert stats["calls"] == 2 and stats["restores"] == 2 and stats["rollbacks"] == 0

    direct = _direct_slave(model_description, unzipdir, vr, params)
    fv, pv = [vr[n] for n in F_NAMES], [vr[n] for n in P_NAMES]
    for k, (t, F, P, A, rec) in enumerate(seen):
        lam = t / times[-1]
        # the point sees the affine motion's F (to rounding: F = I + ∇u of the interpolated u)
        np.testing.assert_allclose(F, np.eye(3) + lam * (F_final - np.eye(3)), rtol=0, atol=1e-14)
        direct.setReal(fv, list(F.ravel()))
        direct.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        P_direct = np.reshape(direct.getReal(pv), (3, 3))
        A_direct = np.array([direct.getDirectionalDerivative(pv, [v], [1.0]) for v in fv]).T.reshape(3, 3, 3, 3)
        assert np.array_equal(P[0].view(np.uint64), P_direct.view(np.uint64)), (P[0], P_direct)
        assert np.array_equal(A[0].view(np.uint64), A_direct.view(np.uint64))
        assert np.abs(P_direct).max() > 0
        forces = [rec["reactions"][f"face_x1_force_{i + 1}"] for i in range(3)]
        np.testing.assert_allclose(forces, P_direct[:, 0], rtol=1e-12, atol=1e-14 * np.abs(P_direct).max())
    direct.terminate()
    direct.freeInstance()


def _beam_run(model, problem, dt):
    return fe.run(problem, model, fe.Settings(dt=dt, rtol=1e-10, print_iterations=False), log=lambda m: None)


def test_neo_hookean_verification_on_a_coarse_beam(fmu_path):
    """A beam bent by a 45° end rotation (6 × 1 × 1 elements, 48 points, two steps): FMU material
    points (model = neo-hookean) and the same law written directly in scikit-fem give the same
    displacements to solver tolerance, with the same Newton iteration counts."""
    problem = beam_bending(6, 1, 1, angle=np.radians(45))
    direct = _beam_run(fe.DirectNeoHookean(problem, MU, LAMBDA), problem, 0.5)
    pts = SerialPoints(fmu_path, problem.n_points, NEO)
    fmu = _beam_run(fe.FmuModel(problem, pts), problem, 0.5)
    pts.close()
    scale = np.abs(direct["u"]).max()
    assert scale > 1.0  # mm: a large deflection of the 10 mm beam
    assert np.abs(fmu["u"] - direct["u"]).max() <= 1e-10 * scale
    assert [r["iterations"] for r in fmu["history"]] == [r["iterations"] for r in direct["history"]]


def test_newton_converges_quadratically_with_the_fmu_tangent_and_linearly_with_the_initial_one(fmu_path):
    """One step to a 5° end rotation: with the FMU's consistent tangent each residual is of the
    order of the square of the previous one; with the tangent frozen at its initial value the
    residual falls by a constant factor per iteration."""
    problem = beam_bending(6, 1, 1, angle=np.radians(5))
    settings = fe.Settings(dt=1.0, rtol=1e-10, max_iterations=200, print_iterations=False)
    out = {}
    for tangent in ("consistent", "initial"):
        pts = SerialPoints(fmu_path, problem.n_points, NEO)
        out[tangent] = fe.newton_study(problem, fe.FmuModel(problem, pts, tangent=tangent), settings, log=lambda m: None)
        pts.close()
    r, outcome = out["consistent"]
    assert outcome == "converged" and len(r) <= 5
    # quadratic: r_{k+1} <= C r_k^2 with a modest C over the iterations above round-off
    for a, b in zip(r[1:-1], r[2:]):
        if b > 1e-13:
            assert b <= 10 * a * a, r
    r, outcome = out["initial"]
    assert outcome == "converged" and len(r) > 15
    ratios = np.array(r[6:]) / np.array(r[5:-1])
    assert np.all((ratios > 0.1) & (ratios < 0.95)), ratios
    assert ratios.max() / ratios.min() < 1.5  # a constant rate: linear convergence


def test_a_material_point_failure_cuts_the_step_and_the_run_completes(fmu_path):
    """A 180° end rotation in one step inverts elements at the first iterate: the FMU rejects
    det F <= 0 (fmi2Error, its state intact), the step is retried with half the step from the
    restored states, and the run reaches the full load, where it agrees with a run of eight
    uniform steps that never fails."""
    problem = beam_bending(6, 1, 1, angle=np.pi)
    pts = SerialPoints(fmu_path, problem.n_points, NEO)
    cut = _beam_run(fe.FmuModel(problem, pts), problem, 1.0)
    stats = pts.stats()[0]
    pts.close()
    assert cut["cuts"] >= 1 and stats["failures"] >= 1
    assert "det F" in cut["cut_reasons"][0]["reason"] and "fmi2DoStep error" in cut["cut_reasons"][0]["reason"]
    assert cut["history"][-1]["time"] == 1.0 and problem.load(cut["history"][-1]["time"]) == 1.0
    pts = SerialPoints(fmu_path, problem.n_points, NEO)
    uniform = _beam_run(fe.FmuModel(problem, pts), problem, 0.125)
    pts.close()
    assert uniform["cuts"] == 0
    assert np.abs(cut["u"] - uniform["u"]).max() <= 1e-9 * np.abs(uniform["u"]).max()


def test_a_discarding_rve_point_cuts_the_step_and_keeps_its_state(fmu_path, model_description, unzipdir, vr,
                                                                    tmp_path):
    """fmi2Discard from an RVE point: with `solver.min_step_fraction = 1` and 6 Newton iterations
    the point's RVE cannot finish a 2 % stretch in one step and returns fmi2Discard (it does not
    cut its own internal steps). The FE² run cuts the macroscopic step and completes; the point,
    restored after the discard, ends bit for bit where one FMU instance driven directly through the
    accepted steps (same F, same times, never failing) ends: the discarded attempt left no trace."""
    scene = tmp_path / "no_cuts.toml"
    scene.write_text("[effects.drag]\nviscosity = 6.9e-4\n[solver]\nmax_iterations = 6\nmin_step_fraction = 1.0\n")
    params = {**RVE_PARAMS, "scene": str(scene), "internal_time_step": 0.5}
    F_final = np.diag([1.0, 1.0, 1.02])
    problem = one_point_element(F_final, [0.0, 1.0])
    pts = SerialPoints(fmu_path, 1, params)
    seen = []
    result = fe.run(problem, fe.FmuModel(problem, pts), fe.Settings(dt=1.0, print_iterations=False),
                    log=lambda m: None,
                    on_step=lambda step, t, u, rec, m: seen.append((t, m.last_P[0].copy())) if rec else None)
    stats = pts.stats()[0]
    pts.close()
    assert result["cuts"] >= 1 and stats["failures"] >= 1
    reason = result["cut_reasons"][0]["reason"]
    assert "fmi2DoStep discard" in reason and "incomplete" in reason and "last successful time" in reason, reason
    assert seen[-1][0] == 1.0 and len(seen) >= 2

    direct = _direct_slave(model_description, unzipdir, vr, params)
    fv, pv = [vr[n] for n in F_NAMES], [vr[n] for n in P_NAMES]
    t0 = 0.0
    for t, P in seen:
        direct.setReal(fv, list((np.eye(3) + t * (F_final - np.eye(3))).ravel()))
        direct.doStep(currentCommunicationPoint=t0, communicationStepSize=t - t0)
        t0 = t
    P_direct = np.reshape(direct.getReal(pv), (3, 3))
    direct.terminate()
    direct.freeInstance()
    assert np.abs(P_direct).max() > 0
    assert np.array_equal(seen[-1][1].view(np.uint64), P_direct.view(np.uint64)), (seen[-1][1], P_direct)


class _FailingOnce:
    """A model that rejects the first Newton iterate after the predictor of every step (as an RVE
    point rejects an overshooting F), and is otherwise the direct neo-Hookean law."""

    def __init__(self, inner):
        self.inner, self.calls_in_step, self.failures = inner, 0, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def linearize(self, u, t, h):
        self.calls_in_step += 1
        if self.calls_in_step == 2:
            self.failures += 1
            return None, None, ["point 0: fmi2DoStep discard: rejected iterate"]
        return self.inner.linearize(u, t, h)

    def commit(self):
        self.calls_in_step = 0
        self.inner.commit()


def test_a_point_failure_at_a_later_iterate_halves_the_increment_instead_of_cutting():
    """A material point that fails at an iterate after the first (not at the step's predictor)
    makes the macroscopic Newton halve its increment and go on, instead of cutting the step: the
    run takes the steps it would take anyway (no cut), and ends where the run without failures
    ends, to the solver tolerance."""
    problem = beam_bending(6, 1, 1, angle=np.radians(20))
    plain = _beam_run(fe.DirectNeoHookean(problem, MU, LAMBDA), problem, 0.5)
    failing = _FailingOnce(fe.DirectNeoHookean(problem, MU, LAMBDA))
    res = _beam_run(failing, problem, 0.5)
    assert failing.failures == 2 and res["cuts"] == 0 and len(res["history"]) == 2
    assert all(r["backtracks"] == 1 for r in res["history"])
    assert np.abs(res["u"] - plain["u"]).max() <= 1e-9 * np.abs(plain["u"]).max()


def test_the_scene_hook_reaches_the_fmu(fmu_path):
    """The tissue demo's --scene option is the FMU's `scene` parameter: an unknown name fails at
    instantiation with the FMU's message listing the presets."""
    with pytest.raises(RuntimeError, match="no scene preset 'no_such_scene'.*quasi_static"):
        SerialPoints(fmu_path, 1, {**RVE_PARAMS, "scene": "no_such_scene"})


def test_partition_is_disjoint_and_complete():
    for n in (1, 7, 48, 320):
        for size in (1, 2, 3, 4):
            off = partition(n, size)
            assert off[0] == 0 and off[-1] == n and all(a <= b for a, b in zip(off, off[1:]))


def _mpirun(n, out, *args):
    mpirun = shutil.which("mpirun")
    assert mpirun, "mpirun not found: scripts/python-env.sh installs Debian's Open MPI"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "examples" / "fe2"))
    cmd = [mpirun, "--oversubscribe", "-n", str(n)]
    if os.geteuid() == 0:
        cmd.insert(1, "--allow-run-as-root")
    cmd += [sys.executable, "-m", "mpi4py", "-m", "fe2", "solve", "--out", str(out), "--quiet", *args]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return np.load(out / "result.npz"), json.loads((out / "summary.json").read_text())


def test_one_and_two_mpi_ranks_give_bitwise_identical_results(fmu_path, tmp_path):
    """The beam of the failure test (cuts included) on 1 and 2 ranks: displacements, stresses,
    reactions, residual histories and call counts are identical bit for bit."""
    args = ["--fmu", fmu_path, "--problem", "beam", "--mesh", "6,1,1", "--angle-deg", "180", "--dt", "1"]
    one, s1 = _mpirun(1, tmp_path / "n1", *args)
    two, s2 = _mpirun(2, tmp_path / "n2", *args)
    assert s1["ranks"] == 1 and s2["ranks"] == 2 and s1["cuts"] >= 1
    for key in ("u", "P", "reactions", "times"):
        assert np.array_equal(one[key].view(np.uint64), two[key].view(np.uint64)), key
    assert s1["residuals"] == s2["residuals"] and s1["cut_reasons"] == s2["cut_reasons"]
    per_rank = s2["material_points"]["ranks"]
    # 24 points per rank, every point evaluated at every iterate
    evaluations = s1["material_points"]["total"]["calls"] // 48
    assert [r["calls"] for r in per_rank] == [24 * evaluations, 24 * evaluations]


def test_the_tissue_command_holds_a_passive_strip_free_of_tension(fmu_path, tmp_path):
    """The cells variant of the tissue demo is `tissue --scene CELLS --stretch 0 --ramp-time 0
    --hold-time T`: the strip held at its reference length between the clamps. With the passive
    RVE (no cells yet) nothing pulls: the clamp force stays at the RVE's reference-state stress
    (|P| < 1e-9 Pa, times the 0.125 mm² cross-section) at every step, and the outputs exist."""
    from fe2 import cli

    out = tmp_path / "hold"
    cli.main(["tissue", "--fmu", fmu_path, "--out", str(out), "--mesh", "1,1,1", "--stretch", "0",
              "--ramp-time", "0", "--hold-time", "2", "--dt", "1", "--quiet", "--scene", "default"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 2 and summary["params"]["scene"] == "default"
    assert summary["material_points"]["total"]["calls"] == 2 * 8
    rows = (out / "reaction.csv").read_text().splitlines()
    assert len(rows) == 1 + 3  # header, t = 0, 1, 2
    forces = [float(r.split(",")[3]) for r in rows[1:]]
    assert all(abs(f) < 1e-9 * 0.125 for f in forces), forces
    assert (out / "reaction.png").stat().st_size > 0 and (out / "fe2.pvd").is_file()
    import meshio

    mesh = meshio.read(out / "vtk" / "step_0002.vtu")
    assert mesh.point_data["u"].shape == (8, 3) and mesh.cell_data["P"][0].shape == (1, 9)
