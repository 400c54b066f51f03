//! Homogenised quantities of the RVE: Cauchy stress and the consistent macroscopic tangent
//! A = dP/dF by static condensation (docs/MODEL.md §3).
//!
//! With r(x; F) the residual of the (quasi-static or time-discrete) RVE equations and
//! P(x; F) the homogenised stress, equilibrium r = 0 defines x(F), and
//! dP/dF = ∂P/∂F|ₓ − ∂P/∂x · K⁻¹ · ∂r/∂F|ₓ = (K_FF − K_Fu K_uu⁻¹ K_uF)/V₀.
//! F enters only through the image positions x_b + F·(L∘n) and through the effects (the drag
//! acts on the motion relative to the affine background, see `Effect::add_f_coupling`), so
//! every block comes from the tangents of the elements that cross the periodic faces — beam
//! elements and the effects' elements alike ([`crate::assembly::BoundaryTerm`]) — the
//! effects' couplings, and one factorisation of K with 9 solves.
//!
//! Over several time steps towards one prescribed F_T (an FMI communication step) the states the
//! later steps start from depend on F_T too when an effect remembers the step start (the drag):
//! [`TangentChain`] carries du/dF_T from step to step, K_k du_k = −(G·dF_k/dF_T + ∂r_k/∂s_{k−1}
//! · ds_{k−1}/dF_T), so that dP/dF_T is the derivative of the whole interval. The state's
//! sensitivity includes the internal variables an effect fixed inside the interval from a
//! state that depended on F_T (a stress fiber's rest length at its formation): they act on
//! every later step, not only on the step that fixed them.

use nalgebra::{Matrix3, SMatrix};

use crate::assembly::DOFS_PER_NODE;
use crate::effects::{ChainVariables, StartSensitivity};
use crate::linear_solver::LinearSolver;
use crate::newton::{NonlinearProblem, ProblemError};
use crate::rve::Rve;
use crate::state::RveState;

/// Cauchy stress σ = P·Fᵀ / det F (Pa).
pub fn cauchy_stress(p: &Matrix3<f64>, f: &Matrix3<f64>) -> Matrix3<f64> {
    p * f.transpose() / f.determinant()
}

/// Index of component (i, J) of a 3×3 tensor in the row-major 9-vector.
#[inline]
pub fn voigt9(i: usize, j: usize) -> usize {
    3 * i + j
}

impl Rve {
    /// Consistent tangent A = dP/dF (Pa), 9×9, row-major in (iJ, kL): A[(3i+J, 3k+L)] =
    /// ∂P_iJ/∂F_kL, at a converged `state` of the last solve (in overdamped mode: the
    /// algorithmic tangent of the last time step, drag included). Re-assembles and factors the
    /// tangent at `state` with `solver` (whose symbolic analysis is reused).
    pub fn macroscopic_tangent(
        &mut self,
        state: &RveState,
        solver: &mut LinearSolver,
    ) -> Result<SMatrix<f64, 9, 9>, ProblemError> {
        Ok(self
            .chained_tangent(state, solver, &SMatrix::identity(), None)?
            .tangent)
    }

    /// The tangent chained through the steps since a [`TangentChain`] began: with
    /// F_T the F a host prescribes for the whole interval, the state's own F depending on it
    /// through `df` = dF/dF_T (the identity at the interval's end, 0 before), and `start` the
    /// sensitivity of the converged state this step began from, returns dP/dF_T and du/dF_T
    /// at `state` (the step's equations differentiated: K du + G·df + ∂r/∂sₙ·δsₙ = 0).
    pub(crate) fn chained_tangent(
        &mut self,
        state: &RveState,
        solver: &mut LinearSolver,
        df: &SMatrix<f64, 9, 9>,
        start: Option<&TangentChain>,
    ) -> Result<TangentChain, ProblemError> {
        let n = self.block_pattern().num_dofs();
        let mut residual = vec![0.0; n];
        let mut values = vec![0.0; self.block_pattern().nnz()];
        let solving = std::mem::replace(&mut self.step.info.solving, false);
        let evaluated = self.evaluate(state, 1.0, &mut residual, Some(&mut values));
        self.step.info.solving = solving;
        evaluated?;
        solver
            .factor(self.block_pattern().matrix(&values))
            .map_err(|e| ProblemError(e.to_string()))?;

        // Every element reaching across the periodic faces (fibers and effects' elements): F
        // enters through its image nodes x + F·(L∘n).
        let terms = self.boundary_terms(state, true)?;
        // G = ∂r/∂F at fixed nodal unknowns, one column per (k, L); D = ∂P/∂F at fixed x.
        let mut g = vec![0.0; 9 * n];
        let mut d = SMatrix::<f64, 9, 9>::zeros();
        for term in &terms {
            let kt = term.tangent.as_deref().unwrap_or(&[]);
            let m = DOFS_PER_NODE * term.nodes.len();
            if kt.len() != m * m {
                return Err(ProblemError(
                    "macroscopic tangent: a boundary term without its tangent".into(),
                ));
            }
            for (b, sb) in term.shifts.iter().enumerate() {
                if *sb == [0, 0, 0] {
                    continue;
                }
                let lb = self.model.lattice(sb);
                for k in 0..3 {
                    let col = 6 * b + k;
                    for ll in 0..3 {
                        if lb[ll] == 0.0 {
                            continue;
                        }
                        let gcol = &mut g[voigt9(k, ll) * n..(voigt9(k, ll) + 1) * n];
                        for (a, &node) in term.nodes.iter().enumerate() {
                            for c in 0..6 {
                                gcol[node * 6 + c] += kt[col * m + 6 * a + c] * lb[ll];
                            }
                        }
                        // ∂P/∂F at fixed x: rows of the image ends.
                        for (a, sa) in term.shifts.iter().enumerate() {
                            if *sa == [0, 0, 0] {
                                continue;
                            }
                            let la = self.model.lattice(sa);
                            for i in 0..3 {
                                let kval = kt[col * m + 6 * a + i] * lb[ll];
                                for jj in 0..3 {
                                    d[(voigt9(i, jj), voigt9(k, ll))] += kval * la[jj];
                                }
                            }
                        }
                    }
                }
            }
        }
        for slot in 0..self.effects().len() {
            self.effects()[slot].add_f_coupling(&self.ctx(slot), state, &mut g);
        }
        // F enters as F(F_T): the columns become G·dF/dF_T, D becomes D·dF/dF_T.
        if *df != SMatrix::<f64, 9, 9>::identity() {
            let mut gt = vec![0.0; 9 * n];
            for c in 0..9 {
                for m in 0..9 {
                    let w = df[(m, c)];
                    if w != 0.0 {
                        let (src, dst) = (&g[m * n..(m + 1) * n], &mut gt[c * n..(c + 1) * n]);
                        dst.iter_mut().zip(src).for_each(|(d, s)| *d += w * s);
                    }
                }
            }
            g = gt;
            d *= df;
        }
        let none = ChainVariables::new();
        let mut variables = vec![ChainVariables::new(); self.effects().len()];
        // ∂P/∂q·dq/dF_T of the internal variables q, at fixed unknowns (pN·µm before ÷ V₀).
        let mut direct = SMatrix::<f64, 9, 9>::zeros();
        if let Some(start) = start {
            for (slot, v) in variables.iter_mut().enumerate() {
                *v = start.variables.get(slot).cloned().unwrap_or_default();
            }
            for c in 0..9 {
                let col = &mut g[c * n..(c + 1) * n];
                let mut stress = Matrix3::zeros();
                for (slot, v) in variables.iter_mut().enumerate() {
                    let sensitivity = StartSensitivity {
                        du: &start.du[c * n..(c + 1) * n],
                        df: Matrix3::from_fn(|i, j| start.df[(voigt9(i, j), c)]),
                        column: c,
                        variables: start.variables.get(slot).unwrap_or(&none),
                    };
                    self.effects()[slot].add_start_coupling(
                        &self.ctx(slot),
                        state,
                        &sensitivity,
                        v,
                        col,
                        &mut stress,
                    )?;
                }
                for i in 0..3 {
                    for j in 0..3 {
                        direct[(voigt9(i, j), c)] = stress[(i, j)];
                    }
                }
            }
        }
        // Held unknowns (node 0's translation when quasi-static, the points' rotations) do not move.
        for col in 0..9 {
            let gc = &mut g[col * n..(col + 1) * n];
            if self.is_quasi_static() {
                gc[..3].fill(0.0);
            }
            for points in &self.model.points {
                for node in points.nodes.clone() {
                    gc[6 * node + 3..6 * node + 6].fill(0.0);
                }
            }
        }
        // Y = K⁻¹ G, exactly: an inexact Krylov solve (acceptable for a Newton direction) is not
        // acceptable for the tangent.
        let inexact_before = solver.counters().inexact_solves;
        for col in 0..9 {
            solver
                .solve_in_place(&mut g[col * n..(col + 1) * n])
                .map_err(|e| ProblemError(e.to_string()))?;
        }
        if solver.counters().inexact_solves > inexact_before {
            return Err(ProblemError(
                "macroscopic tangent: the iterative solve with K did not converge to its tolerance"
                    .into(),
            ));
        }
        // A = (D − H·Y)/V₀, H the rows of the image ends' forces.
        let mut hy = SMatrix::<f64, 9, 9>::zeros();
        for term in &terms {
            let kt = term.tangent.as_deref().unwrap_or(&[]);
            let m = DOFS_PER_NODE * term.nodes.len();
            for (a, sa) in term.shifts.iter().enumerate() {
                if *sa == [0, 0, 0] {
                    continue;
                }
                let la = self.model.lattice(sa);
                for i in 0..3 {
                    let row = 6 * a + i;
                    for col in 0..9 {
                        let y = &g[col * n..(col + 1) * n];
                        let mut s = 0.0;
                        for (bn, &node) in term.nodes.iter().enumerate() {
                            for c in 0..6 {
                                s += kt[(6 * bn + c) * m + row] * y[node * 6 + c];
                            }
                        }
                        for jj in 0..3 {
                            hy[(voigt9(i, jj), col)] += s * la[jj];
                        }
                    }
                }
            }
        }
        let tangent = (d + direct - hy) / self.volume();
        g.iter_mut().for_each(|y| *y = -*y);
        Ok(TangentChain {
            du: g,
            df: *df,
            tangent,
            variables,
        })
    }
}

/// How the current converged state depends on F_T, the deformation gradient a host
/// prescribes for an interval of several time steps (an FMI communication step): the chain
/// rule through the steps makes dP/dF_T the derivative of the whole interval, where the
/// tangent of its last step alone misses how the earlier steps' states depend on F_T (they do
/// when an effect, such as the drag, remembers each step's start).
#[derive(Clone, Debug, PartialEq)]
pub struct TangentChain {
    /// du/dF_T: nine columns (`voigt9` order) of `num_dofs` values (µm, rad per unit F).
    pub du: Vec<f64>,
    /// dF/dF_T of the state's own F (9×9, `voigt9` order).
    pub df: SMatrix<f64, 9, 9>,
    /// dP/dF_T at the state (Pa), row-major (iJ, kL).
    pub tangent: SMatrix<f64, 9, 9>,
    /// Per effect slot, the internal variables fixed inside the interval and their
    /// sensitivities to F_T (a rest length carried from its formation to the interval's end).
    pub variables: Vec<ChainVariables>,
}

impl TangentChain {
    /// The start of an interval: the current state does not depend on the F to come.
    pub fn start(num_dofs: usize) -> Self {
        Self {
            du: vec![0.0; 9 * num_dofs],
            df: SMatrix::zeros(),
            tangent: SMatrix::zeros(),
            variables: Vec::new(),
        }
    }
}

/// The directional derivative of P along ΔF from a 9×9 tangent: ΔP = A : ΔF.
pub fn apply_tangent(a: &SMatrix<f64, 9, 9>, df: &Matrix3<f64>) -> Matrix3<f64> {
    let mut v = SMatrix::<f64, 9, 1>::zeros();
    for i in 0..3 {
        for j in 0..3 {
            v[voigt9(i, j)] = df[(i, j)];
        }
    }
    let r = a * v;
    Matrix3::from_fn(|i, j| r[voigt9(i, j)])
}
