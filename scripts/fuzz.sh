#!/usr/bin/env bash
# Fuzzing (cargo-fuzz, libFuzzer, nightly): runs each target for SECONDS (default 60) from its seed
# corpus in fuzz/corpus/<target> and prints the executions and crashes per target. Not part of
# CI (.ci/run) for its time budget; docs/HARDENING.md records the last figures.
#
#   ./scripts/fuzz.sh            # all targets, 60 s each
#   ./scripts/fuzz.sh 300 fmi_sequence
#
# cargo-fuzz is installed into the project (.tools/, not the user's cargo home) when missing.
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_PER_TARGET="${1:-60}"
shift || true
TARGETS=("$@")
if [ ${#TARGETS[@]} -eq 0 ]; then
    TARGETS=(network_reader scene_parser state_decoder fmi_sequence)
fi
if ! rustup toolchain list | grep -q '^nightly'; then
    echo "fuzz.sh: the nightly toolchain is needed: rustup toolchain install nightly" >&2
    exit 1
fi
export PATH="$PWD/.tools/bin:$PATH"
if ! command -v cargo-fuzz >/dev/null; then
    cargo install cargo-fuzz --locked --root .tools
fi
mkdir -p fuzz/artifacts
for t in "${TARGETS[@]}"; do
    corpus="fuzz/corpus/$t"
    mkdir -p "$corpus"
    # The run's corpus grows in a scratch copy: the committed seeds stay small.
    work="$(mktemp -d)"
    cp -r "$corpus/." "$work/"
    log="fuzz/artifacts/$t.log"
    status=0
    cargo +nightly fuzz run --fuzz-dir fuzz "$t" "$work" -- \
        -max_total_time="$SECONDS_PER_TARGET" -print_final_stats=1 -rss_limit_mb=4096 -max_len=65536 \
        -artifact_prefix="fuzz/artifacts/$t-" >"$log" 2>&1 || status=$?
    execs="$(grep -Eo 'stat::number_of_executed_units: *[0-9]+' "$log" | grep -Eo '[0-9]+$' | tail -n 1)"
    crashes="$(find fuzz/artifacts -maxdepth 1 -name "$t-crash-*" -o -maxdepth 1 -name "$t-oom-*" -o -maxdepth 1 -name "$t-timeout-*" | wc -l)"
    echo "$t: ${execs:-?} executions in ${SECONDS_PER_TARGET} s, $crashes crash/oom/timeout artifacts (exit $status; log $log)"
    rm -rf "$work"
done
