//! Outputs of a run: CSV time series, PNG plots, VTK snapshots.
