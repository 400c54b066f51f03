//! The pipeline: scenes, simulations (checkpoints, thread-count independence, hard cases),
//! effects (the effect interface and its verification effect, effects a scene does not enable),
//! outputs, and the command line.

mod cells;
mod cli_run;
mod cli_stress;
mod crosslinkers;
mod effects;
mod effects_off;
mod output;
mod rollback;
mod scene;
mod simulation;
mod study;
