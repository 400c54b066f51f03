"""Command line: `python -m fe2 COMMAND` (under `mpirun ... python -m mpi4py -m fe2 COMMAND` for
several ranks; examples/fe2/run.sh does both). Rank 0 runs the macroscopic solver and writes the
outputs; the other ranks serve their material points.

Commands:
  solve    one problem (beam bending or the strip) with one material (FMU neo-Hookean, FMU RVE,
           or the direct scikit-fem neo-Hookean law)
  verify   the neo-Hookean verification: FMU material points against the direct scikit-fem law,
           and Newton with the consistent tangent against the initial tangent
  tissue   a strip of collagen gel with the RVE material point, clamped and stretched, then held
"""
import argparse
import json
import os
import pathlib
import sys
import time

import numpy as np

from . import fe
from .distributed import DistributedPoints, SerialPoints
from .output import Recorder, plot_convergence, plot_deformed
from .problems import beam_bending, strip

ROOT = pathlib.Path(__file__).resolve().parents[3]
DEFAULT_FMU = ROOT / "fmu" / "Homeostat.fmu"
MU, LAMBDA = 1000.0, 2000.0  # Pa, the neo-Hookean verification material


def _under_mpi():
    return any(k in os.environ for k in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"))


def _comm():
    if not _under_mpi():
        return None
    from mpi4py import MPI

    return MPI.COMM_WORLD


COMM = None


def rank():
    return COMM.Get_rank() if COMM is not None else 0


def ranks():
    return COMM.Get_size() if COMM is not None else 1


def log(msg):
    if rank() == 0:
        print(msg, flush=True)


def make_points(fmu, n_points, params):
    """Rank 0: the material points of all ranks. Other ranks: serve theirs until rank 0 closes
    them, then None."""
    if COMM is None or COMM.Get_size() == 1:
        return SerialPoints(str(fmu), n_points, params)
    pts = DistributedPoints(str(fmu), n_points, params, comm=COMM)
    if COMM.Get_rank() != 0:
        pts.serve()
        return None
    return pts


def _stats_summary(per_rank, comm_time):
    total = {k: sum(r[k] for r in per_rank) for k in per_rank[0]}
    return {"ranks": per_rank, "total": total, "mpi_time_rank0_s": comm_time}


def solve_fmu(problem, fmu, params, settings, out, tangent="consistent", vtk=True, label=""):
    """One FMU-driven solve; returns (result, summary) on rank 0, None on the other ranks."""
    for k in fe.TIMERS:
        fe.TIMERS[k] = 0.0
    t0 = time.perf_counter()
    pts = make_points(fmu, problem.n_points, params)
    if pts is None:
        return None
    t_init = time.perf_counter() - t0
    try:
        model = fe.FmuModel(problem, pts, tangent=tangent)
        rec = Recorder(problem, out, vtk=vtk)
        log(f"== {label or problem.name}: {problem.n_points} material points ({params.get('model')}) "
            f"on {ranks()} rank(s), tangent {tangent}")
        t1 = time.perf_counter()
        failure = None
        try:
            result = fe.run(problem, model, settings, log=log, on_step=rec)
        except fe.StepFailed as e:
            # what converged before the failure is still a result: write it, then fail
            failure, result = e, e.partial
        wall = time.perf_counter() - t1
        stats = pts.stats()
        comm_time = pts.comm_time
    finally:
        pts.close()
    summary = _summary(problem, params, settings, result, wall, t_init, tangent)
    summary["material_points"] = _stats_summary(stats, comm_time)
    if failure is not None:
        summary["failed"] = str(failure)
    rec.finish(summary)
    if failure is not None:
        # result.npz holds the final state's P: after a failure the last P is a failed iterate's
        raise failure
    _save_arrays(out, problem, result, model)
    return result, summary


def solve_direct(problem, settings, out, mu=MU, lam=LAMBDA, vtk=True):
    for k in fe.TIMERS:
        fe.TIMERS[k] = 0.0
    model = fe.DirectNeoHookean(problem, mu, lam)
    rec = Recorder(problem, out, vtk=vtk)
    log(f"== {problem.name}: direct scikit-fem neo-Hookean (mu = {mu} Pa, lambda = {lam} Pa)")
    t1 = time.perf_counter()
    result = fe.run(problem, model, settings, log=log, on_step=rec)
    wall = time.perf_counter() - t1
    summary = _summary(problem, {"model": "direct-neo-hookean", "mu": mu, "lambda": lam}, settings,
                       result, wall, 0.0, "consistent")
    rec.finish(summary)
    _save_arrays(out, problem, result, model)
    return result, summary


def _summary(problem, params, settings, result, wall, t_init, tangent):
    h = result["history"]
    return {
        "problem": problem.name, "problem_info": problem.info, "elements": problem.basis.nelems,
        "quadrature_points": problem.n_points, "dofs": problem.basis.N, "params": params,
        "ranks": ranks(), "tangent": tangent, "settings": vars(settings),
        "wall_s": wall, "instantiate_s": t_init, "timers_rank0_s": dict(fe.TIMERS),
        "steps": len(h), "cuts": result["cuts"], "cut_reasons": result["cut_reasons"],
        "newton_iterations": [r["iterations"] for r in h],
        "step_wall_s": [r["wall_s"] for r in h],
        "residuals": [r["residuals"] for r in h],
        "reference": [r["reference"] for r in h],
        "final_reactions_uN": h[-1]["reactions"] if h else {},
    }


def _save_arrays(out, problem, result, model):
    np.savez(pathlib.Path(out) / "result.npz", u=result["u"], P=model.last_P,
             reactions=np.array([[v for v in r["reactions"].values()] for r in result["history"]]),
             times=np.array([r["time"] for r in result["history"]]))


def _problem(args):
    if args.problem == "beam":
        nx, ny, nz = args.mesh or (10, 2, 2)
        return beam_bending(nx, ny, nz, angle=np.radians(args.angle_deg), ramp_time=args.ramp_time)
    nx, ny, nz = args.mesh or (2, 1, 1)
    return strip(nx, ny, nz, length=args.length, width=args.width, thickness=args.thickness,
                 stretch=args.stretch, ramp_time=args.ramp_time, hold_time=args.hold_time)


def _rve_params(args):
    # a scene file given relative to the working directory: the FMU resolves relative paths
    # against its own resources/, so pass it absolute
    scene = args.scene
    if scene.endswith(".toml") and pathlib.Path(scene).is_file():
        scene = str(pathlib.Path(scene).resolve())
    return {"model": "rve", "scene": scene, "edge_length": args.edge, "concentration": args.concentration,
            "seed": args.seed, "internal_time_step": args.internal_time_step or args.dt}


def _neo_params(mu=MU, lam=LAMBDA):
    return {"model": "neo-hookean", "neo_hookean.mu": mu, "neo_hookean.lambda": lam}


def _settings(args, **kw):
    return fe.Settings(dt=args.dt, rtol=args.rtol, max_iterations=args.max_iterations,
                       print_iterations=not args.quiet, **kw)


def cmd_solve(args):
    problem = _problem(args)
    out = pathlib.Path(args.out)
    settings = _settings(args)
    if args.material == "direct":
        if rank() == 0:
            solve_direct(problem, settings, out, vtk=not args.no_vtk)
        return
    params = _neo_params() if args.material == "neo-hookean" else _rve_params(args)
    res = solve_fmu(problem, args.fmu, params, settings, out, tangent=args.tangent, vtk=not args.no_vtk)
    if res is not None:
        _report(res[1])


def _report(summary):
    mp = summary["material_points"]["total"]
    log(f"wall {summary['wall_s']:.3f} s, {summary['steps']} steps, {summary['cuts']} cuts, "
        f"Newton iterations {summary['newton_iterations']}, material-point calls {mp['calls']}, "
        f"rollbacks {mp['rollbacks']}, failures {mp['failures']}")


def _rates(r):
    """Per-iteration ratios r_{k+1}/r_k and estimated orders log r_{k+1}/log r_k (r normalised)."""
    r = np.asarray(r, dtype=float)
    ratio = r[1:] / r[:-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        order = np.log(r[1:]) / np.log(r[:-1])
    return ratio, order


def cmd_verify(args):
    nx, ny, nz = args.mesh or (10, 2, 2)
    out = pathlib.Path(args.out)
    settings = _settings(args)
    problem = beam_bending(nx, ny, nz, angle=np.radians(args.angle_deg), ramp_time=1.0)
    direct = solve_direct(problem, settings, out / "direct") if rank() == 0 else None
    fmu = solve_fmu(problem, args.fmu, _neo_params(), settings, out / "fmu", label="beam, FMU neo-Hookean")
    # the tangent study: one load step, consistent tangent against the initial (reference) tangent
    one = beam_bending(nx, ny, nz, angle=np.radians(args.study_angle_deg), ramp_time=1.0)
    s1 = _settings(args)
    s_init = _settings(args)
    s_init.max_iterations = args.initial_tangent_iterations
    study = {}
    if rank() == 0:
        study["direct scikit-fem"] = fe.newton_study(one, fe.DirectNeoHookean(one, MU, LAMBDA), s1, log=log)
    for label, tangent, st in (("FMU, consistent tangent", "consistent", s1),
                               ("FMU, initial tangent", "initial", s_init)):
        pts = make_points(args.fmu, one.n_points, _neo_params())
        if pts is None:
            continue
        try:
            log(f"== one step to {args.study_angle_deg:g}°: {label}")
            study[label] = fe.newton_study(one, fe.FmuModel(one, pts, tangent=tangent), st, log=log)
        finally:
            pts.close()
    if rank() != 0:
        return
    ud, uf = direct[0]["u"], fmu[0]["u"]
    diff = float(np.max(np.abs(uf - ud)))
    scale = float(np.max(np.abs(ud)))
    series = {k: study[k][0] for k in ("FMU, consistent tangent", "direct scikit-fem", "FMU, initial tangent")}
    plot_deformed(out / "beam.png", problem, uf, np.load(out / "fmu" / "result.npz")["P"],
                  f"beam bent by a {args.angle_deg:g}° end rotation (FMU neo-Hookean points)")
    plot_convergence(out / "convergence.png", series,
                     f"beam bending, one step to {args.study_angle_deg:g}°: Newton residuals")
    with open(out / "convergence.csv", "w") as f:
        f.write("iteration," + ",".join(f'"{k}"' for k in series) + "\n")
        n = max(len(v) for v in series.values())
        for k in range(n):
            f.write(f"{k}," + ",".join(f"{v[k]:.6e}" if k < len(v) else "" for v in series.values()) + "\n")
    log("")
    log(f"displacements, {problem.basis.nelems} elements, {args.angle_deg:g}° in {len(fmu[0]['history'])} steps: "
        f"max |u_FMU - u_direct| = {diff:.3e} mm, max |u| = {scale:.4g} mm (relative {diff / scale:.3e})")
    log(f"Newton iterations per step: FMU {fmu[1]['newton_iterations']}, direct {direct[1]['newton_iterations']}")
    log(f"one step to {args.study_angle_deg:g}°, |R_free|/reference per iteration:")
    for label, r in series.items():
        ratio, order = _rates(r)
        log(f"  {label}: {study[label][1]}")
        for k, v in enumerate(r):
            o = order[k - 1]
            extra = "" if k == 0 else f"   ratio {ratio[k - 1]:.3e}   order " + (f"{o:.2f}" if np.isfinite(o) else "-")
            log(f"    {k:3d}  {v:.3e}{extra}")
    verdict = {"max_abs_u_difference_mm": diff, "max_abs_u_mm": scale, "relative": diff / scale,
               "newton_iterations_fmu": fmu[1]["newton_iterations"],
               "newton_iterations_direct": direct[1]["newton_iterations"],
               "study_angle_deg": args.study_angle_deg, "study_residuals": series,
               "study_outcome": {k: v[1] for k, v in study.items()},
               "wall_s": {"direct": direct[1]["wall_s"], "fmu": fmu[1]["wall_s"]}}
    (out / "verify.json").write_text(json.dumps(verdict, indent=2) + "\n")


def cmd_tissue(args):
    problem = _problem(args)
    out = pathlib.Path(args.out)
    params = _rve_params(args)
    res = solve_fmu(problem, args.fmu, params, _settings(args), out, label=f"strip, RVE {args.edge:g} um, scene {args.scene}")
    if res is None:
        return
    s = res[1]
    _report(s)
    mp = s["material_points"]
    tot = mp["total"]
    fmi = {k[2:]: v for k, v in tot.items() if k.startswith("t_")}
    log(f"FMI time summed over ranks (s): " + ", ".join(f"{k} {v:.3f}" for k, v in fmi.items()))
    log(f"rank-0 timers (s): " + ", ".join(f"{k} {v:.3f}" for k, v in s["timers_rank0_s"].items())
        + f", mpi {mp['mpi_time_rank0_s']:.3f}")
    log(f"final clamp force {s['final_reactions_uN']} µN; step wall times (s) {[round(x, 3) for x in s['step_wall_s']]}")


def parser():
    p = argparse.ArgumentParser(prog="fe2", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, problem_default):
        sp.add_argument("--fmu", default=str(DEFAULT_FMU), help="the FMU (default: fmu/Homeostat.fmu)")
        sp.add_argument("--out", default=f"out/fe2/{sp.prog.split()[-1]}", help="output directory")
        sp.add_argument("--mesh", type=lambda s: tuple(int(x) for x in s.split(",")),
                        help="elements nx,ny,nz (default: beam 10,2,2; strip 2,1,1)")
        sp.add_argument("--dt", type=float, default=0.25, help="macroscopic time step (s)")
        sp.add_argument("--rtol", type=float, default=1e-10, help="Newton: |R_free| <= rtol * reference")
        sp.add_argument("--max-iterations", type=int, default=12, help="Newton iterations before a step is cut")
        sp.add_argument("--quiet", action="store_true", help="do not print the Newton iterations")
        sp.add_argument("--no-vtk", action="store_true", help="skip the VTK snapshots")
        sp.add_argument("--problem", choices=("beam", "strip"), default=problem_default)
        sp.add_argument("--angle-deg", type=float, default=90.0, help="beam: end rotation (degrees)")
        sp.add_argument("--ramp-time", type=float, default=1.0, help="load ramp duration (s)")
        sp.add_argument("--hold-time", type=float, default=0.0, help="strip: hold after the ramp (s)")
        sp.add_argument("--stretch", type=float, default=0.05, help="strip: end displacement / length")
        sp.add_argument("--length", type=float, default=2.0, help="strip length (mm)")
        sp.add_argument("--width", type=float, default=0.5, help="strip width (mm)")
        sp.add_argument("--thickness", type=float, default=0.25, help="strip thickness (mm)")
        # the RVE material point
        sp.add_argument("--scene", default="default",
                        help="RVE: the FMU's scene parameter (a preset name or a .toml path); the hook for "
                             "scenes with cells once they exist")
        sp.add_argument("--edge", type=float, default=40.0, help="RVE edge length (um)")
        sp.add_argument("--concentration", type=float, default=1.5, help="RVE collagen concentration (mg/ml)")
        sp.add_argument("--seed", type=int, default=1, help="RVE network seed")
        sp.add_argument("--internal-time-step", type=float, default=None,
                        help="RVE internal time step (s); default: the macroscopic dt")

    fmt = argparse.ArgumentDefaultsHelpFormatter
    s = sub.add_parser("solve", help="one problem with one material", formatter_class=fmt)
    common(s, "beam")
    s.add_argument("--material", choices=("neo-hookean", "rve", "direct"), default="neo-hookean")
    s.add_argument("--tangent", choices=("consistent", "initial"), default="consistent")
    s.set_defaults(func=cmd_solve)

    v = sub.add_parser("verify", help="neo-Hookean verification (FMU vs direct scikit-fem)", formatter_class=fmt)
    common(v, "beam")
    v.add_argument("--study-angle-deg", type=float, default=5.0, help="end rotation of the one-step tangent study")
    v.add_argument("--initial-tangent-iterations", type=int, default=200)
    v.set_defaults(func=cmd_verify)

    t = sub.add_parser("tissue", help="a collagen strip with RVE material points", formatter_class=fmt)
    common(t, "strip")
    # the documented demonstration (docs/FE2.md): 5 % over 5 s in 1 s steps, held 3 s
    t.set_defaults(func=cmd_tissue, dt=1.0, rtol=1e-8, ramp_time=5.0, hold_time=3.0)
    return p


def main(argv=None):
    global COMM
    COMM = _comm()
    args = parser().parse_args(argv)
    args.func(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
