//! Step 3 of the network construction (docs/MODEL.md §1, paper Appendix A1): simulated annealing
//! of the node positions at fixed connectivity.
//!
//! A move picks a random node and displaces it uniformly within a ball of radius δ. It is
//! rejected outright if one of the node's fibers would grow beyond the length cap
//! (1/3 of the smallest box edge; a fiber that starts above it, possible only in boxes a few
//! cells wide, may only shrink) or become shorter than a floor (which keeps fibers of zero
//! length out of the file). Otherwise it is accepted by Metropolis (Eq. A6) on
//!
//! E = w_l E^l + w_c E^c + w_ρ n_f (L_tot/L_target − 1)²,
//!
//! Eq. A5 plus a concentration term **\[decision\]**: Eq. A5 alone matches the shape of the
//! normalised length distribution but lets L_tot (hence the concentration, Eq. 1) drift
//! with the sampling noise of its mean; the quadratic term, O(1) to update, holds it to a
//! small fraction of a per cent (w_ρ = 0 switches it off). The factor n_f (fiber count)
//! puts it on the scale of E^l, a CvM statistic that grows like n·D² for a CDF error D: a
//! relative length error ε shifts the CDF by ≈ ε in ln l, i.e. D ≈ 0.66 ε for σ = 0.6.
//!
//! Cost of a move: the node's fibers (z lengths), the direction cosines at the node
//! (z(z−1)/2) and at its neighbours (Σ (z_w − 1)); each changed sample is a −1/+1 event of
//! its histogram, and [`BinnedCvm::delta`] sums only over the bins between old and new
//! bins: O(valency²) plus at most O(b), usually far less. Counts are u32, sums f64.
//!
//! Temperature: T = 0.95^k T0 with k the cooling stage, a stage being a fixed number of
//! moves **\[decision\]** (docs/MODEL.md §1). T0 is calibrated, not taken from the paper's Table:
//! trial moves from the start configuration give the uphill ΔE's, and T0 solves
//! mean(exp(−ΔE⁺/T0)) = 0.5 — the paper's criterion. The move radius δ adapts once per
//! stage to keep the acceptance rate in [0.2, 0.5] (deterministic). The run stops when E falls
//! below a threshold, at a move cap, when a number of stages in a row accept no move, or
//! when — once the temperature has fallen by 0.95^100 — E has improved by less than a
//! relative tolerance over a window of stages (converged: more cold moves only polish noise).
//! Everything is sequential and drawn from one ChaCha8 stream: the result depends on the seed
//! only.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::descriptors::{BinnedCvm, CosineDistribution, LengthDistribution};
use super::io::{Fiber, Network, NetworkError};

/// Default move cap of the annealing, per network node (dimensionless): the stopping rule that
/// ends the default schedule (the energy is still falling slowly there; docs/ACCURACY.md).
pub const DEFAULT_MOVES_PER_NODE: f64 = 200.0;

/// Default energy threshold of the annealing (dimensionless, on E of Eq. A5 plus the
/// concentration term): 0, never reached, so the move cap or the stall rule stops it.
pub const DEFAULT_ENERGY_THRESHOLD: f64 = 0.0;

/// Parameters of the annealing (units in the field docs).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AnnealConfig {
    /// Target of the normalised fiber length (Eq. A1).
    pub length: LengthDistribution,
    /// Target of the direction cosine (Eq. A3).
    pub cosine: CosineDistribution,
    /// Bins b_l of the length histogram (paper Table: 1000) over [0, l_hi), l_hi = e^{μ+4σ}
    /// or the normalised length cap if smaller.
    pub length_bins: usize,
    /// Bins b_c of the cosine histogram over [−1, 1] (paper Table: 1000).
    pub cosine_bins: usize,
    /// w_l of Eq. A5 (paper Table: 1).
    pub w_length: f64,
    /// w_c of Eq. A5 (paper Table: 1).
    pub w_cosine: f64,
    /// w_ρ of the concentration term (dimensionless, multiplies n_f); 0 disables it.
    pub w_concentration: f64,
    /// Target total fiber length L_target (µm) of the concentration term.
    pub target_total_length: f64,
    /// Longest allowed fiber (µm): 1/3 of the smallest box edge in the paper.
    pub max_fiber_length: f64,
    /// Shortest allowed fiber, as a fraction of the mean fiber length at the start.
    pub min_fiber_fraction: f64,
    /// Cooling factor per stage (paper: 0.95).
    pub cooling: f64,
    /// Moves per cooling stage.
    pub moves_per_stage: u64,
    /// Move cap (stopping rule).
    pub max_moves: u64,
    /// Energy threshold (stopping rule), on E = w_l E^l + w_c E^c + concentration term.
    pub energy_threshold: f64,
    /// Stop after this many consecutive stages without an accepted move.
    pub frozen_stages: u32,
    /// Stall rule: not before this many stages.
    pub stall_min_stages: u64,
    /// Stall rule: window (stages) over which E must improve.
    pub stall_window: u64,
    /// Stall rule: stop if E(now) > (1 − tolerance)·E(window stages ago).
    pub stall_tolerance: f64,
    /// Initial temperature; `None` calibrates it to `uphill_acceptance`.
    pub t0: Option<f64>,
    /// Mean acceptance probability of uphill moves at the start (paper: ≈ 0.5).
    pub uphill_acceptance: f64,
    /// Trial moves used for the T0 calibration.
    pub calibration_moves: u64,
    /// Initial move radius δ as a fraction of the mean fiber length.
    pub initial_step: f64,
}

impl AnnealConfig {
    /// Defaults of the paper (bins, weights, cooling) with our stopping rules, for a network
    /// of `n_nodes` nodes in `box_size` (µm) that must carry `target_total_length` (µm).
    pub fn for_network(n_nodes: usize, box_size: [f64; 3], target_total_length: f64) -> Self {
        let lmin = box_size.iter().copied().fold(f64::INFINITY, f64::min);
        AnnealConfig {
            length: LengthDistribution::default(),
            cosine: CosineDistribution::default(),
            length_bins: 1000,
            cosine_bins: 1000,
            w_length: 1.0,
            w_cosine: 1.0,
            w_concentration: 1.0,
            target_total_length,
            max_fiber_length: lmin / 3.0,
            min_fiber_fraction: 1e-3,
            cooling: 0.95,
            moves_per_stage: (n_nodes as u64 / 4).max(1000),
            max_moves: (DEFAULT_MOVES_PER_NODE * n_nodes as f64).round() as u64,
            energy_threshold: DEFAULT_ENERGY_THRESHOLD,
            frozen_stages: 30,
            stall_min_stages: 100,
            stall_window: 20,
            stall_tolerance: 2e-3,
            t0: None,
            uphill_acceptance: 0.5,
            calibration_moves: 4000,
            initial_step: 0.5,
        }
    }

    fn check(&self) -> Result<(), NetworkError> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        let nonneg = |x: f64| x.is_finite() && x >= 0.0;
        if self.length_bins < 2 || self.cosine_bins < 2 {
            return Err(NetworkError::Config(
                "need at least 2 bins per histogram".into(),
            ));
        }
        if !(nonneg(self.w_length) && nonneg(self.w_cosine) && nonneg(self.w_concentration)) {
            return Err(NetworkError::Config(
                "weights must be finite and ≥ 0".into(),
            ));
        }
        if !(pos(self.max_fiber_length) && pos(self.target_total_length) && pos(self.initial_step))
        {
            return Err(NetworkError::Config(
                "length cap, target length and initial step must be positive".into(),
            ));
        }
        if !(self.cooling > 0.0 && self.cooling < 1.0) {
            return Err(NetworkError::Config(format!(
                "cooling factor {} not in (0, 1)",
                self.cooling
            )));
        }
        if !(self.uphill_acceptance > 0.0 && self.uphill_acceptance < 1.0) {
            return Err(NetworkError::Config(
                "uphill acceptance must lie in (0, 1)".into(),
            ));
        }
        if self.t0.is_some_and(|t| !pos(t)) {
            return Err(NetworkError::Config("T0 must be positive".into()));
        }
        if !(self.length.sigma > 0.0 && self.length.mu.is_finite()) {
            return Err(NetworkError::Config(
                "length distribution needs σ > 0".into(),
            ));
        }
        if self.stall_window == 0 || !(self.stall_tolerance.is_finite()) {
            return Err(NetworkError::Config(
                "stall window must be ≥ 1 and tolerance finite".into(),
            ));
        }
        if self.moves_per_stage == 0 {
            return Err(NetworkError::Config("moves per stage must be ≥ 1".into()));
        }
        Ok(())
    }
}

/// One record of the energy history (taken at the start and after every stage).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EnergySample {
    /// Moves attempted so far.
    pub moves: u64,
    /// Total annealing energy E (with the concentration term).
    pub energy: f64,
    /// E^l, binned CvM of the normalised length (Eq. A7).
    pub energy_length: f64,
    /// E^c, binned CvM of the direction cosine (Eq. A7).
    pub energy_cosine: f64,
    /// Temperature of the stage that just ended.
    pub temperature: f64,
    /// Acceptance rate of that stage.
    pub acceptance: f64,
    /// Move radius δ of that stage (µm).
    pub step: f64,
}

/// Why the annealing stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum StopReason {
    /// E fell below the threshold.
    EnergyThreshold,
    /// The move cap was reached.
    MoveCap,
    /// No move was accepted for `frozen_stages` stages in a row.
    Frozen,
    /// E improved by less than the stall tolerance over the stall window.
    Converged,
}

/// Result summary of an annealing run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AnnealOutcome {
    /// Initial temperature used (calibrated or given).
    pub t0: f64,
    /// Mean uphill acceptance probability at T0 over the calibration moves.
    pub t0_uphill_acceptance: f64,
    /// Fraction of uphill moves actually accepted during the first stage (paper: ≈ 0.5).
    pub first_stage_uphill_acceptance: f64,
    /// Moves attempted.
    pub moves: u64,
    /// Moves accepted.
    pub accepted: u64,
    /// Moves rejected by the length cap or floor (before Metropolis).
    pub rejected_by_length: u64,
    /// Moves not attempted because they picked a pinned node (see [`anneal_pinned`]; 0 for the
    /// default generator).
    pub rejected_pinned: u64,
    /// Cooling stages run.
    pub stages: u64,
    /// Why it stopped.
    pub stop: StopReason,
    /// Energy history (start + every stage).
    pub history: Vec<EnergySample>,
}

/// Progress of the annealing, reported once per stage.
#[derive(Debug, Clone, Copy)]
pub struct AnnealProgress {
    /// Moves attempted so far.
    pub moves: u64,
    /// Move cap.
    pub max_moves: u64,
    /// Current energy.
    pub energy: f64,
    /// Current temperature.
    pub temperature: f64,
}

#[derive(Clone, Copy)]
struct End {
    fiber: u32,
    other: u32,
    /// local index of the same fiber's end at `other`
    rev: u32,
    /// +1 if this node is the fiber's `a`, −1 if it is `b`
    sign: f64,
}

struct State {
    box_size: [f64; 3],
    pos: Vec<[f64; 3]>,
    fibers: Vec<Fiber>,
    end_start: Vec<usize>,
    ends: Vec<End>,
    angle_start: Vec<usize>,
    fdir: Vec<[f64; 3]>,
    flen: Vec<f64>,
    fbin: Vec<u32>,
    abin: Vec<u32>,
    hl: BinnedCvm,
    hc: BinnedCvm,
    /// length normalisation (N/V)^{1/3}
    norm: f64,
    total_length: f64,
    // scratch
    new_dir: Vec<[f64; 3]>,
    new_len: Vec<f64>,
    new_fbin: Vec<u32>,
    new_abin: Vec<(usize, u32)>,
    ev_l: Vec<(u32, i32)>,
    ev_c: Vec<(u32, i32)>,
}

#[inline]
fn pair_index(z: usize, i: usize, j: usize) -> usize {
    // i < j; pairs enumerated (0,1),(0,2),..,(0,z-1),(1,2),...
    i * (2 * z - i - 1) / 2 + (j - i - 1)
}

#[inline]
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl State {
    fn new(net: &Network, cfg: &AnnealConfig) -> Result<State, NetworkError> {
        let n = net.nodes.len();
        let z = net.valency();
        let mut end_start = vec![0usize; n + 1];
        for i in 0..n {
            end_start[i + 1] = end_start[i] + z[i] as usize;
        }
        let mut fill = end_start.clone();
        let mut ends = vec![
            End {
                fiber: 0,
                other: 0,
                rev: 0,
                sign: 0.0
            };
            end_start[n]
        ];
        for (fi, f) in net.fibers.iter().enumerate() {
            if f.a == f.b {
                return Err(NetworkError::Generation(format!(
                    "annealing needs a simple graph; fiber {fi} joins node {} to its own image",
                    f.a
                )));
            }
            let la = fill[f.a] - end_start[f.a];
            let lb = fill[f.b] - end_start[f.b];
            ends[fill[f.a]] = End {
                fiber: fi as u32,
                other: f.b as u32,
                rev: lb as u32,
                sign: 1.0,
            };
            ends[fill[f.b]] = End {
                fiber: fi as u32,
                other: f.a as u32,
                rev: la as u32,
                sign: -1.0,
            };
            fill[f.a] += 1;
            fill[f.b] += 1;
        }
        for u in 0..n {
            let e = &ends[end_start[u]..end_start[u + 1]];
            for i in 0..e.len() {
                for j in i + 1..e.len() {
                    if e[i].other == e[j].other {
                        return Err(NetworkError::Generation(format!(
                            "annealing needs a simple graph; nodes {u} and {} share two fibers",
                            e[i].other
                        )));
                    }
                }
            }
        }
        let mut angle_start = vec![0usize; n + 1];
        for i in 0..n {
            let zi = z[i] as usize;
            angle_start[i + 1] = angle_start[i] + zi * zi.saturating_sub(1) / 2;
        }
        let norm = super::descriptors::length_normalisation(n, net.volume());
        let mut fdir = Vec::with_capacity(net.fibers.len());
        let mut flen = Vec::with_capacity(net.fibers.len());
        for i in 0..net.fibers.len() {
            let v = net.fiber_vector(i);
            let l = dot(v, v).sqrt();
            fdir.push([v[0] / l, v[1] / l, v[2] / l]);
            flen.push(l);
        }
        let lengths: Vec<f64> = flen.iter().map(|l| l * norm).collect();
        let l_hi = (cfg.length.mu + 4.0 * cfg.length.sigma)
            .exp()
            .min(cfg.max_fiber_length * norm);
        let ld = cfg.length;
        let hl = BinnedCvm::new(&lengths, 0.0, l_hi, cfg.length_bins, |x| ld.cdf(x));
        let fbin = lengths.iter().map(|&x| hl.bin(x)).collect();
        let mut cos = vec![0.0; angle_start[n]];
        for u in 0..n {
            let e = &ends[end_start[u]..end_start[u + 1]];
            for i in 0..e.len() {
                for j in i + 1..e.len() {
                    let di = fdir[e[i].fiber as usize];
                    let dj = fdir[e[j].fiber as usize];
                    cos[angle_start[u] + pair_index(e.len(), i, j)] =
                        (e[i].sign * e[j].sign * dot(di, dj)).clamp(-1.0, 1.0);
                }
            }
        }
        let cd = cfg.cosine;
        let hc = BinnedCvm::new(&cos, -1.0, 1.0, cfg.cosine_bins, |x| cd.cdf(x));
        let abin = cos.iter().map(|&x| hc.bin(x)).collect();
        let total_length = flen.iter().sum();
        let zmax = z.iter().copied().max().unwrap_or(0) as usize;
        Ok(State {
            box_size: net.box_size,
            pos: net.nodes.clone(),
            fibers: net.fibers.clone(),
            end_start,
            ends,
            angle_start,
            fdir,
            flen,
            fbin,
            abin,
            hl,
            hc,
            norm,
            total_length,
            new_dir: vec![[0.0; 3]; zmax],
            new_len: vec![0.0; zmax],
            new_fbin: vec![0; zmax],
            new_abin: Vec::with_capacity(4 * zmax * zmax),
            ev_l: Vec::with_capacity(2 * zmax),
            ev_c: Vec::with_capacity(8 * zmax * zmax),
        })
    }

    fn concentration_term(&self, cfg: &AnnealConfig, total: f64) -> f64 {
        let r = total / cfg.target_total_length - 1.0;
        cfg.w_concentration * self.flen.len() as f64 * r * r
    }

    fn energy(&self, cfg: &AnnealConfig) -> f64 {
        cfg.w_length * self.hl.energy()
            + cfg.w_cosine * self.hc.energy()
            + self.concentration_term(cfg, self.total_length)
    }

    /// Evaluates moving node `u` to `p`; `None` if the length cap or floor rejects it,
    /// else ΔE. Leaves the candidate in the scratch buffers for [`State::commit`].
    fn propose(&mut self, cfg: &AnnealConfig, lmin: f64, u: usize, p: [f64; 3]) -> Option<f64> {
        let (s, e) = (self.end_start[u], self.end_start[u + 1]);
        let z = e - s;
        self.ev_l.clear();
        self.ev_c.clear();
        self.new_abin.clear();
        let mut dlen = 0.0;
        for i in 0..z {
            let end = self.ends[s + i];
            let f = end.fiber as usize;
            let q = self.pos[end.other as usize];
            let sh = self.fibers[f].shift;
            let mut v = [0.0; 3];
            for k in 0..3 {
                let img = self.box_size[k] * sh[k] as f64;
                v[k] = if end.sign > 0.0 {
                    q[k] + img - p[k]
                } else {
                    p[k] + img - q[k]
                };
            }
            let l = dot(v, v).sqrt();
            // a fiber may not grow beyond the cap (one that starts above it may only shrink)
            if (l > cfg.max_fiber_length && l > self.flen[f]) || l < lmin {
                return None;
            }
            self.new_dir[i] = [v[0] / l, v[1] / l, v[2] / l];
            self.new_len[i] = l;
            dlen += l - self.flen[f];
            let b = self.hl.bin(l * self.norm);
            self.new_fbin[i] = b;
            if b != self.fbin[f] {
                self.ev_l.push((self.fbin[f], -1));
                self.ev_l.push((b, 1));
            }
        }
        // cosines at u
        let a0 = self.angle_start[u];
        for i in 0..z {
            let di = self.new_dir[i];
            let si = self.ends[s + i].sign;
            for j in i + 1..z {
                let c = (si * self.ends[s + j].sign * dot(di, self.new_dir[j])).clamp(-1.0, 1.0);
                let idx = a0 + pair_index(z, i, j);
                let b = self.hc.bin(c);
                if b != self.abin[idx] {
                    self.ev_c.push((self.abin[idx], -1));
                    self.ev_c.push((b, 1));
                    self.new_abin.push((idx, b));
                }
            }
        }
        // cosines at the neighbours, between the fiber to u and their other fibers
        for i in 0..z {
            let end = self.ends[s + i];
            let w = end.other as usize;
            let (ws, we) = (self.end_start[w], self.end_start[w + 1]);
            let zw = we - ws;
            let r = end.rev as usize;
            // direction of this fiber pointing away from w
            let sw = -end.sign;
            let d = self.new_dir[i];
            let dw = [sw * d[0], sw * d[1], sw * d[2]];
            let aw = self.angle_start[w];
            for k in 0..zw {
                if k == r {
                    continue;
                }
                let ek = self.ends[ws + k];
                let dk = self.fdir[ek.fiber as usize];
                let c = (ek.sign * dot(dw, dk)).clamp(-1.0, 1.0);
                let idx = aw
                    + if k < r {
                        pair_index(zw, k, r)
                    } else {
                        pair_index(zw, r, k)
                    };
                let b = self.hc.bin(c);
                if b != self.abin[idx] {
                    self.ev_c.push((self.abin[idx], -1));
                    self.ev_c.push((b, 1));
                    self.new_abin.push((idx, b));
                }
            }
        }
        let de_l = if self.ev_l.is_empty() {
            0.0
        } else {
            self.hl.delta(&mut self.ev_l)
        };
        let de_c = if self.ev_c.is_empty() {
            0.0
        } else {
            self.hc.delta(&mut self.ev_c)
        };
        let de_rho = self.concentration_term(cfg, self.total_length + dlen)
            - self.concentration_term(cfg, self.total_length);
        Some(cfg.w_length * de_l + cfg.w_cosine * de_c + de_rho)
    }

    fn commit(&mut self, u: usize, p: [f64; 3]) {
        let (s, e) = (self.end_start[u], self.end_start[u + 1]);
        self.pos[u] = p;
        for i in 0..e - s {
            let f = self.ends[s + i].fiber as usize;
            self.total_length += self.new_len[i] - self.flen[f];
            self.flen[f] = self.new_len[i];
            self.fdir[f] = self.new_dir[i];
            self.fbin[f] = self.new_fbin[i];
        }
        for &(idx, b) in &self.new_abin {
            self.abin[idx] = b;
        }
        self.hl.apply(&self.ev_l);
        self.hc.apply(&self.ev_c);
    }

    fn sample(&self, cfg: &AnnealConfig, moves: u64, t: f64, acc: f64, step: f64) -> EnergySample {
        let el = self.hl.energy();
        let ec = self.hc.energy();
        EnergySample {
            moves,
            energy: cfg.w_length * el
                + cfg.w_cosine * ec
                + self.concentration_term(cfg, self.total_length),
            energy_length: el,
            energy_cosine: ec,
            temperature: t,
            acceptance: acc,
            step,
        }
    }
}

fn random_in_ball(rng: &mut ChaCha8Rng, r: f64) -> [f64; 3] {
    loop {
        let v: [f64; 3] = std::array::from_fn(|_| 2.0 * rng.random::<f64>() - 1.0);
        if dot(v, v) <= 1.0 {
            return [r * v[0], r * v[1], r * v[2]];
        }
    }
}

/// Anneals the node positions of `net` in place (connectivity unchanged); afterwards the
/// nodes are wrapped back into the box and the fibers' image shifts updated.
pub fn anneal(
    net: &mut Network,
    cfg: &AnnealConfig,
    rng: &mut ChaCha8Rng,
    progress: Option<&dyn Fn(AnnealProgress)>,
) -> Result<AnnealOutcome, NetworkError> {
    anneal_pinned(net, cfg, &[], rng, progress)
}

/// As [`anneal`], with the nodes `i` with `pinned[i]` held in place: a move that picks one is
/// rejected before its displacement is drawn (counted in [`AnnealOutcome::rejected_pinned`]),
/// as bionetgen's length check does for the end nodes of its long fibers. Nodes beyond
/// `pinned.len()` are free; an empty slice gives exactly [`anneal`].
pub fn anneal_pinned(
    net: &mut Network,
    cfg: &AnnealConfig,
    pinned: &[bool],
    rng: &mut ChaCha8Rng,
    progress: Option<&dyn Fn(AnnealProgress)>,
) -> Result<AnnealOutcome, NetworkError> {
    cfg.check()?;
    let is_pinned = |u: usize| pinned.get(u).copied().unwrap_or(false);
    let n = net.nodes.len();
    if n == 0 || net.fibers.is_empty() {
        return Err(NetworkError::Generation(
            "nothing to anneal: empty network".into(),
        ));
    }
    if (0..n).all(is_pinned) {
        return Err(NetworkError::Generation(
            "nothing to anneal: every node is pinned".into(),
        ));
    }
    let mut st = State::new(net, cfg)?;
    let mean_len = st.total_length / st.flen.len() as f64;
    let lmin = cfg.min_fiber_fraction * mean_len;
    let mut step = cfg.initial_step * mean_len;
    let (step_min, step_max) = (1e-3 * mean_len, 2.0 * mean_len);

    // --- T0 calibration: uphill ΔE's of trial moves from the start configuration
    let mut uphill = Vec::new();
    for _ in 0..cfg.calibration_moves {
        let u = rng.random_range(0..n);
        if is_pinned(u) {
            continue;
        }
        let d = random_in_ball(rng, step);
        let p0 = st.pos[u];
        let p = [p0[0] + d[0], p0[1] + d[1], p0[2] + d[2]];
        if let Some(de) = st.propose(cfg, lmin, u, p) {
            if de > 0.0 {
                uphill.push(de);
            }
        }
    }
    let mean_acc =
        |t: f64| uphill.iter().map(|&de| (-de / t).exp()).sum::<f64>() / uphill.len() as f64;
    let t0 = match cfg.t0 {
        Some(t) => t,
        None if uphill.is_empty() => 1e-12,
        None => {
            // mean acceptance rises monotonically with T: bisect on log T
            let (mut lo, mut hi) = (
                uphill.iter().copied().fold(f64::INFINITY, f64::min) * 1e-3,
                uphill.iter().copied().fold(0.0, f64::max) * 1e3,
            );
            for _ in 0..200 {
                let mid = (lo * hi).sqrt();
                if mean_acc(mid) < cfg.uphill_acceptance {
                    lo = mid;
                } else {
                    hi = mid;
                }
                if hi / lo < 1.0 + 1e-12 {
                    break;
                }
            }
            (lo * hi).sqrt()
        }
    };
    let t0_acc = if uphill.is_empty() { 1.0 } else { mean_acc(t0) };

    // --- annealing
    let mut e = st.energy(cfg);
    let mut history = vec![st.sample(cfg, 0, t0, 0.0, step)];
    let mut t = t0;
    let (mut moves, mut accepted, mut by_length, mut stages) = (0u64, 0u64, 0u64, 0u64);
    let mut by_pin = 0u64;
    let mut frozen = 0u32;
    let (mut up_tried, mut up_acc) = (0u64, 0u64);
    let mut first_stage_uphill = 0.0;
    let stop = loop {
        let mut acc_stage = 0u64;
        let mut tried = 0u64;
        let mut stop = None;
        while tried < cfg.moves_per_stage {
            if moves >= cfg.max_moves {
                stop = Some(StopReason::MoveCap);
                break;
            }
            if e <= cfg.energy_threshold {
                stop = Some(StopReason::EnergyThreshold);
                break;
            }
            let u = rng.random_range(0..n);
            if is_pinned(u) {
                // not a move: the stage counts (and the step adaptation) see free nodes only
                by_pin += 1;
                continue;
            }
            moves += 1;
            tried += 1;
            let d = random_in_ball(rng, step);
            let p0 = st.pos[u];
            let p = [p0[0] + d[0], p0[1] + d[1], p0[2] + d[2]];
            let Some(de) = st.propose(cfg, lmin, u, p) else {
                by_length += 1;
                continue;
            };
            let ok = de <= 0.0 || rng.random::<f64>() < (-de / t).exp();
            if stages == 0 && de > 0.0 {
                up_tried += 1;
                up_acc += ok as u64;
            }
            if ok {
                st.commit(u, p);
                e += de;
                acc_stage += 1;
            }
        }
        if tried > 0 {
            if stages == 0 {
                first_stage_uphill = up_acc as f64 / up_tried.max(1) as f64;
            }
            stages += 1;
            accepted += acc_stage;
            let rate = acc_stage as f64 / tried as f64;
            // fresh O(b + n_f) evaluation: no drift of the incremental sums
            st.total_length = st.flen.iter().sum();
            e = st.energy(cfg);
            history.push(st.sample(cfg, moves, t, rate, step));
            if let Some(cb) = progress {
                cb(AnnealProgress {
                    moves,
                    max_moves: cfg.max_moves,
                    energy: e,
                    temperature: t,
                });
            }
            frozen = if acc_stage == 0 { frozen + 1 } else { 0 };
            if rate < 0.2 {
                step = (step * 0.8).max(step_min);
            } else if rate > 0.5 {
                step = (step * 1.25).min(step_max);
            }
            t *= cfg.cooling;
        }
        if let Some(s) = stop {
            break s;
        }
        if frozen >= cfg.frozen_stages {
            break StopReason::Frozen;
        }
        if stages >= cfg.stall_min_stages.max(cfg.stall_window) {
            let ago = history[history.len() - 1 - cfg.stall_window as usize].energy;
            if e > (1.0 - cfg.stall_tolerance) * ago {
                break StopReason::Converged;
            }
        }
        if e <= cfg.energy_threshold {
            break StopReason::EnergyThreshold;
        }
    };

    // --- back into the reference box, shifts follow (x' = x − L k ⇒ n' = n + k_b − k_a)
    let mut k = vec![[0i32; 3]; n];
    for (i, p) in st.pos.iter_mut().enumerate() {
        for c in 0..3 {
            let w = super::voronoi::wrap(p[c], st.box_size[c]);
            k[i][c] = ((p[c] - w) / st.box_size[c]).round() as i32;
            p[c] = w;
        }
    }
    for f in st.fibers.iter_mut() {
        for c in 0..3 {
            f.shift[c] += k[f.b][c] - k[f.a][c];
        }
    }
    net.nodes = st.pos;
    net.fibers = st.fibers;
    Ok(AnnealOutcome {
        t0,
        t0_uphill_acceptance: t0_acc,
        first_stage_uphill_acceptance: first_stage_uphill,
        moves,
        accepted,
        rejected_by_length: by_length,
        rejected_pinned: by_pin,
        stages,
        stop,
        history,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    use rand::SeedableRng;

    #[test]
    fn incremental_histograms_equal_a_rebuild_after_annealing() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut net = super::super::voronoi::periodic_voronoi([30.0; 3], 150, &mut rng).unwrap();
        super::super::valency::adjust_valency(&mut net, &Default::default(), 10.0, &mut rng)
            .unwrap();
        let mut cfg = AnnealConfig::for_network(net.nodes.len(), net.box_size, net.total_length());
        cfg.max_moves = 20_000;
        cfg.moves_per_stage = 1000;
        let out = anneal(&mut net, &cfg, &mut rng, None).unwrap();
        assert!(out.accepted > 1000);
        net.validate().unwrap();
        let last = out.history.last().unwrap();
        let st = State::new(&net, &cfg).unwrap();
        // same counts ⇒ same energies (the wrap into the box moves lengths by round-off only)
        assert!((st.hl.energy() - last.energy_length).abs() <= 1e-9 * last.energy_length);
        assert!((st.hc.energy() - last.energy_cosine).abs() <= 1e-9 * last.energy_cosine);
        assert!(last.energy < out.history[0].energy);
    }

    #[test]
    fn pair_index_enumerates_the_triangle() {
        for z in 2..8 {
            let mut k = 0;
            for i in 0..z {
                for j in i + 1..z {
                    assert_eq!(pair_index(z, i, j), k);
                    k += 1;
                }
            }
        }
    }
}
