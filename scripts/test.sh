#!/usr/bin/env bash
# The full test suite: Rust unit and integration tests, then the FMU tests through fmpy in the
# project-local Python virtual environment (.venv, created by scripts/python-env.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --workspace --all-targets 2>&1
./scripts/test-python.sh
