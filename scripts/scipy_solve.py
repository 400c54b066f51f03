#!/usr/bin/env python3
"""Times SciPy's sparse direct solvers on one MatrixMarket matrix, for the Homeostat
sparse-linear-solver benchmark (examples/linear_solver_bench.rs calls this in the same run).

Methods (comma-separated in --methods):
  cholmod-amd, cholmod-metis   CHOLMOD (scikit-sparse) supernodal LL^T of S = (A + A^T)/2:
                               analyse once, then numeric factorisations with cholesky_inplace
  superlu-colamd               scipy.sparse.linalg.splu(A), SciPy defaults (COLAMD, threshold
                               partial pivoting 1.0); analysis cannot be separated from factor
  superlu-symmetric            splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.01,
                               SymmetricMode=True), SuperLU's setting for structurally
                               symmetric, nearly diagonally dominant matrices

Prints one JSON object per method on stdout:
  {"method", "analyze_s", "factor_s" (median), "factor_all_s", "solve_s" (median), "nnz_factor",
   "residual"}; "error" instead when the method fails.
"""
import argparse
import json
import statistics
import sys
import time

import numpy as np
import scipy
import scipy.io
import scipy.sparse as sp
import scipy.sparse.linalg as spla


def timed(f):
    t0 = time.perf_counter()
    out = f()
    return time.perf_counter() - t0, out


def rel_res(m, x, b):
    return float(np.linalg.norm(m @ x - b) / np.linalg.norm(b))


def run_cholmod(a, s, b, ordering, reps):
    from sksparse.cholmod import analyze

    t_an, fac = timed(lambda: analyze(s, mode="supernodal", ordering_method=ordering))
    times = []
    for _ in range(reps):
        t, _ = timed(lambda: fac.cholesky_inplace(s))
        times.append(t)
    solves = []
    for _ in range(reps):
        t, x = timed(lambda: fac(b))
        solves.append(t)
    res = rel_res(s, x, b)
    # L() converts the supernodal factor to a simplicial copy: only after the timings
    nnz = int(fac.L().nnz)
    return dict(analyze_s=t_an, factor_s=statistics.median(times), factor_all_s=times,
                solve_s=statistics.median(solves), nnz_factor=nnz, residual=res)


def run_superlu(a, b, reps, symmetric):
    kw = {}
    if symmetric:
        kw = dict(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.01,
                  options=dict(SymmetricMode=True))
    times = []
    for _ in range(reps):
        t, lu = timed(lambda: spla.splu(a, **kw))
        times.append(t)
    solves = []
    for _ in range(reps):
        t, x = timed(lambda: lu.solve(b))
        solves.append(t)
    return dict(analyze_s=None, factor_s=statistics.median(times), factor_all_s=times,
                solve_s=statistics.median(solves), nnz_factor=int(lu.L.nnz + lu.U.nnz - a.shape[0]),
                residual=rel_res(a, x, b))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("matrix")
    ap.add_argument("--methods", default="cholmod-amd,cholmod-metis,superlu-colamd")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()

    t_read, a = timed(lambda: scipy.io.mmread(args.matrix))
    a = sp.csc_matrix(a)
    s = sp.csc_matrix((a + a.T) * 0.5)
    n = a.shape[0]
    b = np.cos(np.arange(n, dtype=float))  # same right-hand side as the Rust side
    print(json.dumps(dict(method="read", seconds=t_read, n=n, nnz=int(a.nnz),
                          scipy=scipy.__version__)), flush=True)
    for m in args.methods.split(","):
        m = m.strip()
        if not m:
            continue
        try:
            if m == "cholmod-amd":
                r = run_cholmod(a, s, b, "amd", args.reps)
            elif m == "cholmod-metis":
                r = run_cholmod(a, s, b, "metis", args.reps)
            elif m == "superlu-colamd":
                r = run_superlu(a, b, args.reps, symmetric=False)
            elif m == "superlu-symmetric":
                r = run_superlu(a, b, args.reps, symmetric=True)
            else:
                raise ValueError(f"unknown method {m}")
            r["method"] = m
        except Exception as e:  # reported, not fatal: the other methods still run
            r = dict(method=m, error=f"{type(e).__name__}: {e}")
        print(json.dumps(r), flush=True)


if __name__ == "__main__":
    sys.exit(main())
