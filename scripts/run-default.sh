#!/usr/bin/env bash
# The main job: builds the FMU (release library + `homeostat pack`) and runs the default scene
# through it with `fmu-run`: a 100 µm RVE of collagen at 1.5 mg/ml (generated at instantiation
# with the paper's generator, seed 1) in water, stretched along z by 5 % over 5 s (internal time step 1 s), printing the
# stress over time as CSV. Extra arguments go to fmu-run (e.g. --param edge_length=120).
set -euo pipefail
cd "$(dirname "$0")/.."
TARGET_DIR="${CARGO_TARGET_DIR:-target}"
cargo build --release --lib --bin homeostat --bin fmu-run
"$TARGET_DIR/release/homeostat" pack --output fmu/Homeostat.fmu --library "$TARGET_DIR/release/libhomeostat.so"
exec "$TARGET_DIR/release/fmu-run" fmu/Homeostat.fmu \
    --param internal_time_step=1 --ramp 'F[3,3]=1:1.05' --stop-time 5 --step 1 \
    --output 'P[1,1],P[2,2],P[3,3],P[1,3],sigma[3,3],strain_energy_density,newton_iterations' "$@"
