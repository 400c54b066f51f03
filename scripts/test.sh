#!/usr/bin/env bash
# The full test suite: Rust unit and integration tests (and, once the FMU lands, the fmpy tests in a
# project-local Python virtual environment that this script creates).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --workspace --all-targets 2>&1
