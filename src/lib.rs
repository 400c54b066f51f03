//! # Homeostat
//!
//! A representative volume element (RVE) of cell-seeded collagen: a periodic network of
//! geometrically exact Simo–Reissner beams (the collagen fibers), loaded by a macroscopic
//! deformation gradient, returning the homogenised first Piola–Kirchhoff stress and its
//! consistent tangent. The model is specified in `docs/MODEL.md`, after
//! Eichinger et al., "A computational framework for modeling cell–matrix interactions in
//! soft biological tissues" (*the paper*).
//!
//! Units everywhere: micrometre (µm), second (s), piconewton (pN). Stress is then
//! pN/µm² = Pa, energy pN·µm = aJ.
//!
//! Layers, bottom up:
//! - math: [`rotation`] (unit quaternions, exponential/logarithm maps, tangent operators);
//! - mechanics: [`beam`] (the Simo–Reissner element), [`assembly`] (sparsity pattern and
//!   parallel assembly), [`linear_solver`] (sparse factorisations), [`newton`] (nonlinear
//!   solver with line search and load-step cutting), [`structure`] (a beam structure with
//!   supports and loads, used by the verification problems);
//! - verification: [`verification`] (beam problems with independent references);
//! - network: [`network`] (the collagen network: file format, generator);
//! - model: [`rve`] (the periodic RVE under a macroscopic F), [`homogenize`] (stress and
//!   consistent tangent), [`control`] (quasi-static, overdamped and mixed loading);
//! - studies: [`study`] (what accuracy costs: a scene across the values of one knob, errors
//!   against a converged reference, cost; `homeostat study`, docs/ACCURACY.md);
//! - faces: [`fmi`] (the FMI 2.0 co-simulation FMU), [`host`] (an FMU importer for `fmu-run`).

pub mod assembly;
pub mod beam;
pub mod control;
pub mod effects;
pub mod fmi;
pub mod homogenize;
pub mod host;
pub mod linear_solver;
pub mod material_point;
pub mod model;
pub mod network;
pub mod newton;
pub mod output;
pub mod package;
pub mod plot_font;
pub mod random;
pub mod rotation;
pub mod rve;
pub mod scene;
pub mod search;
pub mod simulation;
pub mod state;
pub mod structure;
pub mod study;
pub mod text_input;
pub mod units;
pub mod verification;
