//! # Homeostat
//!
//! A representative volume element (RVE) of cell-seeded collagen: a periodic network of
//! geometrically exact Simo–Reissner beams (the collagen fibers), loaded by a macroscopic
//! deformation gradient, returning the homogenised first Piola–Kirchhoff stress and its
//! consistent tangent. The model is specified in `shared/design/MODEL.md`, after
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
//! - network: [`network`] (the collagen network: file format, generator).

pub mod assembly;
pub mod beam;
pub mod linear_solver;
pub mod network;
pub mod newton;
pub mod rotation;
pub mod structure;
pub mod fmi;
pub mod host;
