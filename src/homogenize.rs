//! Homogenised quantities of the RVE: Cauchy stress and the consistent macroscopic tangent
//! A = dP/dF by static condensation (MODEL.md §3).
//!
//! With r(x; F) the residual of the (quasi-static or time-discrete) RVE equations and
//! P(x; F) the homogenised stress, equilibrium r = 0 defines x(F), and
//! dP/dF = ∂P/∂F|ₓ − ∂P/∂x · K⁻¹ · ∂r/∂F|ₓ = (K_FF − K_Fu K_uu⁻¹ K_uF)/V₀.
//! F enters only through the image positions x_b + F·(L∘n) and through the effects (the drag
//! acts on the motion relative to the affine background, see `Effect::add_f_coupling`), so
//! every block comes from the element tangents of the elements that cross the periodic faces,
//! the effects' couplings, and one factorisation of K with 9 solves.

use nalgebra::{Matrix3, SMatrix};

use crate::assembly::{LocalContribution, DOFS_PER_NODE};
use crate::beam::ElementOutput;
use crate::linear_solver::LinearSolver;
use crate::newton::{NonlinearProblem, ProblemError};
use crate::rve::{Rve, RveState};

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
        let n = self.pattern.num_dofs();
        let mut residual = vec![0.0; n];
        let mut values = vec![0.0; self.pattern.nnz()];
        self.evaluate(state, 1.0, &mut residual, Some(&mut values))?;
        solver.factor(self.pattern.matrix(&values)).map_err(|e| ProblemError(e.to_string()))?;

        // G = ∂r/∂F at fixed nodal unknowns, one column per (k, L).
        let mut g = vec![0.0; 9 * n];
        let mut d = SMatrix::<f64, 9, 9>::zeros();
        let mut scratch = ElementOutput::default();
        let mut out = LocalContribution::new_empty();
        let boundary: Vec<usize> = (0..self.elements.len()).filter(|&e| self.elements[e].has_image()).collect();
        for &e in &boundary {
            self.eval_element(&mut scratch, e, state, &mut out, true)?;
            let el = &self.elements[e];
            let m = DOFS_PER_NODE * el.nodes.len();
            let kt = &out.tangent[..m * m];
            for (b, sb) in el.shifts.iter().enumerate() {
                if *sb == [0, 0, 0] {
                    continue;
                }
                let lb = self.lattice(sb);
                for k in 0..3 {
                    let col = 6 * b + k;
                    for ll in 0..3 {
                        if lb[ll] == 0.0 {
                            continue;
                        }
                        let gcol = &mut g[voigt9(k, ll) * n..(voigt9(k, ll) + 1) * n];
                        for (a, &node) in el.nodes.iter().enumerate() {
                            for c in 0..6 {
                                gcol[node * 6 + c] += kt[col * m + 6 * a + c] * lb[ll];
                            }
                        }
                        // ∂P/∂F at fixed x: rows of the image ends.
                        for (a, sa) in el.shifts.iter().enumerate() {
                            if *sa == [0, 0, 0] {
                                continue;
                            }
                            let la = self.lattice(sa);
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
        for e in &self.effects {
            e.add_f_coupling(self, state, &mut g);
        }
        if self.is_quasi_static() {
            for col in 0..9 {
                g[col * n..col * n + 3].fill(0.0);
            }
        }
        // Y = K⁻¹ G, exactly: an inexact Krylov solve (acceptable for a Newton direction) is not
        // acceptable for the tangent.
        let inexact_before = solver.counters().inexact_solves;
        for col in 0..9 {
            solver.solve_in_place(&mut g[col * n..(col + 1) * n]).map_err(|e| ProblemError(e.to_string()))?;
        }
        if solver.counters().inexact_solves > inexact_before {
            return Err(ProblemError(
                "macroscopic tangent: the iterative solve with K did not converge to its tolerance".into(),
            ));
        }
        // A = (D − H·Y)/V₀, H the rows of the image ends' forces.
        let mut hy = SMatrix::<f64, 9, 9>::zeros();
        for &e in &boundary {
            self.eval_element(&mut scratch, e, state, &mut out, true)?;
            let el = &self.elements[e];
            let m = DOFS_PER_NODE * el.nodes.len();
            let kt = &out.tangent[..m * m];
            for (a, sa) in el.shifts.iter().enumerate() {
                if *sa == [0, 0, 0] {
                    continue;
                }
                let la = self.lattice(sa);
                for i in 0..3 {
                    let row = 6 * a + i;
                    for col in 0..9 {
                        let y = &g[col * n..(col + 1) * n];
                        let mut s = 0.0;
                        for (bn, &node) in el.nodes.iter().enumerate() {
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
        Ok((d - hy) / self.volume())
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
