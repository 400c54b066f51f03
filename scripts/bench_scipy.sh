#!/usr/bin/env bash
# Sparse-linear-solver benchmark: faer (src/linear_solver.rs) against SciPy's SuperLU and
# CHOLMOD (scikit-sparse) on the same matrices, in one run. Not part of the test suite.
#
#   scripts/bench_scipy.sh --setup-only      # install SuiteSparse + a venv, nothing else
#   scripts/bench_scipy.sh [bench options]   # install if needed, then run the benchmark
#
# Idempotent: apt and pip are only called when something is missing. scikit-sparse 0.4.13 is
# the last release that builds against Debian's SuiteSparse 5 (0.5 does not).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
VENV=${VENV:-$ROOT/target/venv-bench}

# OpenBLAS: Debian's default libblas3 is the unblocked reference BLAS, which would make
# CHOLMOD's supernodal kernels several times slower than they are in practice.
if ! dpkg -s libsuitesparse-dev libopenblas0-pthread >/dev/null 2>&1; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
    $SUDO apt-get update
    $SUDO apt-get install -y libsuitesparse-dev libopenblas0-pthread
fi
if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
if ! "$VENV/bin/python" -c "import scipy, sksparse.cholmod" 2>/dev/null; then
    "$VENV/bin/pip" install --quiet "numpy<2" "scipy>=1.11,<1.14" "Cython<3.1" setuptools wheel
    # built against the installed numpy 1.x and Debian's headers
    CFLAGS="-I/usr/include/suitesparse" "$VENV/bin/pip" install --quiet --no-build-isolation "scikit-sparse==0.4.13"
fi
"$VENV/bin/python" -c "import scipy, sksparse.cholmod; print('scipy', scipy.__version__, 'scikit-sparse OK')"
if [ "${1:-}" = "--setup-only" ]; then
    exit 0
fi
cd "$ROOT"
cargo run --release --example linear_solver_bench -- \
    --python "$VENV/bin/python" --scipy-script "$ROOT/scripts/scipy_solve.py" "$@"
