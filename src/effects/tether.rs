//! A verification effect (`[effects.tether]`): linear springs between material points of two
//! fibers whose connection crosses a periodic face, and a particle tethered to both points.
//!
//! No biology: it exists to exercise, with an energy simple enough to check by hand, everything
//! the cells and crosslinkers need from the effect interface — an unknown point of its own, elements
//! between any nodes (a point on a 3-node element and a particle; points on two elements: 6
//! nodes), forces transferred through the elements' shape functions, contributions across a
//! periodic face to the homogenised stress and its tangent, a changing sparsity pattern (the
//! direct spring binds and unbinds at rates `binding_rate`/`unbinding_rate`, drawn from keyed random
//! streams with the exact probabilities 1 − exp(−kΔt)), and the periodic search (optional probe).
//!
//! Springs: s₀ between the anchors A and B (B seen through a nonzero image shift n), s₁ between A
//! and the particle P, s₂ between P and B. Energy ½k(ℓ − ℓ₀)² each, ℓ₀ = `rest_fraction` times the
//! reference length. The particle moves overdamped with drag ζ (pN·s/µm) on its motion relative to
//! the affinely deforming background, like the fibers in [`super::drag`]; s₁ and s₂ are permanent,
//! so the particle is never free.
//!
//! Anchors: unless given, the pair of elements of different fibers that share no node, whose
//! centres are closest among the pairs connected through a nonzero image (found with the
//! periodic search at F = I), each at its middle (ξ = 0).

use nalgebra::{Matrix3, Vector3};

use super::spring;
use super::{
    decode_effect_state, Assembly, ChainVariables, Ctx, Effect, EffectInit, EffectSpec,
    EffectState, InitCtx, OutputSpec, ParamError, ParameterSpec, SearchRequest, StartSensitivity,
    ValueKind,
};
use crate::homogenize::voigt9;
use crate::model::{add_shifts, RveModel};
use crate::newton::ProblemError;
use crate::random;
use crate::state::RveState;

/// Registry entry: `[effects.tether]`.
pub const SPEC: EffectSpec = EffectSpec {
    name: "tether",
    summary: "verification effect: springs across a periodic face and a tethered particle (no biology)",
    outputs: &[
        OutputSpec {
            name: "bound",
            unit: None,
            kind: ValueKind::Integer,
            description: "Springs bound (verification effect)",
        },
        OutputSpec {
            name: "events",
            unit: None,
            kind: ValueKind::Integer,
            description: "Binding and unbinding events of the direct spring since instantiation (verification effect)",
        },
        OutputSpec {
            name: "energy",
            unit: Some("pN.um"),
            kind: ValueKind::Real,
            description: "Elastic energy of the springs (verification effect)",
        },
        OutputSpec {
            name: "tension",
            unit: Some("pN"),
            kind: ValueKind::Real,
            description: "Tension of the direct spring across the periodic face, 0 when unbound (verification effect)",
        },
        OutputSpec {
            name: "nearby",
            unit: None,
            kind: ValueKind::Integer,
            description:
                "Beam elements within probe_radius of the particle at the last converged step (verification effect)",
        },
    ],
    parameters: &[ParameterSpec {
        key: "stiffness",
        kind: ValueKind::Real,
        unit: Some("pN/um"),
        start: 50.0,
        description: "Spring stiffness of the verification effect tether",
    }],
    requires: &[],
    build,
};

super::call_counter!("Calls into this module on the current thread: the evidence that a scene without the tether runs none of it (see [`super::drag::calls`]).");

/// An anchor given explicitly: element index and parent coordinate ξ ∈ [−1, 1].
pub type Anchor = (usize, f64);

/// Parameters of `[effects.tether]`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TetherParams {
    /// Spring stiffness k (pN/µm).
    pub stiffness: f64,
    /// Rest length over reference length (dimensionless, > 0); 1 leaves the reference stress-free.
    pub rest_fraction: f64,
    /// Drag of the particle ζ (pN·s/µm).
    pub particle_drag: f64,
    /// Rate at which the unbound direct spring binds (1/s).
    pub binding_rate: f64,
    /// Rate at which the bound direct spring unbinds (1/s).
    pub unbinding_rate: f64,
    /// Radius of the probe that counts elements near the particle (µm); 0: no search.
    pub probe_radius: f64,
    /// Anchors A and B as (element, ξ); B is seen through `anchor_shift`. Empty: automatic.
    pub anchors: Vec<Anchor>,
    /// Image shift of B when the anchors are given.
    pub anchor_shift: [i32; 3],
}

impl Default for TetherParams {
    fn default() -> Self {
        Self {
            stiffness: 50.0,
            rest_fraction: 1.0,
            particle_drag: 0.05,
            binding_rate: 0.0,
            unbinding_rate: 0.0,
            probe_radius: 0.0,
            anchors: Vec::new(),
            anchor_shift: [0, 0, 0],
        }
    }
}

fn build(table: &toml::Table) -> Result<Box<dyn Effect>, ParamError> {
    let p: TetherParams = super::parse_params(table)?;
    let positive = |key: &str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(ParamError::new(
                key,
                format!("must be finite and positive, got {v}"),
            ))
        }
    };
    let non_negative = |key: &str, v: f64| {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(ParamError::new(
                key,
                format!("must be finite and ≥ 0, got {v}"),
            ))
        }
    };
    positive("stiffness", p.stiffness)?;
    positive("rest_fraction", p.rest_fraction)?;
    positive("particle_drag", p.particle_drag)?;
    non_negative("binding_rate", p.binding_rate)?;
    non_negative("unbinding_rate", p.unbinding_rate)?;
    non_negative("probe_radius", p.probe_radius)?;
    if !(p.anchors.is_empty() || p.anchors.len() == 2) {
        return Err(ParamError::new(
            "anchors",
            format!(
                "give two anchors [element, xi] or none, got {}",
                p.anchors.len()
            ),
        ));
    }
    if let Some((_, xi)) = p.anchors.iter().find(|(_, xi)| !(xi.abs() <= 1.0)) {
        return Err(ParamError::new(
            "anchors",
            format!("ξ must lie in [−1, 1], got {xi}"),
        ));
    }
    Ok(Box::new(Tether::new(p)))
}

/// One end of a spring: a material point of an element seen through an image, or the particle.
#[derive(Clone, Copy, Debug, PartialEq)]
enum End {
    Element {
        element: usize,
        xi: f64,
        shift: [i32; 3],
    },
    Particle,
}

/// The persistent state of the tether.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TetherState {
    /// Whether each spring (s₀ direct, s₁ A–P, s₂ P–B) is bound.
    pub bound: [bool; 3],
    /// Binding and unbinding events so far.
    pub events: u64,
    /// Elements within the probe radius of the particle at the start of the last step.
    pub nearby: u64,
    /// Time up to which the direct spring's binding was decided (s).
    pub clock: f64,
}

/// The tether effect (parameters, the anchors chosen at build time, the step's workspace).
#[derive(Clone, Debug)]
pub struct Tether {
    params: TetherParams,
    /// Spring ends and rest lengths (µm), fixed at build.
    springs: Vec<([End; 2], f64)>,
    particle: usize,
    /// Particle position at the step start after the affine predictor, and the step (s).
    start: Vector3<f64>,
    dt: f64,
}

impl Tether {
    /// An effect with these parameters (anchors chosen in [`Effect::init`]).
    pub fn new(params: TetherParams) -> Self {
        Self {
            params,
            springs: Vec::new(),
            particle: 0,
            start: Vector3::zeros(),
            dt: 0.0,
        }
    }

    /// An end at the current state.
    fn end_at(&self, model: &RveModel, state: &RveState, end: &End) -> spring::End {
        match *end {
            End::Particle => spring::End::point(state, self.particle),
            End::Element { element, xi, shift } => {
                spring::End::on_element(model, state, element, xi, &shift)
            }
        }
    }

    /// Reference position of an end (µm), for rest lengths.
    fn reference_end(model: &RveModel, end: &End, particle_ref: &Vector3<f64>) -> Vector3<f64> {
        match *end {
            End::Particle => *particle_ref,
            End::Element { element, xi, shift } => {
                let el = &model.elements[element];
                let n = el.nodes.len();
                let shape = el.beam.interpolation().shape_functions(xi);
                let mut x = Vector3::zeros();
                for k in 0..n {
                    x += (model.reference_positions[el.nodes[k]]
                        + model.lattice(&add_shifts(&el.shifts[k], &shift)))
                        * shape[k];
                }
                x
            }
        }
    }

    /// Assembles spring `s`: energy, forces, tangent (translational blocks only: the ends'
    /// positions do not depend on rotations).
    fn spring(
        &self,
        model: &RveModel,
        state: &RveState,
        s: usize,
        out: &mut Assembly,
    ) -> Result<f64, ProblemError> {
        let ([e1, e2], rest) = self.springs[s];
        let (a, b) = (
            self.end_at(model, state, &e1),
            self.end_at(model, state, &e2),
        );
        let k = self.params.stiffness;
        let stretch = spring::length(&a, &b) - rest;
        spring::add_axial(out, &a, &b, k * stretch, k)
            .map_err(|e| ProblemError(format!("tether: spring {s}: {}", e.0)))?;
        Ok(0.5 * k * stretch * stretch)
    }

    /// Nodes of spring `s` (for the pattern).
    fn spring_nodes(&self, model: &RveModel, s: usize) -> Vec<usize> {
        let mut nodes = Vec::new();
        for end in &self.springs[s].0 {
            match *end {
                End::Particle => nodes.push(self.particle),
                End::Element { element, .. } => {
                    nodes.extend_from_slice(&model.elements[element].nodes)
                }
            }
        }
        nodes
    }

    /// The automatic anchors: closest element centres of different fibers, sharing no node,
    /// connected through a nonzero image.
    fn choose_anchors(model: &RveModel) -> Result<([End; 2], Vector3<f64>), String> {
        let centres: Vec<Vector3<f64>> = model
            .elements
            .iter()
            .map(|el| {
                el.nodes
                    .iter()
                    .zip(&el.shifts)
                    .map(|(&n, s)| model.reference_positions[n] + model.lattice(s))
                    .sum::<Vector3<f64>>()
                    / el.nodes.len() as f64
            })
            .collect();
        if centres.len() < 2 {
            return Err("needs at least two beam elements".into());
        }
        let lmin = model.box_lengths.min();
        let search =
            crate::search::PeriodicSearch::at_rest(model.box_lengths, 0.25 * lmin, &centres);
        let mut r = 0.05 * lmin;
        loop {
            let best = search
                .pairs(r)
                .into_iter()
                .filter(|&(i, j, n)| {
                    let (a, b) = (&model.elements[i], &model.elements[j]);
                    n != [0, 0, 0]
                        && a.fiber != b.fiber
                        && !a.nodes.iter().any(|x| b.nodes.contains(x))
                })
                .map(|(i, j, n)| {
                    let d = (centres[j] + model.lattice(&n) - centres[i]).norm();
                    (d, i, j, n)
                })
                .min_by(|a, b| {
                    a.0.total_cmp(&b.0)
                        .then((a.1, a.2, a.3).cmp(&(b.1, b.2, b.3)))
                });
            if let Some((_, i, j, n)) = best {
                let a = End::Element {
                    element: i,
                    xi: 0.0,
                    shift: [0, 0, 0],
                };
                let b = End::Element {
                    element: j,
                    xi: 0.0,
                    shift: n,
                };
                let mid = 0.5 * (centres[i] + centres[j] + model.lattice(&n));
                return Ok(([a, b], mid));
            }
            if r >= lmin {
                return Err(
                    "no pair of elements of different fibers across a periodic face".into(),
                );
            }
            r = (2.0 * r).min(lmin);
        }
    }
}

impl Effect for Tether {
    fn name(&self) -> &'static str {
        "tether"
    }

    fn init(&mut self, ctx: &InitCtx) -> Result<EffectInit, String> {
        count();
        let model = ctx.model;
        let ([a, b], mid) = if self.params.anchors.is_empty() {
            Self::choose_anchors(model)?
        } else {
            let ne = model.elements.len();
            let (ea, xa) = self.params.anchors[0];
            let (eb, xb) = self.params.anchors[1];
            if ea >= ne || eb >= ne {
                return Err(format!(
                    "anchor element out of range ({ea}, {eb}; {ne} elements)"
                ));
            }
            let a = End::Element {
                element: ea,
                xi: xa,
                shift: [0, 0, 0],
            };
            let b = End::Element {
                element: eb,
                xi: xb,
                shift: self.params.anchor_shift,
            };
            let zero = Vector3::zeros();
            let mid = 0.5
                * (Self::reference_end(model, &a, &zero) + Self::reference_end(model, &b, &zero));
            ([a, b], mid)
        };
        self.particle = model.num_nodes();
        let ends = [[a, b], [a, End::Particle], [End::Particle, b]];
        self.springs = ends
            .iter()
            .map(|e| {
                let len = (Self::reference_end(model, &e[1], &mid)
                    - Self::reference_end(model, &e[0], &mid))
                .norm();
                (*e, self.params.rest_fraction * len)
            })
            .collect();
        if let Some(s) = self.springs.iter().position(|(_, l)| !(*l > 0.0)) {
            return Err(format!(
                "spring {s} has zero reference length (anchors coincide)"
            ));
        }
        Ok(EffectInit {
            points: vec![mid],
            state: Box::new(TetherState {
                bound: [true; 3],
                events: 0,
                nearby: 0,
                clock: 0.0,
            }),
        })
    }

    fn search_request(&self) -> Option<SearchRequest> {
        (self.params.probe_radius > 0.0).then_some(SearchRequest {
            bin_size: self.params.probe_radius,
            skin: 0.5,
        })
    }

    fn couplings(&self, ctx: &Ctx, state: &RveState, out: &mut Vec<Vec<usize>>) {
        count();
        if let Ok(s) = ctx.own::<TetherState>(state) {
            for k in 0..3 {
                if s.bound[k] {
                    out.push(self.spring_nodes(ctx.model, k));
                }
            }
        }
    }

    fn begin_step(&mut self, ctx: &Ctx, state: &mut RveState) -> Result<(), ProblemError> {
        count();
        // What happened since the last decision, from the converged state: the probe, then the
        // direct spring's binding or unbinding with the exact probability 1 − exp(−k·elapsed).
        let nearby = match ctx.search {
            Some(es) if self.params.probe_radius > 0.0 => {
                let p = state.nodes.positions[self.particle];
                let mut hits = std::collections::BTreeSet::new();
                es.search
                    .for_each_within(&p, self.params.probe_radius + es.max_radius, |nb| {
                        if nb.distance <= self.params.probe_radius + es.radii[nb.index] {
                            hits.insert(nb.index);
                        }
                    });
                hits.len() as u64
            }
            _ => 0,
        };
        let (on, off) = (self.params.binding_rate, self.params.unbinding_rate);
        let time = state.time;
        let s = ctx.own_mut::<TetherState>(state)?;
        s.nearby = nearby;
        if ctx.step.opens_interval {
            let elapsed = time - s.clock;
            s.clock = time;
            let mut rng = ctx.stream("tether", 0, 0);
            let rate = if s.bound[0] { off } else { on };
            if random::event(&mut rng, rate, elapsed) {
                s.bound[0] = !s.bound[0];
                s.events += 1;
            }
        }
        self.dt = ctx.step.dt;
        let xr = ctx.model.reference_positions[self.particle];
        self.start = state.nodes.positions[self.particle] + (ctx.step.f1 - state.f) * xr;
        Ok(())
    }

    fn assemble(
        &self,
        ctx: &Ctx,
        state: &RveState,
        out: &mut Assembly,
    ) -> Result<(), ProblemError> {
        count();
        let s = ctx.own::<TetherState>(state)?;
        let mut energy = 0.0;
        for k in 0..3 {
            if s.bound[k] {
                energy += self.spring(ctx.model, state, k, out)?;
            }
        }
        out.add_energy(energy);
        if out.wants_forces() && self.dt > 0.0 {
            let zeta = self.params.particle_drag / self.dt;
            let f = (state.nodes.positions[self.particle] - self.start) * zeta;
            out.add_force(self.particle, &[f.x, f.y, f.z, 0.0, 0.0, 0.0]);
            let mut block = [0.0; 36];
            for i in 0..3 {
                block[i * 6 + i] = zeta;
            }
            out.add_block(self.particle, self.particle, &block)
                .map_err(|e| ProblemError(format!("tether: {e}")))?;
        }
        Ok(())
    }

    fn add_f_coupling(&self, ctx: &Ctx, _state: &RveState, g: &mut [f64]) {
        // The particle's drag acts on x − xₙ − (F − Fₙ)X: ∂r/∂F_kl = −ζ δ_ik X_l / Δt.
        if !(self.dt > 0.0) {
            return;
        }
        let n = ctx.model.num_dofs();
        let zeta = self.params.particle_drag / self.dt;
        let xr = ctx.model.reference_positions[self.particle];
        for k in 0..3 {
            for l in 0..3 {
                g[voigt9(k, l) * n + self.particle * 6 + k] -= zeta * xr[l];
            }
        }
    }

    fn add_start_coupling(
        &self,
        ctx: &Ctx,
        _state: &RveState,
        start: &StartSensitivity,
        _variables: &mut ChainVariables,
        out: &mut [f64],
        _stress: &mut Matrix3<f64>,
    ) -> Result<(), ProblemError> {
        let (du_start, df_start) = (start.du, &start.df);
        // x_start = xₙ + (F − Fₙ)X: δx_start = δxₙ − δFₙ X.
        if !(self.dt > 0.0) {
            return Ok(());
        }
        let zeta = self.params.particle_drag / self.dt;
        let p = self.particle;
        let ds = Vector3::new(du_start[6 * p], du_start[6 * p + 1], du_start[6 * p + 2])
            - df_start * ctx.model.reference_positions[p];
        for i in 0..3 {
            out[6 * p + i] -= zeta * ds[i];
        }
        Ok(())
    }

    fn outputs(&self, ctx: &Ctx, state: &RveState) -> Vec<f64> {
        let Ok(s) = ctx.own::<TetherState>(state) else {
            return vec![0.0; 5];
        };
        let (mut energy, mut tension) = (0.0, 0.0);
        for k in (0..3).filter(|&k| s.bound[k]) {
            let ([e1, e2], rest) = self.springs[k];
            let len = spring::length(
                &self.end_at(ctx.model, state, &e1),
                &self.end_at(ctx.model, state, &e2),
            );
            energy += 0.5 * self.params.stiffness * (len - rest).powi(2);
            if k == 0 {
                tension = self.params.stiffness * (len - rest);
            }
        }
        vec![
            s.bound.iter().filter(|b| **b).count() as f64,
            s.events as f64,
            energy,
            tension,
            s.nearby as f64,
        ]
    }

    fn decode_state(&self, _ctx: &Ctx, bytes: &[u8]) -> Result<Box<dyn EffectState>, String> {
        let state = decode_effect_state::<TetherState>(bytes)?;
        let s = state
            .as_any()
            .downcast_ref::<TetherState>()
            .ok_or("tether state")?;
        if !(s.bound[1] && s.bound[2]) {
            return Err("the particle's springs are permanent; a state with them unbound is not the tether's".into());
        }
        Ok(state)
    }

    fn clone_box(&self) -> Box<dyn Effect> {
        Box::new(self.clone())
    }
}
