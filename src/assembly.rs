//! Sparsity pattern and parallel assembly of the global tangent and residual.
//!
//! Every node carries [`DOFS_PER_NODE`] = 6 unknowns (3 displacements in µm, 3 spatial rotation
//! increments in rad), so the global matrix is made of dense 6×6 node blocks. The pattern is
//! built once per topology from the node lists of the elements ([`BlockPattern::new`]); each
//! element keeps the positions of its node blocks in the value array, so re-assembly writes
//! values into a fixed pattern and never rebuilds a matrix from triplets.
//!
//! Assembly is deterministic whatever the thread count: element contributions are computed in
//! parallel in fixed-size chunks, then added to the global arrays sequentially in element order,
//! so every matrix entry is summed in the same order on 1 or 2+ threads (bitwise identical).

use faer::sparse::{SparseColMatRef, SymbolicSparseColMat, SymbolicSparseColMatRef};
use rayon::prelude::*;

/// Unknowns per node: displacement (µm) and spatial rotation increment (rad).
pub const DOFS_PER_NODE: usize = 6;

/// Largest number of nodes of one assembled element (3-node beams).
pub const MAX_ELEMENT_NODES: usize = 3;

/// Elements evaluated in parallel before their contributions are scattered in order.
const CHUNK: usize = 2048;

/// The fixed block-sparse pattern of a structure's tangent matrix, in compressed sparse
/// column form with sorted row indices, plus, for every element, where its node blocks live.
#[derive(Clone, Debug)]
pub struct BlockPattern {
    num_nodes: usize,
    symbolic: SymbolicSparseColMat<usize>,
    /// For block column J (node J), the sorted block rows present.
    block_rows: Vec<Vec<usize>>,
    /// For element e with n nodes: n·n slot numbers, column-major over (local row node, local
    /// column node); the slot is the position of the block row within its block column.
    element_slots: Vec<Vec<u32>>,
    /// Node lists of the elements, as given.
    element_nodes: Vec<Vec<usize>>,
}

impl BlockPattern {
    /// Builds the pattern of `num_nodes` 6-DOF nodes coupled by elements with the given node
    /// lists. Every diagonal block is present even for nodes that no element touches (so that a
    /// constraint or a drag term can always be stored there).
    ///
    /// # Panics
    /// Never on valid input; a node index ≥ `num_nodes` is reported as an error.
    pub fn new(num_nodes: usize, element_nodes: Vec<Vec<usize>>) -> Result<Self, AssemblyError> {
        let mut block_rows: Vec<Vec<usize>> = (0..num_nodes).map(|j| vec![j]).collect();
        for (e, nodes) in element_nodes.iter().enumerate() {
            if nodes.is_empty() || nodes.len() > MAX_ELEMENT_NODES {
                return Err(AssemblyError::BadElement { element: e, nodes: nodes.len() });
            }
            for &j in nodes {
                if j >= num_nodes {
                    return Err(AssemblyError::NodeOutOfRange { element: e, node: j, num_nodes });
                }
                block_rows[j].extend(nodes.iter().copied());
            }
        }
        for rows in &mut block_rows {
            rows.sort_unstable();
            rows.dedup();
        }
        let n = num_nodes * DOFS_PER_NODE;
        let mut col_ptr = Vec::with_capacity(n + 1);
        let nnz: usize = block_rows.iter().map(|r| r.len()).sum::<usize>() * 36;
        let mut row_idx = Vec::with_capacity(nnz);
        col_ptr.push(0);
        for rows in &block_rows {
            for _ in 0..DOFS_PER_NODE {
                for &bi in rows {
                    row_idx.extend((0..DOFS_PER_NODE).map(|a| bi * DOFS_PER_NODE + a));
                }
                col_ptr.push(row_idx.len());
            }
        }
        let symbolic = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
        let element_slots = element_nodes
            .iter()
            .map(|nodes| {
                let mut slots = Vec::with_capacity(nodes.len() * nodes.len());
                for &j in nodes {
                    for &i in nodes {
                        // The block row is present by construction.
                        let s = block_rows[j].binary_search(&i).unwrap_or(0);
                        slots.push(s as u32);
                    }
                }
                slots
            })
            .collect();
        Ok(Self { num_nodes, symbolic, block_rows, element_slots, element_nodes })
    }

    /// Number of nodes (block rows/columns).
    pub fn num_nodes(&self) -> usize {
        self.num_nodes
    }

    /// Number of unknowns, 6 per node.
    pub fn num_dofs(&self) -> usize {
        self.num_nodes * DOFS_PER_NODE
    }

    /// Number of stored matrix entries.
    pub fn nnz(&self) -> usize {
        self.symbolic.row_idx().len()
    }

    /// The symbolic CSC structure (sorted rows, no duplicates).
    pub fn symbolic(&self) -> SymbolicSparseColMatRef<'_, usize> {
        self.symbolic.as_ref()
    }

    /// A matrix view of `values` (length [`Self::nnz`]) in this pattern.
    pub fn matrix<'a>(&'a self, values: &'a [f64]) -> SparseColMatRef<'a, usize, f64> {
        SparseColMatRef::new(self.symbolic.as_ref(), values)
    }

    /// Number of elements the pattern was built for.
    pub fn num_elements(&self) -> usize {
        self.element_nodes.len()
    }

    /// Node list of element `e`.
    pub fn element_nodes(&self, e: usize) -> &[usize] {
        &self.element_nodes[e]
    }

    /// Index into the value array of entry (row, col), if stored.
    pub fn find(&self, row: usize, col: usize) -> Option<usize> {
        let (bi, bj) = (row / DOFS_PER_NODE, col / DOFS_PER_NODE);
        let slot = self.block_rows.get(bj)?.binary_search(&bi).ok()?;
        Some(self.block_value_index(slot, col) + row % DOFS_PER_NODE)
    }

    /// Value index of the first row of the block in `slot` of the column `col`.
    #[inline]
    fn block_value_index(&self, slot: usize, col: usize) -> usize {
        self.symbolic.col_ptr()[col] + slot * DOFS_PER_NODE
    }

    /// Adds the dense 6×6 block `block` (column-major) to block (node i, node j) if stored.
    pub fn add_block(&self, values: &mut [f64], i: usize, j: usize, block: &[f64; 36]) -> bool {
        let Ok(slot) = self.block_rows[j].binary_search(&i) else { return false };
        for b in 0..DOFS_PER_NODE {
            let start = self.block_value_index(slot, j * DOFS_PER_NODE + b);
            for a in 0..DOFS_PER_NODE {
                values[start + a] += block[b * DOFS_PER_NODE + a];
            }
        }
        true
    }

    /// Replaces row and column `dof` by the identity: used to eliminate a prescribed unknown
    /// while keeping the pattern (and so the symbolic factorisation) unchanged.
    pub fn constrain_dof(&self, values: &mut [f64], dof: usize) {
        let n = self.num_dofs();
        let node = dof / DOFS_PER_NODE;
        // Column `dof`.
        let range = self.symbolic.col_ptr()[dof]..self.symbolic.col_ptr()[dof + 1];
        for k in range {
            values[k] = if self.symbolic.row_idx()[k] == dof { 1.0 } else { 0.0 };
        }
        // Row `dof`: only the block columns whose block rows contain `node` hold it; the
        // pattern is structurally symmetric, so these are the block rows of column `node`.
        for &bj in &self.block_rows[node] {
            let slot = self.block_rows[bj].binary_search(&node).unwrap_or(0);
            for b in 0..DOFS_PER_NODE {
                let col = bj * DOFS_PER_NODE + b;
                if col == dof || col >= n {
                    continue;
                }
                values[self.block_value_index(slot, col) + dof % DOFS_PER_NODE] = 0.0;
            }
        }
    }
}

/// The output of one element evaluation, in its local DOF order (node by node, 6 per node).
#[derive(Clone, Debug)]
pub struct LocalContribution {
    /// Number of element nodes.
    pub num_nodes: usize,
    /// Strain energy, pN·µm.
    pub energy: f64,
    /// Internal force vector (pN, pN·µm), length 6n.
    pub residual: [f64; DOFS_PER_NODE * MAX_ELEMENT_NODES],
    /// Tangent (column-major, (6n)×(6n)), only filled when requested.
    pub tangent: Vec<f64>,
}

impl LocalContribution {
    /// A zeroed contribution with room for the largest element.
    pub fn new_empty() -> Self {
        Self::new()
    }

    fn new() -> Self {
        let m = DOFS_PER_NODE * MAX_ELEMENT_NODES;
        Self { num_nodes: 0, energy: 0.0, residual: [0.0; DOFS_PER_NODE * MAX_ELEMENT_NODES], tangent: vec![0.0; m * m] }
    }
}

/// Assembles element contributions into the global residual, tangent values and energy.
///
/// `eval(e, out, want_tangent)` evaluates element `e` (whose nodes are
/// `pattern.element_nodes(e)`) into `out`: it must set `out.num_nodes`, `out.energy`,
/// `out.residual` and, if `want_tangent`, `out.tangent` (column-major, leading dimension
/// 6·num_nodes). `residual` (length `pattern.num_dofs()`) and `tangent` (length `pattern.nnz()`)
/// are overwritten. Returns the total energy (pN·µm).
pub fn assemble<E, F>(pattern: &BlockPattern, eval: F, residual: &mut [f64], tangent: Option<&mut [f64]>) -> Result<f64, E>
where
    F: Fn(usize, &mut LocalContribution, bool) -> Result<(), E> + Sync,
    E: Send,
{
    assemble_with(pattern, || (), |_: &mut (), e, out, want| eval(e, out, want), residual, tangent)
}

/// [`assemble`] with a per-task scratch value made by `init` (element workspaces that should
/// not be allocated per element).
pub fn assemble_with<E, S, I, F>(
    pattern: &BlockPattern,
    init: I,
    eval: F,
    residual: &mut [f64],
    mut tangent: Option<&mut [f64]>,
) -> Result<f64, E>
where
    I: Fn() -> S + Sync + Send,
    F: Fn(&mut S, usize, &mut LocalContribution, bool) -> Result<(), E> + Sync,
    E: Send,
{
    residual.fill(0.0);
    if let Some(t) = tangent.as_deref_mut() {
        t.fill(0.0);
    }
    let want_tangent = tangent.is_some();
    let ne = pattern.num_elements();
    let mut buffers: Vec<LocalContribution> = (0..CHUNK.min(ne)).map(|_| LocalContribution::new()).collect();
    let mut energy = 0.0;
    for start in (0..ne).step_by(CHUNK) {
        let end = (start + CHUNK).min(ne);
        buffers[..end - start]
            .par_iter_mut()
            .enumerate()
            .try_for_each_init(&init, |scratch, (k, out)| eval(scratch, start + k, out, want_tangent))?;
        for (k, out) in buffers[..end - start].iter().enumerate() {
            scatter(pattern, start + k, out, residual, tangent.as_deref_mut());
            energy += out.energy;
        }
    }
    Ok(energy)
}

/// Adds one element's contribution to the global arrays.
fn scatter(pattern: &BlockPattern, e: usize, out: &LocalContribution, residual: &mut [f64], tangent: Option<&mut [f64]>) {
    let nodes = pattern.element_nodes(e);
    let n = nodes.len();
    debug_assert_eq!(out.num_nodes, n);
    for (a, &node) in nodes.iter().enumerate() {
        for d in 0..DOFS_PER_NODE {
            residual[node * DOFS_PER_NODE + d] += out.residual[a * DOFS_PER_NODE + d];
        }
    }
    let Some(values) = tangent else { return };
    let ld = n * DOFS_PER_NODE;
    let slots = &pattern.element_slots[e];
    for (bj, &nj) in nodes.iter().enumerate() {
        for bi in 0..n {
            let slot = slots[bj * n + bi] as usize;
            for b in 0..DOFS_PER_NODE {
                let start_v = pattern.block_value_index(slot, nj * DOFS_PER_NODE + b);
                let local = (bj * DOFS_PER_NODE + b) * ld + bi * DOFS_PER_NODE;
                for a in 0..DOFS_PER_NODE {
                    values[start_v + a] += out.tangent[local + a];
                }
            }
        }
    }
}

/// Errors of pattern construction.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum AssemblyError {
    /// An element refers to a node that does not exist.
    #[error("element {element} refers to node {node}, but there are only {num_nodes} nodes")]
    NodeOutOfRange { element: usize, node: usize, num_nodes: usize },
    /// An element with no nodes or more than the supported number.
    #[error("element {element} has {nodes} nodes; 1 to 3 are supported")]
    BadElement { element: usize, nodes: usize },
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dense(pattern: &BlockPattern, values: &[f64]) -> Vec<Vec<f64>> {
        let n = pattern.num_dofs();
        let mut m = vec![vec![0.0; n]; n];
        let s = pattern.symbolic();
        for j in 0..n {
            for k in s.col_ptr()[j]..s.col_ptr()[j + 1] {
                m[s.row_idx()[k]][j] += values[k];
            }
        }
        m
    }

    #[test]
    fn assembly_matches_dense_reference_and_is_thread_independent() {
        // A chain with a 3-node element and 2-node elements sharing nodes, scrambled numbering.
        let elements = vec![vec![3, 0], vec![0, 4, 1], vec![1, 2], vec![2, 3]];
        let pattern = BlockPattern::new(5, elements.clone()).unwrap();
        let local = |e: usize, out: &mut LocalContribution, _t: bool| -> Result<(), ()> {
            let n = elements[e].len();
            out.num_nodes = n;
            out.energy = e as f64;
            let m = 6 * n;
            for i in 0..m {
                out.residual[i] = (e * 100 + i) as f64 * 0.37;
                for j in 0..m {
                    out.tangent[j * m + i] = ((e + 1) * (i + 3) * (j + 7) % 17) as f64 - 8.0 + 1e-3 * e as f64;
                }
            }
            Ok(())
        };
        let mut r = vec![0.0; pattern.num_dofs()];
        let mut v = vec![0.0; pattern.nnz()];
        let energy = assemble(&pattern, local, &mut r, Some(&mut v)).unwrap();
        assert_eq!(energy, 6.0);
        // Dense reference by direct scatter.
        let n = pattern.num_dofs();
        let mut mref = vec![vec![0.0; n]; n];
        let mut rref = vec![0.0; n];
        for (e, nodes) in elements.iter().enumerate() {
            let mut out = LocalContribution::new();
            local(e, &mut out, true).unwrap();
            let m = 6 * nodes.len();
            for i in 0..m {
                let gi = nodes[i / 6] * 6 + i % 6;
                rref[gi] += out.residual[i];
                for j in 0..m {
                    let gj = nodes[j / 6] * 6 + j % 6;
                    mref[gi][gj] += out.tangent[j * m + i];
                }
            }
        }
        assert_eq!(r, rref);
        assert_eq!(dense(&pattern, &v), mref);
        for (i, row) in mref.iter().enumerate() {
            for (j, &x) in row.iter().enumerate() {
                if x != 0.0 {
                    assert_eq!(v[pattern.find(i, j).unwrap()], x);
                }
            }
        }
        // Same on one thread, bitwise.
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let (r1, v1) = pool.install(|| {
            let mut r1 = vec![0.0; n];
            let mut v1 = vec![0.0; pattern.nnz()];
            assemble(&pattern, local, &mut r1, Some(&mut v1)).unwrap();
            (r1, v1)
        });
        assert_eq!(r1, r);
        assert_eq!(v1, v);
    }

    #[test]
    fn constraining_a_dof_gives_identity_row_and_column() {
        let pattern = BlockPattern::new(3, vec![vec![0, 1], vec![1, 2]]).unwrap();
        let mut v: Vec<f64> = (0..pattern.nnz()).map(|k| 1.0 + k as f64).collect();
        pattern.constrain_dof(&mut v, 8);
        let m = dense(&pattern, &v);
        for k in 0..pattern.num_dofs() {
            let expect = if k == 8 { 1.0 } else { 0.0 };
            assert_eq!(m[8][k], expect, "row entry {k}");
            assert_eq!(m[k][8], expect, "column entry {k}");
        }
        assert!(m[7][9] != 0.0);
    }

    #[test]
    fn bad_node_is_an_error() {
        assert_eq!(
            BlockPattern::new(2, vec![vec![0, 2]]).unwrap_err(),
            AssemblyError::NodeOutOfRange { element: 0, node: 2, num_nodes: 2 }
        );
    }
}
