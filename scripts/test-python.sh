#!/usr/bin/env bash
# The FMU tests through fmpy (an independent FMI 2.0 importer): builds the library (release unless
# HOMEOSTAT_PROFILE says otherwise), packs
# fmu/Homeostat.fmu, creates/updates the project-local venv (.venv: fmpy, pytest, scikit-fem,
# mpi4py... from PyPI; Debian's Open MPI via apt-get when missing) and runs pytest, including the
# FE² example's tests (tests/python/test_fe2.py, examples/fe2; they start mpirun for 2 ranks). Tests with a custom logger run in their own pytest process, because fmpy's global
# logger proxy crashes a process that mixes a custom logger with the default callbacks.
# Exits non-zero on any failure; pytest's exit code 5 (no tests collected) counts as a failure.
# CARGO_TARGET_DIR selects the cargo target directory (default target/); the FMU is always packed
# to fmu/Homeostat.fmu (with the shipped scenes and pre-generated networks, see docs/FMU.md).
set -euo pipefail
cd "$(dirname "$0")/.."
TARGET_DIR="${CARGO_TARGET_DIR:-target}"
# HOMEOSTAT_PROFILE=test (what scripts/test.sh sets) packs the library `cargo test` has just built
# (the test profile: optimised, line tables) instead of compiling every dependency again for
# release: the same code, minutes less on a clean machine. Default: release.
PROFILE="${HOMEOSTAT_PROFILE:-release}"
case "$PROFILE" in
    release) OUT_DIR="$TARGET_DIR/release" ;;
    test | dev) OUT_DIR="$TARGET_DIR/debug" ;;
    *) echo "HOMEOSTAT_PROFILE must be release, test or dev, not $PROFILE" >&2; exit 2 ;;
esac
LIBRARY="$OUT_DIR/libhomeostat.so"
BINARY="$OUT_DIR/homeostat"
# `cargo test` builds the library's cdylib too (target/debug/deps/libhomeostat.so) and the
# binary, but a `cargo build --profile test` after it compiles the whole crate again: the test
# build unifies the dev-dependencies' features into shared dependencies, so its units differ.
# When both artifacts are newer than every source, pack those (minutes of CI); otherwise build.
fresh() {
    [ -f "$1" ] && [ -z "$(find src Cargo.toml Cargo.lock build.rs -newer "$1" -print -quit 2>/dev/null)" ]
}
if [ "$PROFILE" = test ] && fresh "$OUT_DIR/deps/libhomeostat.so" && fresh "$BINARY"; then
    LIBRARY="$OUT_DIR/deps/libhomeostat.so"
    echo "test-python.sh: packing the library and binary cargo test built ($LIBRARY)"
else
    cargo build --profile "$PROFILE" --lib --bin homeostat
fi
"$BINARY" pack --output fmu/Homeostat.fmu --library "$LIBRARY"
./scripts/python-env.sh

status=0
run_pytest() {
    local rc=0
    .venv/bin/python -m pytest -q -p no:cacheprovider "$@" || rc=$?
    if [ "$rc" -eq 5 ]; then
        echo "pytest collected no tests in $*: failing" >&2
        rc=1
    fi
    if [ "$rc" -ne 0 ]; then
        status=1
    fi
}
run_pytest tests/python/test_fmu_default_logger.py
run_pytest tests/python/test_fmu_custom_logger.py
HOMEOSTAT_BIN="$OUT_DIR/homeostat" run_pytest tests/python/test_run_outputs.py
# FE² installs its own FMI logger (one logger style per process): its own pytest process
run_pytest tests/python/test_fe2.py
exit "$status"
