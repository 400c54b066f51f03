//! Benchmark of the sparse linear solver (`homeostat::linear_solver`) on random periodic 3D beam
//! networks, against SciPy's SuperLU and CHOLMOD (scikit-sparse) on the same matrices, in the
//! same run. Run through `scripts/bench_scipy.sh` (which installs SciPy/CHOLMOD), or directly:
//!
//! ```text
//! cargo run --release --example linear_solver_bench -- --sizes 1e4,3e4 [--python PY --scipy-script scripts/scipy_solve.py]
//! ```
//!
//! BENCH MATRIX GENERATOR. The matrices are not the project's Simo–Reissner tangent (that lives
//! in `src/beam/`): they are the linear 3D Euler–Bernoulli frame stiffness of collagen fibers
//! (EA = 27 992 pN, EI = 56.68 pN·µm², GJ = 43.6 pN·µm², segments ≈ 5 µm) between random points
//! of a periodic box, each joined to its 3 nearest neighbours through periodic images, plus a
//! drag 4πηL ≈ 1e-2 pN·s/µm per DOF (the viscous background that removes the rigid modes), plus
//! a skew rotational term ½·spin(m), m = EI·κ with |κ| ≤ 0.1 µm⁻¹, standing for the
//! non-symmetric part of the Simo–Reissner tangent away from equilibrium. Same pattern (6×6
//! node blocks, structurally symmetric), same magnitudes, same conditioning class.

#![allow(clippy::needless_range_loop)] // dense 12×12 element algebra reads best indexed

use clap::Parser;
use faer::sparse::{SparseColMat, Triplet};
use faer::Par;
use homeostat::linear_solver::{
    Factorization, KrylovConfig, LinearSolver, LinearSolverConfig, Ordering,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Axial stiffness of a collagen fiber, pN.
const EA: f64 = 27992.0;
/// Bending stiffness, pN·µm².
const EI: f64 = 56.68;
/// Torsional stiffness, pN·µm².
const GJ: f64 = 43.6;
/// Viscous drag per DOF, 4πηL with η ≈ 1e-3 pN·s/µm² ... ≈ 1e-2 (pN·s/µm, per unit time step).
const DRAG: f64 = 1e-2;
/// Target mean segment length, µm.
const SEGMENT: f64 = 5.0;
/// Hard-core distance between network nodes, µm (no segment shorter than this).
const HARD_CORE: f64 = 1.5;
/// Neighbours each node is joined to.
const K_NEAREST: usize = 3;

#[derive(Parser, Debug)]
#[command(about = "Sparse linear solver benchmark (faer vs SciPy SuperLU / CHOLMOD)")]
struct Args {
    /// Target sizes in DOFs (6 per node), comma separated, e.g. 1e4,3e4,1e5.
    #[arg(long, default_value = "1e4,3e4,1e5,2e5,5e5")]
    sizes: String,
    /// faer configurations: lu-amd, lu-nd, lu-colamd (supernodal LU), lus-amd, lus-nd
    /// (simplicial LU), chol-amd, chol-nd, ldlt-amd, ldlt-nd.
    #[arg(
        long,
        default_value = "chol-amd,chol-nd,lu-amd,lu-nd,lu-colamd,ldlt-nd"
    )]
    configs: String,
    /// Thread counts for the numeric factorisations.
    #[arg(long, default_value = "1,2")]
    threads: String,
    /// Repetitions of factor/solve (medians reported) for n ≤ 35 000, n ≤ 120 000, larger.
    #[arg(long, default_value = "5,3,2")]
    reps: String,
    /// Skip a configuration whose factor would exceed this many GB (8 bytes per stored entry).
    #[arg(long, default_value_t = 8.0)]
    max_factor_gb: f64,
    /// Skip a configuration at a size if its time at the previous size, scaled by (n ratio)²,
    /// exceeds this many seconds per factorisation.
    #[arg(long, default_value_t = 400.0)]
    max_factor_seconds: f64,
    /// LU configurations are only analysed (nnz bound, analyse time) above this many DOFs.
    #[arg(long, default_value_t = 1e12)]
    lu_factor_max_dofs: f64,
    /// Python interpreter with scipy and scikit-sparse; without it SciPy is not run.
    #[arg(long)]
    python: Option<PathBuf>,
    /// Path of scripts/scipy_solve.py.
    #[arg(long, default_value = "scripts/scipy_solve.py")]
    scipy_script: PathBuf,
    /// SuperLU is run up to this many DOFs.
    #[arg(long, default_value_t = 120_000.0)]
    superlu_max: f64,
    /// Thread counts (OPENBLAS_NUM_THREADS) for CHOLMOD.
    #[arg(long, default_value = "1,2")]
    scipy_threads: String,
    /// Kill a SciPy run after this many seconds.
    #[arg(long, default_value_t = 1800)]
    scipy_timeout: u64,
    /// Directory for the MatrixMarket exports (default: a fresh temp dir, removed at the end).
    #[arg(long)]
    mtx_dir: Option<PathBuf>,
    /// Write the result rows as JSON lines here.
    #[arg(long)]
    json_out: Option<PathBuf>,
    /// Write the markdown table here.
    #[arg(long)]
    md_out: Option<PathBuf>,
    /// Seed of the network generator.
    #[arg(long, default_value_t = 2024)]
    seed: u64,
}

/// One measured row.
#[derive(Debug, Clone, serde::Serialize)]
struct Row {
    dofs: usize,
    nodes: usize,
    nnz_k: usize,
    solver: String,
    ordering: String,
    threads: usize,
    analyze_s: Option<f64>,
    factor_s: Option<f64>,
    factor_all_s: Vec<f64>,
    solve_s: Option<f64>,
    nnz_factor: Option<usize>,
    residual: Option<f64>,
    note: String,
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let m = s.len();
    if m % 2 == 1 {
        s[m / 2]
    } else {
        0.5 * (s[m / 2 - 1] + s[m / 2])
    }
}

fn parse_list<T: std::str::FromStr>(s: &str) -> Vec<T> {
    s.split(',')
        .filter(|t| !t.trim().is_empty())
        .map(|t| t.trim().parse().ok().expect("bad list entry"))
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Bench matrix generator
// ---------------------------------------------------------------------------------------------

/// Periodic network: node positions in [0, box)³ and segments (a, b, periodic image shift of b
/// so that x_b + shift − x_a is the minimum-image segment vector).
struct Network {
    box_len: f64,
    x: Vec<[f64; 3]>,
    edges: Vec<(usize, usize, [f64; 3])>,
}

/// A uniform grid of cells over the periodic box, for neighbour searches.
struct Grid {
    m: usize,
    cell: f64,
    cells: Vec<Vec<usize>>,
}

impl Grid {
    fn new(box_len: f64, target_cell: f64) -> Self {
        let m = ((box_len / target_cell).floor() as usize).max(1);
        Grid {
            m,
            cell: box_len / m as f64,
            cells: vec![Vec::new(); m * m * m],
        }
    }
    fn coords(&self, p: &[f64; 3]) -> [usize; 3] {
        let c = |v: f64| ((v / self.cell) as usize).min(self.m - 1);
        [c(p[0]), c(p[1]), c(p[2])]
    }
    fn index(&self, c: [isize; 3]) -> usize {
        let m = self.m as isize;
        let w = |v: isize| v.rem_euclid(m) as usize;
        w(c[0]) + self.m * (w(c[1]) + self.m * w(c[2]))
    }
    /// Cells within `r` cells of p's cell (each once, even when 2r+1 > m).
    fn around(&self, p: &[f64; 3], r: isize) -> Vec<usize> {
        let c = self.coords(p);
        let mut out = Vec::new();
        for dz in -r..=r {
            for dy in -r..=r {
                for dx in -r..=r {
                    out.push(self.index([
                        c[0] as isize + dx,
                        c[1] as isize + dy,
                        c[2] as isize + dz,
                    ]));
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }
}

fn min_image(d: f64, l: f64) -> f64 {
    d - l * (d / l).round()
}

fn generate_network(n_nodes: usize, seed: u64) -> Network {
    // For Poisson points the mean distance to the 1st..3rd neighbour is ≈ 0.72 ρ^{-1/3}.
    let spacing = SEGMENT / 0.72;
    let box_len = spacing * (n_nodes as f64).cbrt();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut grid = Grid::new(box_len, spacing * 1.2);
    let mut x: Vec<[f64; 3]> = Vec::with_capacity(n_nodes);
    while x.len() < n_nodes {
        let p = [
            rng.random::<f64>() * box_len,
            rng.random::<f64>() * box_len,
            rng.random::<f64>() * box_len,
        ];
        let too_close = grid.around(&p, 1).iter().any(|&c| {
            grid.cells[c].iter().any(|&j| {
                let d: f64 = (0..3)
                    .map(|k| min_image(x[j][k] - p[k], box_len).powi(2))
                    .sum();
                d < HARD_CORE * HARD_CORE
            })
        });
        if !too_close {
            let c = grid.coords(&p);
            let idx = grid.index([c[0] as isize, c[1] as isize, c[2] as isize]);
            grid.cells[idx].push(x.len());
            x.push(p);
        }
    }
    let mut edges = Vec::new();
    for a in 0..n_nodes {
        let mut r = 1isize;
        loop {
            let mut cand: Vec<(f64, usize)> = grid
                .around(&x[a], r)
                .iter()
                .flat_map(|&c| grid.cells[c].iter().copied())
                .filter(|&j| j != a)
                .map(|j| {
                    (
                        (0..3)
                            .map(|k| min_image(x[j][k] - x[a][k], box_len).powi(2))
                            .sum::<f64>()
                            .sqrt(),
                        j,
                    )
                })
                .collect();
            cand.sort_by(|p, q| p.partial_cmp(q).unwrap());
            // exact once the k-th distance is within the searched radius
            if cand.len() >= K_NEAREST && cand[K_NEAREST - 1].0 <= r as f64 * grid.cell
                || (2 * r + 1) as usize >= grid.m
            {
                for &(_, b) in cand.iter().take(K_NEAREST) {
                    edges.push((a.min(b), a.max(b)));
                }
                break;
            }
            r += 1;
        }
    }
    edges.sort_unstable();
    edges.dedup();
    let edges = edges
        .into_iter()
        .map(|(a, b)| {
            let mut shift = [0.0; 3];
            for k in 0..3 {
                let d = x[b][k] - x[a][k];
                shift[k] = min_image(d, box_len) - d;
            }
            (a, b, shift)
        })
        .collect();
    Network { box_len, x, edges }
}

/// Linear 3D Euler–Bernoulli frame element stiffness in global axes (DOFs: u_a, θ_a, u_b, θ_b).
fn frame_stiffness(d: [f64; 3]) -> [[f64; 12]; 12] {
    let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let e1 = [d[0] / l, d[1] / l, d[2] / l];
    // any unit vector normal to e1 (isotropic section: the choice does not matter)
    let helper = if e1[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let e2 = {
        let c = cross(e1, helper);
        let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
        [c[0] / n, c[1] / n, c[2] / n]
    };
    let e3 = cross(e1, e2);
    let r = [e1, e2, e3]; // rows: local axes in global coordinates
    let (l2, l3) = (l * l, l * l * l);
    let mut k = [[0.0; 12]; 12];
    let mut set = |i: usize, j: usize, v: f64| {
        k[i][j] = v;
        k[j][i] = v;
    };
    set(0, 0, EA / l);
    set(0, 6, -EA / l);
    set(6, 6, EA / l);
    set(3, 3, GJ / l);
    set(3, 9, -GJ / l);
    set(9, 9, GJ / l);
    // bending in the local x–y plane (v, θz)
    set(1, 1, 12.0 * EI / l3);
    set(1, 5, 6.0 * EI / l2);
    set(1, 7, -12.0 * EI / l3);
    set(1, 11, 6.0 * EI / l2);
    set(5, 5, 4.0 * EI / l);
    set(5, 7, -6.0 * EI / l2);
    set(5, 11, 2.0 * EI / l);
    set(7, 7, 12.0 * EI / l3);
    set(7, 11, -6.0 * EI / l2);
    set(11, 11, 4.0 * EI / l);
    // bending in the local x–z plane (w, θy)
    set(2, 2, 12.0 * EI / l3);
    set(2, 4, -6.0 * EI / l2);
    set(2, 8, -12.0 * EI / l3);
    set(2, 10, -6.0 * EI / l2);
    set(4, 4, 4.0 * EI / l);
    set(4, 8, 6.0 * EI / l2);
    set(4, 10, 2.0 * EI / l);
    set(8, 8, 12.0 * EI / l3);
    set(8, 10, 6.0 * EI / l2);
    set(10, 10, 4.0 * EI / l);
    // K_g = Tᵀ k T with T = diag(R, R, R, R)
    let mut t = [[0.0; 12]; 12];
    for blk in 0..4 {
        for i in 0..3 {
            for j in 0..3 {
                t[3 * blk + i][3 * blk + j] = r[i][j];
            }
        }
    }
    let mut kt = [[0.0; 12]; 12];
    for i in 0..12 {
        for j in 0..12 {
            kt[i][j] = (0..12).map(|m| k[i][m] * t[m][j]).sum();
        }
    }
    let mut kg = [[0.0; 12]; 12];
    for i in 0..12 {
        for j in 0..12 {
            kg[i][j] = (0..12).map(|m| t[m][i] * kt[m][j]).sum();
        }
    }
    kg
}

/// Checks the generator: an element must not resist rigid motions u = c + ω×x, θ = ω.
fn check_frame_element() {
    let d = [3.0, -2.0, 4.0];
    let k = frame_stiffness(d);
    let (c, w) = ([0.3, -0.7, 0.2], [0.5, 0.1, -0.4]);
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let wb = cross(w, d);
    let u = [
        c[0],
        c[1],
        c[2],
        w[0],
        w[1],
        w[2],
        c[0] + wb[0],
        c[1] + wb[1],
        c[2] + wb[2],
        w[0],
        w[1],
        w[2],
    ];
    let f: f64 = (0..12)
        .map(|i| (0..12).map(|j| k[i][j] * u[j]).sum::<f64>().abs())
        .fold(0.0, f64::max);
    assert!(f < 1e-9 * EA, "frame element resists a rigid motion: {f}");
}

fn assemble(net: &Network, seed: u64) -> SparseColMat<usize, f64> {
    let n = 6 * net.x.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let mut t = Vec::with_capacity(net.edges.len() * 144 + n + net.edges.len() * 12);
    for &(a, b, shift) in &net.edges {
        let d = [0, 1, 2].map(|k| net.x[b][k] + shift[k] - net.x[a][k]);
        let k = frame_stiffness(d);
        let dof = |loc: usize| {
            if loc < 6 {
                6 * a + loc
            } else {
                6 * b + loc - 6
            }
        };
        for i in 0..12 {
            for j in 0..12 {
                t.push(Triplet::new(dof(i), dof(j), k[i][j]));
            }
        }
        // skew rotational term ½ spin(m), m = EI κ, |κ| ≤ 0.1 µm⁻¹, with opposite signs at the ends
        let m = [0, 1, 2].map(|_| EI * 0.1 * (2.0 * rng.random::<f64>() - 1.0) / 3f64.sqrt());
        let spin = [[0.0, -m[2], m[1]], [m[2], 0.0, -m[0]], [-m[1], m[0], 0.0]];
        for (node, sign) in [(a, 0.5), (b, -0.5)] {
            for i in 0..3 {
                for j in 0..3 {
                    if i != j {
                        t.push(Triplet::new(
                            6 * node + 3 + i,
                            6 * node + 3 + j,
                            sign * spin[i][j],
                        ));
                    }
                }
            }
        }
    }
    for i in 0..n {
        t.push(Triplet::new(i, i, DRAG));
    }
    SparseColMat::try_new_from_triplets(n, n, &t).expect("valid triplets")
}

/// MatrixMarket coordinate export (1-based, shortest round-trip decimal representation).
fn write_matrix_market(a: &SparseColMat<usize, f64>, path: &Path) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::with_capacity(1 << 22, std::fs::File::create(path)?);
    writeln!(w, "%%MatrixMarket matrix coordinate real general")?;
    writeln!(
        w,
        "% homeostat linear_solver_bench: periodic 3D frame network, 6 DOFs per node"
    )?;
    writeln!(w, "{} {} {}", a.nrows(), a.ncols(), a.val().len())?;
    let ar = a.as_ref();
    for j in 0..a.ncols() {
        for (i, v) in ar.row_idx_of_col(j).zip(ar.val_of_col(j)) {
            writeln!(w, "{} {} {:e}", i + 1, j + 1, v)?;
        }
    }
    w.flush()
}

// ---------------------------------------------------------------------------------------------
// Timing
// ---------------------------------------------------------------------------------------------

fn parse_config(s: &str) -> (Factorization, Ordering, bool) {
    let (s, krylov) = match s.strip_suffix("-gmres") {
        Some(base) => (base, true),
        None => (s, false),
    };
    let (f, o) = match s {
        "lu-amd" => (Factorization::Lu, Ordering::Amd),
        "lu-nd" => (Factorization::Lu, Ordering::NestedDissection),
        "lu-colamd" => (Factorization::Lu, Ordering::Colamd),
        "lus-amd" => (Factorization::LuSimplicial, Ordering::Amd),
        "lus-nd" => (Factorization::LuSimplicial, Ordering::NestedDissection),
        "chol-amd" => (Factorization::Cholesky, Ordering::Amd),
        "chol-nd" => (Factorization::Cholesky, Ordering::NestedDissection),
        "ldlt-amd" => (Factorization::Ldlt, Ordering::Amd),
        "ldlt-nd" => (Factorization::Ldlt, Ordering::NestedDissection),
        other => panic!("unknown config {other}"),
    };
    (f, o, krylov)
}

fn matvec(a: &SparseColMat<usize, f64>, x: &[f64], sym: bool) -> Vec<f64> {
    let mut y = vec![0.0; a.nrows()];
    let ar = a.as_ref();
    for j in 0..a.ncols() {
        for (i, v) in ar.row_idx_of_col(j).zip(ar.val_of_col(j)) {
            if sym {
                y[i] += 0.5 * v * x[j];
                y[j] += 0.5 * v * x[i];
            } else {
                y[i] += v * x[j];
            }
        }
    }
    y
}

fn rel_residual(a: &SparseColMat<usize, f64>, x: &[f64], b: &[f64], sym: bool) -> f64 {
    let ax = matvec(a, x, sym);
    let r: f64 = ax
        .iter()
        .zip(b)
        .map(|(p, q)| (p - q) * (p - q))
        .sum::<f64>()
        .sqrt();
    r / b.iter().map(|v| v * v).sum::<f64>().sqrt()
}

fn run_faer(
    k: &SparseColMat<usize, f64>,
    name: &str,
    threads: &[usize],
    reps: usize,
    args: &Args,
    prev: Option<(usize, f64)>,
    base: &Row,
) -> (Vec<Row>, Option<f64>) {
    let (f, o, krylov) = parse_config(name);
    let n = k.nrows();
    // with GMRES the symmetric factorisations solve K itself
    let sym = !krylov && !matches!(f, Factorization::Lu | Factorization::LuSimplicial);
    let mut rows = Vec::new();
    let mk = |threads: usize| Row {
        solver: format!(
            "faer {}",
            match f {
                Factorization::Lu => "LU",
                Factorization::LuSimplicial => "LU simpl.",
                Factorization::Cholesky if krylov => "LLᵀ+GMRES",
                Factorization::Cholesky => "LLᵀ",
                Factorization::Ldlt if krylov => "LDLᵀ+GMRES",
                Factorization::Ldlt => "LDLᵀ",
            }
        ),
        ordering: match o {
            Ordering::Amd => "AMD",
            Ordering::NestedDissection => "METIS",
            Ordering::Colamd => "COLAMD",
        }
        .into(),
        threads,
        ..base.clone()
    };
    if let Some((n_prev, t_prev)) = prev {
        let predicted = t_prev * (n as f64 / n_prev as f64).powi(2);
        if predicted > args.max_factor_seconds {
            let mut r = mk(threads[0]);
            r.note = format!(
                "skipped: predicted factor time {predicted:.0} s > {} s",
                args.max_factor_seconds
            );
            rows.push(r);
            return (rows, None);
        }
    }
    let mut solver = LinearSolver::new(LinearSolverConfig {
        factorization: f,
        ordering: o,
        min_rcond: None,
        krylov: krylov.then(KrylovConfig::default),
        ..Default::default()
    });
    if let Err(e) = solver.analyze(k.symbolic()) {
        let mut r = mk(threads[0]);
        r.note = format!("analyse failed: {e}");
        rows.push(r);
        return (rows, None);
    }
    let analyze_s = solver.counters().analyze_seconds;
    let mut nnz_factor = solver.counters().nnz_factor;
    let is_lu = matches!(f, Factorization::Lu | Factorization::LuSimplicial);
    // faer's supernodal LU needs several times its nnz bound in storage and workspace (a 1e5-DOF
    // run with a 7 GB bound reached 23 GB): guard it with a margin
    let gb = nnz_factor as f64 * 8.0 / 1e9 * if is_lu { 3.0 } else { 1.0 };
    if is_lu && n as f64 > args.lu_factor_max_dofs {
        let mut r = mk(threads[0]);
        r.analyze_s = Some(analyze_s);
        r.nnz_factor = Some(nnz_factor);
        r.note = format!("analysed only (LU above {} DOFs)", args.lu_factor_max_dofs);
        eprintln!(
            "  {} {}: analyse {analyze_s:.3} s, nnz bound {nnz_factor}, not factored",
            r.solver, r.ordering
        );
        rows.push(r);
        return (rows, None);
    }
    if gb > args.max_factor_gb {
        let mut r = mk(threads[0]);
        r.analyze_s = Some(analyze_s);
        r.nnz_factor = Some(nnz_factor);
        r.note = format!("factor skipped: {gb:.1} GB > {} GB", args.max_factor_gb);
        rows.push(r);
        return (rows, None);
    }
    let b: Vec<f64> = (0..n).map(|i| (i as f64).cos()).collect();
    let mut first_solution: Option<Vec<f64>> = None;
    let mut t1 = None;
    for &th in threads {
        solver
            .set_par(if th <= 1 { Par::Seq } else { Par::rayon(th) })
            .expect("scratch");
        let mut times = Vec::new();
        let mut solves = Vec::new();
        let mut x = b.clone();
        let mut failed = None;
        for _ in 0..reps {
            let t0 = Instant::now();
            if let Err(e) = solver.factor(k.as_ref()) {
                failed = Some(e);
                break;
            }
            times.push(t0.elapsed().as_secs_f64());
            x.copy_from_slice(&b);
            let t0 = Instant::now();
            if let Err(e) = solver.solve_in_place(&mut x) {
                failed = Some(e);
                break;
            }
            solves.push(t0.elapsed().as_secs_f64());
        }
        let mut r = mk(th);
        r.analyze_s = Some(analyze_s);
        r.nnz_factor = Some(nnz_factor);
        if let Some(e) = failed {
            r.note = format!("failed: {e}");
            rows.push(r);
            continue;
        }
        nnz_factor = solver.counters().nnz_factor; // simplicial LU: known after factor
        r.nnz_factor = Some(nnz_factor);
        r.factor_s = Some(median(&times));
        r.factor_all_s = times.clone();
        r.solve_s = Some(median(&solves));
        r.residual = Some(rel_residual(k, &x, &b, sym));
        if krylov {
            r.note = format!("{} GMRES it.; ", solver.counters().last_krylov_iterations);
        }
        match &first_solution {
            None => first_solution = Some(x.clone()),
            Some(x1) => {
                let same = x1.iter().zip(&x).all(|(p, q)| p.to_bits() == q.to_bits());
                r.note += if same {
                    "solution bitwise = 1 thread"
                } else {
                    "solution differs from 1 thread"
                };
            }
        }
        if th == threads[0] {
            t1 = r.factor_s;
        }
        eprintln!(
            "  {:<10} {:<6} {}T analyse {:>8.3} s factor {:>8.3} s solve {:>7.4} s nnz {:>11} res {:.1e} {}",
            r.solver, r.ordering, th, analyze_s, r.factor_s.unwrap(), r.solve_s.unwrap(), nnz_factor, r.residual.unwrap(), r.note
        );
        rows.push(r);
    }
    (rows, t1)
}

fn run_scipy(
    path: &Path,
    methods: &str,
    threads: usize,
    reps: usize,
    args: &Args,
    base: &Row,
) -> Vec<Row> {
    let py = args.python.as_ref().expect("python");
    let mut child = match Command::new(py)
        .arg(&args.scipy_script)
        .arg(path)
        .arg("--methods")
        .arg(methods)
        .arg("--reps")
        .arg(reps.to_string())
        .env("OPENBLAS_NUM_THREADS", threads.to_string())
        .env("OMP_NUM_THREADS", threads.to_string())
        .stdout(Stdio::piped())
        .spawn()
    {
        Ok(c) => c,
        Err(e) => {
            eprintln!("  cannot start {}: {e}", py.display());
            return Vec::new();
        }
    };
    let stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<String>>()
    });
    let t0 = Instant::now();
    let mut timed_out = false;
    loop {
        match child.try_wait() {
            Ok(Some(_)) => break,
            Ok(None) if t0.elapsed() > Duration::from_secs(args.scipy_timeout) => {
                let _ = child.kill();
                let _ = child.wait();
                timed_out = true;
                break;
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(200)),
            Err(_) => break,
        }
    }
    let lines = reader.join().unwrap_or_default();
    let mut rows = Vec::new();
    let mut seen = Vec::new();
    for l in lines {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(&l) else {
            continue;
        };
        let m = v["method"].as_str().unwrap_or("").to_string();
        if m == "read" {
            continue;
        }
        seen.push(m.clone());
        let (solver, ordering) = match m.as_str() {
            "cholmod-amd" => ("CHOLMOD LLᵀ", "AMD"),
            "cholmod-metis" => ("CHOLMOD LLᵀ", "METIS"),
            "superlu-colamd" => ("SuperLU", "COLAMD"),
            "superlu-symmetric" => ("SuperLU sym", "MMD(A+Aᵀ)"),
            _ => ("?", "?"),
        };
        let mut r = Row {
            solver: solver.into(),
            ordering: ordering.into(),
            threads,
            ..base.clone()
        };
        if let Some(e) = v.get("error").and_then(|e| e.as_str()) {
            r.note = format!("error: {e}");
        } else {
            r.analyze_s = v["analyze_s"].as_f64();
            r.factor_s = v["factor_s"].as_f64();
            r.factor_all_s = v["factor_all_s"]
                .as_array()
                .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
                .unwrap_or_default();
            r.solve_s = v["solve_s"].as_f64();
            r.nnz_factor = v["nnz_factor"].as_u64().map(|x| x as usize);
            r.residual = v["residual"].as_f64();
            if m.starts_with("superlu") {
                r.note = "factor includes analysis".into();
            }
        }
        eprintln!(
            "  {:<12} {:<9} {}T analyse {:>8} factor {:>9} solve {:>8} nnz {:>11} res {} {}",
            r.solver,
            r.ordering,
            threads,
            r.analyze_s.map_or("-".into(), |t| format!("{t:.3} s")),
            r.factor_s.map_or("-".into(), |t| format!("{t:.3} s")),
            r.solve_s.map_or("-".into(), |t| format!("{t:.4} s")),
            r.nnz_factor.map_or("-".into(), |t| t.to_string()),
            r.residual.map_or("-".into(), |t| format!("{t:.1e}")),
            r.note
        );
        rows.push(r);
    }
    for m in methods.split(',') {
        if !seen.iter().any(|s| s == m) {
            let mut r = Row {
                solver: m.into(),
                ordering: String::new(),
                threads,
                ..base.clone()
            };
            r.note = if timed_out {
                format!("killed after {} s", args.scipy_timeout)
            } else {
                "no result".into()
            };
            eprintln!("  {m}: {}", r.note);
            rows.push(r);
        }
    }
    rows
}

fn markdown(rows: &[Row]) -> String {
    let mut s = String::new();
    s.push_str("| DOFs | nnz(K) | solver | ordering | thr | analyse s | factor s | solve s | nnz(factor) | ‖r‖/‖b‖ | vs CHOLMOD (same ord., thr) | note |\n");
    s.push_str("|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---|\n");
    let f = |t: Option<f64>, p: usize| t.map_or("–".to_string(), |t| format!("{t:.p$}"));
    for r in rows {
        let chol = rows.iter().find(|c| {
            c.dofs == r.dofs
                && c.solver.starts_with("CHOLMOD")
                && c.threads == r.threads
                && c.ordering == r.ordering
        });
        let ratio = match (r.factor_s, chol.and_then(|c| c.factor_s)) {
            (Some(a), Some(b)) if !r.solver.starts_with("CHOLMOD") => format!("{:.2}", a / b),
            _ => "–".into(),
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.dofs,
            r.nnz_k,
            r.solver,
            r.ordering,
            r.threads,
            f(r.analyze_s, 3),
            f(r.factor_s, 3),
            f(r.solve_s, 4),
            r.nnz_factor
                .map_or("–".into(), |v| format!("{:.3e}", v as f64)),
            r.residual.map_or("–".into(), |v| format!("{v:.0e}")),
            ratio,
            r.note
        ));
    }
    s
}

fn main() {
    let args = Args::parse();
    check_frame_element();
    let sizes: Vec<f64> = parse_list(&args.sizes);
    let configs: Vec<String> = parse_list(&args.configs);
    let threads: Vec<usize> = parse_list(&args.threads);
    let scipy_threads: Vec<usize> = parse_list(&args.scipy_threads);
    let reps_by_size: Vec<usize> = parse_list(&args.reps);
    let (mtx_dir, remove_dir) = match &args.mtx_dir {
        Some(d) => (d.clone(), false),
        None => (
            std::env::temp_dir().join(format!("homeostat-solver-bench-{}", std::process::id())),
            true,
        ),
    };
    std::fs::create_dir_all(&mtx_dir).expect("mtx dir");
    let mut all_rows: Vec<Row> = Vec::new();
    let mut prev_times: std::collections::HashMap<String, (usize, f64)> = Default::default();
    let mut json = args
        .json_out
        .as_ref()
        .map(|p| std::fs::File::create(p).expect("json out"));
    for &target in &sizes {
        let n_nodes = (target / 6.0).round() as usize;
        let t0 = Instant::now();
        let net = generate_network(n_nodes, args.seed);
        let k = assemble(&net, args.seed);
        let mean_len: f64 = net
            .edges
            .iter()
            .map(|&(a, b, s)| {
                (0..3)
                    .map(|c| (net.x[b][c] + s[c] - net.x[a][c]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .sum::<f64>()
            / net.edges.len() as f64;
        let n = k.nrows();
        eprintln!(
            "n = {n} DOFs ({} nodes, {} segments, mean degree {:.2}, mean length {:.2} µm, box {:.1} µm), nnz(K) = {}, built in {:.1} s",
            n_nodes,
            net.edges.len(),
            2.0 * net.edges.len() as f64 / n_nodes as f64,
            mean_len,
            net.box_len,
            k.val().len(),
            t0.elapsed().as_secs_f64()
        );
        let reps = if n <= 35_000 {
            reps_by_size[0]
        } else if n <= 120_000 {
            reps_by_size[1.min(reps_by_size.len() - 1)]
        } else {
            reps_by_size[2.min(reps_by_size.len() - 1)]
        };
        let base = Row {
            dofs: n,
            nodes: n_nodes,
            nnz_k: k.val().len(),
            solver: String::new(),
            ordering: String::new(),
            threads: 1,
            analyze_s: None,
            factor_s: None,
            factor_all_s: Vec::new(),
            solve_s: None,
            nnz_factor: None,
            residual: None,
            note: String::new(),
        };
        let mut rows = Vec::new();
        for c in &configs {
            let (r, t) = run_faer(
                &k,
                c,
                &threads,
                reps,
                &args,
                prev_times.get(c).copied(),
                &base,
            );
            if let Some(t) = t {
                prev_times.insert(c.clone(), (n, t));
            } else if r
                .iter()
                .any(|r| r.note.starts_with("skipped") || r.note.starts_with("factor skipped"))
            {
                prev_times.insert(c.clone(), (n, f64::INFINITY));
            }
            rows.extend(r);
        }
        if args.python.is_some() {
            let path = mtx_dir.join(format!("frame_network_{n}.mtx"));
            let t0 = Instant::now();
            write_matrix_market(&k, &path).expect("write mtx");
            eprintln!(
                "  exported {} in {:.1} s",
                path.display(),
                t0.elapsed().as_secs_f64()
            );
            for &th in &scipy_threads {
                let mut methods = vec!["cholmod-amd", "cholmod-metis"];
                if th == 1 && (n as f64) <= args.superlu_max {
                    methods.push("superlu-colamd");
                    methods.push("superlu-symmetric");
                }
                rows.extend(run_scipy(&path, &methods.join(","), th, reps, &args, &base));
            }
            let _ = std::fs::remove_file(&path);
        }
        if let Some(j) = json.as_mut() {
            for r in &rows {
                writeln!(j, "{}", serde_json::to_string(r).unwrap()).unwrap();
            }
        }
        all_rows.extend(rows);
        let table = markdown(&all_rows);
        if let Some(p) = &args.md_out {
            std::fs::write(p, &table).expect("md out");
        }
    }
    if remove_dir {
        let _ = std::fs::remove_dir_all(&mtx_dir);
    }
    println!("{}", markdown(&all_rows));
}
