//! Cells (`[effects.cells]`, paper §2.4, docs/MODEL.md §6): point-like cells that bind to the
//! fibers through focal adhesions of integrin clusters with catch–slip bonds and pull on them
//! through contracting stress fibers, until the constrained tissue holds a homeostatic tension.
//!
//! Unknowns: the cell centres (three translational unknowns each, points of the effect), moved
//! overdamped — drag 6πηR on the motion relative to the affinely deforming fluid — by the sum of
//! their stress-fiber forces. Elements: one per focal adhesion, between its cell centre and its
//! spot on a beam element (seen through the image the search found it in, so an adhesion across a
//! periodic face counts in P and dP/dF); its energy is that of the FA's parallel stress fibers,
//! W = Σⱼ ½k_SF(ℓ − ℓ₀ⱼ)₊² (tension only).
//!
//! Chemistry (binding, unbinding, re-forming, dissolving, contraction; [`focal_adhesion`]) is
//! applied at the start of each solver step for the interval since the last one, from the
//! converged state of its end and with keyed random streams; the mechanics of a step is solved
//! with the bond set and rest lengths frozen.

pub mod catch_slip;
pub mod focal_adhesion;
pub mod placement;
pub mod spots;

use std::collections::HashSet;

use nalgebra::{Matrix3, Vector3};

use self::catch_slip::CatchSlip;
use self::focal_adhesion::{contract, step_cluster, FocalAdhesion, IntegrinCluster, Kinetics};
use self::spots::ElementSpan;
use super::spring::{self, End};
use super::{
    decode_effect_state, Assembly, ChainVariables, Ctx, Effect, EffectGeometry, EffectInit,
    EffectSpec, EffectState, InitCtx, OutputSpec, ParamError, ParameterSpec, SearchRequest,
    StartSensitivity, ValueKind,
};
use crate::homogenize::voigt9;
use crate::newton::ProblemError;
use crate::random;
use crate::state::RveState;

/// Registry entry: `[effects.cells]`.
pub const SPEC: EffectSpec = EffectSpec {
    name: "cells",
    summary: "cells with focal adhesions, catch-slip integrin clusters and contracting stress fibers (docs/MODEL.md §6)",
    outputs: &[
        OutputSpec { name: "count", unit: None, kind: ValueKind::Integer, description: "Number of cells" },
        OutputSpec { name: "focal_adhesions", unit: None, kind: ValueKind::Integer, description: "Focal adhesions (with at least one bound cluster)" },
        OutputSpec { name: "clusters", unit: None, kind: ValueKind::Integer, description: "Bound integrin clusters (each with its stress fiber)" },
        OutputSpec { name: "integrins", unit: None, kind: ValueKind::Integer, description: "Bound integrins" },
        OutputSpec {
            name: "integrin_force_mean",
            unit: Some("pN"),
            kind: ValueKind::Real,
            description: "Mean force per bound integrin, F_SF / N_bonded averaged over bound integrins (paper Eq. 5)",
        },
        OutputSpec { name: "integrin_force_max", unit: Some("pN"), kind: ValueKind::Real, description: "Largest force per bound integrin" },
        OutputSpec {
            name: "stress_fiber_force_mean",
            unit: Some("pN"),
            kind: ValueKind::Real,
            description: "Mean tension of the stress fibers of bound clusters",
        },
        OutputSpec { name: "tension", unit: Some("pN"), kind: ValueKind::Real, description: "Summed tension of all stress fibers" },
        OutputSpec {
            name: "spots_tested",
            unit: None,
            kind: ValueKind::Integer,
            description: "Integrin binding spots whose distance to a cell was evaluated, since instantiation",
        },
        OutputSpec { name: "adhesions_formed", unit: None, kind: ValueKind::Integer, description: "Focal adhesions formed since instantiation" },
        OutputSpec {
            name: "adhesions_dissolved",
            unit: None,
            kind: ValueKind::Integer,
            description: "Focal adhesions dissolved since instantiation",
        },
    ],
    parameters: &[
        ParameterSpec {
            key: "density",
            kind: ValueKind::Real,
            unit: None,
            start: 5e5,
            description: "Cell density (cells/ml); the count is density x volume, rounded up",
        },
        ParameterSpec {
            key: "binding_rate",
            kind: ValueKind::Real,
            unit: Some("1/s"),
            start: 0.1,
            description: "Binding rate k_on of focal adhesions, clusters and integrins",
        },
        ParameterSpec {
            key: "stress_fiber_stiffness",
            kind: ValueKind::Real,
            unit: Some("pN/um"),
            start: 1000.0,
            description: "Stiffness of each stress fiber",
        },
        ParameterSpec {
            key: "contraction_speed",
            kind: ValueKind::Real,
            unit: Some("um/s"),
            start: 0.1,
            description: "Shortening speed of the stress fibers' rest lengths",
        },
        ParameterSpec {
            key: "disrupt_time",
            kind: ValueKind::Real,
            unit: Some("s"),
            start: 1e300,
            description: "From this time on k_on = 0 (actomyosin disrupted, the residual-tension protocol)",
        },
        ParameterSpec {
            key: "chemistry_substeps",
            kind: ValueKind::Integer,
            unit: None,
            start: 1.0,
            description: "Sub-steps of the bond kinetics per mechanical step (at frozen forces)",
        },
    ],
    requires: &["drag"],
    build,
};

crate::effects::call_counter!(
    "Calls into this module on the current thread (see [`super::drag::calls`])."
);

/// Parameters of `[effects.cells]`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CellsParams {
    /// Cell density (cells/ml); the count is density × volume rounded up. Default when neither
    /// `count` nor `positions` is given: 5e5.
    pub density: Option<f64>,
    /// Number of cells, placed at random.
    pub count: Option<usize>,
    /// Explicit cell positions (µm, reference box).
    pub positions: Vec<[f64; 3]>,
    /// Cell radius R (µm).
    pub radius: f64,
    /// Half-width ΔR of the binding shell [R − ΔR, R + ΔR] (µm).
    pub shell: f64,
    /// Spacing of integrin binding spots along the fibers (µm).
    pub spot_spacing: f64,
    /// Binding rate k_on^{c−f} (1/s): adhesions per free eligible spot, clusters, integrins.
    pub binding_rate: f64,
    /// Largest number of focal adhesions per cell.
    pub max_focal_adhesions: usize,
    /// Integrin clusters per focal adhesion.
    pub clusters_per_adhesion: usize,
    /// Integrins per cluster.
    pub integrins_per_cluster: u8,
    /// Stress-fiber stiffness k_SF (pN/µm).
    pub stress_fiber_stiffness: f64,
    /// Rest-length shortening speed ċ (µm/s).
    pub contraction_speed: f64,
    /// No shortening while the stress fiber is at most this many R long.
    pub min_length_factor: f64,
    /// Viscosity of the fluid the cells move in (Pa·s); set it equal to `[effects.drag]`'s.
    pub viscosity: f64,
    /// The catch–slip lifetime law (paper Eq. 6).
    pub catch_slip: CatchSlip,
    /// From this time on (s) the binding rate is 0 (actomyosin disrupted); default never.
    pub disrupt_time: f64,
    /// Sub-steps of the bond kinetics within one mechanical step, at frozen forces.
    pub chemistry_substeps: usize,
    /// Skin of the spatial search (µm).
    pub search_skin: f64,
}

impl Default for CellsParams {
    fn default() -> Self {
        Self {
            density: None,
            count: None,
            positions: Vec::new(),
            radius: 12.0,
            shell: 3.0,
            spot_spacing: 0.05,
            binding_rate: 0.1,
            max_focal_adhesions: 65,
            clusters_per_adhesion: 50,
            integrins_per_cluster: 20,
            stress_fiber_stiffness: 1000.0,
            contraction_speed: 0.1,
            min_length_factor: 1.01,
            viscosity: super::drag::WATER_VISCOSITY,
            catch_slip: CatchSlip::default(),
            disrupt_time: f64::INFINITY,
            chemistry_substeps: 1,
            search_skin: 2.0,
        }
    }
}

fn build(table: &toml::Table) -> Result<Box<dyn Effect>, ParamError> {
    let p: CellsParams = super::parse_params(table)?;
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
    let given = [
        p.density.is_some(),
        p.count.is_some(),
        !p.positions.is_empty(),
    ]
    .iter()
    .filter(|g| **g)
    .count();
    if given > 1 {
        return Err(ParamError::new(
            "density",
            "give one of density, count and positions",
        ));
    }
    if let Some(d) = p.density {
        positive("density", d, "cells/ml")?;
    }
    if p.count == Some(0) {
        return Err(ParamError::new("count", "must be at least 1"));
    }
    if let Some(x) = p.positions.iter().flatten().find(|v| !v.is_finite()) {
        return Err(ParamError::new(
            "positions",
            format!("must be finite (µm), got {x}"),
        ));
    }
    positive("radius", p.radius, "µm")?;
    if !(p.shell.is_finite() && p.shell >= 0.0 && p.shell < p.radius) {
        return Err(ParamError::new(
            "shell",
            format!("must lie in [0, radius) (µm), got {}", p.shell),
        ));
    }
    positive("spot_spacing", p.spot_spacing, "µm")?;
    if !(p.binding_rate.is_finite() && p.binding_rate >= 0.0) {
        return Err(ParamError::new(
            "binding_rate",
            format!("must be finite and ≥ 0 (1/s), got {}", p.binding_rate),
        ));
    }
    for (key, v) in [
        ("max_focal_adhesions", p.max_focal_adhesions),
        ("clusters_per_adhesion", p.clusters_per_adhesion),
    ] {
        if v == 0 {
            return Err(ParamError::new(key, "must be at least 1"));
        }
    }
    if p.clusters_per_adhesion > 64 {
        return Err(ParamError::new(
            "clusters_per_adhesion",
            format!(
                "at most 64 (random streams are keyed by spot and cluster), got {}",
                p.clusters_per_adhesion
            ),
        ));
    }
    if p.integrins_per_cluster == 0 {
        return Err(ParamError::new(
            "integrins_per_cluster",
            "must be at least 1",
        ));
    }
    positive("stress_fiber_stiffness", p.stress_fiber_stiffness, "pN/µm")?;
    if !(p.contraction_speed.is_finite() && p.contraction_speed >= 0.0) {
        return Err(ParamError::new(
            "contraction_speed",
            format!("must be finite and ≥ 0 (µm/s), got {}", p.contraction_speed),
        ));
    }
    positive("min_length_factor", p.min_length_factor, "1")?;
    positive("viscosity", p.viscosity, "Pa·s")?;
    p.catch_slip
        .check()
        .map_err(|(k, m)| ParamError::new(format!("catch_slip.{k}"), m))?;
    if p.disrupt_time.is_nan() {
        return Err(ParamError::new(
            "disrupt_time",
            "must be a time (s), not NaN",
        ));
    }
    if p.chemistry_substeps == 0 || p.chemistry_substeps > 1000 {
        return Err(ParamError::new(
            "chemistry_substeps",
            format!("must lie in 1..=1000, got {}", p.chemistry_substeps),
        ));
    }
    if !(p.search_skin.is_finite() && p.search_skin >= 0.0) {
        return Err(ParamError::new(
            "search_skin",
            format!("must be finite and ≥ 0 (µm), got {}", p.search_skin),
        ));
    }
    Ok(Box::new(Cells::new(p)))
}

/// Work counters of the cells (cumulative, part of the state).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CellCounters {
    /// Spots whose distance to a cell centre was evaluated.
    pub spots_tested: u64,
    /// Focal adhesions formed.
    pub adhesions_formed: u64,
    /// Focal adhesions dissolved.
    pub adhesions_dissolved: u64,
    /// Integrins that bound (a re-formed cluster counts one).
    pub integrins_bound: u64,
    /// Integrins that unbound.
    pub integrins_unbound: u64,
    /// Clusters re-formed in existing adhesions.
    pub clusters_reformed: u64,
    /// Clusters dissolved.
    pub clusters_dissolved: u64,
}

/// The persistent state of the cells (their centres are nodes of the RVE state).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CellsState {
    /// The focal adhesions of all cells.
    pub adhesions: Vec<FocalAdhesion>,
    /// Time up to which the kinetics were applied (s).
    pub clock: f64,
    /// Work counters.
    pub counters: CellCounters,
}

/// The cells effect: parameters, the elements' spans along their fibers, and the step's workspace.
#[derive(Clone, Debug)]
pub struct Cells {
    params: CellsParams,
    spans: Vec<ElementSpan>,
    /// Cell centres at the step start after the affine predictor (µm), and the step (s).
    start: Vec<Vector3<f64>>,
    dt: f64,
    /// Stress fibers whose rest length this step's kinetics took from the start state's geometry
    /// (new adhesions, re-formed clusters): they make the step depend on where it started.
    formed: Vec<FormedRest>,
}

/// Stress fibers of one adhesion whose rest lengths were set from the start state: ℓ₀ = ℓ(sₙ) − ċΔt.
#[derive(Clone, Debug)]
struct FormedRest {
    /// Index of the adhesion in the state.
    adhesion: usize,
    /// Its clusters concerned.
    clusters: Vec<usize>,
    /// Direction from the cell to the spot at the start state.
    direction: Vector3<f64>,
    /// The nodes ℓ(sₙ) depends on, with image shifts and signed weights (−1 for the cell).
    nodes: Vec<spring::NodeWeight>,
}

/// One integrin cluster's key: its adhesion's spot and its index (at most 64 clusters per
/// adhesion, checked with the parameters), for its random streams and its chain variables.
fn cluster_key(spot: u64, cluster: usize) -> u64 {
    spot.wrapping_mul(64).wrapping_add(cluster as u64)
}

impl Cells {
    /// The effect with these parameters (cells placed in [`Effect::init`]).
    pub fn new(params: CellsParams) -> Self {
        Self {
            params,
            spans: Vec::new(),
            start: Vec::new(),
            dt: 0.0,
            formed: Vec::new(),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &CellsParams {
        &self.params
    }

    fn kinetics(&self, binding_rate: f64) -> Kinetics {
        let p = &self.params;
        Kinetics {
            integrins_per_cluster: p.integrins_per_cluster,
            binding_rate,
            catch_slip: p.catch_slip,
            stiffness: p.stress_fiber_stiffness,
            contraction_speed: p.contraction_speed,
            min_length: p.min_length_factor * p.radius,
        }
    }

    /// Drag coefficient of a cell, 6πηR (pN·s/µm).
    fn drag(&self) -> f64 {
        6.0 * std::f64::consts::PI * self.params.viscosity * self.params.radius
    }

    fn ends(&self, ctx: &Ctx, state: &RveState, fa: &FocalAdhesion) -> (End, End) {
        let cell = End::point(state, ctx.points.start + fa.cell as usize);
        let spot = End::on_element(ctx.model, state, fa.element as usize, fa.xi, &fa.shift);
        (cell, spot)
    }

    /// The kinetics of the interval (t₀, t₁] at the converged state `state` (its time is t₁):
    /// new adhesions, cluster kinetics, dissolution, contraction, in `chemistry_substeps` pieces.
    fn kinetics_step(
        &self,
        ctx: &Ctx,
        state: &mut RveState,
        t0: f64,
        t1: f64,
    ) -> Result<std::collections::BTreeMap<u64, Vec<usize>>, ProblemError> {
        let mut formed: std::collections::BTreeMap<u64, Vec<usize>> =
            std::collections::BTreeMap::new();
        let n_sub = self.params.chemistry_substeps;
        let h = (t1 - t0) / n_sub as f64;
        // Lengths of the existing adhesions (frozen over the interval).
        let mut own = ctx.own::<CellsState>(state)?.clone();
        let mut lengths: Vec<f64> = own
            .adhesions
            .iter()
            .map(|fa| {
                let (a, b) = self.ends(ctx, state, fa);
                spring::length(&a, &b)
            })
            .collect();
        let num_cells = ctx.points.len();
        let p = &self.params;
        for sub in 0..n_sub {
            let (s0, s1) = (t0 + h * sub as f64, t0 + h * (sub + 1) as f64);
            let binding_dt = (s1.min(p.disrupt_time) - s0).max(0.0);
            let kin = self.kinetics(p.binding_rate);
            let p_on = -(-p.binding_rate * binding_dt).exp_m1();
            let existing = own.adhesions.len();
            // 1. New adhesions at free eligible spots, while a cell has fewer than the maximum.
            if p_on > 0.0 {
                let search = ctx
                    .search
                    .ok_or_else(|| ProblemError("cells: the spatial search is missing".into()))?;
                let mut occupied: HashSet<u64> = own.adhesions.iter().map(|fa| fa.spot).collect();
                let mut per_cell = vec![0usize; num_cells];
                for fa in &own.adhesions {
                    per_cell[fa.cell as usize] += 1;
                }
                for cell in 0..num_cells {
                    let room = p.max_focal_adhesions.saturating_sub(per_cell[cell]);
                    if room == 0 {
                        continue;
                    }
                    let centre = state.nodes.positions[ctx.points.start + cell];
                    let mut won: Vec<(f64, spots::Spot)> = Vec::new();
                    let tested = spots::for_each_in_shell(
                        ctx.model,
                        state,
                        &self.spans,
                        search,
                        p.spot_spacing,
                        &centre,
                        p.radius - p.shell,
                        p.radius + p.shell,
                        |spot| {
                            if occupied.contains(&spot.key) {
                                return;
                            }
                            let u = random::uniform_open0(&mut ctx.stream(
                                "cells",
                                spot.key,
                                4 * sub as u64,
                            ));
                            if u <= p_on {
                                won.push((u, spot));
                            }
                        },
                    );
                    own.counters.spots_tested += tested;
                    // The same spot seen through two images of its element: keep the nearer.
                    won.sort_by(|a, b| {
                        a.0.total_cmp(&b.0)
                            .then(a.1.key.cmp(&b.1.key))
                            .then(a.1.distance.total_cmp(&b.1.distance))
                    });
                    for (_, spot) in won {
                        if per_cell[cell] >= p.max_focal_adhesions {
                            break;
                        }
                        if !occupied.insert(spot.key) {
                            continue;
                        }
                        per_cell[cell] += 1;
                        own.counters.adhesions_formed += 1;
                        own.counters.integrins_bound += p.clusters_per_adhesion as u64;
                        formed.insert(spot.key, (0..p.clusters_per_adhesion).collect());
                        own.adhesions.push(FocalAdhesion {
                            cell: cell as u32,
                            element: spot.element,
                            xi: spot.xi,
                            shift: spot.shift,
                            spot: spot.key,
                            clusters: vec![
                                IntegrinCluster {
                                    bound: 1,
                                    rest_length: spot.distance
                                };
                                p.clusters_per_adhesion
                            ],
                        });
                        lengths.push(spot.distance);
                    }
                }
            }
            // 2. Cluster kinetics of the adhesions that existed at the start of the sub-step.
            for (fa, &len) in own.adhesions.iter_mut().zip(&lengths).take(existing) {
                for (j, c) in fa.clusters.iter_mut().enumerate() {
                    let entity = cluster_key(fa.spot, j);
                    let mut bind = ctx.stream("cells", entity, 4 * sub as u64 + 1);
                    let mut unbind = ctx.stream("cells", entity, 4 * sub as u64 + 2);
                    let ev = step_cluster(c, &kin, len, h, binding_dt, &mut bind, &mut unbind);
                    if ev.reformed > 0 {
                        formed.entry(fa.spot).or_default().push(j);
                    }
                    own.counters.integrins_bound += ev.bound;
                    own.counters.integrins_unbound += ev.unbound;
                    own.counters.clusters_reformed += ev.reformed;
                    own.counters.clusters_dissolved += ev.dissolved;
                }
            }
            // 3. Adhesions without a bound cluster dissolve (their spots become free).
            let mut k = 0;
            while k < own.adhesions.len() {
                if own.adhesions[k].is_dissolved() {
                    own.adhesions.remove(k);
                    lengths.remove(k);
                    own.counters.adhesions_dissolved += 1;
                } else {
                    k += 1;
                }
            }
            // 4. Contraction of every stress fiber for what follows.
            for (fa, &len) in own.adhesions.iter_mut().zip(&lengths) {
                for c in fa.clusters.iter_mut() {
                    contract(c, &kin, len, h);
                }
            }
        }
        own.clock = t1;
        *ctx.own_mut::<CellsState>(state)? = own;
        Ok(formed)
    }

    /// Per adhesion: its length (µm) and summed tension (pN).
    fn adhesion_forces(&self, ctx: &Ctx, state: &RveState, s: &CellsState) -> Vec<(f64, f64)> {
        s.adhesions
            .iter()
            .map(|fa| {
                let (a, b) = self.ends(ctx, state, fa);
                let len = spring::length(&a, &b);
                (len, fa.tension(len, self.params.stress_fiber_stiffness).0)
            })
            .collect()
    }
}

impl Effect for Cells {
    fn name(&self) -> &'static str {
        "cells"
    }

    fn init(&mut self, ctx: &InitCtx) -> Result<EffectInit, String> {
        count();
        let model = ctx.model;
        self.spans = spots::element_spans(model);
        let l = model.box_lengths;
        let p = &self.params;
        let min_distance = 2.0 * (p.radius + p.shell);
        let points = if !p.positions.is_empty() {
            let pts: Vec<Vector3<f64>> = p.positions.iter().map(|x| Vector3::from(*x)).collect();
            for (i, a) in pts.iter().enumerate() {
                for b in &pts[..i] {
                    let d = placement::periodic_distance(a, b, &l);
                    if d < min_distance {
                        return Err(format!("positions: cells {d:.3} µm apart, closer than 2R + 2ΔR = {min_distance} µm"));
                    }
                }
            }
            pts
        } else {
            let n = match (p.count, p.density) {
                (Some(n), _) => n,
                (None, d) => placement::count_from_density(d.unwrap_or(5e5), model.volume()),
            };
            placement::place(ctx, &l, n, min_distance, 10_000)?
        };
        Ok(EffectInit {
            points,
            state: Box::new(CellsState::default()),
        })
    }

    fn search_request(&self) -> Option<SearchRequest> {
        let p = &self.params;
        Some(SearchRequest {
            bin_size: 0.5 * (p.radius + p.shell),
            skin: p.search_skin,
        })
    }

    fn couplings(&self, ctx: &Ctx, state: &RveState, out: &mut Vec<Vec<usize>>) {
        count();
        let Ok(s) = ctx.own::<CellsState>(state) else {
            return;
        };
        for fa in &s.adhesions {
            let mut nodes = vec![ctx.points.start + fa.cell as usize];
            nodes.extend_from_slice(&ctx.model.elements[fa.element as usize].nodes);
            out.push(nodes);
        }
    }

    fn begin_step(&mut self, ctx: &Ctx, state: &mut RveState) -> Result<(), ProblemError> {
        count();
        let clock = ctx.own::<CellsState>(state)?.clock;
        self.formed.clear();
        if state.time > clock && ctx.step.opens_interval {
            let formed = self.kinetics_step(ctx, state, clock, state.time)?;
            let s = ctx.own::<CellsState>(state)?;
            for (adhesion, fa) in s.adhesions.iter().enumerate() {
                if let Some(clusters) = formed.get(&fa.spot) {
                    let (a, b) = self.ends(ctx, state, fa);
                    let direction = (b.position - a.position).normalize();
                    let nodes = a
                        .nodes
                        .iter()
                        .map(|&(n, sh, w)| (n, sh, -w))
                        .chain(b.nodes.iter().copied())
                        .collect();
                    let mut clusters = clusters.clone();
                    clusters.sort_unstable();
                    clusters.dedup();
                    self.formed.push(FormedRest {
                        adhesion,
                        clusters,
                        direction,
                        nodes,
                    });
                }
            }
        }
        self.dt = ctx.step.dt;
        let df = ctx.step.f1 - state.f;
        self.start.clear();
        for node in ctx.points.clone() {
            self.start
                .push(state.nodes.positions[node] + df * ctx.model.reference_positions[node]);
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
        let s = ctx.own::<CellsState>(state)?;
        let k = self.params.stress_fiber_stiffness;
        let mut energy = 0.0;
        for fa in &s.adhesions {
            let (a, b) = self.ends(ctx, state, fa);
            let len = spring::length(&a, &b);
            let (f, df, _) = fa.tension(len, k);
            if f == 0.0 && df == 0.0 {
                continue;
            }
            energy += fa
                .clusters
                .iter()
                .filter(|c| c.bound > 0)
                .map(|c| 0.5 * k * (len - c.rest_length).max(0.0).powi(2))
                .sum::<f64>();
            spring::add_axial(out, &a, &b, f, df).map_err(|e| {
                ProblemError(format!("cells: adhesion at spot {}: {}", fa.spot, e.0))
            })?;
        }
        out.add_energy(energy);
        if out.wants_forces() && self.dt > 0.0 && self.start.len() == ctx.points.len() {
            let zeta = self.drag() / self.dt;
            let mut block = [0.0; 36];
            for i in 0..3 {
                block[i * 6 + i] = zeta;
            }
            for (c, node) in ctx.points.clone().enumerate() {
                let f = (state.nodes.positions[node] - self.start[c]) * zeta;
                out.add_force(node, &[f.x, f.y, f.z, 0.0, 0.0, 0.0]);
                out.add_block(node, node, &block)
                    .map_err(|e| ProblemError(format!("cells: {e}")))?;
            }
        }
        Ok(())
    }

    fn add_f_coupling(&self, ctx: &Ctx, _state: &RveState, g: &mut [f64]) {
        // The cells' drag acts on x − xₙ − (F − Fₙ)X: ∂r/∂F_kl = −ζ δ_ik X_l / Δt.
        if !(self.dt > 0.0) {
            return;
        }
        let n = ctx.model.num_dofs();
        let zeta = self.drag() / self.dt;
        for node in ctx.points.clone() {
            let xr = ctx.model.reference_positions[node];
            for k in 0..3 {
                for l in 0..3 {
                    g[voigt9(k, l) * n + node * 6 + k] -= zeta * xr[l];
                }
            }
        }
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
        let (du_start, df_start) = (start.du, &start.df);
        let column = start.column;
        // Rest lengths taken from a start state, ℓ₀ = ℓ(sₙ) − ċΔt: δℓ₀ = tₙ·δ(x_spot − x_cell)ₙ,
        // recorded for the rest of the interval (a fiber formed in its second step still pulls
        // with that rest length in its last); the residual of a taut stress fiber changes by
        // −k_SF·(±wₐ t)·δℓ₀; so do the forces at its image ends, hence P at fixed unknowns.
        let s = ctx.own::<CellsState>(state)?;
        for fr in &self.formed {
            let Some(fa) = s.adhesions.get(fr.adhesion) else {
                continue;
            };
            let mut dl0 = 0.0;
            for &(node, shift, w) in &fr.nodes {
                let dx = Vector3::new(
                    du_start[6 * node],
                    du_start[6 * node + 1],
                    du_start[6 * node + 2],
                ) + df_start * ctx.model.lattice(&shift);
                dl0 += w * fr.direction.dot(&dx);
            }
            for &j in &fr.clusters {
                variables.entry(cluster_key(fa.spot, j)).or_insert([0.0; 9])[column] = dl0;
            }
        }
        let k = self.params.stress_fiber_stiffness;
        for fa in &s.adhesions {
            let (a, b) = self.ends(ctx, state, fa);
            let len = spring::length(&a, &b);
            if len == 0.0 {
                continue;
            }
            let dl0: f64 = fa
                .clusters
                .iter()
                .enumerate()
                .filter(|(_, c)| c.bound > 0 && len > c.rest_length)
                .filter_map(|(j, _)| variables.get(&cluster_key(fa.spot, j)))
                .map(|d| d[column])
                .sum();
            if dl0 == 0.0 {
                continue;
            }
            let t = (b.position - a.position) / len;
            spring::add_force_change(ctx.model, &a, &b, &(t * (-k * dl0)), out, stress);
        }
        if !(self.dt > 0.0) {
            return Ok(());
        }
        let zeta = self.drag() / self.dt;
        for node in ctx.points.clone() {
            let ds = Vector3::new(
                du_start[6 * node],
                du_start[6 * node + 1],
                du_start[6 * node + 2],
            ) - df_start * ctx.model.reference_positions[node];
            for i in 0..3 {
                out[6 * node + i] -= zeta * ds[i];
            }
        }
        Ok(())
    }

    fn outputs(&self, ctx: &Ctx, state: &RveState) -> Vec<f64> {
        let Ok(s) = ctx.own::<CellsState>(state) else {
            return vec![0.0; SPEC.outputs.len()];
        };
        let k = self.params.stress_fiber_stiffness;
        let (mut clusters, mut integrins, mut tension, mut fi_max) = (0u64, 0u64, 0.0, 0.0f64);
        for (fa, (len, _)) in s.adhesions.iter().zip(self.adhesion_forces(ctx, state, s)) {
            for c in fa.clusters.iter().filter(|c| c.bound > 0) {
                let f = k * (len - c.rest_length).max(0.0);
                clusters += 1;
                integrins += u64::from(c.bound);
                tension += f;
                fi_max = fi_max.max(f / f64::from(c.bound));
            }
        }
        let mean = |a: f64, n: u64| if n > 0 { a / n as f64 } else { 0.0 };
        let c = &s.counters;
        vec![
            ctx.points.len() as f64,
            s.adhesions.len() as f64,
            clusters as f64,
            integrins as f64,
            mean(tension, integrins),
            fi_max,
            mean(tension, clusters),
            tension,
            c.spots_tested as f64,
            c.adhesions_formed as f64,
            c.adhesions_dissolved as f64,
        ]
    }

    fn geometry(&self, ctx: &Ctx, state: &RveState) -> Option<EffectGeometry> {
        let s = ctx.own::<CellsState>(state).ok()?;
        let k = self.params.stress_fiber_stiffness;
        let mut g = EffectGeometry::default();
        let (mut kind, mut radius, mut adhesions, mut force, mut clusters, mut integrins) = (
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
        );
        let mut per_cell = vec![0.0; ctx.points.len()];
        for fa in &s.adhesions {
            per_cell[fa.cell as usize] += 1.0;
        }
        // The cells: vertices with their radius and adhesion count.
        for (c, node) in ctx.points.clone().enumerate() {
            g.points.push(state.nodes.positions[node]);
            g.cells.push(vec![c]);
            kind.push(0.0);
            radius.push(self.params.radius);
            adhesions.push(per_cell[c]);
            force.push(0.0);
            clusters.push(0.0);
            integrins.push(0.0);
        }
        // Each adhesion: its bound spot (a vertex) and its stress fibers (a segment from the cell).
        for fa in &s.adhesions {
            let (a, b) = self.ends(ctx, state, fa);
            let len = spring::length(&a, &b);
            let f = fa.tension(len, k).0;
            let bound = fa.clusters.iter().filter(|c| c.bound > 0).count() as f64;
            let n_int = fa.clusters.iter().map(|c| f64::from(c.bound)).sum::<f64>();
            let spot = g.points.len();
            g.points.push(b.position);
            for (cells, values) in [(vec![spot], 1.0), (vec![fa.cell as usize, spot], 2.0)] {
                g.cells.push(cells);
                kind.push(values);
                radius.push(0.0);
                adhesions.push(0.0);
                force.push(f);
                clusters.push(bound);
                integrins.push(n_int);
            }
        }
        g.cell_data = vec![
            ("kind_cell0_spot1_fiber2", kind),
            ("radius_um", radius),
            ("focal_adhesions", adhesions),
            ("force_pN", force),
            ("bound_clusters", clusters),
            ("bound_integrins", integrins),
        ];
        Some(g)
    }

    fn decode_state(&self, ctx: &Ctx, bytes: &[u8]) -> Result<Box<dyn EffectState>, String> {
        let state = decode_effect_state::<CellsState>(bytes)?;
        let s = state
            .as_any()
            .downcast_ref::<CellsState>()
            .ok_or("cells state")?;
        if !(s.clock.is_finite() && s.clock >= 0.0) {
            return Err(format!("clock {} s", s.clock));
        }
        let (cells, elements) = (ctx.points.len(), ctx.model.elements.len());
        let mut spots = HashSet::new();
        for (i, fa) in s.adhesions.iter().enumerate() {
            let bad = |why: String| Err(format!("adhesion {i}: {why}"));
            if fa.cell as usize >= cells || fa.element as usize >= elements {
                return bad(format!(
                    "cell {} of {cells}, element {} of {elements}",
                    fa.cell, fa.element
                ));
            }
            if !(fa.xi.abs() <= 1.0) || fa.shift.iter().any(|s| s.abs() > 1 << 20) {
                return bad(format!("ξ = {}, shift {:?}", fa.xi, fa.shift));
            }
            if fa.clusters.len() != self.params.clusters_per_adhesion {
                return bad(format!(
                    "{} clusters, the effect has {}",
                    fa.clusters.len(),
                    self.params.clusters_per_adhesion
                ));
            }
            if let Some(c) = fa.clusters.iter().find(|c| {
                c.bound > self.params.integrins_per_cluster
                    || !(c.rest_length.is_finite() && c.rest_length >= 0.0)
            }) {
                return bad(format!(
                    "a cluster with {} bound integrins, rest length {} µm",
                    c.bound, c.rest_length
                ));
            }
            if fa.is_dissolved() {
                return bad("no bound cluster".into());
            }
            if !spots.insert(fa.spot) {
                return bad(format!("spot {} held twice", fa.spot));
            }
        }
        Ok(state)
    }

    fn clone_box(&self) -> Box<dyn Effect> {
        Box::new(self.clone())
    }
}
