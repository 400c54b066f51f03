//! The simulation pipeline.
