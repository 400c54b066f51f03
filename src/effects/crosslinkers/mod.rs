//! Fiber–fiber crosslinkers (`[effects.crosslinkers]`, paper §2.3, docs/MODEL.md §5): transient
//! bonds between binding spots of two fibers that form with p_on = 1 − exp(−k_on Δt) (Eq. 2) per
//! eligible pair and step, stress free in the configuration they form in, and break with Bell's
//! slip law p_off = 1 − exp(−k_off(F) Δt), k_off = k_off,0 exp(F Δx/k_BT) (Eqs. 3–4); k_off,0 = 0
//! makes them covalent. After cells have remodelled the network, the bonds formed in the
//! deformed configuration hold part of the deformation when the cells let go: the residual
//! matrix tension (experiment E5).
//!
//! No unknowns: each linker is an element between two material points of two beam elements
//! ([`linker`]), coupled in the sparsity pattern (which changes only when the bond set does) and
//! counted in P and dP/dF through its image shift when it crosses a periodic face. Events are
//! decided at the start of each solver step for the interval since the last one, from the
//! converged state, in the cells' order: bind, then unbind (a linker is not tried in the step it
//! formed in), with keyed random streams (pair of spot keys, step).
//!
//! A linker formed at the start of a step takes its reference from the converged state the step
//! began from. Over an FMU interval of several steps that state depends on the interval's F, so
//! the chained tangent carries the reference's sensitivity from the step that formed the linker
//! to the interval's end ([`Effect::add_start_coupling`], keyed by [`linker::reference_key`]).

pub mod bell;
pub mod binding_spots;
pub mod linker;

use std::collections::HashSet;

use self::bell::Bell;
use self::linker::{
    reference_key, Joint, Linker, LinkerElement, ReferenceMap, REFERENCE_COMPONENTS,
};
use super::cells::spots::{self, ElementSpan};
use super::{
    decode_effect_state, Assembly, ChainVariables, Ctx, Effect, EffectGeometry, EffectInit,
    EffectSpec, EffectState, InitCtx, OutputSpec, ParamError, ParameterSpec, StartSensitivity,
    ValueKind,
};
use crate::beam::BeamSection;
use crate::newton::ProblemError;
use crate::random;
use crate::state::RveState;
use nalgebra::Matrix3;

/// Registry entry: `[effects.crosslinkers]`.
pub const SPEC: EffectSpec = EffectSpec {
    name: "crosslinkers",
    summary:
        "transient or covalent fiber-fiber crosslinkers with Bell slip bonds (docs/MODEL.md §5)",
    outputs: &[
        OutputSpec {
            name: "bound",
            unit: None,
            kind: ValueKind::Integer,
            description: "Bound crosslinkers",
        },
        OutputSpec {
            name: "formed",
            unit: None,
            kind: ValueKind::Integer,
            description: "Crosslinkers formed since instantiation",
        },
        OutputSpec {
            name: "broken",
            unit: None,
            kind: ValueKind::Integer,
            description: "Crosslinkers broken since instantiation",
        },
        OutputSpec {
            name: "tension_mean",
            unit: Some("pN"),
            kind: ValueKind::Real,
            description: "Mean axial force of the bound crosslinkers (compression negative)",
        },
        OutputSpec {
            name: "tension_max",
            unit: Some("pN"),
            kind: ValueKind::Real,
            description: "Largest axial tension of a bound crosslinker",
        },
        OutputSpec {
            name: "pairs_tested",
            unit: None,
            kind: ValueKind::Integer,
            description: "Eligible free spot pairs a formation was drawn for, since instantiation",
        },
    ],
    parameters: &[
        ParameterSpec {
            key: "binding_rate",
            kind: ValueKind::Real,
            unit: Some("1/s"),
            start: 1e-4,
            description: "Formation rate k_on per eligible spot pair (paper Eq. 2)",
        },
        ParameterSpec {
            key: "unbinding_rate",
            kind: ValueKind::Real,
            unit: Some("1/s"),
            start: 1e-4,
            description: "Force-free unbinding rate k_off,0 of Bell's law (Eq. 4); 0: covalent",
        },
        ParameterSpec {
            key: "spot_spacing",
            kind: ValueKind::Real,
            unit: Some("um"),
            start: 0.8,
            description: "Spacing of the binding spots along the fibers",
        },
        ParameterSpec {
            key: "min_length",
            kind: ValueKind::Real,
            unit: Some("um"),
            start: 0.3,
            description: "Smallest spot distance at which a linker forms",
        },
        ParameterSpec {
            key: "max_length",
            kind: ValueKind::Real,
            unit: Some("um"),
            start: 0.7,
            description: "Largest spot distance at which a linker forms",
        },
        ParameterSpec {
            key: "truss",
            kind: ValueKind::Boolean,
            unit: None,
            start: 0.0,
            description: "Pin-jointed truss linkers instead of rigidly joined beams",
        },
        ParameterSpec {
            key: "binding_start",
            kind: ValueKind::Real,
            unit: Some("s"),
            start: 0.0,
            description: "Linkers form only from this time on (k_on = 0 before; the E5 protocol lets them form in the homeostatic state)",
        },
    ],
    requires: &[],
    build,
};

crate::effects::call_counter!(
    "Calls into this module on the current thread (see [`super::drag::calls`])."
);

/// Parameters of `[effects.crosslinkers]`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CrosslinkersParams {
    /// Spacing of the binding spots along the fibers (µm).
    pub spot_spacing: f64,
    /// Smallest spot distance at which a linker forms (µm).
    pub min_length: f64,
    /// Largest spot distance at which a linker forms (µm).
    pub max_length: f64,
    /// Formation rate k_on per eligible pair (1/s, Eq. 2).
    pub binding_rate: f64,
    /// Force-free unbinding rate k_off,0 (1/s, Eq. 4); 0 makes the linkers covalent.
    pub unbinding_rate: f64,
    /// Bell's bond length Δx (µm).
    pub bond_length: f64,
    /// Thermal energy k_BT (pN·µm).
    pub thermal_energy: f64,
    /// Pin-jointed truss linkers instead of rigidly joined beams.
    pub truss: bool,
    /// Linker diameter (µm); default the fibers'.
    pub diameter: Option<f64>,
    /// Linker Young's modulus (Pa); default the fibers'.
    pub youngs_modulus: Option<f64>,
    /// Linker Poisson ratio, used when `diameter` or `youngs_modulus` is given.
    pub poisson_ratio: f64,
    /// No linker forms before this time (s): k_on = 0 until then, the protocol of E5 in which
    /// linkers form in the homeostatic state rather than while the cells first contract.
    pub binding_start: f64,
}

impl Default for CrosslinkersParams {
    fn default() -> Self {
        Self {
            spot_spacing: 0.8,
            min_length: 0.3,
            max_length: 0.7,
            binding_rate: 1e-4,
            unbinding_rate: 1e-4,
            bond_length: bell::BOND_LENGTH,
            thermal_energy: bell::THERMAL_ENERGY,
            truss: false,
            diameter: None,
            youngs_modulus: None,
            poisson_ratio: 0.3,
            binding_start: 0.0,
        }
    }
}

fn build(table: &toml::Table) -> Result<Box<dyn Effect>, ParamError> {
    let p: CrosslinkersParams = super::parse_params(table)?;
    let positive = |key: &str, v: f64, unit: &str| {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(ParamError::new(
                key,
                format!("must be finite and positive ({unit}), got {v}"),
            ))
        }
    };
    let non_negative = |key: &str, v: f64, unit: &str| {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(ParamError::new(
                key,
                format!("must be finite and ≥ 0 ({unit}), got {v}"),
            ))
        }
    };
    positive("spot_spacing", p.spot_spacing, "µm")?;
    positive("min_length", p.min_length, "µm")?;
    positive("max_length", p.max_length, "µm")?;
    if p.min_length > p.max_length {
        return Err(ParamError::new(
            "max_length",
            format!(
                "must be at least min_length = {} µm, got {}",
                p.min_length, p.max_length
            ),
        ));
    }
    non_negative("binding_rate", p.binding_rate, "1/s")?;
    non_negative("unbinding_rate", p.unbinding_rate, "1/s")?;
    non_negative("binding_start", p.binding_start, "s")?;
    positive("bond_length", p.bond_length, "µm")?;
    positive("thermal_energy", p.thermal_energy, "pN·µm")?;
    if let Some(d) = p.diameter {
        positive("diameter", d, "µm")?;
    }
    if let Some(e) = p.youngs_modulus {
        positive("youngs_modulus", e, "Pa")?;
    }
    if !(p.poisson_ratio > -1.0 && p.poisson_ratio <= 0.5) {
        return Err(ParamError::new(
            "poisson_ratio",
            format!("must lie in (−1, 0.5], got {}", p.poisson_ratio),
        ));
    }
    Ok(Box::new(Crosslinkers::new(p)))
}

/// Work counters of the crosslinkers (cumulative, part of the state).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CrosslinkerCounters {
    /// Linkers formed.
    pub formed: u64,
    /// Linkers broken.
    pub broken: u64,
    /// Eligible free pairs a formation was drawn for.
    pub pairs_tested: u64,
    /// Steps whose events changed the bond set (the sparsity pattern follows).
    pub topology_changes: u64,
}

/// The persistent state of the crosslinkers.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CrosslinkersState {
    /// The bound linkers, in order of formation.
    pub linkers: Vec<Linker>,
    /// Time up to which the kinetics were applied (s).
    pub clock: f64,
    /// Work counters.
    pub counters: CrosslinkerCounters,
}

/// The crosslinkers effect: parameters, the linkers' section, the elements' spans and the step's
/// workspace.
#[derive(Clone, Debug)]
pub struct Crosslinkers {
    params: CrosslinkersParams,
    section: BeamSection,
    spans: Vec<ElementSpan>,
    /// The linkers this step's kinetics formed from the start state (index in the state, and how
    /// their reference depends on that state): they make the step depend on where it started.
    formed: Vec<(usize, ReferenceMap)>,
}

/// Sub-stream of the formation draws of a pair.
const BIND: u64 = 0;
/// Sub-stream of the unbinding draws of a linker.
const UNBIND: u64 = 1;

/// The random-stream entity of a spot pair.
fn pair_entity(a: u64, b: u64) -> u64 {
    a.wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(31) ^ b
}

impl Crosslinkers {
    /// The effect with these parameters (section and spans set in [`Effect::init`]).
    pub fn new(params: CrosslinkersParams) -> Self {
        Self {
            params,
            section: BeamSection::collagen(),
            spans: Vec::new(),
            formed: Vec::new(),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &CrosslinkersParams {
        &self.params
    }

    fn bell(&self) -> Bell {
        Bell {
            rate: self.params.unbinding_rate,
            bond_length: self.params.bond_length,
            thermal_energy: self.params.thermal_energy,
        }
    }

    fn element<'a>(&'a self, ctx: &Ctx<'a>) -> LinkerElement<'a> {
        LinkerElement {
            model: ctx.model,
            section: &self.section,
            joint: if self.params.truss {
                Joint::Pin
            } else {
                Joint::Rigid
            },
        }
    }

    /// The events of the interval (t₀, t₁] at the converged `state` (its time is t₁): formation
    /// at free eligible pairs, then unbinding of the linkers that existed before. Returns the
    /// number formed: they are the last of the state's linkers.
    fn kinetics(&self, ctx: &Ctx, state: &mut RveState, dt: f64) -> Result<usize, ProblemError> {
        let mut own = ctx.own::<CrosslinkersState>(state)?.clone();
        let element = self.element(ctx);
        let p = &self.params;
        let existing = own.linkers.len();
        let mut changed = false;
        let mut formed = 0;
        // 1. Formation, over the part of the interval from `binding_start` on (the whole
        // interval once it has passed: the same arithmetic as without a start time).
        let t0 = state.time - dt;
        let binding_dt = if t0 >= p.binding_start {
            dt
        } else {
            (state.time - p.binding_start).max(0.0)
        };
        let p_on = -(-p.binding_rate * binding_dt).exp_m1();
        if p_on > 0.0 {
            let set = binding_spots::spots(ctx.model, state, &self.spans, p.spot_spacing);
            let pairs =
                binding_spots::eligible_pairs(ctx.model, state, &set, p.min_length, p.max_length);
            let mut occupied: HashSet<u64> = own.linkers.iter().flat_map(|l| l.spots).collect();
            let mut won = Vec::new();
            for pair in &pairs {
                let (ka, kb) = (set.keys[pair.a], set.keys[pair.b]);
                if occupied.contains(&ka) || occupied.contains(&kb) {
                    continue;
                }
                own.counters.pairs_tested += 1;
                let u = random::uniform_open0(&mut ctx.stream(
                    "crosslinkers",
                    pair_entity(ka, kb),
                    BIND,
                ));
                if u <= p_on {
                    won.push((u, *pair));
                }
            }
            // At most one linker per spot: the earliest draws win.
            won.sort_by(|x, y| {
                x.0.total_cmp(&y.0)
                    .then(set.keys[x.1.a].cmp(&set.keys[y.1.a]))
                    .then(set.keys[x.1.b].cmp(&set.keys[y.1.b]))
                    .then(x.1.shift.cmp(&y.1.shift))
            });
            for (_, pair) in won {
                let (ka, kb) = (set.keys[pair.a], set.keys[pair.b]);
                if occupied.contains(&ka) || occupied.contains(&kb) {
                    continue;
                }
                occupied.insert(ka);
                occupied.insert(kb);
                own.linkers.push(element.form(
                    state,
                    [ka, kb],
                    set.elements[pair.a] as usize,
                    set.xi[pair.a],
                    set.elements[pair.b] as usize,
                    set.xi[pair.b],
                    pair.shift,
                ));
                own.counters.formed += 1;
                formed += 1;
                changed = true;
            }
        }
        // 2. Unbinding of the linkers that existed at the start of the interval.
        let bell = self.bell();
        if bell.rate > 0.0 {
            let mut keep = Vec::with_capacity(own.linkers.len());
            for (i, l) in own.linkers.drain(..).enumerate() {
                if i < existing {
                    let force = element.tension(state, &l)?;
                    let mut rng =
                        ctx.stream("crosslinkers", pair_entity(l.spots[0], l.spots[1]), UNBIND);
                    if random::event(&mut rng, bell.rate(force), dt) {
                        own.counters.broken += 1;
                        changed = true;
                        continue;
                    }
                }
                keep.push(l);
            }
            own.linkers = keep;
        }
        if changed {
            own.counters.topology_changes += 1;
        }
        own.clock = state.time;
        *ctx.own_mut::<CrosslinkersState>(state)? = own;
        Ok(formed)
    }
}

impl Effect for Crosslinkers {
    fn name(&self) -> &'static str {
        "crosslinkers"
    }

    fn init(&mut self, ctx: &InitCtx) -> Result<EffectInit, String> {
        count();
        let model = ctx.model;
        self.spans = spots::element_spans(model);
        let p = &self.params;
        self.section = if p.diameter.is_none() && p.youngs_modulus.is_none() {
            model.section
        } else {
            let d = p.diameter.unwrap_or_else(|| model.section_diameter());
            let area = std::f64::consts::PI * d * d / 4.0;
            let e = p.youngs_modulus.unwrap_or(model.section.ea / area);
            BeamSection::circular(d, e, p.poisson_ratio)
                .map_err(|e| format!("crosslinker section: {e}"))?
        };
        Ok(EffectInit {
            points: Vec::new(),
            state: Box::new(CrosslinkersState::default()),
        })
    }

    fn couplings(&self, ctx: &Ctx, state: &RveState, out: &mut Vec<Vec<usize>>) {
        count();
        let Ok(s) = ctx.own::<CrosslinkersState>(state) else {
            return;
        };
        for l in &s.linkers {
            let mut nodes = ctx.model.elements[l.elements[0] as usize].nodes.clone();
            nodes.extend_from_slice(&ctx.model.elements[l.elements[1] as usize].nodes);
            out.push(nodes);
        }
    }

    fn begin_step(&mut self, ctx: &Ctx, state: &mut RveState) -> Result<(), ProblemError> {
        count();
        let clock = ctx.own::<CrosslinkersState>(state)?.clock;
        self.formed.clear();
        if state.time > clock && ctx.step.opens_interval {
            let formed = self.kinetics(ctx, state, state.time - clock)?;
            let s = ctx.own::<CrosslinkersState>(state)?;
            let element = self.element(ctx);
            let first = s.linkers.len() - formed;
            let maps = (first..s.linkers.len())
                .map(|i| (i, element.reference_map(state, &s.linkers[i])))
                .collect();
            self.formed = maps;
        }
        Ok(())
    }

    fn assemble(
        &self,
        ctx: &Ctx,
        state: &RveState,
        out: &mut Assembly,
    ) -> Result<(), ProblemError> {
        count();
        let s = ctx.own::<CrosslinkersState>(state)?;
        let element = self.element(ctx);
        let mut energy = 0.0;
        for l in &s.linkers {
            energy += element.assemble(state, l, out)?;
        }
        out.add_energy(energy);
        Ok(())
    }

    fn add_start_coupling(
        &self,
        ctx: &Ctx,
        state: &RveState,
        start: &StartSensitivity,
        variables: &mut ChainVariables,
        out: &mut [f64],
        stress: &mut Matrix3<f64>,
    ) -> Result<(), ProblemError> {
        // The references this step took from its start state, δref = ∂ref/∂sₙ·δsₙ, recorded for
        // the rest of the interval (a linker formed in its second step still holds that
        // reference in its last); then every linker whose reference moved changes its forces,
        // and across a periodic face P at fixed unknowns.
        let s = ctx.own::<CrosslinkersState>(state)?;
        let column = start.column;
        for (index, map) in &self.formed {
            let l = s.linkers.get(*index).ok_or_else(|| {
                ProblemError(format!(
                    "crosslinkers: linker {index} formed in the step is gone"
                ))
            })?;
            let dref = map.variation(ctx.model, start.du, &start.df);
            for (c, v) in dref.iter().enumerate() {
                variables.entry(reference_key(l, c)).or_insert([0.0; 9])[column] = *v;
            }
        }
        if variables.is_empty() {
            return Ok(());
        }
        let element = self.element(ctx);
        for l in &s.linkers {
            let mut dref = [0.0; REFERENCE_COMPONENTS];
            for (c, d) in dref.iter_mut().enumerate() {
                if let Some(v) = variables.get(&reference_key(l, c)) {
                    *d = v[column];
                }
            }
            if dref.iter().all(|d| *d == 0.0) {
                continue;
            }
            element
                .add_reference_change(state, l, &dref, out, stress)
                .map_err(|e| ProblemError(format!("crosslinkers: {}", e.0)))?;
        }
        Ok(())
    }

    fn outputs(&self, ctx: &Ctx, state: &RveState) -> Vec<f64> {
        let Ok(s) = ctx.own::<CrosslinkersState>(state) else {
            return vec![0.0; SPEC.outputs.len()];
        };
        let element = self.element(ctx);
        let (mut sum, mut max) = (0.0, 0.0f64);
        for l in &s.linkers {
            let f = element.tension(state, l).unwrap_or(0.0);
            sum += f;
            max = max.max(f);
        }
        let n = s.linkers.len();
        let c = &s.counters;
        vec![
            n as f64,
            c.formed as f64,
            c.broken as f64,
            if n > 0 { sum / n as f64 } else { 0.0 },
            max,
            c.pairs_tested as f64,
        ]
    }

    fn geometry(&self, ctx: &Ctx, state: &RveState) -> Option<EffectGeometry> {
        let s = ctx.own::<CrosslinkersState>(state).ok()?;
        let element = self.element(ctx);
        let mut g = EffectGeometry::default();
        let mut force = Vec::new();
        for l in &s.linkers {
            let (a, b) = element.positions(state, l);
            let i = g.points.len();
            g.points.push(a);
            g.points.push(b);
            g.cells.push(vec![i, i + 1]);
            force.push(element.tension(state, l).unwrap_or(0.0));
        }
        g.cell_data = vec![("tension_pN", force)];
        Some(g)
    }

    fn decode_state(&self, ctx: &Ctx, bytes: &[u8]) -> Result<Box<dyn EffectState>, String> {
        let state = decode_effect_state::<CrosslinkersState>(bytes)?;
        let s = state
            .as_any()
            .downcast_ref::<CrosslinkersState>()
            .ok_or("crosslinkers state")?;
        if !(s.clock.is_finite() && s.clock >= 0.0) {
            return Err(format!("clock {} s", s.clock));
        }
        let element = self.element(ctx);
        let mut spots = HashSet::new();
        for (i, l) in s.linkers.iter().enumerate() {
            element
                .check(l)
                .map_err(|why| format!("linker {i}: {why}"))?;
            if !l.spots.iter().all(|k| spots.insert(*k)) {
                return Err(format!("linker {i}: a spot of {:?} held twice", l.spots));
            }
        }
        Ok(state)
    }

    fn clone_box(&self) -> Box<dyn Effect> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::StreamKey;

    /// The lifetime (s) of a linker on `spots` under a constant `force` from step 1 on, drawn
    /// as the effect draws it: one Bell event per step from the keyed unbinding stream.
    fn lifetime(bell: &Bell, spots: [u64; 2], force: f64, dt: f64) -> f64 {
        let mut step = 1;
        loop {
            let mut rng = random::stream(&StreamKey {
                seed: 42,
                effect: "crosslinkers",
                entity: pair_entity(spots[0], spots[1]),
                step,
                sub: UNBIND,
            });
            if random::event(&mut rng, bell.rate(force), dt) {
                return step as f64 * dt;
            }
            step += 1;
        }
    }

    #[test]
    fn lifetimes_at_fixed_force_are_exponential_with_mean_one_over_bell_rate() {
        let bell = Bell {
            rate: 1e-3,
            bond_length: bell::BOND_LENGTH,
            thermal_energy: bell::THERMAL_ENERGY,
        };
        let n = 3000;
        for force in [-40.0, 0.0, 10.0, 40.0] {
            let k = bell.rate(force);
            let dt = 0.01 / k;
            let mut t: Vec<f64> = (0..n)
                .map(|i| lifetime(&bell, [7 * i as u64, (1u64 << 33) + i as u64], force, dt))
                .collect();
            t.sort_by(f64::total_cmp);
            // Kolmogorov–Smirnov against the exact law of a lifetime counted in steps,
            // P(T ≤ jΔt) = 1 − exp(−k jΔt) (the exponential at the step times); 5 % level.
            let mut d: f64 = 0.0;
            for (i, &ti) in t.iter().enumerate() {
                let last_of_tie = i + 1 == n || t[i + 1] > ti;
                if last_of_tie {
                    let cdf = -(-k * ti).exp_m1();
                    d = d.max(((i + 1) as f64 / n as f64 - cdf).abs());
                }
                if i == 0 || t[i - 1] < ti {
                    let below = -(-k * (ti - dt)).exp_m1();
                    d = d.max((i as f64 / n as f64 - below).abs());
                }
            }
            let critical = 1.358 / (n as f64).sqrt();
            assert!(
                d < critical,
                "F = {force} pN: KS D = {d:.4} ≥ {critical:.4}"
            );
            // The mean against 1/k (the step grid adds Δt/(1 − e^{−kΔt}) − 1/k ≈ Δt/2).
            let mean = t.iter().sum::<f64>() / n as f64;
            let exact = dt / (-(-k * dt).exp_m1());
            let sigma = exact / (n as f64).sqrt();
            assert!(
                (mean - exact).abs() < 4.0 * sigma,
                "F = {force} pN: mean {mean:.4e} s, expected {exact:.4e} ± {sigma:.1e}"
            );
            assert!((exact - 1.0 / k).abs() < 0.006 / k);
        }
        // Compression counts as no force.
        assert_eq!(bell.rate(-40.0), bell.rate(0.0));
    }
}
