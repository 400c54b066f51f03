//! TEMPORARY local stand-in (not committed): faer sparse LU via the high-level API.
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::linalg::solvers::SolveCore;

#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct LinearSolverConfig {}

#[derive(Debug, Clone, thiserror::Error)]
pub enum LinearSolverError {
    #[error("singular: {0}")]
    Singular(String),
}

pub struct LinearSolver { lu: Option<faer::sparse::linalg::solvers::Lu<usize, f64>> }

impl LinearSolver {
    pub fn new(_c: LinearSolverConfig) -> Self { Self { lu: None } }
    pub fn analyze(&mut self, _p: SymbolicSparseColMatRef<'_, usize>) -> Result<(), LinearSolverError> { Ok(()) }
    pub fn factor(&mut self, a: SparseColMatRef<'_, usize, f64>) -> Result<(), LinearSolverError> {
        self.lu = Some(a.sp_lu().map_err(|e| LinearSolverError::Singular(format!("{e:?}")))?);
        Ok(())
    }
    pub fn solve_in_place(&mut self, rhs: &mut [f64]) -> Result<(), LinearSolverError> {
        let n = rhs.len();
        let lu = self.lu.as_ref().unwrap();
        let mut m = faer::MatMut::from_column_major_slice_mut(rhs, n, 1);
        lu.solve_in_place_with_conj(faer::Conj::No, m.as_mut());
        if rhs.iter().any(|v| !v.is_finite()) { return Err(LinearSolverError::Singular("non-finite solution".into())); }
        Ok(())
    }
}
