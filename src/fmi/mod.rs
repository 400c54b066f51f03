//! The FMI face: Homeostat as an FMI 2.0 co-simulation FMU (see `docs/FMU.md`).
//!
//! - [`model`]: the physics-free boundary, the [`model::MaterialPoint`] trait and its factories;
//! - [`variables`]: the variables table, single source of truth of `modelDescription.xml`;
//! - [`instance`]: the FMI state machine in safe Rust;
//! - [`state`]: FMU states and their versioned serialisation;
//! - [`uri`]: resource-location URIs;
//! - [`ffi`]: the 34 `fmi2*` C functions, a thin layer over [`instance`];
//! - [`pack`]: builds the `.fmu` archive.

pub mod ffi;
pub mod instance;
pub mod model;
pub mod pack;
pub mod state;
pub mod uri;
pub mod variables;

pub use variables::{GUID, MODEL_IDENTIFIER};
