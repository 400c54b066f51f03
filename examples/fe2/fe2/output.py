"""Outputs of a macroscopic run: VTK snapshots (.vtu per step + .pvd collection, readable by
meshio and ParaView), the reaction force against time (CSV and PNG), a JSON summary."""
import csv
import json
import pathlib
from xml.sax.saxutils import quoteattr

import numpy as np


class Recorder:
    """on_step callback for fe.run: writes vtk/step_NNNN.vtu (displacement u in mm at the nodes,
    element-averaged P in Pa, 9 components row-major P_iJ, and P_11) and collects the series."""

    def __init__(self, problem, out, vtk=True):
        self.problem, self.out, self.vtk = problem, pathlib.Path(out), vtk
        self.out.mkdir(parents=True, exist_ok=True)
        if vtk:
            (self.out / "vtk").mkdir(exist_ok=True)
        self.rows = []
        self.snapshots = []

    def __call__(self, step, t, u, rec, model):
        pb = self.problem
        reactions = rec["reactions"] if rec else {k: 0.0 for k in pb.reaction_dofs}
        self.rows.append({"step": step, "time_s": t, "load_factor": pb.load(t),
                          **{f"{k}_uN": v for k, v in reactions.items()},
                          "newton_iterations": rec["iterations"] if rec else 0,
                          "cuts_so_far": rec["cuts_so_far"] if rec else 0})
        # rewritten at every step: a long run that is stopped (Ctrl-C, a job limit) keeps its series
        self._write_csv()
        if not self.vtk:
            return
        b = pb.basis
        U = u[b.nodal_dofs].T  # (nnodes, 3)
        nq = b.X.shape[1]
        P = model.last_P.reshape(b.nelems, nq, 3, 3)
        Pc = np.einsum("eqij,q->eij", P, b.quadrature[1]) / b.quadrature[1].sum()
        name = f"vtk/step_{step:04d}.vtu"
        pb.mesh.save(str(self.out / name), point_data={"u": U},
                     cell_data={"P": [Pc.reshape(-1, 9)], "P_11": [Pc[:, 0, 0]]})
        self.snapshots.append((t, name))

    def _write_csv(self):
        path, tmp = self.out / "reaction.csv", self.out / "reaction.csv.tmp"
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(self.rows[0]))
            w.writeheader()
            w.writerows(self.rows)
        tmp.replace(path)

    def finish(self, summary, plot_key=None):
        out = self.out
        if self.vtk:
            entries = "\n".join(f'    <DataSet timestep="{t!r}" part="0" file={quoteattr(n)}/>' for t, n in self.snapshots)
            (out / "fe2.pvd").write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n'
                                         f"  <Collection>\n{entries}\n  </Collection>\n</VTKFile>\n")
        self._write_csv()
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_jsonable) + "\n")
        key = plot_key or next(k for k in self.rows[0] if k.endswith("_uN"))
        plot_series(out / "reaction.png", [r["time_s"] for r in self.rows], [r[key] for r in self.rows],
                    "time (s)", f"{key[:-3]} (µN)", f"{self.problem.name}: reaction at the clamp")


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))


def plot_series(path, x, y, xlabel, ylabel, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    ax.plot(x, y, "o-")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_convergence(path, series, title):
    """series: {label: [residual norms relative to the reference]}; semilog over iterations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    for (label, r), style in zip(series.items(), ("o-", "s--", "^:", "d-.")):
        r = np.asarray(r, dtype=float)
        ax.semilogy(np.arange(len(r)), np.maximum(r, 1e-17), style, label=label)
    ax.set_xlabel("Newton iteration")
    ax.set_ylabel("|R_free| / reference")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_deformed(path, problem, u, P, title):
    """Side view (x–z plane) of the deformed mesh: each element's face of smallest y, coloured by
    the element-averaged P_11 (Pa)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    b = problem.basis
    mesh = problem.mesh
    x = mesh.p + u[b.nodal_dofs]
    nq = b.X.shape[1]
    w = b.quadrature[1]
    p11 = np.einsum("eq,q->e", P.reshape(b.nelems, nq, 3, 3)[:, :, 0, 0], w) / w.sum()
    polys, values = [], []
    ymin = mesh.p[1].min()
    for e in range(b.nelems):
        nodes = mesh.t[:, e]
        front = nodes[np.isclose(mesh.p[1, nodes], mesh.p[1, nodes].min())]
        if not np.isclose(mesh.p[1, front[0]], ymin):
            continue
        ref = mesh.p[[0, 2]][:, front]
        order = np.argsort(np.arctan2(ref[1] - ref[1].mean(), ref[0] - ref[0].mean()))
        polys.append(x[[0, 2]][:, front[order]].T)
        values.append(p11[e])
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    pc = PolyCollection(polys, array=np.array(values), cmap="coolwarm", edgecolors="k", linewidths=0.4)
    ax.add_collection(pc)
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("z (mm)")
    ax.set_title(title)
    fig.colorbar(pc, ax=ax, label="P_11 (Pa), element average")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
