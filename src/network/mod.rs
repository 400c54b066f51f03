//! The collagen network: file format ([`io`]), generator (paper §2.1 and Appendix A1,
//! docs/MODEL.md §1), descriptors and their targets ([`descriptors`]), VTK output ([`vtk`]) and
//! report plots ([`plot`]).
//!
//! The generator, [`generate`], runs the three steps of docs/MODEL.md §1:
//! 1. [`voronoi`]: periodic Voronoi tessellation of N' random seeds (voro++), vertices merged
//!    by face topology (O(N));
//! 2. [`valency`]: a matching of fibers removed and nearby spare ends joined until the valency
//!    counts match the target exactly (up to one node per parity constraint);
//! 3. [`anneal`]: simulated annealing of node positions on the binned Cramér–von Mises
//!    energies of normalised length and direction cosine (Eq. A5–A7), incremental.
//!
//! **Choice of N \[decision\]** (Remark A1: same normalised targets at every concentration).
//! The concentration fixes L_tot = 4 ρ v_c V/(π D²) (Eq. 1). If the annealed lengths follow
//! the target, L_tot = n_f · mean(l) · (V/N)^{1/3} with n_f = z̄N/2 fibers, so
//! N = (2 L_tot /(z̄ · mean(l) · V^{1/3}))^{3/2}. The tessellation gives ≈ 24π²/35 = 6.77
//! vertices per seed, so N' = N/6.77 seeds; the actual vertex count is what it is, and the
//! normalisation uses it. The small remaining mismatch (sampling noise of the vertex count
//! and of the mean length) is removed by the concentration term of the annealing energy,
//! see [`anneal`]: the reached concentration is reported and tested to be within 1 %.

pub mod anneal;
pub mod descriptors;
pub mod io;
pub mod plot;
pub mod valency;
pub mod voronoi;
pub mod vtk;

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub use anneal::{
    AnnealConfig, AnnealOutcome, EnergySample, StopReason, DEFAULT_ENERGY_THRESHOLD,
    DEFAULT_MOVES_PER_NODE,
};
pub use descriptors::{Connectivity, CosineDistribution, LengthDistribution};
pub use io::{Fiber, GeneratorInfo, Network, NetworkError};
pub use valency::{ValencyPartners, ValencyTarget};

/// Configuration of [`generate`]. Lengths in µm, concentration in mg/ml.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GeneratorConfig {
    /// Target collagen concentration ρ_c (mg/ml), Eq. 1.
    pub concentration_mg_per_ml: f64,
    /// Edge lengths of the periodic box (µm).
    pub box_size: [f64; 3],
    /// Seed of all random streams (Voronoi seeds, valency, annealing use separate streams).
    pub seed: u64,
    /// Target valency distribution.
    pub valency: ValencyTarget,
    /// Target of the normalised fiber length (Eq. A1).
    pub length: LengthDistribution,
    /// Target of the direction cosine (Eq. A3).
    pub cosine: CosineDistribution,
    /// Override the number of Voronoi seeds N' (otherwise derived from the concentration).
    pub voronoi_seeds: Option<usize>,
    /// Annealing schedule overrides; `None` fields take [`AnnealConfig::for_network`] values.
    pub anneal: AnnealOverrides,
    /// Partner rule of the fibers added in the valency step (default: nearest, the paper's
    /// model; [`ValencyPartners::Random`] reproduces bionetgen's long fibers).
    #[serde(default)]
    pub valency_partners: ValencyPartners,
}

/// Optional overrides of the annealing schedule (see [`AnnealConfig`] for the meaning).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AnnealOverrides {
    /// Moves per cooling stage.
    pub moves_per_stage: Option<u64>,
    /// Move cap.
    pub max_moves: Option<u64>,
    /// Move cap as a multiple of the node count (used if `max_moves` is `None`).
    pub moves_per_node: Option<f64>,
    /// Energy threshold.
    pub energy_threshold: Option<f64>,
    /// Initial temperature (skip the calibration).
    pub t0: Option<f64>,
    /// Cooling factor per stage.
    pub cooling: Option<f64>,
    /// Weight of the concentration term (0 = the paper's Eq. A5 alone).
    pub w_concentration: Option<f64>,
    /// Histogram bins (both descriptors).
    pub bins: Option<usize>,
}

impl GeneratorConfig {
    /// The paper's targets for a cube of edge `edge` (µm) at `concentration` (mg/ml).
    pub fn cube(concentration: f64, edge: f64, seed: u64) -> Self {
        GeneratorConfig {
            concentration_mg_per_ml: concentration,
            box_size: [edge; 3],
            seed,
            valency: ValencyTarget::default(),
            length: LengthDistribution::default(),
            cosine: CosineDistribution::default(),
            voronoi_seeds: None,
            anneal: AnnealOverrides::default(),
            valency_partners: ValencyPartners::Nearest,
        }
    }

    /// Total fiber length that gives the requested concentration (µm), inverse of Eq. 1.
    pub fn target_total_length(&self) -> f64 {
        io::length_for_concentration(self.concentration_mg_per_ml, self.box_size.iter().product())
    }

    /// Expected node count N for the requested concentration (see the module docs). With
    /// random valency partners ([`ValencyPartners::is_random`]) the n_a = N·Σ_{z>4}(z−4)f_z/2
    /// added fibers are not drawn from the length target but uniformly from the ball of radius
    /// cap = L_min/3 (mean ¾·cap), so N solves
    /// (z̄N/2 − n_a)·mean(l)·(V/N)^{1/3} + n_a·¾·cap = L_tot (bisection; the left side
    /// grows with N).
    pub fn expected_nodes(&self) -> f64 {
        let v: f64 = self.box_size.iter().product();
        let zbar = self.valency.mean();
        let nominal =
            (2.0 * self.target_total_length() / (zbar * self.length.mean() * v.cbrt())).powf(1.5);
        if !self.valency_partners.is_random() {
            return nominal;
        }
        let added_per_node: f64 = self
            .valency
            .normalised()
            .iter()
            .filter(|&&(z, _)| z > 4)
            .map(|&(z, f)| (z - 4) as f64 * f)
            .sum::<f64>()
            / 2.0;
        let cap = self.box_size.iter().copied().fold(f64::INFINITY, f64::min) / 3.0;
        let total = |n: f64| {
            (zbar / 2.0 - added_per_node) * n * self.length.mean() * (v / n).cbrt()
                + added_per_node * n * 0.75 * cap
        };
        let (mut lo, mut hi) = (0.0, nominal);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if total(mid) < self.target_total_length() {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }

    /// Number of Voronoi seeds N' used.
    pub fn seeds(&self) -> usize {
        self.voronoi_seeds.unwrap_or_else(|| {
            (self.expected_nodes() / voronoi::VERTICES_PER_SEED).round() as usize
        })
    }

    fn check(&self) -> Result<(), NetworkError> {
        if !(self.concentration_mg_per_ml.is_finite() && self.concentration_mg_per_ml > 0.0) {
            return Err(NetworkError::Config(format!(
                "concentration {} mg/ml must be positive",
                self.concentration_mg_per_ml
            )));
        }
        if self.box_size.iter().any(|l| !(l.is_finite() && *l > 0.0)) {
            return Err(NetworkError::Config(format!(
                "box {:?} µm must have positive finite edges",
                self.box_size
            )));
        }
        self.valency.check()?;
        let n = self.seeds();
        if n < 8 && self.voronoi_seeds.is_none() {
            // The seed count grows with the volume: the smallest box of these proportions.
            let scaled = |s: f64| {
                let mut c = self.clone();
                c.box_size = self.box_size.map(|l| l * s);
                c.seeds()
            };
            let (mut lo, mut hi) = (1.0, 2.0);
            while scaled(hi) < 8 && hi < 1e6 {
                hi *= 2.0;
            }
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if scaled(mid) < 8 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let edges = self.box_size.map(|l| (l * hi * 10.0).ceil() / 10.0);
            return Err(NetworkError::Config(format!(
                "{n} Voronoi seeds from {:.4} mg/ml in a {:?} µm box; the generator needs at least 8: \
                 at this concentration the box must be at least {edges:?} µm (raise the edge length \
                 or the concentration)",
                self.concentration_mg_per_ml, self.box_size
            )));
        }
        if !(8..=50_000_000).contains(&n) {
            return Err(NetworkError::Config(format!(
                "{n} Voronoi seeds (from {:.4} mg/ml in {:?} µm): need 8 ..= 5e7",
                self.concentration_mg_per_ml, self.box_size
            )));
        }
        Ok(())
    }
}

/// Phase of the generation, for progress reporting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Voronoi tessellation.
    Voronoi,
    /// Valency adjustment.
    Valency,
    /// Simulated annealing (with `done`/`total` moves).
    Anneal,
}

/// A progress notification of [`generate`].
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Current phase.
    pub phase: Phase,
    /// Work done in this phase (annealing: moves).
    pub done: u64,
    /// Work planned in this phase (annealing: the move cap).
    pub total: u64,
    /// Current annealing energy (0 outside the annealing).
    pub energy: f64,
}

/// Measured descriptors of a network against the targets.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DescriptorSummary {
    /// Nodes per valency (index = valency).
    pub valency_histogram: Vec<usize>,
    /// Binned CvM energy E^l of the normalised length (Eq. A7).
    pub energy_length: f64,
    /// Binned CvM energy E^c of the direction cosine (Eq. A7).
    pub energy_cosine: f64,
    /// KS distance max|ECDF − CDF| of the normalised length (unbinned).
    pub ks_length: f64,
    /// KS distance of the direction cosine (unbinned).
    pub ks_cosine: f64,
    /// Mean normalised length.
    pub mean_normalised_length: f64,
    /// Longest fiber (µm).
    pub max_fiber_length: f64,
    /// Collagen concentration (mg/ml), Eq. 1.
    pub concentration_mg_per_ml: f64,
}

/// Evaluates the descriptors of `net` against `cfg`'s targets with `bins` bins per histogram.
pub fn summarise(net: &Network, cfg: &GeneratorConfig, bins: usize) -> DescriptorSummary {
    let l = descriptors::normalised_lengths(net);
    let c = descriptors::direction_cosines(net);
    let ld = cfg.length;
    let cd = cfg.cosine;
    let n = net.nodes.len();
    let lmin = net.box_size.iter().copied().fold(f64::INFINITY, f64::min);
    let l_hi = (ld.mu + 4.0 * ld.sigma)
        .exp()
        .min(lmin / 3.0 * descriptors::length_normalisation(n, net.volume()));
    let hl = descriptors::BinnedCvm::new(&l, 0.0, l_hi, bins, |x| ld.cdf(x));
    let hc = descriptors::BinnedCvm::new(&c, -1.0, 1.0, bins, |x| cd.cdf(x));
    let max_len = (0..net.fibers.len())
        .map(|i| net.fiber_length(i))
        .fold(0.0, f64::max);
    DescriptorSummary {
        valency_histogram: descriptors::valency_histogram(net),
        energy_length: hl.energy(),
        energy_cosine: hc.energy(),
        ks_length: descriptors::ks_distance(&l, |x| ld.cdf(x)),
        ks_cosine: descriptors::ks_distance(&c, |x| cd.cdf(x)),
        mean_normalised_length: l.iter().sum::<f64>() / l.len().max(1) as f64,
        max_fiber_length: max_len,
        concentration_mg_per_ml: net.concentration_mg_per_ml(),
    }
}

/// Statistics of the fibers added in the valency step, measured on the final network.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct AddedFibers {
    /// Number of added fibers (the last `count` fibers of the network).
    pub count: usize,
    /// Their share of all fibers.
    pub fraction_of_fibers: f64,
    /// Their share of the total fiber length L_tot (hence of the concentration, Eq. 1).
    pub fraction_of_length: f64,
    /// Mean length (µm).
    pub mean_length: f64,
    /// Median length (µm).
    pub median_length: f64,
    /// Longest (µm).
    pub max_length: f64,
    /// Mean length of the other fibers (µm), for comparison.
    pub mean_length_others: f64,
}

impl AddedFibers {
    /// Measures the last `added` fibers of `net` against the others.
    pub fn measure(net: &Network, added: usize) -> Self {
        let nf = net.fibers.len();
        let mut l: Vec<f64> = (nf - added..nf).map(|i| net.fiber_length(i)).collect();
        l.sort_by(f64::total_cmp);
        let sum: f64 = l.iter().sum();
        let total = net.total_length();
        let others = nf - added;
        AddedFibers {
            count: added,
            fraction_of_fibers: added as f64 / nf.max(1) as f64,
            fraction_of_length: if total > 0.0 { sum / total } else { 0.0 },
            mean_length: if added > 0 { sum / added as f64 } else { 0.0 },
            median_length: match added {
                0 => 0.0,
                k if k % 2 == 1 => l[k / 2],
                k => 0.5 * (l[k / 2 - 1] + l[k / 2]),
            },
            max_length: l.last().copied().unwrap_or(0.0),
            mean_length_others: if others > 0 {
                (total - sum) / others as f64
            } else {
                0.0
            },
        }
    }
}

/// What [`generate`] did and what it reached.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GenerationReport {
    /// Voronoi seeds N'.
    pub voronoi_seeds: usize,
    /// Nodes N.
    pub nodes: usize,
    /// Fibers.
    pub fibers: usize,
    /// Requested concentration (mg/ml).
    pub concentration_requested: f64,
    /// Reached concentration (mg/ml), Eq. 1.
    pub concentration_reached: f64,
    /// Target valency fractions (valency, fraction).
    pub valency_target: Vec<(u32, f64)>,
    /// Descriptors of the raw Voronoi network (all valency 4).
    pub voronoi: DescriptorSummary,
    /// Descriptors after the valency adjustment (start of the annealing).
    pub initial: DescriptorSummary,
    /// Descriptors of the final network (`"final"` in JSON).
    #[serde(rename = "final")]
    pub final_: DescriptorSummary,
    /// Annealing record (T0, moves, history, stop reason).
    pub anneal: AnnealOutcome,
    /// Connectivity of the final network.
    pub connectivity: Connectivity,
    /// Fibers longer than the cap (1/3 of the smallest box edge) in the final network; 0
    /// unless the box is only a few Voronoi cells wide.
    pub fibers_over_cap: usize,
    /// The fibers added in the valency step (long ones with random partners).
    pub added_fibers: AddedFibers,
    /// Nodes held in place during the annealing (the ends of the added fibers with
    /// [`ValencyPartners::Random`], else 0).
    pub pinned_nodes: usize,
    /// Wall time per phase (s): Voronoi, valency, annealing, total. Not written to files.
    pub seconds: [f64; 4],
    /// The seeds, targets and schedule actually used.
    pub config: GeneratorConfig,
    /// The annealing parameters actually used.
    pub anneal_config: AnnealConfig,
}

/// Generates a periodic collagen network (docs/MODEL.md §1). The result depends on `cfg` only
/// (seeded ChaCha8 streams; sequential where order matters), never on the thread count.
/// `progress` is called now and then from the calling thread.
pub fn generate(
    cfg: &GeneratorConfig,
    progress: Option<&dyn Fn(Progress)>,
) -> Result<(Network, GenerationReport), NetworkError> {
    cfg.check()?;
    let t_start = Instant::now();
    let notify = |phase, done, total, energy| {
        if let Some(cb) = progress {
            cb(Progress {
                phase,
                done,
                total,
                energy,
            });
        }
    };
    let stream = |id: u64| {
        let mut r = ChaCha8Rng::seed_from_u64(cfg.seed);
        r.set_stream(id);
        r
    };
    let n_seeds = cfg.seeds();
    notify(Phase::Voronoi, 0, 1, 0.0);
    let mut net = voronoi::periodic_voronoi(cfg.box_size, n_seeds, &mut stream(1))?;
    let t_vor = t_start.elapsed().as_secs_f64();
    let bins = cfg.anneal.bins.unwrap_or(1000);
    let voronoi_summary = summarise(&net, cfg, bins);
    notify(Phase::Voronoi, 1, 1, 0.0);

    notify(Phase::Valency, 0, 1, 0.0);
    let lmin = cfg.box_size.iter().copied().fold(f64::INFINITY, f64::min);
    let added = valency::adjust_valency_with(
        &mut net,
        &cfg.valency,
        lmin / 3.0,
        cfg.valency_partners,
        &mut stream(2),
    )?;
    let t_val = t_start.elapsed().as_secs_f64();
    let initial = summarise(&net, cfg, bins);
    notify(Phase::Valency, 1, 1, 0.0);

    let n = net.nodes.len();
    let mut acfg = AnnealConfig::for_network(n, cfg.box_size, cfg.target_total_length());
    acfg.length = cfg.length;
    acfg.cosine = cfg.cosine;
    acfg.length_bins = bins;
    acfg.cosine_bins = bins;
    let o = &cfg.anneal;
    if let Some(v) = o.moves_per_stage {
        acfg.moves_per_stage = v;
    }
    if let Some(v) = o.moves_per_node {
        acfg.max_moves = (v * n as f64).round() as u64;
    }
    if let Some(v) = o.max_moves {
        acfg.max_moves = v;
    }
    if let Some(v) = o.energy_threshold {
        acfg.energy_threshold = v;
    }
    acfg.t0 = o.t0;
    if let Some(v) = o.cooling {
        acfg.cooling = v;
    }
    if let Some(v) = o.w_concentration {
        acfg.w_concentration = v;
    }
    let cb = |p: anneal::AnnealProgress| notify(Phase::Anneal, p.moves, p.max_moves, p.energy);
    notify(Phase::Anneal, 0, acfg.max_moves, 0.0);
    let mut pinned = Vec::new();
    if cfg.valency_partners == ValencyPartners::Random {
        pinned = vec![false; n];
        for f in &net.fibers[net.fibers.len() - added..] {
            pinned[f.a] = true;
            pinned[f.b] = true;
        }
    }
    let outcome = anneal::anneal_pinned(&mut net, &acfg, &pinned, &mut stream(3), Some(&cb))?;
    let t_ann = t_start.elapsed().as_secs_f64();

    net.generator = Some(GeneratorInfo {
        program: format!("homeostat {}", env!("CARGO_PKG_VERSION")),
        seed: cfg.seed,
        concentration_mg_per_ml: cfg.concentration_mg_per_ml,
        valency_partners: cfg
            .valency_partners
            .is_random()
            .then_some(cfg.valency_partners),
    });
    net.validate()?;
    let final_ = summarise(&net, cfg, bins);
    let connectivity = descriptors::connectivity(&net);
    let fibers_over_cap = (0..net.fibers.len())
        .filter(|&i| net.fiber_length(i) > acfg.max_fiber_length)
        .count();
    let added_fibers = AddedFibers::measure(&net, added);
    let report = GenerationReport {
        voronoi_seeds: n_seeds,
        nodes: n,
        fibers: net.fibers.len(),
        concentration_requested: cfg.concentration_mg_per_ml,
        concentration_reached: final_.concentration_mg_per_ml,
        valency_target: cfg.valency.normalised(),
        voronoi: voronoi_summary,
        initial,
        final_,
        anneal: outcome,
        connectivity,
        fibers_over_cap,
        added_fibers,
        pinned_nodes: pinned.iter().filter(|&&p| p).count(),
        seconds: [
            t_vor,
            t_val - t_vor,
            t_ann - t_val,
            t_start.elapsed().as_secs_f64(),
        ],
        config: cfg.clone(),
        anneal_config: acfg,
    };
    Ok((net, report))
}
