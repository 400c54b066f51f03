//! The viscous background (MODEL.md §4): the fibers move overdamped through a fluid.
//!
//! Drag per unit length of a cylinder of radius r in a fluid of viscosity η: ζ∥ = 2πη along
//! the axis, ζ⊥ = 4πη across it, 4πηr² for rotation about the axis (the drag model of the
//! paper's framework, BACI/4C, without thermal noise). Lumped to the nodes (trapezoidal rule
//! for 2-node, Simpson's rule for 3-node elements). With backward Euler the force on node i is
//! C_i·(x_i − x_i,n − ΔF·X_i)/Δt: it acts on the *non-affine* velocity, the background fluid
//! being taken to deform affinely with the box, so an affine deformation costs no drag. The
//! drag tensors are frozen at the converged start of each step (fiber axes of that state), so
//! the step's residual and tangent are exact for that choice and do not depend on the new F.
//!
//! The drag also removes the rigid and floppy modes that make a purely static network
//! singular: with it no node needs to be held.

use std::f64::consts::PI;
use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::{Counter, Effect, EffectSpec, ParamError};
use crate::beam::Interpolation;
use crate::homogenize::voigt9;
use crate::newton::ProblemError;
use crate::rotation;
use crate::rve::{Rve, RveState};

/// Viscosity of water at 37 °C (Pa·s = pN·s/µm²), the default background (MODEL.md, Units).
pub const WATER_VISCOSITY: f64 = 6.9e-4;

/// Registry entry: `[effects.drag]`.
pub const SPEC: EffectSpec = EffectSpec {
    name: "drag",
    summary: "viscous background fluid: overdamped fibers, backward Euler (MODEL.md §4)",
    build,
};

/// Calls into this module's code since the process started (constructions, step starts and
/// evaluations of every drag instance): the evidence that a scene without drag runs none of it.
pub static CALLS: AtomicU64 = AtomicU64::new(0);

/// Parameters of `[effects.drag]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DragParams {
    /// Fluid viscosity η (Pa·s = pN·s/µm²); default water at 37 °C, 6.9e-4.
    pub viscosity: f64,
}

impl Default for DragParams {
    fn default() -> Self {
        Self { viscosity: WATER_VISCOSITY }
    }
}

fn build(table: &toml::Table) -> Result<Box<dyn Effect>, ParamError> {
    let p: DragParams = super::parse_params(table)?;
    Ok(Box::new(Drag::new(p.viscosity).map_err(|m| ParamError::new("viscosity", m))?))
}

/// The viscous background as an effect.
#[derive(Debug)]
pub struct Drag {
    /// Fluid viscosity η (Pa·s).
    pub viscosity: f64,
    dt: f64,
    /// Positions at the step start after the affine predictor (µm): x_n + ΔF·X.
    start_positions: Vec<Vector3<f64>>,
    start_triads: Vec<UnitQuaternion<f64>>,
    /// Chord of each element at the step start (µm), from which the tensors were lumped.
    start_chords: Vec<Vector3<f64>>,
    /// Lumped translational drag per node (pN·s/µm).
    translational: Vec<Matrix3<f64>>,
    /// Lumped rotational drag per node (pN·µm·s).
    rotational: Vec<Matrix3<f64>>,
    steps: u64,
    evaluations: AtomicU64,
}

impl Clone for Drag {
    fn clone(&self) -> Self {
        Self {
            viscosity: self.viscosity,
            dt: self.dt,
            start_positions: self.start_positions.clone(),
            start_triads: self.start_triads.clone(),
            start_chords: self.start_chords.clone(),
            translational: self.translational.clone(),
            rotational: self.rotational.clone(),
            steps: self.steps,
            evaluations: AtomicU64::new(self.evaluations.load(Ordering::Relaxed)),
        }
    }
}

#[derive(serde::Serialize, serde::Deserialize)]
struct SavedDrag {
    viscosity: f64,
    steps: u64,
    evaluations: u64,
}

impl Drag {
    /// A background of viscosity `viscosity` (Pa·s, finite and positive).
    pub fn new(viscosity: f64) -> Result<Self, String> {
        CALLS.fetch_add(1, Ordering::Relaxed);
        if !(viscosity.is_finite() && viscosity > 0.0) {
            return Err(format!("viscosity must be finite and positive (Pa·s), got {viscosity}"));
        }
        Ok(Self {
            viscosity,
            dt: 0.0,
            start_positions: Vec::new(),
            start_triads: Vec::new(),
            start_chords: Vec::new(),
            translational: Vec::new(),
            rotational: Vec::new(),
            steps: 0,
            evaluations: AtomicU64::new(0),
        })
    }

    /// Water at 37 °C.
    pub fn water() -> Self {
        Self::new(WATER_VISCOSITY).expect("positive viscosity")
    }

    /// Friction coefficients per unit length (pN·s/µm²): along the axis, across it, and for
    /// spin about it (pN·s).
    fn coefficients(&self, rve: &Rve) -> (f64, f64, f64) {
        let radius = 0.5 * rve.section_diameter();
        let eta = self.viscosity;
        (2.0 * PI * eta, 4.0 * PI * eta, 4.0 * PI * eta * radius * radius)
    }

    /// Lumped drag tensors at `state` (fiber axes of that state): translational (pN·s/µm) and
    /// rotational (pN·µm·s) per node, and the element chords they were built from (µm).
    fn tensors(&self, rve: &Rve, state: &RveState) -> (Vec<Matrix3<f64>>, Vec<Matrix3<f64>>, Vec<Vector3<f64>>) {
        let n = rve.num_nodes();
        let mut ct = vec![Matrix3::zeros(); n];
        let mut cr = vec![Matrix3::zeros(); n];
        let mut chords = Vec::with_capacity(rve.elements.len());
        let (z_par, z_perp, z_rot) = self.coefficients(rve);
        let weights = lumping_weights(rve.discretisation.interpolation);
        let (first, last) = chord_ends(rve.discretisation.interpolation);
        for el in &rve.elements {
            let mut x = [Vector3::zeros(); 3];
            let mut r = [UnitQuaternion::identity(); 3];
            rve.gather(el, state, &mut x, &mut r);
            let axis = x[last] - x[first];
            chords.push(axis);
            let t = axis.try_normalize(1e-300).unwrap_or_else(Vector3::x);
            let ttt = t * t.transpose();
            let trans = Matrix3::identity() * z_perp + ttt * (z_par - z_perp);
            let rot = ttt * z_rot;
            let len = axis.norm();
            for (k, &node) in el.nodes.iter().enumerate() {
                let w = weights[k] * len;
                ct[node] += trans * w;
                cr[node] += rot * w;
            }
        }
        (ct, cr, chords)
    }
}

/// Lumping weights in the element's node order.
fn lumping_weights(interpolation: Interpolation) -> &'static [f64] {
    match interpolation {
        Interpolation::Linear => &[0.5, 0.5],
        Interpolation::Quadratic => &QUADRATIC_LUMPING,
    }
}

/// Positions in the element's node order of the fiber's first and last node: the chord runs
/// from one to the other.
fn chord_ends(interpolation: Interpolation) -> (usize, usize) {
    match interpolation {
        Interpolation::Linear => (0, 1),
        Interpolation::Quadratic => match crate::structure::QUADRATIC_MIDDLE {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        },
    }
}

/// Variation of ℓ·(α I + β t tᵀ) = α ℓ I + β a aᵀ/ℓ (a the chord, ℓ = |a|, t = a/ℓ) along δa.
fn lumped_variation(a: &Vector3<f64>, da: &Vector3<f64>, alpha: f64, beta: f64) -> Matrix3<f64> {
    let len = a.norm();
    if !(len > 0.0) {
        return Matrix3::zeros();
    }
    let dlen = a.dot(da) / len;
    let outer = da * a.transpose() + a * da.transpose();
    Matrix3::identity() * (alpha * dlen) + (outer / len - a * a.transpose() * (dlen / (len * len))) * beta
}

/// Lumping weights of a quadratic element in the element's node order (Simpson's rule: 1/6 at
/// the ends, 4/6 in the middle).
const QUADRATIC_LUMPING: [f64; 3] = {
    let mut w = [1.0 / 6.0; 3];
    w[crate::structure::QUADRATIC_MIDDLE] = 4.0 / 6.0;
    w
};

impl Effect for Drag {
    fn name(&self) -> &'static str {
        "drag"
    }

    fn is_dissipative(&self) -> bool {
        true
    }

    fn begin_step(&mut self, rve: &Rve, state: &RveState, dt: f64) -> Result<(), ProblemError> {
        CALLS.fetch_add(1, Ordering::Relaxed);
        let (ct, cr, chords) = self.tensors(rve, state);
        self.translational = ct;
        self.rotational = cr;
        self.start_chords = chords;
        self.dt = dt;
        self.steps += 1;
        // The start positions include the affine predictor: x − x_start is then the
        // non-affine displacement of the step.
        let df = rve.step_f_end() - state.f;
        self.start_positions.clear();
        self.start_positions.extend(state.nodes.positions.iter().zip(&rve.reference_positions).map(|(x, xr)| x + df * xr));
        self.start_triads.clone_from(&state.nodes.triads);
        Ok(())
    }

    fn assemble(
        &self,
        rve: &Rve,
        state: &RveState,
        residual: &mut [f64],
        mut tangent: Option<&mut [f64]>,
    ) -> Result<(), ProblemError> {
        CALLS.fetch_add(1, Ordering::Relaxed);
        self.evaluations.fetch_add(1, Ordering::Relaxed);
        if !(self.dt > 0.0) {
            return Ok(());
        }
        if self.translational.len() != rve.num_nodes() {
            return Err(ProblemError("drag: evaluated before the start of a step".into()));
        }
        let inv_dt = 1.0 / self.dt;
        let pattern = rve.block_pattern();
        for node in 0..rve.num_nodes() {
            let dx = state.nodes.positions[node] - self.start_positions[node];
            let ft = self.translational[node] * dx * inv_dt;
            let dtheta = rotation::log_map(&(state.nodes.triads[node] * self.start_triads[node].inverse()));
            let fr = self.rotational[node] * dtheta * inv_dt;
            for d in 0..3 {
                residual[node * 6 + d] += ft[d];
                residual[node * 6 + 3 + d] += fr[d];
            }
            if let Some(t) = tangent.as_deref_mut() {
                let kt = self.translational[node] * inv_dt;
                let kr = self.rotational[node] * rotation::dexp_left_inv(&dtheta) * inv_dt;
                let mut block = [0.0; 36];
                for b in 0..3 {
                    for a in 0..3 {
                        block[b * 6 + a] = kt[(a, b)];
                        block[(b + 3) * 6 + a + 3] = kr[(a, b)];
                    }
                }
                pattern.add_block(t, node, node, &block);
            }
        }
        Ok(())
    }

    fn add_f_coupling(&self, rve: &Rve, _state: &RveState, g: &mut [f64]) {
        // r = C (x − x_n − (F − F_n) X)/Δt ⇒ ∂r_i/∂F_kl = −C_ik X_l / Δt.
        if !(self.dt > 0.0) || self.translational.len() != rve.num_nodes() {
            return;
        }
        let n = rve.block_pattern().num_dofs();
        let inv_dt = 1.0 / self.dt;
        for node in 0..rve.num_nodes() {
            let c = self.translational[node] * inv_dt;
            let xr = rve.reference_positions[node];
            for k in 0..3 {
                for l in 0..3 {
                    let col = &mut g[voigt9(k, l) * n..(voigt9(k, l) + 1) * n];
                    for i in 0..3 {
                        col[node * 6 + i] -= c[(i, k)] * xr[l];
                    }
                }
            }
        }
    }

    fn add_start_coupling(
        &self,
        rve: &Rve,
        state: &RveState,
        du_start: &[f64],
        df_start: &Matrix3<f64>,
        out: &mut [f64],
    ) {
        // r = [C(sₙ)(x − xₛ) ; C_r(sₙ) θ]/Δt with xₛ = xₙ + (F − Fₙ)X and θ = log(R Rₙ⁻¹):
        // δxₛ = δxₙ − δFₙ X, δθ = −J_r⁻¹(θ) δφₙ (Rₙ ← exp(δφₙ) Rₙ), and the tensors vary with
        // the start chords, δa = δx_last − δx_first + δFₙ (L_last − L_first) across images.
        if !(self.dt > 0.0) || self.translational.len() != rve.num_nodes() || self.start_chords.len() != rve.elements.len()
        {
            return;
        }
        CALLS.fetch_add(1, Ordering::Relaxed);
        let inv_dt = 1.0 / self.dt;
        let dof = |node: usize, off: usize| Vector3::new(du_start[node * 6 + off], du_start[node * 6 + off + 1], du_start[node * 6 + off + 2]);
        let mut thetas = Vec::with_capacity(rve.num_nodes());
        for node in 0..rve.num_nodes() {
            let ds = dof(node, 0) - df_start * rve.reference_positions[node];
            let theta = rotation::log_map(&(state.nodes.triads[node] * self.start_triads[node].inverse()));
            let ft = -(self.translational[node] * ds) * inv_dt;
            let fr = -(self.rotational[node] * rotation::dexp_right_inv(&theta) * dof(node, 3)) * inv_dt;
            for d in 0..3 {
                out[node * 6 + d] += ft[d];
                out[node * 6 + 3 + d] += fr[d];
            }
            thetas.push(theta);
        }
        let (z_par, z_perp, z_rot) = self.coefficients(rve);
        let weights = lumping_weights(rve.discretisation.interpolation);
        let (first, last) = chord_ends(rve.discretisation.interpolation);
        for (el, a) in rve.elements.iter().zip(&self.start_chords) {
            let (nf, nl) = (el.nodes[first], el.nodes[last]);
            let da = dof(nl, 0) - dof(nf, 0) + df_start * (rve.lattice(&el.shifts[last]) - rve.lattice(&el.shifts[first]));
            let dtrans = lumped_variation(a, &da, z_perp, z_par - z_perp);
            let drot = lumped_variation(a, &da, 0.0, z_rot);
            for (k, &node) in el.nodes.iter().enumerate() {
                let dx = state.nodes.positions[node] - self.start_positions[node];
                let ft = dtrans * dx * (weights[k] * inv_dt);
                let fr = drot * thetas[node] * (weights[k] * inv_dt);
                for d in 0..3 {
                    out[node * 6 + d] += ft[d];
                    out[node * 6 + 3 + d] += fr[d];
                }
            }
        }
    }

    fn counters(&self) -> Vec<Counter> {
        vec![("steps", self.steps), ("evaluations", self.evaluations.load(Ordering::Relaxed))]
    }

    fn save_state(&self) -> serde_json::Value {
        serde_json::to_value(SavedDrag {
            viscosity: self.viscosity,
            steps: self.steps,
            evaluations: self.evaluations.load(Ordering::Relaxed),
        })
        .expect("plain numbers serialise")
    }

    fn restore_state(&mut self, state: &serde_json::Value) -> Result<(), String> {
        let s: SavedDrag = serde_json::from_value(state.clone()).map_err(|e| format!("drag state: {e}"))?;
        self.viscosity = s.viscosity;
        self.steps = s.steps;
        self.evaluations.store(s.evaluations, Ordering::Relaxed);
        Ok(())
    }

    fn clone_box(&self) -> Box<dyn Effect> {
        Box::new(self.clone())
    }
}

/// The effect list of an RVE in a background of viscosity `viscosity` (Pa·s) and nothing else.
pub fn background(viscosity: f64) -> Result<super::Effects, String> {
    Ok(vec![Box::new(Drag::new(viscosity)?)])
}
