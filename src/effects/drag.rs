//! The viscous background (docs/MODEL.md §4): the fibers move overdamped through a fluid.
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

use super::{
    decode_effect_state, Assembly, ChainVariables, Ctx, Effect, EffectInit, EffectSpec,
    EffectState, InitCtx, OutputSpec, ParamError, ParameterSpec, StartSensitivity, ValueKind,
};
use crate::beam::Interpolation;
use crate::homogenize::voigt9;
use crate::model::RveModel;
use crate::newton::ProblemError;
use crate::rotation;
use crate::state::RveState;

/// Viscosity of water at 37 °C (Pa·s = pN·s/µm²), the default background (docs/MODEL.md, Units).
pub const WATER_VISCOSITY: f64 = 6.9e-4;

/// Registry entry: `[effects.drag]`.
pub const SPEC: EffectSpec = EffectSpec {
    name: "drag",
    summary: "viscous background fluid: overdamped fibers, backward Euler (docs/MODEL.md §4)",
    outputs: &[
        OutputSpec {
            name: "steps",
            unit: None,
            kind: ValueKind::Integer,
            description: "Converged time steps of the viscous background since instantiation",
        },
        OutputSpec {
            name: "evaluations",
            unit: None,
            kind: ValueKind::Integer,
            description: "Residual evaluations of the viscous background by the Newton solves of converged steps since instantiation (tangent evaluations do not count)",
        },
    ],
    parameters: &[ParameterSpec {
        key: "viscosity",
        kind: ValueKind::Real,
        unit: Some("Pa.s"),
        start: WATER_VISCOSITY,
        description: "Viscosity of the background fluid (overrides the scene's [effects.drag] viscosity)",
    }],
    requires: &[],
    build,
};

super::call_counter!("Calls into this module's code on the current thread (constructions, step starts, evaluations, step ends of every drag instance): the evidence that a scene without drag runs none of it. Per thread, so that tests running drag on other threads do not count here.");

/// Parameters of `[effects.drag]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DragParams {
    /// Fluid viscosity η (Pa·s = pN·s/µm²); default water at 37 °C, 6.9e-4.
    pub viscosity: f64,
}

impl Default for DragParams {
    fn default() -> Self {
        Self {
            viscosity: WATER_VISCOSITY,
        }
    }
}

fn build(table: &toml::Table) -> Result<Box<dyn Effect>, ParamError> {
    let p: DragParams = super::parse_params(table)?;
    Ok(Box::new(
        Drag::new(p.viscosity).map_err(|m| ParamError::new("viscosity", m))?,
    ))
}

/// The persistent state of the drag: its counters.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DragState {
    /// Converged steps.
    pub steps: u64,
    /// Residual evaluations within converged steps.
    pub evaluations: u64,
}

/// The viscous background as an effect (parameters and the step's frozen tensors; its
/// counters live in [`DragState`]).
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
    /// Evaluations since the step began (added to the state when the step converges).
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
            evaluations: AtomicU64::new(self.evaluations.load(Ordering::Relaxed)),
        }
    }
}

impl Drag {
    /// A background of viscosity `viscosity` (Pa·s, finite and positive).
    pub fn new(viscosity: f64) -> Result<Self, String> {
        count();
        if !(viscosity.is_finite() && viscosity > 0.0) {
            return Err(format!(
                "viscosity must be finite and positive (Pa·s), got {viscosity}"
            ));
        }
        Ok(Self {
            viscosity,
            dt: 0.0,
            start_positions: Vec::new(),
            start_triads: Vec::new(),
            start_chords: Vec::new(),
            translational: Vec::new(),
            rotational: Vec::new(),
            evaluations: AtomicU64::new(0),
        })
    }

    /// Water at 37 °C.
    pub fn water() -> Self {
        Self::new(WATER_VISCOSITY).expect("positive viscosity")
    }

    /// Friction coefficients per unit length (pN·s/µm²): along the axis, across it, and for
    /// spin about it (pN·s).
    fn coefficients(&self, model: &RveModel) -> (f64, f64, f64) {
        let radius = 0.5 * model.section_diameter();
        let eta = self.viscosity;
        (
            2.0 * PI * eta,
            4.0 * PI * eta,
            4.0 * PI * eta * radius * radius,
        )
    }

    /// Lumped drag tensors at `state` (fiber axes of that state): translational (pN·s/µm) and
    /// rotational (pN·µm·s) per node, and the element chords they were built from (µm).
    fn tensors(&self, model: &RveModel, state: &RveState) -> LumpedTensors {
        let n = model.num_fiber_nodes;
        let mut ct = vec![Matrix3::zeros(); n];
        let mut cr = vec![Matrix3::zeros(); n];
        let mut chords = Vec::with_capacity(model.elements.len());
        let (z_par, z_perp, z_rot) = self.coefficients(model);
        let weights = lumping_weights(model.discretisation.interpolation);
        let (first, last) = chord_ends(model.discretisation.interpolation);
        for el in &model.elements {
            let mut x = [Vector3::zeros(); 3];
            let mut r = [UnitQuaternion::identity(); 3];
            model.gather(el, state, &[0, 0, 0], &mut x, &mut r);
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

/// Lumped drag tensors per node — translational (pN·s/µm) and rotational (pN·µm·s) — and the
/// element chords (µm) they were built from.
type LumpedTensors = (Vec<Matrix3<f64>>, Vec<Matrix3<f64>>, Vec<Vector3<f64>>);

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
    Matrix3::identity() * (alpha * dlen)
        + (outer / len - a * a.transpose() * (dlen / (len * len))) * beta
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

    fn init(&mut self, _ctx: &InitCtx) -> Result<EffectInit, String> {
        count();
        Ok(EffectInit {
            points: Vec::new(),
            state: Box::new(DragState::default()),
        })
    }

    fn begin_step(&mut self, ctx: &Ctx, state: &mut RveState) -> Result<(), ProblemError> {
        count();
        let model = ctx.model;
        let (ct, cr, chords) = self.tensors(model, state);
        self.translational = ct;
        self.rotational = cr;
        self.start_chords = chords;
        self.dt = ctx.step.dt;
        self.evaluations.store(0, Ordering::Relaxed);
        // The start positions include the affine predictor: x − x_start is then the
        // non-affine displacement of the step.
        let df = ctx.step.f1 - state.f;
        let n = model.num_fiber_nodes;
        self.start_positions.clear();
        self.start_positions.extend(
            state.nodes.positions[..n]
                .iter()
                .zip(&model.reference_positions[..n])
                .map(|(x, xr)| x + df * xr),
        );
        self.start_triads.clear();
        self.start_triads
            .extend_from_slice(&state.nodes.triads[..n]);
        Ok(())
    }

    fn assemble(
        &self,
        ctx: &Ctx,
        state: &RveState,
        out: &mut Assembly,
    ) -> Result<(), ProblemError> {
        if !out.wants_forces() {
            return Ok(());
        }
        count();
        if ctx.step.solving {
            self.evaluations.fetch_add(1, Ordering::Relaxed);
        }
        if !(self.dt > 0.0) {
            return Ok(());
        }
        let n = ctx.model.num_fiber_nodes;
        if self.translational.len() != n {
            return Err(ProblemError(
                "drag: evaluated before the start of a step".into(),
            ));
        }
        let inv_dt = 1.0 / self.dt;
        let want = out.wants_tangent();
        for node in 0..n {
            let dx = state.nodes.positions[node] - self.start_positions[node];
            let ft = self.translational[node] * dx * inv_dt;
            let dtheta =
                rotation::log_map(&(state.nodes.triads[node] * self.start_triads[node].inverse()));
            let fr = self.rotational[node] * dtheta * inv_dt;
            out.add_force(node, &[ft[0], ft[1], ft[2], fr[0], fr[1], fr[2]]);
            if want {
                let kt = self.translational[node] * inv_dt;
                let kr = self.rotational[node] * rotation::dexp_left_inv(&dtheta) * inv_dt;
                let mut block = [0.0; 36];
                for b in 0..3 {
                    for a in 0..3 {
                        block[b * 6 + a] = kt[(a, b)];
                        block[(b + 3) * 6 + a + 3] = kr[(a, b)];
                    }
                }
                out.add_block(node, node, &block)
                    .map_err(|e| ProblemError(format!("drag: {e}")))?;
            }
        }
        Ok(())
    }

    fn add_f_coupling(&self, ctx: &Ctx, _state: &RveState, g: &mut [f64]) {
        // r = C (x − x_n − (F − F_n) X)/Δt ⇒ ∂r_i/∂F_kl = −C_ik X_l / Δt.
        let nf = ctx.model.num_fiber_nodes;
        if !(self.dt > 0.0) || self.translational.len() != nf {
            return;
        }
        let n = ctx.model.num_dofs();
        let inv_dt = 1.0 / self.dt;
        for node in 0..nf {
            let c = self.translational[node] * inv_dt;
            let xr = ctx.model.reference_positions[node];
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
        ctx: &Ctx,
        state: &RveState,
        start: &StartSensitivity,
        _variables: &mut ChainVariables,
        out: &mut [f64],
        _stress: &mut Matrix3<f64>,
    ) -> Result<(), ProblemError> {
        let (du_start, df_start) = (start.du, &start.df);
        // r = [C(sₙ)(x − xₛ) ; C_r(sₙ) θ]/Δt with xₛ = xₙ + (F − Fₙ)X and θ = log(R Rₙ⁻¹):
        // δxₛ = δxₙ − δFₙ X, δθ = −J_r⁻¹(θ) δφₙ (Rₙ ← exp(δφₙ) Rₙ), and the tensors vary with
        // the start chords, δa = δx_last − δx_first + δFₙ (L_last − L_first) across images.
        let model = ctx.model;
        let nf = model.num_fiber_nodes;
        if !(self.dt > 0.0)
            || self.translational.len() != nf
            || self.start_chords.len() != model.elements.len()
        {
            return Ok(());
        }
        count();
        let inv_dt = 1.0 / self.dt;
        let dof = |node: usize, off: usize| {
            Vector3::new(
                du_start[node * 6 + off],
                du_start[node * 6 + off + 1],
                du_start[node * 6 + off + 2],
            )
        };
        let mut thetas = Vec::with_capacity(nf);
        for node in 0..nf {
            let ds = dof(node, 0) - df_start * model.reference_positions[node];
            let theta =
                rotation::log_map(&(state.nodes.triads[node] * self.start_triads[node].inverse()));
            let ft = -(self.translational[node] * ds) * inv_dt;
            let fr =
                -(self.rotational[node] * rotation::dexp_right_inv(&theta) * dof(node, 3)) * inv_dt;
            for d in 0..3 {
                out[node * 6 + d] += ft[d];
                out[node * 6 + 3 + d] += fr[d];
            }
            thetas.push(theta);
        }
        let (z_par, z_perp, z_rot) = self.coefficients(model);
        let weights = lumping_weights(model.discretisation.interpolation);
        let (first, last) = chord_ends(model.discretisation.interpolation);
        for (el, a) in model.elements.iter().zip(&self.start_chords) {
            let (n_first, n_last) = (el.nodes[first], el.nodes[last]);
            let da = dof(n_last, 0) - dof(n_first, 0)
                + df_start * (model.lattice(&el.shifts[last]) - model.lattice(&el.shifts[first]));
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
        Ok(())
    }

    fn end_step(&mut self, ctx: &Ctx, state: &mut RveState) -> Result<(), ProblemError> {
        count();
        let evaluations = self.evaluations.load(Ordering::Relaxed);
        let s = ctx.own_mut::<DragState>(state)?;
        s.steps += 1;
        s.evaluations += evaluations;
        Ok(())
    }

    fn outputs(&self, ctx: &Ctx, state: &RveState) -> Vec<f64> {
        match ctx.own::<DragState>(state) {
            Ok(s) => vec![s.steps as f64, s.evaluations as f64],
            Err(_) => vec![0.0; 2],
        }
    }

    fn decode_state(&self, _ctx: &Ctx, bytes: &[u8]) -> Result<Box<dyn EffectState>, String> {
        decode_effect_state::<DragState>(bytes)
    }

    fn clone_box(&self) -> Box<dyn Effect> {
        Box::new(self.clone())
    }
}

/// The effect list of an RVE in a background of viscosity `viscosity` (Pa·s) and nothing else.
pub fn background(viscosity: f64) -> Result<super::Effects, String> {
    Ok(vec![Box::new(Drag::new(viscosity)?)])
}
