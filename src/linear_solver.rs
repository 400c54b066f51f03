//! Sparse direct solvers for the global tangent system K·Δu = −R (a strategy, not a call).
//!
//! The tangent of a Simo–Reissner beam network has a structurally symmetric pattern of 6×6
//! node blocks (3 displacement and 3 rotation-increment DOFs per node) but, away from
//! equilibrium, non-symmetric values. The pattern is fixed for a topology, the values change
//! every Newton iteration, so the work splits into
//! 1. [`LinearSolver::analyze`], once per pattern: fill-reducing ordering of the node graph
//!    (AMD or METIS nested dissection, expanded to DOFs), symbolic factorisation, allocation of
//!    the factor storage and of the scratch memory;
//! 2. [`LinearSolver::factor`], per iteration: numeric factorisation into the kept storage;
//! 3. [`LinearSolver::solve_in_place`] / [`LinearSolver::solve_many`], per right-hand side.
//!
//! Three factorisations are offered ([`Factorization`]): LU with partial pivoting of the full
//! matrix (solves the true Newton system), and LLᵀ or LDLᵀ of the symmetric part ½(K+Kᵀ)
//! (cheaper, exact at equilibrium where the tangent is symmetric, a quasi-Newton direction
//! elsewhere). LDLᵀ reports the inertia: by Sylvester's law the count of negative pivots equals
//! the count of negative eigenvalues, which flags buckling.
//!
//! For an exact Newton step on the non-symmetric K at the price of the symmetric factorisation,
//! [`LinearSolverConfig::krylov`] runs GMRES on K preconditioned by the LLᵀ/LDLᵀ of ½(K+Kᵀ).
//! Measured costs and the default choice: `docs/BENCHMARKS.md`, section "Sparse linear solver".
//!
//! Failures are values ([`LinearSolverError`]): non-finite input, pattern changes, zero or tiny
//! pivots, an estimated reciprocal condition number below a threshold (Hager–Higham 1-norm
//! estimator, as LAPACK's `xGECON`), loss of positive definiteness, non-finite solutions. No
//! path panics on user input and no NaN is returned silently.
//!
//! Parallelism goes through faer's [`Par`]; see the tests for what holds across thread counts.

mod condense;
mod ordering;

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::ldlt::factor::LdltRegularization;
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::perm::PermRef;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, supernodal::SupernodalLdltRef, supernodal::SupernodalLltRef,
    CholeskySymbolicParams, LdltRef, LltRef, SymbolicCholesky, SymbolicCholeskyRaw,
    SymmetricOrdering,
};
use faer::sparse::linalg::lu::{
    factorize_symbolic_lu, simplicial as lu_simp, supernodal as lu_sn, LuRef, LuSymbolicParams,
    NumericLu, SymbolicLu,
};
use faer::sparse::linalg::{qr, LuError, SymbolicSupernodalParams};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};
use std::time::Instant;

/// Fill-reducing ordering of the unknowns, computed once in [`LinearSolver::analyze`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Ordering {
    /// Approximate minimum degree (faer's AMD) on the node (block) graph, expanded to DOFs.
    /// Used as the symmetric ordering for LLᵀ/LDLᵀ and as the column ordering for LU.
    Amd,
    /// Nested dissection (`METIS_NodeND`) on the node (block) graph, expanded to DOFs.
    /// Used as the symmetric ordering for LLᵀ/LDLᵀ and as the column ordering for LU.
    NestedDissection,
    /// faer's native COLAMD column ordering of the LU factorisation (LU only).
    Colamd,
}

/// Which matrix is factorised and how.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Factorization {
    /// Supernodal LU with partial (row) pivoting of the full, non-symmetric matrix K. faer
    /// allocates its supernodes for the George–Ng bound (the Cholesky factor of KᵀK), which for
    /// beam networks is 10–25× the fill of LLᵀ: see `docs/BENCHMARKS.md`.
    Lu,
    /// Left-looking (Gilbert–Peierls) simplicial LU with partial pivoting of K: the fill follows
    /// the pivots actually chosen, ≈ 2× that of LLᵀ for these nearly symmetric matrices, but it
    /// runs scalar (no dense kernels) and sequentially.
    LuSimplicial,
    /// Supernodal LLᵀ of the symmetric part ½(K+Kᵀ); fails unless it is positive definite.
    Cholesky,
    /// Unpivoted LDLᵀ of ½(K+Kᵀ); reports the inertia (counts of positive, negative and zero
    /// pivots). Unpivoted, so it may break down on indefinite matrices close to singular ones.
    Ldlt,
}

/// Configuration of a [`LinearSolver`].
#[derive(Debug, Clone, Copy)]
pub struct LinearSolverConfig {
    /// Factorisation kind.
    pub factorization: Factorization,
    /// Fill-reducing ordering.
    pub ordering: Ordering,
    /// DOFs per node (6 for the beam network: 3 displacements, 3 rotation increments); the
    /// orderings work on the graph of these blocks. The matrix size must be a multiple of it.
    pub block_size: usize,
    /// Thread parallelism of the numeric factorisation (faer `Par::Seq` or `Par::rayon(n)`); the
    /// factors, hence the solutions, are bitwise the same for any setting. Solves are sequential.
    pub par: Par,
    /// Numeric factorisations of at least this many multiply–adds
    /// ([`LinearSolverCounters::factor_flops`], known from the symbolic analysis) run on all
    /// threads of the current rayon pool (`Par::rayon(0)`) instead of `par`; `None`: always
    /// `par`. Small factorisations lose to the threads' synchronisation, large ones gain; the
    /// factors are bitwise the same either way (tested at 1–4 threads).
    pub parallel_from_flops: Option<usize>,
    /// Relative pivot threshold (dimensionless): a pivot d_j of LLᵀ/LDLᵀ (d_j = L_jj² for LLᵀ)
    /// with |d_j| ≤ `pivot_tolerance`·max_i |S_ij| counts as zero, S = ½(K+Kᵀ).
    pub pivot_tolerance: f64,
    /// Reject the factorisation as singular when the estimated reciprocal 1-norm condition
    /// number 1/(‖Â‖₁‖Â⁻¹‖₁) of the equilibrated matrix Â = W·A·W is below this
    /// (dimensionless); W = diag(1/√|a_jj|) (Jacobi scaling), so that the test does not depend
    /// on the units of the DOFs nor on one very stiff fiber. `None`
    /// skips the estimate, which costs a few solves. This is the only numerical-singularity test of LU, whose pivots
    /// faer does not expose.
    pub min_rcond: Option<f64>,
    /// With LLᵀ/LDLᵀ: solve the true system K·x = b by GMRES preconditioned with the
    /// factorisation of ½(K+Kᵀ), instead of solving ½(K+Kᵀ)·x = b. Ignored by LU.
    pub krylov: Option<KrylovConfig>,
    /// Keep a factorisation across matrix updates ([`LinearSolver::update`]) as the
    /// preconditioner of GMRES on the new matrix, and refactorise by this rule; `None`:
    /// `update` always refactorises.
    pub reuse: Option<ReuseConfig>,
    /// Condense the weakly connected nodes (fiber-interior nodes: node-graph degree ≤ 2 after
    /// series reduction) out of the system before the factorisation, by dense LU of their
    /// blocks, and factorise only the Schur complement on the remaining nodes (module
    /// `condense`). Exact; ignored for the symmetric solves without Krylov.
    pub condense: bool,
}

/// When a held factorisation is replaced (see [`LinearSolver::update`]): after each GMRES
/// solve preconditioned by a factorisation of an older matrix, the iterations beyond those the
/// first solve after that factorisation needed are charged at the (deterministic) operation
/// count of an iteration; once the charge reaches `budget` times the operation count of a
/// factorisation, the next update refactorises. This is the rent-or-buy ("ski rental") rule:
/// the extra Krylov work never exceeds `budget` factorisations per factorisation saved. Costs
/// are operation counts, not wall times, so that results do not depend on the machine's load
/// or the thread count.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReuseConfig {
    /// Extra Krylov work allowed, in factorisations (dimensionless).
    pub budget: f64,
    /// GMRES iterations per right-hand side with a stale factorisation; a solve that needs more
    /// refactorises and starts again.
    pub max_stale_iterations: usize,
    /// Keep the factorisation from one path solve to the next ([`crate::newton::NewtonSolver`]:
    /// across time steps) when the next starts from the state the last one ended at; otherwise
    /// each solve starts with a fresh factorisation. The answer is the same to the Newton
    /// tolerance either way (GMRES solves against the current matrix), but its last bits then
    /// depend on the solves before, not only on the state the solve starts from.
    #[serde(default)]
    pub across_solves: bool,
}

impl Default for ReuseConfig {
    fn default() -> Self {
        Self {
            budget: 1.0,
            max_stale_iterations: 100,
            across_solves: false,
        }
    }
}

/// Right-preconditioned restarted GMRES(m) on K with the symmetric factorisation as
/// preconditioner: exact Newton steps at the price of one LLᵀ of ½(K+Kᵀ) plus a few solves,
/// converging fast when the skew part of K is small against its symmetric part.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KrylovConfig {
    /// Target relative residual ‖K·x − b‖₂ / ‖b‖₂ (dimensionless).
    pub tolerance: f64,
    /// Maximum GMRES iterations (preconditioned matrix–vector products) per right-hand side.
    pub max_iterations: usize,
    /// Restart length m of GMRES(m).
    pub restart: usize,
    /// At the iteration cap, accept the GMRES iterate as an inexact solution if its relative
    /// residual is at most this (dimensionless; 0 disables). Newton then takes an inexact
    /// Newton step with this forcing term instead of failing the load step; counted in
    /// [`LinearSolverCounters::inexact_solves`].
    pub accept_relative_residual: f64,
}

impl Default for KrylovConfig {
    fn default() -> Self {
        // 1e-10: the round-off floor of the residual of a direct solve of these tangents
        // (condition numbers ~1e6–1e7) is ~5e-12, which GMRES cannot beat.
        Self {
            tolerance: 1e-10,
            max_iterations: 200,
            restart: 40,
            // An inexact Newton direction d with ‖K·d + r‖ ≤ η‖r‖, η < 1, is a descent direction
            // of ‖r‖² (rᵀK·d ≤ −(1 − η)‖r‖²), so the line search still makes progress, and GMRES
            // converges fully near equilibrium where K ≈ ½(K+Kᵀ); far from it, on large steps,
            // GMRES preconditioned by the symmetric part stalls (at 1e-3–1e-2 after 200
            // iterations), and failing the step there costs a step cut. Measured: a 40 µm RVE
            // with a cell, laterally compressed by 11 % (docs/FE2.md), whose predictor's matrix
            // has 474 negative eigenvalues, stalled at 1.16e-2 and failed with 1e-2; with 0.1 it
            // converges to the same P as with GMRES(200) and 1 000 iterations, at a quarter of
            // that cost. The macroscopic tangent never accepts inexact solves.
            accept_relative_residual: 0.1,
        }
    }
}

impl Default for LinearSolverConfig {
    fn default() -> Self {
        Self {
            factorization: Factorization::Cholesky,
            ordering: Ordering::NestedDissection,
            block_size: 6,
            par: Par::Seq,
            parallel_from_flops: None,
            pivot_tolerance: 1e-12,
            min_rcond: Some(1e-12),
            krylov: None,
            reuse: None,
            condense: false,
        }
    }
}

/// Why a matrix was declared singular.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SingularReason {
    /// No nonzero pivot exists in the pattern (structural rank deficiency), from faer's LU.
    Structural,
    /// A pivot is exactly zero or, relative to its column of S, below the pivot tolerance.
    /// `relative_pivot` = |d_j| / max_i |S_ij|.
    ZeroPivot {
        /// Pivot magnitude relative to the column scale (dimensionless).
        relative_pivot: f64,
    },
    /// The estimated reciprocal 1-norm condition number is below `min_rcond`; the DOF named is
    /// the largest entry of the estimator's approximate null vector.
    IllConditioned {
        /// Estimated reciprocal condition number 1/(‖A‖₁‖A⁻¹‖₁) (dimensionless; 0 if the
        /// solve overflowed).
        rcond: f64,
    },
}

impl std::fmt::Display for SingularReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SingularReason::Structural => write!(f, "structurally singular (no pivot available)"),
            SingularReason::ZeroPivot { relative_pivot } => {
                write!(
                    f,
                    "zero pivot (|pivot| / column scale = {relative_pivot:.3e})"
                )
            }
            SingularReason::IllConditioned { rcond } => {
                write!(f, "estimated reciprocal condition number {rcond:.3e}")
            }
        }
    }
}

/// Where a non-finite value was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NonFiniteLocation {
    /// An entry of the matrix handed to [`LinearSolver::factor`].
    Matrix,
    /// An entry of a right-hand side.
    RightHandSide,
    /// An entry of a computed solution (overflow in the triangular solves).
    Solution,
}

/// Errors of the sparse linear solver.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinearSolverError {
    /// The matrix (or for LLᵀ/LDLᵀ its symmetric part) is numerically singular.
    #[error("singular matrix near DOF {dof} (node {node}, local DOF {local}): {reason}")]
    Singular {
        /// Global DOF index of the offending pivot / null-vector entry.
        dof: usize,
        /// Node (block) index, `dof / block_size`.
        node: usize,
        /// DOF within the node, `dof % block_size`.
        local: usize,
        /// What was detected.
        reason: SingularReason,
    },
    /// LLᵀ met a non-positive pivot: ½(K+Kᵀ) is indefinite (but not singular, which is
    /// reported as [`LinearSolverError::Singular`]).
    #[error(
        "½(K+Kᵀ) is not positive definite: non-positive pivot at DOF {dof} (node {node}, local DOF \
         {local}); LDLᵀ finds {negative_pivots} negative pivot(s)"
    )]
    NotPositiveDefinite {
        /// Global DOF at which LLᵀ failed.
        dof: usize,
        /// Node (block) index.
        node: usize,
        /// DOF within the node.
        local: usize,
        /// Number of negative pivots of the LDLᵀ of ½(K+Kᵀ) = its number of negative eigenvalues.
        negative_pivots: usize,
    },
    /// The matrix handed to [`LinearSolver::factor`] does not have the analysed pattern.
    #[error("sparsity pattern differs from the analysed one: {reason}")]
    PatternMismatch {
        /// What differs.
        reason: String,
    },
    /// [`LinearSolver::factor`] was called before [`LinearSolver::analyze`].
    #[error("no pattern analysed: call analyze() before factor()")]
    NotAnalyzed,
    /// A solve was requested without a successful factorisation of the current values.
    #[error("no valid factorisation: call factor() (successfully) before solving")]
    NotFactored,
    /// A refactorisation or an iterative solve needs matrix values and none are held (the last
    /// [`LinearSolver::set_matrix`] failed or was never called).
    #[error("no matrix values held: call set_matrix(), update() or factor() first")]
    NoMatrix,
    /// A NaN or infinity was found.
    #[error("non-finite value {value} in {location:?} at row {row}, column {col}")]
    NonFinite {
        /// Which array.
        location: NonFiniteLocation,
        /// Row index.
        row: usize,
        /// Column index (right-hand-side column for rhs/solution).
        col: usize,
        /// The value found.
        value: f64,
    },
    /// A right-hand side has the wrong number of rows.
    #[error("right-hand side has {found} rows, the matrix has {expected}")]
    DimensionMismatch {
        /// Matrix dimension.
        expected: usize,
        /// Rows of the right-hand side.
        found: usize,
    },
    /// The configuration or the pattern cannot be used.
    #[error("invalid configuration: {reason}")]
    InvalidConfig {
        /// Explanation.
        reason: String,
    },
    /// Allocation of the factor or scratch memory failed.
    #[error("out of memory while allocating factor or scratch storage")]
    OutOfMemory,
    /// Internal: GMRES stopped at its cap with an acceptable inexact iterate (never returned
    /// to callers; see [`KrylovConfig::accept_relative_residual`]).
    #[error("GMRES stopped after {iterations} iterations at relative residual {relative_residual:.3e} (accepted as inexact)")]
    KrylovInexact {
        /// Iterations done.
        iterations: usize,
        /// ‖K·x − b‖/‖b‖ reached.
        relative_residual: f64,
    },
    /// GMRES did not reach the tolerance within the iteration limit.
    #[error("GMRES did not converge: relative residual {relative_residual:.3e} after {iterations} iterations")]
    KrylovNotConverged {
        /// Iterations done.
        iterations: usize,
        /// Final relative residual ‖K·x − b‖₂ / ‖b‖₂.
        relative_residual: f64,
    },
    /// Any other failure reported by faer or METIS.
    #[error("sparse backend failure: {reason}")]
    Faer {
        /// Backend message.
        reason: String,
    },
}

/// Cost counters of a [`LinearSolver`] (wall-clock seconds; counts).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LinearSolverCounters {
    /// Matrix dimension n (DOFs) of the analysed pattern.
    pub dimension: usize,
    /// GMRES solves accepted as inexact at the iteration cap (see
    /// [`KrylovConfig::accept_relative_residual`]).
    pub inexact_solves: usize,
    /// Stored entries of the analysed pattern of K.
    pub nnz_matrix: usize,
    /// Entries of the factor(s): nnz(L) (lower triangle with diagonal) for LLᵀ/LDLᵀ; for LU the
    /// George–Ng static bound nnz(L)+nnz(U) ≤ 2·nnz(R) − n, R the Cholesky factor of AᵀA under
    /// the column ordering, which is the structure faer's supernodal LU allocates for.
    pub nnz_factor: usize,
    /// Calls of `analyze`.
    pub analyze_count: usize,
    /// Time in `analyze` (ordering + symbolic factorisation + allocation), s.
    pub analyze_seconds: f64,
    /// Successful numeric factorisations.
    pub factor_count: usize,
    /// Failed numeric factorisations (singular, indefinite, non-finite, ...).
    pub factor_failures: usize,
    /// Time in `factor`, including the value copy/symmetrisation and the condition estimate, s.
    pub factor_seconds: f64,
    /// Time of the condition estimates alone (included in `factor_seconds`), s.
    pub condition_seconds: f64,
    /// Condition estimates run ([`LinearSolver::set_condition_estimate`]).
    pub condition_estimates: usize,
    /// Right-hand-side columns solved.
    pub solve_count: usize,
    /// Time in the solves, s.
    pub solve_seconds: f64,
    /// Last reciprocal condition estimate 1/(‖Â‖₁‖Â⁻¹‖₁) of the equilibrated matrix (see
    /// [`LinearSolverConfig::min_rcond`]), of the last factorisation that ran it
    /// ([`LinearSolver::set_condition_estimate`]), if any did.
    pub last_rcond: Option<f64>,
    /// Total GMRES iterations (with [`LinearSolverConfig::krylov`]).
    pub krylov_iterations: usize,
    /// GMRES iterations of the last right-hand side.
    pub last_krylov_iterations: usize,
    /// Dimension of the system factorised: n, or that of the Schur complement with
    /// [`LinearSolverConfig::condense`].
    pub reduced_dimension: usize,
    /// Nodes condensed out ([`LinearSolverConfig::condense`]).
    pub condensed_nodes: usize,
    /// Multiply–adds of one numeric factorisation (from the symbolic structure; for LU an
    /// estimate, nnz(L+U)²/n).
    pub factor_flops: usize,
    /// Threads the numeric factorisation of the analysed pattern runs on (1: sequential; see
    /// [`LinearSolverConfig::parallel_from_flops`]).
    pub factor_threads: usize,
    /// Time in [`LinearSolver::set_matrix`] (checks, copies, condensation), s.
    pub matrix_seconds: f64,
    /// Matrix updates ([`LinearSolver::update`]) that kept the held factorisation.
    pub reused_factorizations: usize,
    /// Right-hand sides solved with a factorisation of an older matrix (by GMRES).
    pub stale_solves: usize,
    /// Refactorisations forced by a stale solve that did not converge within
    /// [`ReuseConfig::max_stale_iterations`].
    pub fallback_refactorizations: usize,
}

const NONE: usize = usize::MAX;

/// Parallelism of the triangular solves; sequential so that solutions are bitwise independent
/// of the thread count (see [`LinearSolver::solve_many`]).
const SOLVE_PAR: Par = Par::Seq;

/// A compressed-column copy of the analysed pattern, to check that refilled matrices match.
#[derive(Debug, Default)]
struct Pattern {
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
}

/// Aᵀ in compressed columns, with, for every entry, its position in A's value array.
#[derive(Debug)]
struct Transpose {
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    src: Vec<usize>,
}

impl Transpose {
    fn new(p: &Pattern) -> Self {
        let n = p.n;
        let mut col_ptr = vec![0usize; n + 1];
        for &i in &p.row_idx {
            col_ptr[i + 1] += 1;
        }
        for k in 0..n {
            col_ptr[k + 1] += col_ptr[k];
        }
        let mut next = col_ptr.clone();
        let mut row_idx = vec![0usize; p.row_idx.len()];
        let mut src = vec![0usize; p.row_idx.len()];
        for j in 0..n {
            for pos in p.col_ptr[j]..p.col_ptr[j + 1] {
                let i = p.row_idx[pos];
                row_idx[next[i]] = j;
                src[next[i]] = pos;
                next[i] += 1;
            }
        }
        Transpose {
            col_ptr,
            row_idx,
            src,
        }
    }
}

/// The lower triangle of S = ½(A+Aᵀ), with the positions of A_ij and A_ji in A's values.
#[derive(Debug)]
struct SymmetricPart {
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    src_a: Vec<usize>,
    src_at: Vec<usize>,
    values: Vec<f64>,
    /// max_i |S_ij| per column j (full symmetric column), refreshed per factorisation.
    col_scale: Vec<f64>,
}

impl SymmetricPart {
    fn new(p: &Pattern) -> Self {
        let n = p.n;
        // (col, row, src of A(row,col), src of A(col,row)) for row ≥ col.
        let mut entries: Vec<(usize, usize, usize, usize)> =
            Vec::with_capacity(p.row_idx.len() / 2 + n);
        for j in 0..n {
            for pos in p.col_ptr[j]..p.col_ptr[j + 1] {
                let i = p.row_idx[pos];
                if i == j {
                    entries.push((j, i, pos, pos));
                } else if i > j {
                    entries.push((j, i, pos, NONE));
                } else {
                    // A(i,j) with i < j is the transposed partner of S(j,i).
                    entries.push((i, j, NONE, pos));
                }
            }
        }
        entries.sort_unstable_by_key(|e| (e.0, e.1));
        let mut col_ptr = vec![0usize; n + 1];
        let mut row_idx = Vec::with_capacity(entries.len());
        let mut src_a = Vec::with_capacity(entries.len());
        let mut src_at = Vec::with_capacity(entries.len());
        let mut last: Option<(usize, usize)> = None;
        for (c, r, sa, st) in entries {
            if last == Some((c, r)) {
                let k = row_idx.len() - 1;
                if sa != NONE {
                    src_a[k] = sa;
                }
                if st != NONE {
                    src_at[k] = st;
                }
                continue;
            }
            last = Some((c, r));
            row_idx.push(r);
            src_a.push(sa);
            src_at.push(st);
            col_ptr[c + 1] += 1;
        }
        for k in 0..n {
            col_ptr[k + 1] += col_ptr[k];
        }
        let nnz = row_idx.len();
        SymmetricPart {
            col_ptr,
            row_idx,
            src_a,
            src_at,
            values: vec![0.0; nnz],
            col_scale: vec![0.0; n],
        }
    }

    fn symbolic(&self) -> SymbolicSparseColMatRef<'_, usize> {
        let n = self.col_ptr.len() - 1;
        SymbolicSparseColMatRef::new_checked(n, n, &self.col_ptr, None, &self.row_idx)
    }

    /// Refills S = ½(A+Aᵀ) from A's values and its column scales.
    fn refill(&mut self, a_val: &[f64]) {
        let n = self.col_ptr.len() - 1;
        let get = |p: usize| if p == NONE { 0.0 } else { a_val[p] };
        self.col_scale.iter_mut().for_each(|s| *s = 0.0);
        for j in 0..n {
            for k in self.col_ptr[j]..self.col_ptr[j + 1] {
                let i = self.row_idx[k];
                let v = 0.5 * (get(self.src_a[k]) + get(self.src_at[k]));
                self.values[k] = v;
                let av = v.abs();
                self.col_scale[j] = self.col_scale[j].max(av);
                if i != j {
                    self.col_scale[i] = self.col_scale[i].max(av);
                }
            }
        }
    }

    /// [`equilibrated_norm1`] of S (its column scales are its row scales).
    fn equilibrated_norm1(&self) -> (f64, Vec<f64>) {
        let n = self.col_ptr.len() - 1;
        let mut diag = vec![0.0f64; n];
        for j in 0..n {
            for k in self.col_ptr[j]..self.col_ptr[j + 1] {
                if self.row_idx[k] == j {
                    diag[j] = self.values[k].abs();
                }
            }
        }
        let root = root_of_scale(&diag, &self.col_scale);
        let mut col_sum = vec![0.0f64; n];
        for j in 0..n {
            for k in self.col_ptr[j]..self.col_ptr[j + 1] {
                let i = self.row_idx[k];
                let av = self.values[k].abs() / (root[i] * root[j]);
                col_sum[j] += av;
                if i != j {
                    col_sum[i] += av;
                }
            }
        }
        (col_sum.into_iter().fold(0.0, f64::max), root)
    }
}

/// The factorisation-specific state kept between iterations.
enum Kernel {
    /// faer's own LU path with COLAMD.
    LuColamd {
        symbolic: SymbolicLu<usize>,
        numeric: NumericLu<usize, f64>,
    },
    /// Supernodal LU with a custom (AMD / nested-dissection) column ordering.
    LuCustom {
        symbolic: lu_sn::SymbolicSupernodalLu<usize>,
        numeric: lu_sn::SupernodalLu<usize, f64>,
        col_fwd: Vec<usize>,
        col_inv: Vec<usize>,
        row_fwd: Vec<usize>,
        row_inv: Vec<usize>,
        at: Transpose,
        at_values: Vec<f64>,
    },
    /// Simplicial LU with a custom column ordering.
    LuSimplicial {
        numeric: lu_simp::SimplicialLu<usize, f64>,
        col_fwd: Vec<usize>,
        col_inv: Vec<usize>,
        row_fwd: Vec<usize>,
        row_inv: Vec<usize>,
    },
    /// LLᵀ or LDLᵀ of S = ½(A+Aᵀ).
    Symmetric {
        symbolic: SymbolicCholesky<usize>,
        l_values: Vec<f64>,
        s: SymmetricPart,
        perm_fwd: Vec<usize>,
        /// Whether `l_values` holds an LDLᵀ (else LLᵀ) factor.
        ldlt: bool,
    },
}

/// The system actually factorised: K itself, or its Schur complement on the nodes kept by the
/// condensation ([`LinearSolverConfig::condense`]).
struct Inner {
    pattern: Pattern,
    kernel: Kernel,
    factor_mem: MemBuffer,
    solve_mem: MemBuffer,
    solve_mem_cols: usize,
    /// Parallelism of the numeric factorisation ([`LinearSolverConfig::par`] or, above
    /// [`LinearSolverConfig::parallel_from_flops`], the whole pool).
    factor_par: Par,
    /// Values of the last [`LinearSolver::set_matrix`] in `pattern` (K, or its Schur
    /// complement), for the GMRES products and for refactorisations.
    k_values: Vec<f64>,
    /// The operator of the solves is ½(K+Kᵀ) (LLᵀ/LDLᵀ without Krylov), not K.
    symmetric_operator: bool,
}

struct Analysis {
    /// The analysed pattern of K.
    pattern: Pattern,
    /// Static condensation of the weakly connected nodes, if enabled and any were found.
    reduction: Option<condense::Reduction>,
    inner: Inner,
}

impl Analysis {
    /// The pattern of K (the inner one without condensation).
    fn full_pattern(&self) -> &Pattern {
        if self.reduction.is_some() {
            &self.pattern
        } else {
            &self.inner.pattern
        }
    }
}

/// Sparse direct solver with a kept symbolic analysis, factor storage and scratch memory.
///
/// ```
/// use homeostat::linear_solver::{LinearSolver, LinearSolverConfig, Factorization, Ordering};
/// use faer::sparse::{SparseColMat, Triplet};
/// // a 6×6 SPD block: one node
/// let mut t = Vec::new();
/// for i in 0..6 { t.push(Triplet::new(i, i, 4.0)); if i > 0 { t.push(Triplet::new(i, i - 1, -1.0)); t.push(Triplet::new(i - 1, i, -1.0)); } }
/// let k = SparseColMat::<usize, f64>::try_new_from_triplets(6, 6, &t).unwrap();
/// let mut solver = LinearSolver::new(LinearSolverConfig { factorization: Factorization::Lu, ordering: Ordering::Amd, ..Default::default() });
/// solver.analyze(k.symbolic()).unwrap();
/// solver.factor(k.as_ref()).unwrap();
/// let mut x = vec![1.0; 6];
/// solver.solve_in_place(&mut x).unwrap();
/// ```
pub struct LinearSolver {
    config: LinearSolverConfig,
    analysis: Option<Analysis>,
    /// A factorisation is held (of the analysed pattern, usable as a preconditioner).
    factored: bool,
    /// Matrix values are held (the last `set_matrix` succeeded).
    has_matrix: bool,
    /// The held factorisation is that of the held values.
    current: bool,
    inertia: Option<(usize, usize, usize)>,
    reuse: ReuseTracker,
    counters: LinearSolverCounters,
    /// Whether factorisations run the condition estimate of
    /// [`LinearSolverConfig::min_rcond`] ([`LinearSolver::set_condition_estimate`]).
    estimate_condition: bool,
}

/// The bookkeeping of [`ReuseConfig`].
#[derive(Debug, Clone, Default)]
struct ReuseTracker {
    /// GMRES iterations of the first solve after the last factorisation…
    fresh_iterations: Option<usize>,
    /// …and the decades of residual reduction it reached.
    fresh_decades: f64,
    /// Extra Krylov work charged since the last factorisation (multiply–adds).
    excess: f64,
}

impl ReuseTracker {
    /// GMRES iterations per decade of residual reduction with a fresh factorisation.
    fn fresh_iterations_per_decade(&self) -> Option<f64> {
        self.fresh_iterations
            .map(|i| i as f64 / self.fresh_decades.max(1e-3))
    }
}

/// How a solve treats GMRES's stopping criterion.
#[derive(Debug, Clone, Copy, PartialEq)]
enum SolveMode {
    /// [`KrylovConfig`] as configured.
    Default,
    /// No inexact iterate accepted.
    Exact,
    /// A looser relative tolerance (inexact Newton).
    Tolerance(f64),
}

/// Time of a multiply–add in the (sequential, memory-bound) sparse triangular solves relative
/// to one in the (dense-kernel) numeric factorisation, measured on the project's machine: see
/// `docs/BENCHMARKS.md`, "Reusing factorisations".
const SOLVE_FLOP_WEIGHT: f64 = 4.0;

impl std::fmt::Debug for LinearSolver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LinearSolver")
            .field("config", &self.config)
            .field("analysed", &self.analysis.is_some())
            .field("factored", &self.factored)
            .field("current", &self.current)
            .field("inertia", &self.inertia)
            .field("counters", &self.counters)
            .finish()
    }
}

fn faer_err(e: impl std::fmt::Debug) -> LinearSolverError {
    LinearSolverError::Faer {
        reason: format!("{e:?}"),
    }
}

fn alloc(req: StackReq) -> Result<MemBuffer, LinearSolverError> {
    MemBuffer::try_new(req).map_err(|_| LinearSolverError::OutOfMemory)
}

impl LinearSolver {
    /// A solver with the given configuration; nothing is analysed yet.
    pub fn new(config: LinearSolverConfig) -> Self {
        Self {
            config,
            analysis: None,
            factored: false,
            has_matrix: false,
            current: false,
            inertia: None,
            reuse: ReuseTracker::default(),
            counters: LinearSolverCounters::default(),
            estimate_condition: true,
        }
    }

    /// Whether the factorisations that follow run the condition estimate of
    /// [`LinearSolverConfig::min_rcond`] (on by default; without `min_rcond`, never). The
    /// estimate costs about five triangular solves, a third of an LDLᵀ factorisation at
    /// 10⁵ unknowns: [`crate::newton::NewtonSolver`] runs it on the first factorisation of each
    /// step and skips it on the later iterations of the step, whose matrices lie within a
    /// Newton increment of the checked one and whose solves are checked anyway (GMRES's
    /// true residual, Newton's residual test). Pivot and inertia tests run on every
    /// factorisation.
    pub fn set_condition_estimate(&mut self, on: bool) {
        self.estimate_condition = on;
    }

    /// Whether solves are with ½(K+Kᵀ) (LLᵀ/LDLᵀ without Krylov) rather than with K.
    fn solves_symmetric_part(&self) -> bool {
        matches!(
            self.config.factorization,
            Factorization::Cholesky | Factorization::Ldlt
        ) && self.config.krylov.is_none()
    }

    /// The configuration.
    pub fn config(&self) -> &LinearSolverConfig {
        &self.config
    }

    /// Changes the thread parallelism of later factorisations (the factorisation scratch is
    /// re-sized for it); the held factorisation stays valid.
    pub fn set_par(&mut self, par: Par) -> Result<(), LinearSolverError> {
        self.config.par = par;
        self.resize_factor_scratch()
    }

    /// Changes [`LinearSolverConfig::parallel_from_flops`] for later factorisations (the
    /// factorisation scratch is re-sized); the held factorisation stays valid.
    pub fn set_parallel_from_flops(
        &mut self,
        from: Option<usize>,
    ) -> Result<(), LinearSolverError> {
        self.config.parallel_from_flops = from;
        self.resize_factor_scratch()
    }

    fn resize_factor_scratch(&mut self) -> Result<(), LinearSolverError> {
        let flops = self.counters.factor_flops;
        if let Some(an) = self.analysis.as_mut() {
            let par = factor_par(&self.config, flops);
            an.inner.factor_mem = alloc(factor_scratch(&an.inner.kernel, par))?;
            an.inner.factor_par = par;
            self.counters.factor_threads = par.degree();
        }
        Ok(())
    }

    /// Symbolic analysis of a pattern, once per topology: ordering, symbolic factorisation and
    /// allocation of the factor and scratch storage. Any earlier factorisation is discarded.
    pub fn analyze(
        &mut self,
        pattern: SymbolicSparseColMatRef<'_, usize>,
    ) -> Result<(), LinearSolverError> {
        let t0 = Instant::now();
        self.analysis = None;
        self.factored = false;
        self.has_matrix = false;
        self.current = false;
        self.inertia = None;
        self.reuse = ReuseTracker::default();
        let cfg = self.config;
        let n = pattern.nrows();
        if pattern.ncols() != n {
            return Err(LinearSolverError::InvalidConfig {
                reason: format!("matrix is {}×{}, not square", n, pattern.ncols()),
            });
        }
        if cfg.block_size == 0 || n % cfg.block_size != 0 {
            return Err(LinearSolverError::InvalidConfig {
                reason: format!(
                    "dimension {n} is not a multiple of block_size {}",
                    cfg.block_size
                ),
            });
        }
        let bad = |t: f64| t.is_nan() || t < 0.0;
        if bad(cfg.pivot_tolerance) || cfg.min_rcond.is_some_and(bad) {
            return Err(LinearSolverError::InvalidConfig {
                reason: "negative or NaN tolerance".into(),
            });
        }
        if cfg.ordering == Ordering::Colamd && cfg.factorization != Factorization::Lu {
            return Err(LinearSolverError::InvalidConfig {
                reason:
                    "COLAMD is available for the supernodal LU only; use Amd or NestedDissection"
                        .into(),
            });
        }
        // Compact copy of the pattern (also normalises a non-compact input).
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for j in 0..n {
            let rows = pattern.row_idx_of_col_raw(j);
            if rows.windows(2).any(|w| w[0] >= w[1]) {
                return Err(LinearSolverError::InvalidConfig {
                    reason: format!("row indices of column {j} are not sorted and unique"),
                });
            }
            row_idx.extend(rows.iter().copied());
            col_ptr.push(row_idx.len());
        }
        let pat = Pattern {
            n,
            col_ptr,
            row_idx,
        };
        // With condensation the kernel is built for the Schur complement's pattern.
        let mut reduction = if cfg.condense && !self.solves_symmetric_part() {
            condense::Reduction::new(&pat, cfg.block_size)?
        } else {
            None
        };
        let (full, pat) = match reduction.as_mut() {
            Some(r) => (Some(pat), std::mem::take(&mut r.pattern)),
            None => (None, pat),
        };
        let n_full = n;
        let n = pat.n;
        let pat_ref = SymbolicSparseColMatRef::new_checked(n, n, &pat.col_ptr, None, &pat.row_idx);

        let dof_perm = || -> Result<(Vec<usize>, Vec<usize>), LinearSolverError> {
            let graph = ordering::NodeGraph::from_pattern(pat_ref, cfg.block_size);
            let (node_fwd, _) = match cfg.ordering {
                Ordering::Amd => ordering::amd_nodes(&graph)?,
                Ordering::NestedDissection => ordering::metis_nodes(&graph)?,
                Ordering::Colamd => unreachable!("rejected above"),
            };
            Ok(ordering::expand_to_dofs(&node_fwd, cfg.block_size))
        };

        let (kernel, nnz_factor) = match cfg.factorization {
            Factorization::Lu if cfg.ordering == Ordering::Colamd => {
                let symbolic = factorize_symbolic_lu(pat_ref, LuSymbolicParams::default())
                    .map_err(faer_err)?;
                let at = Transpose::new(&pat);
                let (fwd, inv) = symbolic.col_perm().arrays();
                let (fwd, inv) = (fwd.to_vec(), inv.to_vec());
                let (_, bound) = lu_static_structure(pat_ref, &at, &fwd, &inv, false)?;
                (
                    Kernel::LuColamd {
                        symbolic,
                        numeric: NumericLu::new(),
                    },
                    bound,
                )
            }
            Factorization::Lu => {
                let (col_fwd, col_inv) = dof_perm()?;
                let at = Transpose::new(&pat);
                let (symbolic, bound) =
                    lu_static_structure(pat_ref, &at, &col_fwd, &col_inv, true)?;
                let symbolic = symbolic.expect("requested");
                let nnz = pat.row_idx.len();
                (
                    Kernel::LuCustom {
                        symbolic,
                        numeric: lu_sn::SupernodalLu::new(),
                        col_fwd,
                        col_inv,
                        row_fwd: vec![0; n],
                        row_inv: vec![0; n],
                        at,
                        at_values: vec![0.0; nnz],
                    },
                    bound,
                )
            }
            Factorization::LuSimplicial => {
                let (col_fwd, col_inv) = dof_perm()?;
                (
                    Kernel::LuSimplicial {
                        numeric: lu_simp::SimplicialLu::new(),
                        col_fwd,
                        col_inv,
                        row_fwd: vec![0; n],
                        row_inv: vec![0; n],
                    },
                    0,
                )
            }
            Factorization::Cholesky | Factorization::Ldlt => {
                let (fwd, inv) = dof_perm()?;
                let s = SymmetricPart::new(&pat);
                let perm = PermRef::new_checked(&fwd, &inv, n);
                let symbolic = factorize_symbolic_cholesky(
                    s.symbolic(),
                    Side::Lower,
                    SymmetricOrdering::Custom(perm),
                    CholeskySymbolicParams::default(),
                )
                .map_err(faer_err)?;
                debug_assert!(symbolic.perm().is_some_and(|p| p.arrays().0 == &fwd[..]));
                let len = symbolic.len_val();
                let mut l_values = Vec::new();
                l_values
                    .try_reserve_exact(len)
                    .map_err(|_| LinearSolverError::OutOfMemory)?;
                l_values.resize(len, 0.0);
                let nnz_l = cholesky_nnz(&symbolic);
                (
                    Kernel::Symmetric {
                        symbolic,
                        l_values,
                        s,
                        perm_fwd: fwd,
                        ldlt: cfg.factorization == Factorization::Ldlt,
                    },
                    nnz_l,
                )
            }
        };
        let flops = factor_flops(&kernel, nnz_factor, n);
        let par = factor_par(&cfg, flops);
        let factor_mem = alloc(factor_scratch(&kernel, par))?;
        let solve_mem = alloc(solve_scratch(&kernel, n, 1, SOLVE_PAR))?;
        let full_pattern = full.as_ref().unwrap_or(&pat);
        self.counters.dimension = n_full;
        self.counters.nnz_matrix = full_pattern.row_idx.len();
        self.counters.nnz_factor = nnz_factor;
        self.counters.reduced_dimension = n;
        self.counters.condensed_nodes = reduction.as_ref().map_or(0, |r| r.eliminated_nodes());
        self.counters.factor_flops = flops;
        self.counters.factor_threads = par.degree();
        let mut k_values = Vec::new();
        k_values
            .try_reserve_exact(pat.row_idx.len())
            .map_err(|_| LinearSolverError::OutOfMemory)?;
        k_values.resize(pat.row_idx.len(), 0.0);
        let symmetric_operator = self.solves_symmetric_part();
        self.analysis = Some(Analysis {
            pattern: full.unwrap_or_default(),
            reduction,
            inner: Inner {
                pattern: pat,
                kernel,
                factor_mem,
                solve_mem,
                solve_mem_cols: 1,
                factor_par: par,
                k_values,
                symmetric_operator,
            },
        });
        self.counters.analyze_count += 1;
        self.counters.analyze_seconds += t0.elapsed().as_secs_f64();
        Ok(())
    }

    /// Numeric factorisation of values in the analysed pattern, reusing the symbolic analysis,
    /// the factor storage and the scratch memory: [`Self::set_matrix`] then [`Self::refactor`].
    /// On error the previous factorisation is gone (solves return
    /// [`LinearSolverError::NotFactored`]); LDLᵀ inertia stays available when the elimination
    /// itself completed.
    pub fn factor(&mut self, a: SparseColMatRef<'_, usize, f64>) -> Result<(), LinearSolverError> {
        self.factored = false;
        self.current = false;
        self.inertia = None;
        if let Err(e) = self.set_matrix(a) {
            self.counters.factor_failures += 1;
            return Err(e);
        }
        self.refactor()
    }

    /// Takes new matrix values (the analysed pattern) without factorising them: solves then
    /// run GMRES on this matrix preconditioned by the held factorisation of an older one (see
    /// [`Self::factorization_is_current`]). With [`LinearSolverConfig::condense`] this
    /// condenses the matrix (dense LU of the eliminated blocks), so a singular eliminated block
    /// is reported here. On error no matrix is held, the held factorisation stays.
    pub fn set_matrix(
        &mut self,
        a: SparseColMatRef<'_, usize, f64>,
    ) -> Result<(), LinearSolverError> {
        let t0 = Instant::now();
        self.has_matrix = false;
        self.current = false;
        let result = self.set_matrix_impl(a);
        self.counters.matrix_seconds += t0.elapsed().as_secs_f64();
        self.has_matrix = result.is_ok();
        result
    }

    fn set_matrix_impl(
        &mut self,
        a: SparseColMatRef<'_, usize, f64>,
    ) -> Result<(), LinearSolverError> {
        let cfg = self.config;
        let an = self
            .analysis
            .as_mut()
            .ok_or(LinearSolverError::NotAnalyzed)?;
        let full = an.full_pattern();
        check_same_pattern(full, a)?;
        let a_val = a.val();
        if let Some(p) = a_val.iter().position(|v| !v.is_finite()) {
            let col = full.col_ptr.partition_point(|&c| c <= p) - 1;
            return Err(LinearSolverError::NonFinite {
                location: NonFiniteLocation::Matrix,
                row: full.row_idx[p],
                col,
                value: a_val[p],
            });
        }
        match an.reduction.as_mut() {
            None => an.inner.k_values.copy_from_slice(a_val),
            Some(r) => r.condense(
                a_val,
                &mut an.inner.k_values,
                matches!(
                    cfg.factorization,
                    Factorization::Ldlt | Factorization::Cholesky
                ),
                cfg.pivot_tolerance,
            )?,
        }
        Ok(())
    }

    /// Factorises the held matrix values (those of the last [`Self::set_matrix`]).
    pub fn refactor(&mut self) -> Result<(), LinearSolverError> {
        let t0 = Instant::now();
        self.factored = false;
        self.current = false;
        self.inertia = None;
        let result = if self.has_matrix {
            self.factor_impl()
        } else {
            Err(LinearSolverError::NoMatrix)
        };
        clear_upper_vector_state();
        if let Some(an) = &self.analysis {
            if matches!(an.inner.factor_par, Par::Rayon(_)) {
                rayon::broadcast(|_| clear_upper_vector_state());
            }
        }
        self.counters.factor_seconds += t0.elapsed().as_secs_f64();
        match result {
            Ok(()) => {
                self.factored = true;
                self.current = true;
                self.counters.factor_count += 1;
                self.reuse = ReuseTracker::default();
                Ok(())
            }
            Err(e) => {
                self.counters.factor_failures += 1;
                Err(e)
            }
        }
    }

    /// New matrix values, factorised only when the held factorisation no longer pays as a
    /// preconditioner ([`LinearSolverConfig::reuse`]; without it, always). Returns whether
    /// it factorised. On error no factorisation is held.
    pub fn update(
        &mut self,
        a: SparseColMatRef<'_, usize, f64>,
    ) -> Result<bool, LinearSolverError> {
        self.update_with(a, false)
    }

    /// New matrix values solved by GMRES preconditioned by the held factorisation, whatever
    /// [`LinearSolverConfig::reuse`] says (counted as a reused factorisation); without a held
    /// factorisation, they are factorised. The caller's rule: the matrix is known to be close
    /// to the factorised one (a Newton iterate near the last). A stale solve that does not
    /// converge within [`ReuseConfig::max_stale_iterations`] (or the Krylov cap) still
    /// refactorises. Returns whether it factorised. On error no factorisation is held.
    pub fn update_keeping_factorization(
        &mut self,
        a: SparseColMatRef<'_, usize, f64>,
    ) -> Result<bool, LinearSolverError> {
        self.update_with(a, true)
    }

    fn update_with(
        &mut self,
        a: SparseColMatRef<'_, usize, f64>,
        keep: bool,
    ) -> Result<bool, LinearSolverError> {
        if let Err(e) = self.set_matrix(a) {
            self.factored = false;
            return Err(e);
        }
        let refactor = if keep {
            !self.factored
        } else {
            self.refactor_pays()
        };
        if refactor {
            self.refactor()?;
            Ok(true)
        } else {
            self.counters.reused_factorizations += 1;
            Ok(false)
        }
    }

    /// Drops the held factorisation (keeping the analysis, the storage and the matrix values):
    /// the next [`Self::update`] factorises.
    pub fn discard_factorization(&mut self) {
        self.factored = false;
        self.current = false;
        self.inertia = None;
        self.reuse = ReuseTracker::default();
    }

    /// Whether [`Self::update`] would refactorise now.
    pub fn refactor_pays(&self) -> bool {
        match self.config.reuse {
            Some(rc) if self.factored => {
                self.reuse.excess >= rc.budget * self.counters.factor_flops as f64
            }
            _ => true,
        }
    }

    /// Whether a factorisation is held: solves are possible (by GMRES with the held matrix
    /// values when it is not [current](Self::factorization_is_current)).
    pub fn is_factored(&self) -> bool {
        self.factored
    }

    /// Whether the held factorisation is that of the held matrix values (solves are then
    /// direct, or GMRES with the exact symmetric-part preconditioner).
    pub fn factorization_is_current(&self) -> bool {
        self.factored && self.current
    }

    fn factor_impl(&mut self) -> Result<(), LinearSolverError> {
        let cfg = self.config;
        let an = self
            .analysis
            .as_mut()
            .ok_or(LinearSolverError::NotAnalyzed)?;
        let Analysis {
            reduction, inner, ..
        } = an;
        let reduction = &*reduction;
        let an = inner;
        let par = an.factor_par;
        let n = an.pattern.n;
        let a_val = &an.k_values[..];
        let a_ref = SparseColMatRef::new(
            SymbolicSparseColMatRef::new_checked(
                n,
                n,
                &an.pattern.col_ptr,
                None,
                &an.pattern.row_idx,
            ),
            a_val,
        );
        let bs = cfg.block_size;
        let full_dof = |dof: usize| reduction.as_ref().map_or(dof, |r| r.full_dof(dof));
        let singular = |dof: usize, reason| {
            let dof = full_dof(dof);
            LinearSolverError::Singular {
                dof,
                node: dof / bs,
                local: dof % bs,
                reason,
            }
        };
        let stack = MemStack::new(&mut an.factor_mem);
        match &mut an.kernel {
            Kernel::LuColamd { symbolic, numeric } => {
                if let Some(dof) = zero_row_or_column(a_ref) {
                    return Err(singular(
                        dof,
                        SingularReason::ZeroPivot {
                            relative_pivot: 0.0,
                        },
                    ));
                }
                match symbolic.factorize_numeric_lu(numeric, a_ref, par, stack, Default::default())
                {
                    Ok(_) => {}
                    Err(LuError::SymbolicSingular { index }) => {
                        let dof = symbolic.col_perm().arrays().0[index];
                        return Err(singular(dof, SingularReason::Structural));
                    }
                    Err(LuError::Generic(e)) => return Err(faer_err(e)),
                }
            }
            Kernel::LuCustom {
                symbolic,
                numeric,
                col_fwd,
                col_inv,
                row_fwd,
                row_inv,
                at,
                at_values,
            } => {
                if let Some(dof) = zero_row_or_column(a_ref) {
                    return Err(singular(
                        dof,
                        SingularReason::ZeroPivot {
                            relative_pivot: 0.0,
                        },
                    ));
                }
                for (v, &s) in at_values.iter_mut().zip(&at.src) {
                    *v = a_val[s];
                }
                let at_ref = SparseColMatRef::new(
                    SymbolicSparseColMatRef::new_checked(n, n, &at.col_ptr, None, &at.row_idx),
                    &at_values[..],
                );
                let col_perm = PermRef::new_checked(&col_fwd[..], &col_inv[..], n);
                match lu_sn::factorize_supernodal_numeric_lu(
                    row_fwd,
                    row_inv,
                    numeric,
                    a_ref,
                    at_ref,
                    col_perm,
                    symbolic,
                    par,
                    stack,
                    Default::default(),
                ) {
                    Ok(()) => {}
                    Err(LuError::SymbolicSingular { index }) => {
                        return Err(singular(col_fwd[index], SingularReason::Structural));
                    }
                    Err(LuError::Generic(e)) => return Err(faer_err(e)),
                }
            }
            Kernel::LuSimplicial {
                numeric,
                col_fwd,
                col_inv,
                row_fwd,
                row_inv,
            } => {
                if let Some(dof) = zero_row_or_column(a_ref) {
                    return Err(singular(
                        dof,
                        SingularReason::ZeroPivot {
                            relative_pivot: 0.0,
                        },
                    ));
                }
                let col_perm = PermRef::new_checked(&col_fwd[..], &col_inv[..], n);
                match lu_simp::factorize_simplicial_numeric_lu(
                    row_fwd, row_inv, numeric, a_ref, col_perm, stack,
                ) {
                    Ok(()) => {}
                    Err(LuError::SymbolicSingular { index }) => {
                        return Err(singular(col_fwd[index], SingularReason::Structural));
                    }
                    Err(LuError::Generic(e)) => return Err(faer_err(e)),
                }
                // the fill is known only now; the unit diagonal of L is stored too
                self.counters.nnz_factor = numeric.l_factor_unsorted().val().len()
                    + numeric.u_factor_unsorted().val().len()
                    - n;
            }
            Kernel::Symmetric {
                symbolic,
                l_values,
                s,
                perm_fwd,
                ldlt,
            } => {
                *ldlt = cfg.factorization == Factorization::Ldlt;
                s.refill(a_val);
                let s_ref = SparseColMatRef::new(s.symbolic(), &s.values[..]);
                let tol = cfg.pivot_tolerance;
                // Classifies the LDLᵀ pivots (in elimination order) into the inertia and
                // returns the first (relative) zero pivot.
                let classify = |pivots: &[f64]| {
                    let (mut pos, mut neg, mut zero) = (0usize, 0usize, 0usize);
                    let mut first_zero: Option<(usize, f64)> = None;
                    for (k, &d) in pivots.iter().enumerate() {
                        let dof = perm_fwd[k];
                        let scale = s.col_scale[dof];
                        let rel = if scale > 0.0 { d.abs() / scale } else { 0.0 };
                        if rel <= tol || rel.is_nan() || !d.is_finite() {
                            zero += 1;
                            if first_zero.is_none() {
                                first_zero = Some((dof, rel));
                            }
                        } else if d > 0.0 {
                            pos += 1;
                        } else {
                            neg += 1;
                        }
                    }
                    ((pos, neg, zero), first_zero)
                };
                match cfg.factorization {
                    Factorization::Cholesky => {
                        let llt = symbolic.factorize_numeric_llt(
                            l_values,
                            s_ref,
                            Side::Lower,
                            LltRegularization::default(),
                            par,
                            stack,
                            Default::default(),
                        );
                        match llt {
                            Ok(_) => {
                                let mut pivots = diagonal_of_factor(symbolic, l_values, false);
                                pivots.iter_mut().for_each(|d| *d *= *d);
                                let (_, first_zero) = classify(&pivots);
                                if let Some((dof, rel)) = first_zero {
                                    return Err(singular(
                                        dof,
                                        SingularReason::ZeroPivot {
                                            relative_pivot: rel,
                                        },
                                    ));
                                }
                            }
                            Err(e) => {
                                let k = match e {
                                    faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index } => index,
                                };
                                // faer may report the pivot one past the end; never index out of bounds.
                                let dof = full_dof(
                                    perm_fwd.get(k).or(perm_fwd.last()).copied().unwrap_or(0),
                                );
                                // Tell an indefinite matrix from a singular one, and count the
                                // negative eigenvalues, with an LDLᵀ into the same storage.
                                let stack = MemStack::new(&mut an.factor_mem);
                                let ldlt = symbolic.factorize_numeric_ldlt(
                                    l_values,
                                    s_ref,
                                    Side::Lower,
                                    LdltRegularization::default(),
                                    par,
                                    stack,
                                    Default::default(),
                                );
                                return Err(match ldlt {
                                    Err(faer::linalg::cholesky::ldlt::factor::LdltError::ZeroPivot { index }) => {
                                        singular(perm_fwd[index], SingularReason::ZeroPivot { relative_pivot: 0.0 })
                                    }
                                    Ok(_) => {
                                        let pivots = diagonal_of_factor(symbolic, l_values, true);
                                        let ((_, neg, zero), first_zero) = classify(&pivots);
                                        match first_zero {
                                            Some((zdof, rel)) if zero > 0 && neg == 0 => {
                                                singular(zdof, SingularReason::ZeroPivot { relative_pivot: rel })
                                            }
                                            _ => LinearSolverError::NotPositiveDefinite {
                                                dof,
                                                node: dof / bs,
                                                local: dof % bs,
                                                negative_pivots: neg + reduction.as_ref().map_or(0, |r| r.inertia.1),
                                            },
                                        }
                                    }
                                });
                            }
                        }
                    }
                    Factorization::Ldlt => {
                        let ldlt = symbolic.factorize_numeric_ldlt(
                            l_values,
                            s_ref,
                            Side::Lower,
                            LdltRegularization::default(),
                            par,
                            stack,
                            Default::default(),
                        );
                        match ldlt {
                            Ok(_) => {
                                let pivots = diagonal_of_factor(symbolic, l_values, true);
                                let (inertia, first_zero) = classify(&pivots);
                                // Sylvester and Haynsworth: the condensed blocks' inertia adds to the Schur
                                // complement's (exact when K is symmetric).
                                let c = reduction.as_ref().map_or((0, 0, 0), |r| r.inertia);
                                self.inertia =
                                    Some((inertia.0 + c.0, inertia.1 + c.1, inertia.2 + c.2));
                                if let Some((dof, rel)) = first_zero {
                                    return Err(singular(
                                        dof,
                                        SingularReason::ZeroPivot {
                                            relative_pivot: rel,
                                        },
                                    ));
                                }
                            }
                            Err(faer::linalg::cholesky::ldlt::factor::LdltError::ZeroPivot {
                                index,
                            }) => {
                                return Err(singular(
                                    perm_fwd[index],
                                    SingularReason::ZeroPivot {
                                        relative_pivot: 0.0,
                                    },
                                ));
                            }
                        }
                    }
                    Factorization::Lu | Factorization::LuSimplicial => {
                        unreachable!("symmetric kernel")
                    }
                }
            }
        }
        // Numerical singularity test by the 1-norm condition estimate (the only one for LU).
        if let Some(min_rcond) = cfg.min_rcond.filter(|_| self.estimate_condition) {
            let tc = Instant::now();
            let (norm1, root_scale) = match &an.kernel {
                Kernel::Symmetric { s, .. } => s.equilibrated_norm1(),
                _ => equilibrated_norm1(a_ref),
            };
            let (inv_norm, null_dof) = estimate_inverse_norm1(an, SOLVE_PAR, &root_scale);
            let rcond = if inv_norm.is_finite() && norm1 > 0.0 {
                1.0 / (norm1 * inv_norm)
            } else {
                0.0
            };
            self.counters.condition_seconds += tc.elapsed().as_secs_f64();
            self.counters.condition_estimates += 1;
            self.counters.last_rcond = Some(rcond);
            if rcond < min_rcond || rcond.is_nan() {
                return Err(singular(null_dof, SingularReason::IllConditioned { rcond }));
            }
        }
        Ok(())
    }

    /// Solves A·x = b in place (b on entry, x on exit) with the held factorisation; for
    /// LLᵀ/LDLᵀ without Krylov, A is the symmetric part ½(K+Kᵀ). With a factorisation of an
    /// older matrix (after [`Self::set_matrix`] or [`Self::update`]), A is the held matrix and
    /// the solve is GMRES preconditioned by that factorisation, refactorising once if it does
    /// not converge within [`ReuseConfig::max_stale_iterations`].
    pub fn solve_in_place(&mut self, rhs: &mut [f64]) -> Result<(), LinearSolverError> {
        let n = rhs.len();
        self.solve_impl(
            MatMut::from_column_major_slice_mut(rhs, n, 1),
            SolveMode::Default,
        )
    }

    /// [`Self::solve_in_place`] to the full Krylov tolerance: an iterate GMRES stops at short of
    /// it is never accepted ([`KrylovConfig::accept_relative_residual`] is ignored), e.g. for
    /// the macroscopic tangent, which needs exact solves.
    pub fn solve_in_place_exact(&mut self, rhs: &mut [f64]) -> Result<(), LinearSolverError> {
        let n = rhs.len();
        self.solve_impl(
            MatMut::from_column_major_slice_mut(rhs, n, 1),
            SolveMode::Exact,
        )
    }

    /// [`Self::solve_in_place`] with a looser GMRES target ‖A·x − b‖/‖b‖ ≤ `tolerance`
    /// (dimensionless; never tighter than [`KrylovConfig::tolerance`]): the forcing term of an
    /// inexact Newton step. Direct solves ignore it.
    pub fn solve_in_place_with_tolerance(
        &mut self,
        rhs: &mut [f64],
        tolerance: f64,
    ) -> Result<(), LinearSolverError> {
        let n = rhs.len();
        self.solve_impl(
            MatMut::from_column_major_slice_mut(rhs, n, 1),
            SolveMode::Tolerance(tolerance),
        )
    }

    /// Solves A·X = B in place for several right-hand sides (the columns of `rhs`), e.g. for
    /// static condensation; A as for [`Self::solve_in_place`].
    ///
    /// The triangular solves run sequentially whatever [`LinearSolverConfig::par`] says: faer's
    /// parallel sparse triangular solves change the last bits of the solution with the thread
    /// count, while its numeric factorisations do not (tested), and the solves are a small
    /// part of the cost.
    pub fn solve_many(&mut self, rhs: MatMut<'_, f64>) -> Result<(), LinearSolverError> {
        self.solve_impl(rhs, SolveMode::Default)
    }

    /// [`Self::solve_many`] to the full Krylov tolerance (see [`Self::solve_in_place_exact`]).
    pub fn solve_many_exact(&mut self, rhs: MatMut<'_, f64>) -> Result<(), LinearSolverError> {
        self.solve_impl(rhs, SolveMode::Exact)
    }

    fn solve_impl(
        &mut self,
        mut rhs: MatMut<'_, f64>,
        mode: SolveMode,
    ) -> Result<(), LinearSolverError> {
        let t0 = Instant::now();
        let result = self.solve_columns(rhs.rb_mut(), mode);
        self.counters.solve_count += rhs.ncols();
        self.counters.solve_seconds += t0.elapsed().as_secs_f64();
        result?;
        check_finite(rhs.rb(), NonFiniteLocation::Solution)
    }

    /// Whether solves with the held factorisation need GMRES (a stale factorisation, or the
    /// symmetric-part preconditioner of K).
    fn iterative(&self) -> bool {
        let krylov_kernel = self.config.krylov.is_some()
            && matches!(
                self.config.factorization,
                Factorization::Cholesky | Factorization::Ldlt
            );
        !self.current || krylov_kernel
    }

    fn solve_columns(
        &mut self,
        mut rhs: MatMut<'_, f64>,
        mode: SolveMode,
    ) -> Result<(), LinearSolverError> {
        let par = SOLVE_PAR;
        let iterative = self.iterative();
        let an = self
            .analysis
            .as_mut()
            .ok_or(LinearSolverError::NotAnalyzed)?;
        if !self.factored {
            return Err(LinearSolverError::NotFactored);
        }
        let n = an.full_pattern().n;
        if rhs.nrows() != n {
            return Err(LinearSolverError::DimensionMismatch {
                expected: n,
                found: rhs.nrows(),
            });
        }
        let k = rhs.ncols();
        check_finite(rhs.rb(), NonFiniteLocation::RightHandSide)?;
        if iterative && !self.has_matrix {
            return Err(LinearSolverError::NoMatrix);
        }
        if !iterative && an.reduction.is_none() {
            let inner = &mut an.inner;
            if k > inner.solve_mem_cols {
                inner.solve_mem = alloc(solve_scratch(&inner.kernel, n, k, par))?;
                inner.solve_mem_cols = k;
            }
            solve_raw(inner, rhs, par, false);
            return Ok(());
        }
        let mut col = vec![0.0; n];
        for j in 0..k {
            for (i, v) in col.iter_mut().enumerate() {
                *v = rhs[(i, j)];
            }
            self.solve_column(&mut col, mode)?;
            for (i, v) in col.iter().enumerate() {
                rhs[(i, j)] = *v;
            }
        }
        Ok(())
    }

    /// One right-hand side of the full system, through the condensation if any.
    fn solve_column(&mut self, x: &mut [f64], mode: SolveMode) -> Result<(), LinearSolverError> {
        let an = self
            .analysis
            .as_mut()
            .ok_or(LinearSolverError::NotAnalyzed)?;
        let mut b = match an.reduction.as_ref() {
            None => x.to_vec(),
            Some(r) => {
                let mut bk = vec![0.0; an.inner.pattern.n];
                r.reduce_rhs(x, &mut bk);
                bk
            }
        };
        self.solve_reduced(&mut b, mode)?;
        let an = self
            .analysis
            .as_mut()
            .ok_or(LinearSolverError::NotAnalyzed)?;
        match an.reduction.as_ref() {
            None => x.copy_from_slice(&b),
            Some(r) => r.expand(&b, x),
        }
        Ok(())
    }

    /// Solves the factorised (inner) system for one right-hand side: directly, or by GMRES with
    /// the held factorisation, refactorising once when a stale one does not converge in time.
    fn solve_reduced(&mut self, b: &mut [f64], mode: SolveMode) -> Result<(), LinearSolverError> {
        let iterative = self.iterative();
        let stale = !self.current;
        let an = self
            .analysis
            .as_mut()
            .ok_or(LinearSolverError::NotAnalyzed)?;
        let inner = &mut an.inner;
        let n = inner.pattern.n;
        if !iterative {
            solve_raw(
                inner,
                MatMut::from_column_major_slice_mut(b, n, 1),
                SOLVE_PAR,
                false,
            );
            return Ok(());
        }
        let mut kc = self.config.krylov.unwrap_or_default();
        if let SolveMode::Tolerance(t) = mode {
            if t.is_finite() {
                kc.tolerance = kc.tolerance.max(t);
            }
        }
        if matches!(mode, SolveMode::Exact) || stale {
            kc.accept_relative_residual = 0.0;
        }
        let stale_cap = self
            .config
            .reuse
            .map_or(kc.max_iterations, |r| r.max_stale_iterations);
        if stale {
            kc.max_iterations = kc.max_iterations.min(stale_cap);
        }
        let original = if stale { b.to_vec() } else { Vec::new() };
        let result = gmres(inner, b, kc);
        let (iters, reached) = match &result {
            Ok((i, r)) => (*i, *r),
            Err(LinearSolverError::KrylovInexact {
                iterations,
                relative_residual,
            }) => (*iterations, *relative_residual),
            Err(LinearSolverError::KrylovNotConverged {
                iterations,
                relative_residual,
            }) => (*iterations, *relative_residual),
            Err(_) => (0, f64::NAN),
        };
        self.counters.krylov_iterations += iters;
        self.counters.last_krylov_iterations = iters;
        let decades = if reached > 0.0 && reached < 1.0 {
            -reached.log10()
        } else {
            1.0
        };
        if stale {
            self.counters.stale_solves += 1;
            if matches!(result, Err(LinearSolverError::KrylovNotConverged { .. })) {
                // The held factorisation no longer preconditions well: replace it, solve again.
                self.refactor()?;
                self.counters.fallback_refactorizations += 1;
                b.copy_from_slice(&original);
                return self.solve_reduced(b, mode);
            }
            if let Some(rate) = self.reuse.fresh_iterations_per_decade() {
                let extra = (iters as f64 - rate * decades).max(0.0);
                self.reuse.excess += extra * self.krylov_iteration_flops();
            }
        } else if self.reuse.fresh_iterations.is_none() && result.is_ok() {
            self.reuse.fresh_iterations = Some(iters);
            self.reuse.fresh_decades = decades;
        }
        match result {
            Ok(_) => Ok(()),
            Err(LinearSolverError::KrylovInexact { .. }) => {
                self.counters.inexact_solves += 1;
                Ok(())
            }
            Err(e) => Err(e),
        }
    }

    /// Deterministic cost of one GMRES iteration in factorisation multiply–adds: the two
    /// triangular solves (weighted by [`SOLVE_FLOP_WEIGHT`]), the product with A and the
    /// orthogonalisation against half a restart cycle on average.
    fn krylov_iteration_flops(&self) -> f64 {
        let c = &self.counters;
        let restart = self.config.krylov.unwrap_or_default().restart as f64;
        let n = c.reduced_dimension as f64;
        let nnz_a = self
            .analysis
            .as_ref()
            .map_or(0, |a| a.inner.pattern.row_idx.len()) as f64;
        SOLVE_FLOP_WEIGHT * (2.0 * c.nnz_factor as f64 + nnz_a) + n * restart
    }

    /// Inertia (positive, negative, zero pivots) of ½(K+Kᵀ) from the last LDLᵀ; by Sylvester's
    /// law of inertia these are the counts of positive, negative and (numerically) zero
    /// eigenvalues. `None` for LU/LLᵀ or before a completed LDLᵀ elimination.
    pub fn inertia(&self) -> Option<(usize, usize, usize)> {
        self.inertia
    }

    /// Cost counters (wall times, counts, factor size).
    pub fn counters(&self) -> &LinearSolverCounters {
        &self.counters
    }
}

fn check_same_pattern(
    p: &Pattern,
    a: SparseColMatRef<'_, usize, f64>,
) -> Result<(), LinearSolverError> {
    let mismatch = |reason: String| Err(LinearSolverError::PatternMismatch { reason });
    if a.nrows() != p.n || a.ncols() != p.n {
        return mismatch(format!(
            "matrix is {}×{}, analysed {}×{}",
            a.nrows(),
            a.ncols(),
            p.n,
            p.n
        ));
    }
    let s = a.symbolic();
    if s.col_nnz().is_some() {
        return mismatch("non-compact storage (col_nnz set); pass a compact matrix".into());
    }
    if s.col_ptr() != &p.col_ptr[..] {
        let j = s
            .col_ptr()
            .iter()
            .zip(&p.col_ptr)
            .position(|(x, y)| x != y)
            .unwrap_or(0);
        return mismatch(format!(
            "column pointers differ from column {}",
            j.saturating_sub(1)
        ));
    }
    if s.row_idx() != &p.row_idx[..] {
        let k = s
            .row_idx()
            .iter()
            .zip(&p.row_idx)
            .position(|(x, y)| x != y)
            .unwrap_or(0);
        let col = p.col_ptr.partition_point(|&c| c <= k) - 1;
        return mismatch(format!("row indices of column {col} differ"));
    }
    Ok(())
}

fn check_finite(
    m: faer::MatRef<'_, f64>,
    location: NonFiniteLocation,
) -> Result<(), LinearSolverError> {
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            let v = m[(i, j)];
            if !v.is_finite() {
                return Err(LinearSolverError::NonFinite {
                    location,
                    row: i,
                    col: j,
                    value: v,
                });
            }
        }
    }
    Ok(())
}

/// First DOF whose row or column of A is entirely zero: LU would divide by a zero pivot there
/// and fill the factor with NaN, which hides where the singularity is.
fn zero_row_or_column(a: SparseColMatRef<'_, usize, f64>) -> Option<usize> {
    let n = a.ncols();
    let mut row_nonzero = vec![false; n];
    let mut first = None;
    for j in 0..n {
        let mut col_nonzero = false;
        for (i, v) in a.row_idx_of_col(j).zip(a.val_of_col(j)) {
            if *v != 0.0 {
                col_nonzero = true;
                row_nonzero[i] = true;
            }
        }
        if !col_nonzero && first.is_none() {
            first = Some(j);
        }
    }
    let row = row_nonzero.iter().position(|&nz| !nz);
    match (first, row) {
        (Some(c), Some(r)) => Some(c.min(r)),
        (c, r) => c.or(r),
    }
}

/// The symmetric (Jacobi) equilibration of A for the condition estimate: W = diag(1/√c) with
/// c_j = |a_jj|, or the largest |entry| of row and column j where the diagonal is zero (1 for
/// an empty row and column); returns ‖W·A·W‖₁ and √c. Measured on W·A·W the condition number
/// does not depend on the units of the DOFs (µm against rad) nor on the stiffness of one very
/// short fiber, only on how nearly singular the structure is (van der Sluis: for a symmetric
/// positive definite A this scaling is within a factor of the row length of the best one).
fn equilibrated_norm1(a: SparseColMatRef<'_, usize, f64>) -> (f64, Vec<f64>) {
    let n = a.ncols();
    let mut diag = vec![0.0f64; n];
    let mut max = vec![0.0f64; n];
    for j in 0..n {
        for (i, v) in a.row_idx_of_col(j).zip(a.val_of_col(j)) {
            max[i] = max[i].max(v.abs());
            max[j] = max[j].max(v.abs());
            if i == j {
                diag[j] += v.abs();
            }
        }
    }
    let root = root_of_scale(&diag, &max);
    let norm = (0..n)
        .map(|j| {
            a.row_idx_of_col(j)
                .zip(a.val_of_col(j))
                .map(|(i, v)| v.abs() / (root[i] * root[j]))
                .sum::<f64>()
        })
        .fold(0.0, f64::max);
    (norm, root)
}

/// √c_j of [`equilibrated_norm1`] from the diagonal's and the row/column maxima's magnitudes.
fn root_of_scale(diag: &[f64], max: &[f64]) -> Vec<f64> {
    diag.iter()
        .zip(max)
        .map(|(&d, &m)| {
            let c = if d > 0.0 { d } else { m };
            if c > 0.0 && c.is_finite() {
                c.sqrt()
            } else {
                1.0
            }
        })
        .collect()
}

/// Column elimination tree, column counts of R (Cholesky factor of AᵀA) under the column
/// ordering, the George–Ng bound 2·nnz(R) − n on nnz(L+U), and optionally faer's supernodal
/// symbolic LU built on them.
fn lu_static_structure(
    a: SymbolicSparseColMatRef<'_, usize>,
    at: &Transpose,
    fwd: &[usize],
    inv: &[usize],
    build: bool,
) -> Result<(Option<lu_sn::SymbolicSupernodalLu<usize>>, usize), LinearSolverError> {
    let n = a.ncols();
    let perm = PermRef::new_checked(fwd, inv, n);
    let at_ref = SymbolicSparseColMatRef::new_checked(n, n, &at.col_ptr, None, &at.row_idx);
    let req = StackReq::any_of(&[
        qr::col_etree_scratch::<usize>(n, n),
        qr::postorder_scratch::<usize>(n),
        qr::column_counts_aat_scratch::<usize>(n, n),
        lu_sn::factorize_supernodal_symbolic_lu_scratch::<usize>(n, n),
    ]);
    let mut mem = alloc(req)?;
    let mut etree = vec![0usize; n];
    let etree_ref = qr::col_etree(a, Some(perm), &mut etree, MemStack::new(&mut mem));
    let mut post = vec![0usize; n];
    qr::postorder(&mut post, etree_ref, MemStack::new(&mut mem));
    let mut col_counts = vec![0usize; n];
    let mut min_col = vec![0usize; n];
    qr::column_counts_ata(
        &mut col_counts,
        &mut min_col,
        at_ref,
        Some(perm),
        etree_ref,
        &post,
        MemStack::new(&mut mem),
    );
    let nnz_r: usize = col_counts.iter().sum();
    let bound = (2 * nnz_r).saturating_sub(n);
    if !build {
        return Ok((None, bound));
    }
    let symbolic = lu_sn::factorize_supernodal_symbolic_lu(
        a,
        Some(perm),
        &min_col,
        etree_ref,
        &col_counts,
        MemStack::new(&mut mem),
        SymbolicSupernodalParams::default(),
    )
    .map_err(faer_err)?;
    Ok((Some(symbolic), bound))
}

/// nnz of the lower-triangular Cholesky factor (diagonal included), from the symbolic structure.
fn cholesky_nnz(symbolic: &SymbolicCholesky<usize>) -> usize {
    match symbolic.raw() {
        SymbolicCholeskyRaw::Simplicial(s) => s.row_idx().len(),
        SymbolicCholeskyRaw::Supernodal(s) => {
            let begin = s.supernode_begin();
            let end = s.supernode_end();
            (0..s.n_supernodes())
                .map(|k| {
                    let w = end[k] - begin[k];
                    w * (w + 1) / 2 + w * s.nnz_per_super()[k]
                })
                .sum()
        }
    }
}

/// Clears the upper halves of this thread's vector registers (`vzeroupper`), after faer ran
/// on it: after every factorisation on the calling thread, and after a parallel one on every
/// thread of the pool.
///
/// faer's x86 matrix-multiply kernels (crate `private-gemm-x86`) are generated assembly that
/// returns with the upper halves of the vector registers dirty. Our own element code is compiled
/// for baseline x86-64, so its scalar SSE instructions then merge with the stale upper halves, a
/// false dependency on every instruction: on this project's 2-core AMD EPYC machine a pool thread
/// that had helped factorise ran the beam assembly 2× slower until something cleared the state
/// (docs/BENCHMARKS.md, *Parallel factorisation*). It costs one instruction, and nothing on
/// a machine without AVX.
fn clear_upper_vector_state() {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx") {
        // SAFETY: the CPU has AVX (checked just above), the only requirement of the function.
        unsafe { zero_upper_avx() }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn zero_upper_avx() {
    std::arch::x86_64::_mm256_zeroupper();
}

/// The parallelism of a numeric factorisation of `flops` multiply–adds under `cfg`.
fn factor_par(cfg: &LinearSolverConfig, flops: usize) -> Par {
    match cfg.parallel_from_flops {
        Some(t) if flops >= t => Par::rayon(0),
        _ => cfg.par,
    }
}

/// Multiply–adds of one numeric factorisation: Σ_j c_j² over the column counts c_j of L for
/// LLᵀ/LDLᵀ (supernode by supernode); for LU, whose fill depends on the pivots, the estimate
/// nnz(L+U)²/n.
fn factor_flops(kernel: &Kernel, nnz_factor: usize, n: usize) -> usize {
    match kernel {
        Kernel::Symmetric { symbolic, .. } => match symbolic.raw() {
            SymbolicCholeskyRaw::Simplicial(s) => (0..n)
                .map(|j| {
                    let c = s.col_ptr()[j + 1] - s.col_ptr()[j];
                    c * c
                })
                .sum(),
            SymbolicCholeskyRaw::Supernodal(s) => {
                let begin = s.supernode_begin();
                let end = s.supernode_end();
                (0..s.n_supernodes())
                    .map(|k| {
                        let w = end[k] - begin[k];
                        let r = s.nnz_per_super()[k];
                        (0..w).map(|c| (w - c + r) * (w - c + r)).sum::<usize>()
                    })
                    .sum()
            }
        },
        _ => nnz_factor.saturating_mul(nnz_factor) / n.max(1),
    }
}

/// Diagonal of the factor in elimination order: L_jj for LLᵀ, d_j for LDLᵀ.
fn diagonal_of_factor(
    symbolic: &SymbolicCholesky<usize>,
    l_values: &[f64],
    ldlt: bool,
) -> Vec<f64> {
    let n = symbolic.nrows();
    let mut d = vec![0.0; n];
    match symbolic.raw() {
        SymbolicCholeskyRaw::Simplicial(s) => {
            // The diagonal is the first stored entry of each column.
            let col_ptr = s.col_ptr();
            for j in 0..n {
                d[j] = l_values[col_ptr[j]];
            }
        }
        SymbolicCholeskyRaw::Supernodal(s) => {
            for k in 0..s.n_supernodes() {
                let node = if ldlt {
                    SupernodalLdltRef::new(s, l_values).supernode(k)
                } else {
                    SupernodalLltRef::new(s, l_values).supernode(k)
                };
                let start = node.start();
                let m = node.val();
                for c in 0..m.ncols() {
                    d[start + c] = m[(c, c)];
                }
            }
        }
    }
    d
}

fn factor_scratch(kernel: &Kernel, par: Par) -> StackReq {
    match kernel {
        Kernel::LuColamd { symbolic, .. } => {
            symbolic.factorize_numeric_lu_scratch::<f64>(par, Default::default())
        }
        Kernel::LuCustom { symbolic, .. } => lu_sn::factorize_supernodal_numeric_lu_scratch::<
            usize,
            f64,
        >(symbolic, Default::default()),
        Kernel::LuSimplicial { col_fwd, .. } => lu_simp::factorize_simplicial_numeric_lu_scratch::<
            usize,
            f64,
        >(col_fwd.len(), col_fwd.len()),
        Kernel::Symmetric { symbolic, .. } => StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()),
            symbolic.factorize_numeric_ldlt_scratch::<f64>(par, Default::default()),
        ]),
    }
}

fn solve_scratch(kernel: &Kernel, n: usize, k: usize, par: Par) -> StackReq {
    match kernel {
        Kernel::LuColamd { symbolic, .. } => symbolic.solve_in_place_scratch::<f64>(k, par),
        Kernel::LuCustom { .. } => lu_sn::solve_in_place_scratch::<usize, f64>(n, k, par),
        Kernel::LuSimplicial { .. } => lu_simp::solve_in_place_scratch::<usize, f64>(n, k, par),
        Kernel::Symmetric { symbolic, .. } => symbolic.solve_in_place_scratch::<f64>(k, par),
    }
}

/// Triangular solves with the held factorisation, no checks; `transpose` solves Aᵀx = b.
fn solve_raw(an: &mut Inner, rhs: MatMut<'_, f64>, par: Par, transpose: bool) {
    let stack = MemStack::new(&mut an.solve_mem);
    match &an.kernel {
        Kernel::LuColamd { symbolic, numeric } => {
            let lu = LuRef::new_unchecked(symbolic, numeric);
            if transpose {
                lu.solve_transpose_in_place_with_conj(Conj::No, rhs, par, stack);
            } else {
                lu.solve_in_place_with_conj(Conj::No, rhs, par, stack);
            }
        }
        Kernel::LuCustom {
            numeric,
            col_fwd,
            col_inv,
            row_fwd,
            row_inv,
            ..
        } => {
            let n = col_fwd.len();
            let row = PermRef::new_checked(&row_fwd[..], &row_inv[..], n);
            let col = PermRef::new_checked(&col_fwd[..], &col_inv[..], n);
            if transpose {
                numeric.solve_transpose_in_place_with_conj(row, col, Conj::No, rhs, par, stack);
            } else {
                numeric.solve_in_place_with_conj(row, col, Conj::No, rhs, par, stack);
            }
        }
        Kernel::LuSimplicial {
            numeric,
            col_fwd,
            col_inv,
            row_fwd,
            row_inv,
        } => {
            let n = col_fwd.len();
            let row = PermRef::new_checked(&row_fwd[..], &row_inv[..], n);
            let col = PermRef::new_checked(&col_fwd[..], &col_inv[..], n);
            if transpose {
                numeric.solve_transpose_in_place_with_conj(row, col, Conj::No, rhs, par, stack);
            } else {
                numeric.solve_in_place_with_conj(row, col, Conj::No, rhs, par, stack);
            }
        }
        Kernel::Symmetric {
            symbolic,
            l_values,
            ldlt,
            ..
        } => {
            // S is symmetric: the transposed solve is the same solve.
            let _ = transpose;
            if *ldlt {
                LdltRef::new(symbolic, l_values).solve_in_place_with_conj(
                    Conj::No,
                    rhs,
                    par,
                    stack,
                );
            } else {
                LltRef::new(symbolic, l_values).solve_in_place_with_conj(Conj::No, rhs, par, stack);
            }
        }
    }
}

/// y = A·x with the held values: A = K, or ½(K+Kᵀ) for the symmetric solves.
fn k_matvec(an: &Inner, x: &[f64], y: &mut [f64]) {
    y.iter_mut().for_each(|v| *v = 0.0);
    let p = &an.pattern;
    for (j, &xj) in x.iter().enumerate().take(p.n) {
        for k in p.col_ptr[j]..p.col_ptr[j + 1] {
            y[p.row_idx[k]] += an.k_values[k] * xj;
        }
    }
    if an.symmetric_operator {
        for j in 0..p.n {
            let s: f64 = (p.col_ptr[j]..p.col_ptr[j + 1])
                .map(|k| an.k_values[k] * x[p.row_idx[k]])
                .sum();
            y[j] = 0.5 * (y[j] + s);
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Right-preconditioned GMRES(m) for A·x = b, M = the held factorisation (of ½(K+Kᵀ), or of an
/// older matrix); `b` is overwritten by x. Modified Gram–Schmidt, Givens rotations, true
/// residual at every restart. Returns the iteration count and the relative residual reached.
fn gmres(
    an: &mut Inner,
    b: &mut [f64],
    kc: KrylovConfig,
) -> Result<(usize, f64), LinearSolverError> {
    let n = an.pattern.n;
    let m = kc.restart.max(1);
    let b_norm = dot(b, b).sqrt();
    let mut x = vec![0.0; n];
    if b_norm == 0.0 {
        b.copy_from_slice(&x);
        return Ok((0, 0.0));
    }
    let target = kc.tolerance * b_norm;
    let precondition = |an: &mut Inner, v: &mut [f64]| {
        solve_raw(
            an,
            MatMut::from_column_major_slice_mut(v, n, 1),
            SOLVE_PAR,
            false,
        );
    };
    let mut r = b.to_vec();
    let mut beta = b_norm;
    let mut iterations = 0usize;
    let mut w = vec![0.0; n];
    let mut z = vec![0.0; n];
    loop {
        let mut v: Vec<Vec<f64>> = vec![r.iter().map(|ri| ri / beta).collect()];
        let mut h = vec![vec![0.0f64; m]; m + 1];
        let (mut cs, mut sn) = (vec![0.0f64; m], vec![0.0f64; m]);
        let mut g = vec![0.0f64; m + 1];
        g[0] = beta;
        let mut k_done = 0;
        for j in 0..m {
            z.copy_from_slice(&v[j]);
            precondition(an, &mut z);
            k_matvec(an, &z, &mut w);
            for (i, vi) in v.iter().enumerate() {
                let hij = dot(&w, vi);
                h[i][j] = hij;
                w.iter_mut().zip(vi).for_each(|(wk, vk)| *wk -= hij * vk);
            }
            let h_next = dot(&w, &w).sqrt();
            h[j + 1][j] = h_next;
            for i in 0..j {
                let t = cs[i] * h[i][j] + sn[i] * h[i + 1][j];
                h[i + 1][j] = -sn[i] * h[i][j] + cs[i] * h[i + 1][j];
                h[i][j] = t;
            }
            let denom = h[j][j].hypot(h[j + 1][j]);
            if denom == 0.0 || !denom.is_finite() {
                break;
            }
            cs[j] = h[j][j] / denom;
            sn[j] = h[j + 1][j] / denom;
            h[j][j] = denom;
            h[j + 1][j] = 0.0;
            g[j + 1] = -sn[j] * g[j];
            g[j] *= cs[j];
            iterations += 1;
            k_done = j + 1;
            if g[j + 1].abs() <= target || iterations >= kc.max_iterations || h_next == 0.0 {
                break;
            }
            v.push(w.iter().map(|wk| wk / h_next).collect());
        }
        // x += M⁻¹ V y with H y = g (upper triangular, k_done × k_done)
        let mut y = vec![0.0f64; k_done];
        for i in (0..k_done).rev() {
            let s: f64 = ((i + 1)..k_done).map(|l| h[i][l] * y[l]).sum();
            y[i] = (g[i] - s) / h[i][i];
        }
        z.iter_mut().for_each(|zk| *zk = 0.0);
        for (yi, vi) in y.iter().zip(&v) {
            z.iter_mut().zip(vi).for_each(|(zk, vk)| *zk += yi * vk);
        }
        precondition(an, &mut z);
        x.iter_mut().zip(&z).for_each(|(xk, zk)| *xk += zk);
        k_matvec(an, &x, &mut w);
        r.iter_mut()
            .zip(b.iter())
            .zip(&w)
            .for_each(|((rk, bk), wk)| *rk = bk - wk);
        beta = dot(&r, &r).sqrt();
        if !beta.is_finite() {
            return Err(LinearSolverError::NonFinite {
                location: NonFiniteLocation::Solution,
                row: x.iter().position(|v| !v.is_finite()).unwrap_or(0),
                col: 0,
                value: f64::NAN,
            });
        }
        if beta <= target {
            b.copy_from_slice(&x);
            return Ok((iterations, beta / b_norm));
        }
        if (iterations >= kc.max_iterations || k_done == 0)
            && beta <= kc.accept_relative_residual * b_norm
        {
            b.copy_from_slice(&x);
            return Err(LinearSolverError::KrylovInexact {
                iterations,
                relative_residual: beta / b_norm,
            });
        }
        if iterations >= kc.max_iterations || k_done == 0 {
            return Err(LinearSolverError::KrylovNotConverged {
                iterations,
                relative_residual: beta / b_norm,
            });
        }
    }
}

/// Hager–Higham estimate of ‖Â⁻¹‖₁ (LAPACK `dlacn2`) for the equilibrated Â = W·A·W,
/// W⁻¹ = diag(`root_scale`), and the DOF of the largest entry of the best vector Â⁻¹x found,
/// which approximates a null vector when A is nearly singular.
fn estimate_inverse_norm1(an: &mut Inner, par: Par, root_scale: &[f64]) -> (f64, usize) {
    let n = an.pattern.n;
    if n == 0 {
        return (0.0, 0);
    }
    let mut x = vec![1.0 / n as f64; n];
    let argmax = |v: &[f64]| {
        let mut best = (0usize, -1.0f64);
        for (i, &vi) in v.iter().enumerate() {
            let a = if vi.is_finite() {
                vi.abs()
            } else {
                f64::INFINITY
            };
            if a > best.1 {
                best = (i, a);
            }
        }
        best.0
    };
    let norm1 = |v: &[f64]| v.iter().map(|a| a.abs()).sum::<f64>();
    // (W·A·W)⁻¹ = W⁻¹·A⁻¹·W⁻¹ and its transpose, W⁻¹ = diag(root_scale)
    let solve = |an: &mut Inner, v: &mut [f64], t: bool| {
        v.iter_mut().zip(root_scale).for_each(|(x, r)| *x *= r);
        solve_raw(an, MatMut::from_column_major_slice_mut(v, n, 1), par, t);
        v.iter_mut().zip(root_scale).for_each(|(x, r)| *x *= r);
    };
    solve(an, &mut x, false);
    let mut est = norm1(&x);
    let mut null_dof = argmax(&x);
    if !est.is_finite() {
        return (f64::INFINITY, null_dof);
    }
    if n == 1 {
        return (est, 0);
    }
    let sign = |v: &[f64]| {
        v.iter()
            .map(|&a| if a >= 0.0 { 1.0 } else { -1.0 })
            .collect::<Vec<f64>>()
    };
    let mut xi = sign(&x);
    let mut z = xi.clone();
    solve(an, &mut z, true);
    let mut j = argmax(&z);
    for _ in 0..4 {
        x.iter_mut().for_each(|v| *v = 0.0);
        x[j] = 1.0;
        solve(an, &mut x, false);
        let est_old = est;
        est = norm1(&x);
        if !est.is_finite() {
            return (f64::INFINITY, argmax(&x));
        }
        if est > est_old {
            null_dof = argmax(&x);
        }
        let new_xi = sign(&x);
        if new_xi == xi || est <= est_old {
            est = est.max(est_old);
            break;
        }
        xi = new_xi;
        z.copy_from_slice(&xi);
        solve(an, &mut z, true);
        let j_last = j;
        j = argmax(&z);
        if z[j_last].abs() == z[j].abs() {
            break;
        }
    }
    // Higham's safeguard against the rare underestimates: an alternating-sign test vector.
    for (i, v) in x.iter_mut().enumerate() {
        let s = if i % 2 == 0 { 1.0 } else { -1.0 };
        *v = s * (1.0 + i as f64 / (n - 1) as f64);
    }
    solve(an, &mut x, false);
    let alt = 2.0 * norm1(&x) / (3.0 * n as f64);
    if !alt.is_finite() {
        return (f64::INFINITY, argmax(&x));
    }
    if alt > est {
        est = alt;
        null_dof = argmax(&x);
    }
    (est, null_dof)
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use faer::sparse::{SparseColMat, Triplet};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const BS: usize = 6;

    /// Edges of a random node graph: a ring (so it is connected) plus `extra` random chords
    /// per node.
    fn random_edges(n_nodes: usize, extra: usize, rng: &mut ChaCha8Rng) -> Vec<(usize, usize)> {
        let mut e = Vec::new();
        for a in 0..n_nodes {
            e.push((a, (a + 1) % n_nodes));
            for _ in 0..extra {
                let b = rng.random_range(0..n_nodes);
                if b != a {
                    e.push((a.min(b), a.max(b)));
                }
            }
        }
        e.iter_mut().for_each(|p| *p = (p.0.min(p.1), p.0.max(p.1)));
        e.sort_unstable();
        e.dedup();
        e.retain(|p| p.0 != p.1);
        e
    }

    fn random_block(rng: &mut ChaCha8Rng) -> [[f64; BS]; BS] {
        let mut b = [[0.0; BS]; BS];
        for r in b.iter_mut() {
            for v in r.iter_mut() {
                *v = rng.random_range(-1.0..1.0);
            }
        }
        b
    }

    /// Triplets of a block matrix with the pattern of `edges` (both ways) and full diagonal
    /// blocks; `symmetric` mirrors the off-diagonal blocks; diagonal blocks get `shift`·I plus
    /// enough to be strictly diagonally dominant when `dominant`.
    fn block_matrix(
        n_nodes: usize,
        edges: &[(usize, usize)],
        symmetric: bool,
        dominant: bool,
        shift: f64,
        rng: &mut ChaCha8Rng,
    ) -> SparseColMat<usize, f64> {
        let n = n_nodes * BS;
        let mut t = Vec::new();
        let push_block = |t: &mut Vec<Triplet<usize, usize, f64>>,
                          a: usize,
                          b: usize,
                          m: &[[f64; BS]; BS],
                          tr: bool| {
            for r in 0..BS {
                for c in 0..BS {
                    let v = if tr { m[c][r] } else { m[r][c] };
                    t.push(Triplet::new(a * BS + r, b * BS + c, v));
                }
            }
        };
        for &(a, b) in edges {
            let m = random_block(rng);
            push_block(&mut t, a, b, &m, false);
            if symmetric {
                push_block(&mut t, b, a, &m, true);
            } else {
                let m2 = random_block(rng);
                push_block(&mut t, b, a, &m2, false);
            }
        }
        // row and column sums of the off-diagonal blocks, for diagonal dominance of both
        let mut dense_rowsum = vec![0.0f64; n];
        for tr in &t {
            dense_rowsum[tr.row] += tr.val.abs();
            dense_rowsum[tr.col] += tr.val.abs();
        }
        for a in 0..n_nodes {
            let mut m = random_block(rng);
            if symmetric {
                for r in 0..BS {
                    for c in 0..r {
                        m[r][c] = m[c][r];
                    }
                }
            }
            for r in 0..BS {
                let off: f64 = m[r]
                    .iter()
                    .enumerate()
                    .filter(|(c, _)| *c != r)
                    .map(|(_, v)| v.abs())
                    .sum();
                let row = a * BS + r;
                m[r][r] = shift
                    + if dominant {
                        dense_rowsum[row] + off + 1.0
                    } else {
                        m[r][r]
                    };
            }
            push_block(&mut t, a, a, &m, false);
        }
        SparseColMat::try_new_from_triplets(n, n, &t).unwrap()
    }

    /// A "rigid mode" matrix: every edge contributes [[C, −C], [−D, D]], which annihilates any
    /// vector equal to the same 6-vector at every node; `drag`·I is added.
    fn rigid_mode_matrix(
        n_nodes: usize,
        edges: &[(usize, usize)],
        symmetric: bool,
        drag: f64,
        rng: &mut ChaCha8Rng,
    ) -> SparseColMat<usize, f64> {
        let n = n_nodes * BS;
        let mut t = Vec::new();
        let spd = |rng: &mut ChaCha8Rng| {
            let b = random_block(rng);
            let mut c = [[0.0; BS]; BS];
            for r in 0..BS {
                for s in 0..BS {
                    c[r][s] = (0..BS).map(|k| b[r][k] * b[s][k]).sum::<f64>()
                        + if r == s { 0.5 } else { 0.0 };
                }
            }
            c
        };
        for &(a, b) in edges {
            let c = spd(rng);
            let d = if symmetric { c } else { spd(rng) };
            for r in 0..BS {
                for s in 0..BS {
                    t.push(Triplet::new(a * BS + r, a * BS + s, c[r][s]));
                    t.push(Triplet::new(a * BS + r, b * BS + s, -c[r][s]));
                    t.push(Triplet::new(b * BS + r, a * BS + s, -d[r][s]));
                    t.push(Triplet::new(b * BS + r, b * BS + s, d[r][s]));
                }
            }
        }
        for i in 0..n {
            t.push(Triplet::new(i, i, drag));
        }
        SparseColMat::try_new_from_triplets(n, n, &t).unwrap()
    }

    fn matvec(a: &SparseColMat<usize, f64>, x: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; a.nrows()];
        for j in 0..a.ncols() {
            for (i, v) in a.as_ref().row_idx_of_col(j).zip(a.as_ref().val_of_col(j)) {
                y[i] += v * x[j];
            }
        }
        y
    }

    fn sym_part(a: &SparseColMat<usize, f64>) -> SparseColMat<usize, f64> {
        let mut t = Vec::new();
        for j in 0..a.ncols() {
            for (i, v) in a.as_ref().row_idx_of_col(j).zip(a.as_ref().val_of_col(j)) {
                t.push(Triplet::new(i, j, 0.5 * v));
                t.push(Triplet::new(j, i, 0.5 * v));
            }
        }
        SparseColMat::try_new_from_triplets(a.nrows(), a.ncols(), &t).unwrap()
    }

    fn norm(v: &[f64]) -> f64 {
        v.iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    /// ‖x − y‖/‖y‖.
    fn rel_diff(x: &[f64], y: &[f64]) -> f64 {
        let d: Vec<f64> = x.iter().zip(y).map(|(p, q)| p - q).collect();
        norm(&d) / norm(y)
    }

    fn rel_residual(a: &SparseColMat<usize, f64>, x: &[f64], b: &[f64]) -> f64 {
        rel_diff(&matvec(a, x), b)
    }

    fn dense(a: &SparseColMat<usize, f64>) -> nalgebra::DMatrix<f64> {
        let mut m = nalgebra::DMatrix::zeros(a.nrows(), a.ncols());
        for j in 0..a.ncols() {
            for (i, v) in a.as_ref().row_idx_of_col(j).zip(a.as_ref().val_of_col(j)) {
                m[(i, j)] += v;
            }
        }
        m
    }

    fn cfg(f: Factorization, o: Ordering) -> LinearSolverConfig {
        LinearSolverConfig {
            factorization: f,
            ordering: o,
            ..Default::default()
        }
    }

    fn is_lu(f: Factorization) -> bool {
        matches!(f, Factorization::Lu | Factorization::LuSimplicial)
    }

    const ALL: [(Factorization, Ordering); 9] = [
        (Factorization::LuSimplicial, Ordering::Amd),
        (Factorization::LuSimplicial, Ordering::NestedDissection),
        (Factorization::Lu, Ordering::Amd),
        (Factorization::Lu, Ordering::NestedDissection),
        (Factorization::Lu, Ordering::Colamd),
        (Factorization::Cholesky, Ordering::Amd),
        (Factorization::Cholesky, Ordering::NestedDissection),
        (Factorization::Ldlt, Ordering::Amd),
        (Factorization::Ldlt, Ordering::NestedDissection),
    ];

    fn solve_once(
        c: LinearSolverConfig,
        a: &SparseColMat<usize, f64>,
        b: &[f64],
    ) -> Result<Vec<f64>, LinearSolverError> {
        let mut s = LinearSolver::new(c);
        s.analyze(a.symbolic())?;
        s.factor(a.as_ref())?;
        let mut x = b.to_vec();
        s.solve_in_place(&mut x)?;
        Ok(x)
    }

    #[test]
    fn lu_solves_nonsymmetric_block_matrices() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for &n_nodes in &[1usize, 7, 60, 400] {
            let edges = random_edges(n_nodes, 2, &mut rng);
            let a = block_matrix(n_nodes, &edges, false, true, 0.0, &mut rng);
            let x_true: Vec<f64> = (0..a.nrows())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let b = matvec(&a, &x_true);
            for (f, o) in ALL.into_iter().filter(|(f, _)| is_lu(*f)) {
                let x = solve_once(cfg(f, o), &a, &b).unwrap();
                let res = rel_residual(&a, &x, &b);
                assert!(
                    res < 1e-12,
                    "{f:?} {o:?} n_nodes={n_nodes}: residual {res:e}"
                );
                let err = rel_diff(&x, &x_true);
                assert!(err < 1e-10, "{f:?} {o:?}: error {err:e}");
            }
        }
    }

    #[test]
    fn all_factorisations_and_orderings_agree_on_spd() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let n_nodes = 300;
        let edges = random_edges(n_nodes, 2, &mut rng);
        let a = block_matrix(n_nodes, &edges, true, true, 0.0, &mut rng);
        let x_true: Vec<f64> = (0..a.nrows())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let b = matvec(&a, &x_true);
        for (f, o) in ALL {
            let x = solve_once(cfg(f, o), &a, &b).unwrap();
            let res = rel_residual(&a, &x, &b);
            assert!(res < 1e-12, "{f:?}/{o:?}: residual {res:e}");
            let err = rel_diff(&x, &x_true);
            assert!(err < 1e-11, "{f:?}/{o:?}: error {err:e}");
        }
    }

    #[test]
    fn symmetric_factorisations_solve_the_symmetric_part() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n_nodes = 120;
        let edges = random_edges(n_nodes, 2, &mut rng);
        let a = block_matrix(n_nodes, &edges, false, true, 0.0, &mut rng);
        let s = sym_part(&a);
        let b: Vec<f64> = (0..a.nrows())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        for f in [Factorization::Cholesky, Factorization::Ldlt] {
            for o in [Ordering::Amd, Ordering::NestedDissection] {
                let x = solve_once(cfg(f, o), &a, &b).unwrap();
                let res = rel_residual(&s, &x, &b);
                assert!(
                    res < 1e-12,
                    "{f:?}/{o:?}: residual of ½(A+Aᵀ)x=b is {res:e}"
                );
                assert!(rel_residual(&a, &x, &b) > 1e-6, "A itself is not symmetric");
            }
        }
    }

    #[test]
    fn krylov_on_symmetric_factor_solves_the_nonsymmetric_system() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let n_nodes = 150;
        let edges = random_edges(n_nodes, 2, &mut rng);
        let a = block_matrix(n_nodes, &edges, false, true, 0.0, &mut rng);
        let x_true: Vec<f64> = (0..a.nrows())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let b = matvec(&a, &x_true);
        for f in [Factorization::Cholesky, Factorization::Ldlt] {
            for o in [Ordering::Amd, Ordering::NestedDissection] {
                let c = LinearSolverConfig {
                    krylov: Some(KrylovConfig {
                        tolerance: 1e-12,
                        ..Default::default()
                    }),
                    ..cfg(f, o)
                };
                let x = solve_once(c, &a, &b).unwrap();
                let res = rel_residual(&a, &x, &b);
                assert!(res <= 1e-12, "{f:?}/{o:?}: residual of K x = b is {res:e}");
            }
        }
        // too few iterations allowed: a reported failure, not a wrong answer
        let kc = KrylovConfig {
            max_iterations: 1,
            restart: 1,
            tolerance: 1e-14,
            accept_relative_residual: 0.0,
        };
        let mut s = LinearSolver::new(LinearSolverConfig {
            krylov: Some(kc),
            ..cfg(Factorization::Cholesky, Ordering::Amd)
        });
        s.analyze(a.symbolic()).unwrap();
        s.factor(a.as_ref()).unwrap();
        let mut x = b.clone();
        assert!(matches!(
            s.solve_in_place(&mut x),
            Err(LinearSolverError::KrylovNotConverged { iterations: 1, .. })
        ));
        // …unless an inexact iterate is acceptable: then it is returned and counted.
        let relaxed = KrylovConfig {
            accept_relative_residual: 1.0,
            ..kc
        };
        let mut s = LinearSolver::new(LinearSolverConfig {
            krylov: Some(relaxed),
            ..cfg(Factorization::Cholesky, Ordering::Amd)
        });
        s.analyze(a.symbolic()).unwrap();
        s.factor(a.as_ref()).unwrap();
        let mut x = b.clone();
        s.solve_in_place(&mut x).unwrap();
        assert_eq!(s.counters().inexact_solves, 1);
        assert!(rel_residual(&a, &x, &b) <= 1.0);
    }

    #[test]
    fn refactor_same_pattern_without_reanalysis() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let n_nodes = 200;
        let edges = random_edges(n_nodes, 2, &mut rng);
        for (f, o) in ALL {
            let symmetric = !is_lu(f);
            let a1 = block_matrix(
                n_nodes,
                &edges,
                symmetric,
                true,
                0.0,
                &mut ChaCha8Rng::seed_from_u64(10),
            );
            let a2 = block_matrix(
                n_nodes,
                &edges,
                symmetric,
                true,
                0.0,
                &mut ChaCha8Rng::seed_from_u64(11),
            );
            assert_eq!(a1.symbolic().row_idx(), a2.symbolic().row_idx());
            assert!(a1.val() != a2.val());
            let mut s = LinearSolver::new(cfg(f, o));
            s.analyze(a1.symbolic()).unwrap();
            for a in [&a1, &a2, &a1] {
                let b: Vec<f64> = (0..a.nrows())
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect();
                s.factor(a.as_ref()).unwrap();
                let mut x = b.clone();
                s.solve_in_place(&mut x).unwrap();
                let res = rel_residual(a, &x, &b);
                assert!(res < 1e-12, "{f:?}/{o:?}: residual {res:e} after refactor");
            }
            let c = s.counters();
            assert_eq!((c.analyze_count, c.factor_count, c.solve_count), (1, 3, 3));
            assert!(c.nnz_factor >= c.dimension);
        }
    }

    #[test]
    fn solve_many_matches_single_solves() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n_nodes = 80;
        let edges = random_edges(n_nodes, 2, &mut rng);
        let a = block_matrix(n_nodes, &edges, false, true, 0.0, &mut rng);
        let n = a.nrows();
        let k = 5;
        let mut bmat = faer::Mat::<f64>::zeros(n, k);
        for j in 0..k {
            for i in 0..n {
                bmat[(i, j)] = rng.random_range(-1.0..1.0);
            }
        }
        let mut s = LinearSolver::new(cfg(Factorization::Lu, Ordering::NestedDissection));
        s.analyze(a.symbolic()).unwrap();
        s.factor(a.as_ref()).unwrap();
        let mut x = bmat.clone();
        s.solve_many(x.as_mut()).unwrap();
        for j in 0..k {
            let mut xj: Vec<f64> = (0..n).map(|i| bmat[(i, j)]).collect();
            let bj = xj.clone();
            s.solve_in_place(&mut xj).unwrap();
            for i in 0..n {
                assert!((xj[i] - x[(i, j)]).abs() <= 1e-13 * (1.0 + xj[i].abs()));
            }
            assert!(rel_residual(&a, &xj, &bj) < 1e-12);
        }
    }

    #[test]
    fn rigid_modes_are_singular_and_drag_removes_them() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let n_nodes = 150;
        let edges = random_edges(n_nodes, 2, &mut rng);
        for (f, o) in ALL {
            let symmetric = !is_lu(f);
            let a = rigid_mode_matrix(
                n_nodes,
                &edges,
                symmetric,
                0.0,
                &mut ChaCha8Rng::seed_from_u64(20),
            );
            let mut s = LinearSolver::new(cfg(f, o));
            s.analyze(a.symbolic()).unwrap();
            match s.factor(a.as_ref()) {
                Err(LinearSolverError::Singular {
                    dof, node, local, ..
                }) => {
                    assert!(dof < a.nrows() && node == dof / 6 && local == dof % 6);
                }
                other => panic!("{f:?}/{o:?}: expected Singular, got {other:?}"),
            }
            assert!(matches!(
                s.solve_in_place(&mut vec![1.0; a.nrows()]),
                Err(LinearSolverError::NotFactored)
            ));
            if f == Factorization::Ldlt {
                let (_, neg, zero) = s.inertia().expect("LDLᵀ elimination completed");
                assert_eq!(neg, 0, "rigid-mode matrix is positive semidefinite");
                assert!(zero >= 1);
            }
            // the viscous drag term makes the same pattern regular
            let ad = rigid_mode_matrix(
                n_nodes,
                &edges,
                symmetric,
                1e-2,
                &mut ChaCha8Rng::seed_from_u64(20),
            );
            s.factor(ad.as_ref())
                .unwrap_or_else(|e| panic!("{f:?}/{o:?} with drag: {e}"));
            let b: Vec<f64> = (0..a.nrows())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let mut x = b.clone();
            s.solve_in_place(&mut x).unwrap();
            let res = rel_residual(&ad, &x, &b);
            assert!(res < 1e-10, "{f:?}/{o:?}: residual {res:e} with drag");
            if f == Factorization::Ldlt {
                assert_eq!(s.inertia(), Some((a.nrows(), 0, 0)));
            }
        }
    }

    #[test]
    fn zero_block_is_singular() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n_nodes = 40;
        let edges = random_edges(n_nodes, 2, &mut rng);
        for (f, o) in ALL {
            let mut a = block_matrix(n_nodes, &edges, !is_lu(f), true, 0.0, &mut rng);
            // zero every entry of the rows and columns of node 13 (kept in the pattern)
            let (sym, val) = a.parts_mut();
            for j in 0..sym.ncols() {
                for (k, i) in (sym.col_ptr()[j]..sym.col_ptr()[j + 1]).zip(sym.row_idx_of_col(j)) {
                    if i / 6 == 13 || j / 6 == 13 {
                        val[k] = 0.0;
                    }
                }
            }
            let mut s = LinearSolver::new(cfg(f, o));
            s.analyze(a.symbolic()).unwrap();
            match s.factor(a.as_ref()) {
                Err(LinearSolverError::Singular { node, .. }) => {
                    assert_eq!(
                        node, 13,
                        "{f:?}/{o:?}: the singular DOF lies in the zero block"
                    )
                }
                other => panic!("{f:?}/{o:?}: expected Singular, got {other:?}"),
            }
        }
    }

    #[test]
    fn exact_cancellation_is_singular_and_never_panics() {
        // node 5's diagonal block is all ones (rank 1) and uncoupled: elimination meets an
        // exactly zero pivot in the middle of a front (0/0 in LU), not a zero row or column
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let n_nodes = 30;
        let edges: Vec<(usize, usize)> = random_edges(n_nodes, 2, &mut rng)
            .into_iter()
            .filter(|&(a, b)| a != 5 && b != 5)
            .collect();
        for (f, o) in ALL {
            let mut a = block_matrix(n_nodes, &edges, !is_lu(f), true, 0.0, &mut rng);
            let (sym, val) = a.parts_mut();
            for j in 30..36 {
                for k in sym.col_ptr()[j]..sym.col_ptr()[j + 1] {
                    val[k] = 1.0;
                }
            }
            for min_rcond in [Some(1e-12), None] {
                let mut s = LinearSolver::new(LinearSolverConfig {
                    min_rcond,
                    ..cfg(f, o)
                });
                s.analyze(a.symbolic()).unwrap();
                match s.factor(a.as_ref()) {
                    Err(LinearSolverError::Singular { .. }) => {}
                    // without the condition estimate LU cannot see it; the solve must then
                    // refuse to return the NaN/inf it produces
                    Ok(()) if min_rcond.is_none() && is_lu(f) => {
                        let mut x = vec![1.0; a.nrows()];
                        let r = s.solve_in_place(&mut x);
                        assert!(
                            matches!(
                                r,
                                Err(LinearSolverError::NonFinite {
                                    location: NonFiniteLocation::Solution,
                                    ..
                                })
                            ),
                            "{f:?}/{o:?}: {r:?}"
                        );
                    }
                    other => panic!(
                        "{f:?}/{o:?} min_rcond {min_rcond:?}: expected Singular, got {other:?}"
                    ),
                }
            }
        }
    }

    #[test]
    fn indefinite_matrix_inertia_matches_dense_eigenvalues() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let n_nodes = 25;
        let edges = random_edges(n_nodes, 2, &mut rng);
        let spd = block_matrix(n_nodes, &edges, true, false, 0.0, &mut rng);
        let (a, negative) = shifted_into_the_spectrum(&spd);
        let eig_a = nalgebra::SymmetricEigen::new(dense(&a)).eigenvalues;
        assert_eq!(eig_a.iter().filter(|&&e| e < 0.0).count(), negative);
        for o in [Ordering::Amd, Ordering::NestedDissection] {
            let mut s = LinearSolver::new(cfg(Factorization::Ldlt, o));
            s.analyze(a.symbolic()).unwrap();
            s.factor(a.as_ref()).unwrap();
            assert_eq!(
                s.inertia(),
                Some((a.nrows() - negative, negative, 0)),
                "{o:?}"
            );
            let b: Vec<f64> = (0..a.nrows())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let mut x = b.clone();
            s.solve_in_place(&mut x).unwrap();
            assert!(rel_residual(&a, &x, &b) < 1e-10);

            let mut s = LinearSolver::new(cfg(Factorization::Cholesky, o));
            s.analyze(a.symbolic()).unwrap();
            match s.factor(a.as_ref()) {
                Err(LinearSolverError::NotPositiveDefinite {
                    negative_pivots, ..
                }) => {
                    assert_eq!(negative_pivots, negative)
                }
                other => panic!("expected NotPositiveDefinite, got {other:?}"),
            }
        }
    }

    /// 1/(‖Â‖₁‖Â⁻¹‖₁) of Â = W·A·W, W = diag(1/√|a_jj|) (row/column max where a_jj = 0).
    fn dense_equilibrated_rcond(d: &nalgebra::DMatrix<f64>) -> f64 {
        let n = d.nrows();
        let w: Vec<f64> = (0..n)
            .map(|j| {
                let c = if d[(j, j)] != 0.0 {
                    d[(j, j)].abs()
                } else {
                    d.column(j).amax().max(d.row(j).amax())
                };
                1.0 / c.sqrt()
            })
            .collect();
        let e = nalgebra::DMatrix::from_fn(n, n, |i, j| w[i] * d[(i, j)] * w[j]);
        let inv = e.clone().try_inverse().unwrap();
        let norm1 = |m: &nalgebra::DMatrix<f64>| {
            (0..m.ncols())
                .map(|j| m.column(j).abs().sum())
                .fold(0.0, f64::max)
        };
        1.0 / (norm1(&e) * norm1(&inv))
    }

    #[test]
    fn a_badly_scaled_but_regular_matrix_is_not_singular() {
        // D·A·D with D spanning 10⁻⁵…10⁵ (DOFs in wildly different units): its plain condition
        // number is ~10²⁰, the equilibrated one that of A; the old unscaled test rejected it
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let n_nodes = 20;
        let edges = random_edges(n_nodes, 2, &mut rng);
        for (f, o) in ALL {
            let a0 = block_matrix(n_nodes, &edges, !is_lu(f), true, 0.0, &mut rng);
            let mut a = a0.clone();
            let n = a.nrows();
            let dd: Vec<f64> = (0..n)
                .map(|i| 10f64.powf(-5.0 + 10.0 * i as f64 / (n - 1) as f64))
                .collect();
            let (sym, val) = a.parts_mut();
            for j in 0..n {
                for k in sym.col_ptr()[j]..sym.col_ptr()[j + 1] {
                    val[k] *= dd[sym.row_idx()[k]] * dd[j];
                }
            }
            let reference = dense_equilibrated_rcond(&dense(&a));
            assert!(reference > 1e-6, "{reference:e}");
            let mut s = LinearSolver::new(cfg(f, o));
            s.analyze(a.symbolic()).unwrap();
            s.factor(a.as_ref())
                .unwrap_or_else(|e| panic!("{f:?}/{o:?}: {e}"));
            let est = s.counters().last_rcond.unwrap();
            assert!(
                est >= reference * (1.0 - 1e-10) && est <= 10.0 * reference,
                "{f:?}/{o:?}: {est:e} vs {reference:e}"
            );
            // (D·A·D)·x = D·b̂ is solved by x = D⁻¹·y with A·y = b̂
            let b_hat: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let y = solve_once(cfg(f, o), &a0, &b_hat).unwrap();
            let mut x: Vec<f64> = b_hat.iter().zip(&dd).map(|(b, d)| b * d).collect();
            s.solve_in_place(&mut x).unwrap();
            let dx: Vec<f64> = x.iter().zip(&dd).map(|(x, d)| x * d).collect();
            assert!(
                rel_diff(&dx, &y) < 1e-8,
                "{f:?}/{o:?}: {:e}",
                rel_diff(&dx, &y)
            );
        }
    }

    #[test]
    fn condition_estimate_brackets_the_dense_reference() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let n_nodes = 20;
        let edges = random_edges(n_nodes, 2, &mut rng);
        let a = block_matrix(n_nodes, &edges, false, false, 0.0, &mut rng);
        let true_rcond = dense_equilibrated_rcond(&dense(&a));
        for (f, o) in [
            (Factorization::Lu, Ordering::Amd),
            (Factorization::Lu, Ordering::Colamd),
            (Factorization::LuSimplicial, Ordering::NestedDissection),
        ] {
            let mut s = LinearSolver::new(LinearSolverConfig {
                min_rcond: Some(0.0),
                ..cfg(f, o)
            });
            s.analyze(a.symbolic()).unwrap();
            s.factor(a.as_ref()).unwrap();
            let est = s.counters().last_rcond.unwrap();
            // the estimator gives a lower bound of ‖A⁻¹‖₁, so rcond is over-estimated, rarely by > 3
            assert!(
                est >= true_rcond * (1.0 - 1e-10) && est <= 10.0 * true_rcond,
                "{est:e} vs {true_rcond:e}"
            );
        }
    }

    #[test]
    fn non_finite_input_and_pattern_changes_are_errors() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let n_nodes = 30;
        let edges = random_edges(n_nodes, 2, &mut rng);
        for (f, o) in ALL {
            let a = block_matrix(n_nodes, &edges, true, true, 0.0, &mut rng);
            let mut s = LinearSolver::new(cfg(f, o));
            assert!(matches!(
                s.factor(a.as_ref()),
                Err(LinearSolverError::NotAnalyzed)
            ));
            s.analyze(a.symbolic()).unwrap();
            let mut bad = a.clone();
            let k = 17;
            bad.val_mut()[k] = f64::NAN;
            let row = bad.symbolic().row_idx()[k];
            match s.factor(bad.as_ref()) {
                Err(LinearSolverError::NonFinite {
                    location: NonFiniteLocation::Matrix,
                    row: r,
                    ..
                }) => assert_eq!(r, row),
                other => panic!("expected NonFinite, got {other:?}"),
            }
            bad.val_mut()[k] = f64::INFINITY;
            assert!(matches!(
                s.factor(bad.as_ref()),
                Err(LinearSolverError::NonFinite { .. })
            ));
            // a different pattern
            let other = block_matrix(
                n_nodes,
                &random_edges(n_nodes, 2, &mut rng),
                true,
                true,
                0.0,
                &mut rng,
            );
            assert!(matches!(
                s.factor(other.as_ref()),
                Err(LinearSolverError::PatternMismatch { .. })
            ));
            // NaN right-hand side
            s.factor(a.as_ref()).unwrap();
            let mut b = vec![1.0; a.nrows()];
            b[3] = f64::NAN;
            assert!(matches!(
                s.solve_in_place(&mut b),
                Err(LinearSolverError::NonFinite {
                    location: NonFiniteLocation::RightHandSide,
                    row: 3,
                    ..
                })
            ));
            assert!(matches!(
                s.solve_in_place(&mut [1.0; 5]),
                Err(LinearSolverError::DimensionMismatch { .. })
            ));
        }
        // structural errors of the configuration
        let a = block_matrix(3, &[(0, 1)], true, true, 0.0, &mut rng);
        let mut s = LinearSolver::new(LinearSolverConfig {
            block_size: 4,
            ..Default::default()
        });
        assert!(matches!(
            s.analyze(a.symbolic()),
            Err(LinearSolverError::InvalidConfig { .. })
        ));
        let mut s = LinearSolver::new(cfg(Factorization::Cholesky, Ordering::Colamd));
        assert!(matches!(
            s.analyze(a.symbolic()),
            Err(LinearSolverError::InvalidConfig { .. })
        ));
    }

    /// 3D periodic lattice of nodes with 6 neighbours: a graph where orderings matter.
    fn lattice_edges(m: usize) -> Vec<(usize, usize)> {
        let id = |i: usize, j: usize, k: usize| (i % m) + m * ((j % m) + m * (k % m));
        let mut e = Vec::new();
        for i in 0..m {
            for j in 0..m {
                for k in 0..m {
                    let a = id(i, j, k);
                    for b in [id(i + 1, j, k), id(i, j + 1, k), id(i, j, k + 1)] {
                        e.push((a.min(b), a.max(b)));
                    }
                }
            }
        }
        e.sort_unstable();
        e.dedup();
        e
    }

    #[test]
    fn nested_dissection_fill_is_competitive_with_amd() {
        let m = 8;
        let n_nodes = m * m * m;
        let edges = lattice_edges(m);
        let a = block_matrix(
            n_nodes,
            &edges,
            true,
            true,
            0.0,
            &mut ChaCha8Rng::seed_from_u64(11),
        );
        let nnz = |o| {
            let mut s = LinearSolver::new(cfg(Factorization::Cholesky, o));
            s.analyze(a.symbolic()).unwrap();
            s.counters().nnz_factor
        };
        let (amd, nd) = (nnz(Ordering::Amd), nnz(Ordering::NestedDissection));
        // dense factor would be n²/2 ≈ 4.7e6; a wrong permutation direction gives far more fill
        assert!(nd < 2 * amd && amd < 2 * nd, "AMD {amd}, ND {nd}");
        assert!(nd < a.nrows() * a.nrows() / 8, "ND fill {nd}");
    }

    #[test]
    fn thread_count_does_not_change_the_solution() {
        let m = 9;
        let n_nodes = m * m * m;
        let edges = lattice_edges(m);
        for (f, o) in ALL {
            let a = block_matrix(
                n_nodes,
                &edges,
                !is_lu(f),
                true,
                0.0,
                &mut ChaCha8Rng::seed_from_u64(12),
            );
            let b: Vec<f64> = (0..a.nrows())
                .map(|i| ((i * 7919) % 101) as f64 / 101.0 - 0.5)
                .collect();
            let run = |par: Par| {
                let mut s = LinearSolver::new(LinearSolverConfig { par, ..cfg(f, o) });
                s.analyze(a.symbolic()).unwrap();
                s.factor(a.as_ref()).unwrap();
                let mut x = b.clone();
                s.solve_in_place(&mut x).unwrap();
                (x, s.counters().last_rcond)
            };
            let (x1, r1) = run(Par::Seq);
            for threads in [2, 3, 4] {
                let (x2, r2) = run(Par::rayon(threads));
                assert!(
                    x1.iter().zip(&x2).all(|(p, q)| p.to_bits() == q.to_bits()),
                    "{f:?}/{o:?}: solutions differ between 1 and {threads} threads"
                );
                assert_eq!(r1.map(f64::to_bits), r2.map(f64::to_bits));
            }
        }
    }

    /// `parallel_from_flops` switches a large factorisation to the whole rayon pool and a small
    /// one not, and the solution is bitwise the sequential one.
    #[test]
    fn large_factorisations_run_on_the_pool_with_the_same_bits() {
        let m = 9;
        let a = block_matrix(
            m * m * m,
            &lattice_edges(m),
            false,
            true,
            0.0,
            &mut ChaCha8Rng::seed_from_u64(13),
        );
        let b: Vec<f64> = (0..a.nrows())
            .map(|i| ((i * 104729) % 97) as f64 / 97.0 - 0.5)
            .collect();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let run = |from: Option<usize>| {
            pool.install(|| {
                let mut s = LinearSolver::new(LinearSolverConfig {
                    parallel_from_flops: from,
                    ..gmres_cfg(Factorization::Ldlt)
                });
                s.analyze(a.symbolic()).unwrap();
                s.factor(a.as_ref()).unwrap();
                let mut x = b.clone();
                s.solve_in_place(&mut x).unwrap();
                (x, s.counters().factor_threads, s.counters().factor_flops)
            })
        };
        let (x_seq, threads, flops) = run(None);
        assert_eq!(threads, 1);
        let (x_small, threads_small, _) = run(Some(flops + 1));
        assert_eq!(threads_small, 1, "below the threshold: sequential");
        let (x_par, threads_par, _) = run(Some(flops));
        assert_eq!(threads_par, 3, "at the threshold: the pool's three threads");
        for x in [&x_small, &x_par] {
            assert!(x_seq.iter().zip(x).all(|(p, q)| p.to_bits() == q.to_bits()));
        }
    }

    /// A fiber network's node graph: `n_net` network nodes joined by a ring and random fibers;
    /// every fiber is a 3-node element (a middle node m, the triangle a–m–b), every third fiber
    /// two elements in a row (a–m₁–c–m₂–b), and node 0 carries a dangling fiber. Returns the
    /// number of nodes, the edges and the number of nodes that are not network nodes.
    fn fiber_edges(n_net: usize, rng: &mut ChaCha8Rng) -> (usize, Vec<(usize, usize)>, usize) {
        let mut fibers = random_edges(n_net, 1, rng);
        fibers.push((0, usize::MAX));
        let mut n = n_net;
        let mut e = Vec::new();
        let element = |a: usize, b: usize, n: &mut usize, e: &mut Vec<(usize, usize)>| {
            let m = *n;
            *n += 1;
            e.extend([
                (a.min(m), a.max(m)),
                (b.min(m), b.max(m)),
                (a.min(b), a.max(b)),
            ]);
        };
        for (k, &(a, b)) in fibers.iter().enumerate() {
            let b = if b == usize::MAX {
                n += 1;
                n - 1
            } else {
                b
            };
            if k % 3 == 0 {
                let c = n;
                n += 1;
                element(a, c, &mut n, &mut e);
                element(c, b, &mut n, &mut e);
            } else {
                element(a, b, &mut n, &mut e);
            }
        }
        e.sort_unstable();
        e.dedup();
        (n, e, n - n_net)
    }

    fn condensed(c: LinearSolverConfig) -> LinearSolverConfig {
        LinearSolverConfig {
            condense: true,
            ..c
        }
    }

    fn gmres_cfg(f: Factorization) -> LinearSolverConfig {
        LinearSolverConfig {
            krylov: Some(KrylovConfig::default()),
            ..cfg(f, Ordering::NestedDissection)
        }
    }

    #[test]
    fn condensation_eliminates_fiber_interiors_and_solves_the_same_systems() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let (n_nodes, edges, interior) = fiber_edges(60, &mut rng);
        for (c, symmetric) in [
            (cfg(Factorization::Lu, Ordering::Amd), false),
            (gmres_cfg(Factorization::Ldlt), false),
            (gmres_cfg(Factorization::Cholesky), true),
        ] {
            let a = block_matrix(n_nodes, &edges, symmetric, true, 0.0, &mut rng);
            let b: Vec<f64> = (0..a.nrows())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let x_full = solve_once(c, &a, &b).unwrap();
            let mut s = LinearSolver::new(condensed(c));
            s.analyze(a.symbolic()).unwrap();
            // every fiber-interior node (middle nodes, the chain nodes c, the dangling end)
            // (and network nodes left with two fibers, if any)
            let condensed = s.counters().condensed_nodes;
            assert!(
                condensed >= interior,
                "{c:?}: {condensed} of {interior} interior nodes"
            );
            assert_eq!(s.counters().reduced_dimension, (n_nodes - condensed) * BS);
            s.factor(a.as_ref()).unwrap();
            let mut x = b.clone();
            s.solve_in_place(&mut x).unwrap();
            let res = rel_residual(&a, &x, &b);
            assert!(res < 1e-10, "{c:?}: residual {res:e}");
            let diff = rel_diff(&x, &x_full);
            assert!(
                diff < 1e-9,
                "{c:?}: differs from the uncondensed solve by {diff:e}"
            );
            // several right-hand sides at once
            let mut m = faer::Mat::<f64>::from_fn(a.nrows(), 3, |i, j| b[(i + 17 * j) % b.len()]);
            s.solve_many(m.as_mut()).unwrap();
            for j in 0..3 {
                let bj: Vec<f64> = (0..a.nrows()).map(|i| b[(i + 17 * j) % b.len()]).collect();
                let xj: Vec<f64> = (0..a.nrows()).map(|i| m[(i, j)]).collect();
                assert!(rel_residual(&a, &xj, &bj) < 1e-10);
            }
        }
    }

    /// A single fiber is one chain: series reduction would eliminate every node. The solver
    /// then factorises the whole system (nothing condensed) and solves it exactly, where an
    /// empty Schur complement once failed its condition estimate.
    #[test]
    fn a_single_fiber_is_not_condensed_away() {
        let mut rng = ChaCha8Rng::seed_from_u64(33);
        let n_nodes = 9;
        let mut edges: Vec<(usize, usize)> = (0..n_nodes - 1).map(|i| (i, i + 1)).collect();
        edges.extend((0..n_nodes - 2).step_by(2).map(|i| (i, i + 2)));
        edges.sort_unstable();
        for c in [
            cfg(Factorization::Lu, Ordering::Amd),
            gmres_cfg(Factorization::Ldlt),
        ] {
            let a = block_matrix(n_nodes, &edges, false, true, 0.0, &mut rng);
            let b: Vec<f64> = (0..a.nrows())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let mut s = LinearSolver::new(condensed(c));
            s.analyze(a.symbolic()).unwrap();
            assert_eq!(s.counters().condensed_nodes, 0, "{c:?}");
            assert_eq!(s.counters().reduced_dimension, n_nodes * BS, "{c:?}");
            s.factor(a.as_ref()).unwrap();
            let mut x = b.clone();
            s.solve_in_place(&mut x).unwrap();
            let res = rel_residual(&a, &x, &b);
            assert!(res < 1e-10, "{c:?}: residual {res:e}");
        }
    }

    #[test]
    fn condensed_inertia_matches_dense_eigenvalues() {
        let mut rng = ChaCha8Rng::seed_from_u64(32);
        let (n_nodes, edges, _) = fiber_edges(25, &mut rng);
        let spd = block_matrix(n_nodes, &edges, true, false, 0.0, &mut rng);
        let (a, negative) = shifted_into_the_spectrum(&spd);
        let mut s = LinearSolver::new(condensed(gmres_cfg(Factorization::Ldlt)));
        s.analyze(a.symbolic()).unwrap();
        assert!(s.counters().condensed_nodes > 0);
        s.factor(a.as_ref()).unwrap();
        assert_eq!(s.inertia(), Some((a.nrows() - negative, negative, 0)));
    }

    /// `spd` − σI with σ halfway between two well-separated eigenvalues in the middle third of
    /// the spectrum (dense reference), and the number of its negative eigenvalues.
    fn shifted_into_the_spectrum(
        spd: &SparseColMat<usize, f64>,
    ) -> (SparseColMat<usize, f64>, usize) {
        let mut ev: Vec<f64> = nalgebra::SymmetricEigen::new(dense(spd))
            .eigenvalues
            .iter()
            .copied()
            .collect();
        ev.sort_by(f64::total_cmp);
        let k = ev.len() / 3;
        let (i, _) = (k..2 * k)
            .map(|i| (i, ev[i + 1] - ev[i]))
            .fold((k, 0.0), |b, c| if c.1 > b.1 { c } else { b });
        let sigma = 0.5 * (ev[i] + ev[i + 1]);
        let mut t = Vec::new();
        for j in 0..spd.ncols() {
            for (r, v) in spd
                .as_ref()
                .row_idx_of_col(j)
                .zip(spd.as_ref().val_of_col(j))
            {
                t.push(Triplet::new(r, j, if r == j { v - sigma } else { *v }));
            }
        }
        let a = SparseColMat::try_new_from_triplets(spd.nrows(), spd.ncols(), &t).unwrap();
        (a, ev.iter().filter(|&&e| e < sigma).count())
    }

    /// A + ε·(a random matrix of the same pattern).
    fn perturbed(
        a: &SparseColMat<usize, f64>,
        eps: f64,
        rng: &mut ChaCha8Rng,
    ) -> SparseColMat<usize, f64> {
        let mut p = a.clone();
        for v in p.val_mut() {
            *v += eps * rng.random_range(-1.0..1.0);
        }
        p
    }

    #[test]
    fn stale_factorisation_preconditions_exact_solves_of_the_new_matrix() {
        let mut rng = ChaCha8Rng::seed_from_u64(33);
        let (n_nodes, edges, _) = fiber_edges(50, &mut rng);
        for c in [
            gmres_cfg(Factorization::Ldlt),
            cfg(Factorization::Lu, Ordering::Amd),
            cfg(Factorization::Cholesky, Ordering::Amd),
        ] {
            for condense in [false, true] {
                let symmetric = c.factorization == Factorization::Cholesky;
                let a = block_matrix(n_nodes, &edges, symmetric, true, 0.0, &mut rng);
                let a2 = perturbed(&a, 0.05, &mut rng);
                // the reference: A₂ factorised (LLᵀ without Krylov solves ½(A₂+A₂ᵀ))
                let reference = if symmetric { sym_part(&a2) } else { a2.clone() };
                let b: Vec<f64> = (0..a.nrows())
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect();
                let mut s = LinearSolver::new(LinearSolverConfig { condense, ..c });
                s.analyze(a.symbolic()).unwrap();
                s.factor(a.as_ref()).unwrap();
                assert!(s.factorization_is_current());
                s.set_matrix(a2.as_ref()).unwrap();
                assert!(s.is_factored() && !s.factorization_is_current());
                let mut x = b.clone();
                s.solve_in_place_exact(&mut x).unwrap();
                let res = rel_residual(&reference, &x, &b);
                assert!(
                    res < 1e-9,
                    "{c:?} condense {condense}: residual {res:e} against the new matrix"
                );
                assert_eq!(s.counters().stale_solves, 1);
                assert_eq!(
                    s.counters().factor_count,
                    1,
                    "no refactorisation was needed"
                );
                assert!(s.counters().last_krylov_iterations > 0);
            }
        }
    }

    #[test]
    fn stale_solve_that_stalls_refactorises_once() {
        let mut rng = ChaCha8Rng::seed_from_u64(34);
        let (n_nodes, edges, _) = fiber_edges(40, &mut rng);
        let a = block_matrix(n_nodes, &edges, false, true, 0.0, &mut rng);
        let a2 = perturbed(&a, 2.0, &mut rng);
        let c = LinearSolverConfig {
            reuse: Some(ReuseConfig {
                budget: 1.0,
                max_stale_iterations: 2,
                across_solves: false,
            }),
            ..condensed(gmres_cfg(Factorization::Ldlt))
        };
        let mut s = LinearSolver::new(c);
        s.analyze(a.symbolic()).unwrap();
        s.factor(a.as_ref()).unwrap();
        assert!(
            !s.update(a2.as_ref()).unwrap(),
            "a fresh factorisation is kept by the first update"
        );
        let b: Vec<f64> = (0..a.nrows())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut x = b.clone();
        s.solve_in_place(&mut x).unwrap();
        assert!(rel_residual(&a2, &x, &b) < 1e-9);
        assert_eq!(s.counters().fallback_refactorizations, 1);
        assert_eq!(s.counters().factor_count, 2);
        assert!(s.factorization_is_current());
    }

    #[test]
    fn update_refactorises_once_the_extra_krylov_work_reaches_the_budget() {
        let mut rng = ChaCha8Rng::seed_from_u64(35);
        let (n_nodes, edges, _) = fiber_edges(40, &mut rng);
        let a = block_matrix(n_nodes, &edges, false, true, 0.0, &mut rng);
        let b: Vec<f64> = (0..a.nrows())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        for (budget, expect_refactor) in [(0.0, true), (1e6, false)] {
            let c = LinearSolverConfig {
                reuse: Some(ReuseConfig {
                    budget,
                    max_stale_iterations: 100,
                    across_solves: false,
                }),
                ..gmres_cfg(Factorization::Ldlt)
            };
            let mut s = LinearSolver::new(c);
            s.analyze(a.symbolic()).unwrap();
            assert!(
                s.update(a.as_ref()).unwrap(),
                "nothing held: the first update factorises"
            );
            let mut x = b.clone();
            s.solve_in_place(&mut x).unwrap();
            let mut m = a.clone();
            let mut refactored = 0;
            for _ in 0..3 {
                m = perturbed(&m, 0.3, &mut rng);
                refactored += usize::from(s.update(m.as_ref()).unwrap());
                let mut x = b.clone();
                s.solve_in_place(&mut x).unwrap();
                assert!(rel_residual(&m, &x, &b) < 1e-9);
            }
            // budget 0: every stale solve that needed more iterations than a fresh one pays
            if expect_refactor {
                assert!(refactored >= 1, "budget 0 never refactorised");
            } else {
                assert_eq!(refactored, 0);
                assert_eq!(s.counters().reused_factorizations, 3);
            }
        }
        // without a reuse rule every update factorises
        let mut s = LinearSolver::new(gmres_cfg(Factorization::Ldlt));
        s.analyze(a.symbolic()).unwrap();
        assert!(s.update(a.as_ref()).unwrap() && s.update(a.as_ref()).unwrap());
    }

    #[test]
    fn no_matrix_no_iterative_solve() {
        let mut rng = ChaCha8Rng::seed_from_u64(36);
        let (n_nodes, edges, _) = fiber_edges(20, &mut rng);
        let a = block_matrix(n_nodes, &edges, false, true, 0.0, &mut rng);
        let mut s = LinearSolver::new(condensed(gmres_cfg(Factorization::Ldlt)));
        s.analyze(a.symbolic()).unwrap();
        assert!(matches!(s.refactor(), Err(LinearSolverError::NoMatrix)));
        s.factor(a.as_ref()).unwrap();
        let mut bad = a.clone();
        bad.val_mut()[3] = f64::NAN;
        assert!(matches!(
            s.set_matrix(bad.as_ref()),
            Err(LinearSolverError::NonFinite { .. })
        ));
        // the factorisation is kept, but GMRES has no matrix to work with
        assert!(s.is_factored());
        assert!(matches!(
            s.solve_in_place(&mut vec![1.0; a.nrows()]),
            Err(LinearSolverError::NoMatrix)
        ));
    }

    #[test]
    fn singular_condensed_block_names_its_node() {
        let mut rng = ChaCha8Rng::seed_from_u64(37);
        let (n_nodes, edges, _) = fiber_edges(20, &mut rng);
        let mut a = block_matrix(n_nodes, &edges, false, true, 0.0, &mut rng);
        // zero the whole row and column block of the last node (a middle node)
        let victim = n_nodes - 1;
        let (sym, val) = a.parts_mut();
        for j in 0..sym.ncols() {
            for (k, i) in (sym.col_ptr()[j]..sym.col_ptr()[j + 1]).zip(sym.row_idx_of_col(j)) {
                if i / 6 == victim || j / 6 == victim {
                    val[k] = 0.0;
                }
            }
        }
        let mut s = LinearSolver::new(condensed(gmres_cfg(Factorization::Ldlt)));
        s.analyze(a.symbolic()).unwrap();
        match s.factor(a.as_ref()) {
            Err(LinearSolverError::Singular { node, .. }) => assert_eq!(node, victim),
            other => panic!("expected Singular, got {other:?}"),
        }
    }

    #[test]
    fn condensed_solves_do_not_depend_on_the_thread_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(38);
        let (n_nodes, edges, _) = fiber_edges(300, &mut rng);
        let a = block_matrix(n_nodes, &edges, false, true, 0.0, &mut rng);
        let a2 = perturbed(&a, 0.1, &mut rng);
        let b: Vec<f64> = (0..a.nrows())
            .map(|i| ((i * 7919) % 101) as f64 / 101.0 - 0.5)
            .collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut s = LinearSolver::new(condensed(gmres_cfg(Factorization::Ldlt)));
                s.analyze(a.symbolic()).unwrap();
                s.factor(a.as_ref()).unwrap();
                let mut x = b.clone();
                s.solve_in_place(&mut x).unwrap();
                s.set_matrix(a2.as_ref()).unwrap();
                let mut y = b.clone();
                s.solve_in_place(&mut y).unwrap();
                (x, y)
            })
        };
        let (x1, y1) = run(1);
        let (x2, y2) = run(2);
        assert!(x1
            .iter()
            .zip(&x2)
            .chain(y1.iter().zip(&y2))
            .all(|(p, q)| p.to_bits() == q.to_bits()));
    }
}
