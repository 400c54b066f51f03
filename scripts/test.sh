#!/usr/bin/env bash
# The full test suite: Rust unit and integration tests, and the FMU tests through fmpy in the
# project-local Python virtual environment (.venv, created by scripts/python-env.sh).
#
# On 2 cores the suite is ordered for wall time: the Python environment (apt-get and pip, mostly
# waiting on the network) is prepared while cargo compiles, and the FMU tests run beside the Rust
# tests (whose binaries leave a core idle while their longest test finishes). Their output is
# printed after the Rust tests' output; the exit status is non-zero if either part fails.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p target
env_log=target/python-env.log
python_log=target/python-tests.log
./scripts/python-env.sh >"$env_log" 2>&1 &
env_pid=$!
# Library, binaries and integration tests. The examples hold no tests: linking each of them in the
# test profile would only cost CI minutes, and `cargo clippy --all-targets` in .ci/run already
# compiles them.
TESTS=(--workspace --lib --bins --tests)
build_status=0
cargo test "${TESTS[@]}" --no-run 2>&1 || build_status=$?
env_status=0
wait "$env_pid" || env_status=$?
cat "$env_log"
if [ "$build_status" -ne 0 ]; then
    exit "$build_status"
fi
if [ "$env_status" -ne 0 ]; then
    echo "scripts/python-env.sh failed (exit $env_status): its output is above" >&2
    exit "$env_status"
fi
# test-python.sh packs the library and binary the build above made (HOMEOSTAT_PROFILE=test).
HOMEOSTAT_PROFILE=test ./scripts/test-python.sh >"$python_log" 2>&1 &
python_pid=$!
rust_status=0
cargo test "${TESTS[@]}" 2>&1 || rust_status=$?
python_status=0
wait "$python_pid" || python_status=$?
echo "---- FMU tests through fmpy (scripts/test-python.sh, run beside the Rust tests) ----"
cat "$python_log"
if [ "$rust_status" -ne 0 ]; then
    echo "the Rust tests failed (exit $rust_status): their output is above" >&2
fi
if [ "$python_status" -ne 0 ]; then
    echo "the FMU tests through fmpy failed (exit $python_status): their output is just above" >&2
fi
if [ "$rust_status" -ne 0 ] || [ "$python_status" -ne 0 ]; then
    exit 1
fi
echo "all tests passed"
