//! Static condensation of weakly connected nodes before the sparse factorisation.
//!
//! In a fiber network discretised with 3-node beams, the middle node of each element couples
//! only to the element's two end nodes, which are coupled to each other already; more generally
//! every node of a fiber's interior (and every network node of valency ≤ 2) lies on a chain
//! between two nodes of higher degree. Such nodes are found on the node graph by *series
//! reduction*: a node whose current degree is at most 2 is eliminated and its (at most two)
//! neighbours become adjacent, until no such node is left. Each connected set C of eliminated
//! nodes then touches at most two kept nodes B (the neighbours the last of them had when it was
//! eliminated), so eliminating C adds at most one block pair to the kept pattern and
//!   S = K_KK − Σ_C K_KC K_CC⁻¹ K_CK
//! is the kept pattern plus those pairs. K_CC is a small dense block (one 6×6 block per middle
//! node), factorised by LU with partial pivoting of the exact (non-symmetric) values, so that
//! S is the exact Schur complement and solving K·x = b reduces to
//!   S·x_K = b_K − Σ K_KC K_CC⁻¹ b_C,   x_C = K_CC⁻¹ (b_C − K_CK x_K)
//! component by component. Nothing here depends on the thread count: components are
//! condensed in parallel into their own storage and summed into S in component order.

use nalgebra::{DMatrix, Dyn, LU};
use rayon::prelude::*;

use super::ordering::NodeGraph;
use super::{LinearSolverError, Pattern, SingularReason, NONE};

/// Largest number of nodes condensed together (a dense block of 6·this rows): longer chains
/// of valency-2 nodes are cut into several components.
const MAX_COMPONENT_NODES: usize = 16;

const NONE32: u32 = u32::MAX;

/// The condensed structure of one pattern: which nodes are eliminated, the pattern of the
/// Schur complement on the kept nodes and where every dense block lives.
#[derive(Debug)]
pub(crate) struct Reduction {
    bs: usize,
    /// Reduced node → full node.
    kept: Vec<usize>,
    /// Components (eliminated node sets).
    comps: Vec<Component>,
    /// Flat positions, see [`Component`].
    src: Vec<u32>,
    /// Pattern of the Schur complement S (DOF level, compressed columns).
    pub(crate) pattern: Pattern,
    /// For every entry of `pattern`, its position in the full value array (NONE: fill).
    kept_src: Vec<usize>,
    /// Numeric condensation of every component, from the last [`Reduction::condense`].
    numeric: Vec<Numeric>,
    /// (positive, negative, zero) eigenvalue counts of the symmetric parts of the condensed
    /// blocks, from the last [`Reduction::condense`] with inertia requested.
    pub(crate) inertia: Inertia,
}

/// One set of eliminated nodes C with its kept neighbours B.
#[derive(Debug)]
struct Component {
    nodes: Vec<usize>,
    boundary: Vec<usize>,
    /// Offset into `Reduction::src` of, in order and column-major: K_CC (c×c), K_CB (c×b),
    /// K_BC (b×c) as positions in the full values (NONE32: not stored), then the b×b positions
    /// of the update in S's values (c = 6·|C|, b = 6·|B|).
    offset: usize,
}

/// Counts of positive, negative and zero eigenvalues.
type Inertia = (usize, usize, usize);

#[derive(Debug)]
struct Numeric {
    lu: LU<f64, Dyn, Dyn>,
    /// K_CC⁻¹ K_CB.
    z: DMatrix<f64>,
    k_bc: DMatrix<f64>,
}

/// Series reduction of the node graph: the components to eliminate (each with its kept
/// neighbours), deterministic (nodes taken in index order).
fn select(graph: &NodeGraph) -> Vec<(Vec<usize>, Vec<usize>)> {
    let n = graph.n_nodes;
    let mut adj: Vec<Vec<usize>> = (0..n)
        .map(|v| graph.adjncy[graph.xadj[v]..graph.xadj[v + 1]].to_vec())
        .collect();
    let mut eliminated = vec![false; n];
    let mut blocked = vec![false; n];
    // union–find over eliminated nodes, with component sizes
    let mut parent: Vec<usize> = (0..n).collect();
    let mut size = vec![1usize; n];
    fn find(parent: &mut [usize], mut v: usize) -> usize {
        while parent[v] != v {
            parent[v] = parent[parent[v]];
            v = parent[v];
        }
        v
    }
    let mut queue: std::collections::BTreeSet<usize> =
        (0..n).filter(|&v| adj[v].len() <= 2).collect();
    while let Some(v) = queue.pop_first() {
        if eliminated[v] || blocked[v] || adj[v].len() > 2 {
            continue;
        }
        // the component v joins: v and the eliminated nodes next to it in the original graph
        let mut roots: Vec<usize> = graph.adjncy[graph.xadj[v]..graph.xadj[v + 1]]
            .iter()
            .filter(|&&u| eliminated[u])
            .map(|&u| find(&mut parent, u))
            .collect();
        roots.sort_unstable();
        roots.dedup();
        let merged: usize = 1 + roots.iter().map(|&r| size[r]).sum::<usize>();
        if merged > MAX_COMPONENT_NODES {
            blocked[v] = true;
            continue;
        }
        for r in roots {
            parent[r] = v;
        }
        size[v] = merged;
        eliminated[v] = true;
        let nb = std::mem::take(&mut adj[v]);
        for &u in &nb {
            adj[u].retain(|&w| w != v);
        }
        if let [a, b] = nb[..] {
            if !adj[a].contains(&b) {
                adj[a].push(b);
                adj[b].push(a);
            }
        }
        for &u in &nb {
            if adj[u].len() <= 2 && !eliminated[u] && !blocked[u] {
                queue.insert(u);
            }
        }
    }
    let mut members: std::collections::BTreeMap<usize, Vec<usize>> =
        std::collections::BTreeMap::new();
    for v in 0..n {
        if eliminated[v] {
            let r = find(&mut parent, v);
            members.entry(r).or_default().push(v);
        }
    }
    let mut comps: Vec<(Vec<usize>, Vec<usize>)> = members
        .into_values()
        .map(|nodes| {
            let mut boundary: Vec<usize> = nodes
                .iter()
                .flat_map(|&v| {
                    graph.adjncy[graph.xadj[v]..graph.xadj[v + 1]]
                        .iter()
                        .copied()
                })
                .filter(|&u| !eliminated[u])
                .collect();
            boundary.sort_unstable();
            boundary.dedup();
            (nodes, boundary)
        })
        .collect();
    comps.sort_by_key(|c| c.0[0]);
    comps
}

/// Position of entry (row, col) in a compressed-column pattern.
fn position(p: &Pattern, row: usize, col: usize) -> Option<usize> {
    let rows = &p.row_idx[p.col_ptr[col]..p.col_ptr[col + 1]];
    rows.binary_search(&row).ok().map(|k| p.col_ptr[col] + k)
}

fn dofs(nodes: &[usize], bs: usize) -> Vec<usize> {
    nodes
        .iter()
        .flat_map(|&v| (0..bs).map(move |d| v * bs + d))
        .collect()
}

impl Reduction {
    /// The condensation of `full` (blocks of `bs` DOFs), or `None` when no node can be
    /// eliminated, or when every node would be (a network that is one chain, such as a single
    /// fiber: nothing would be left to factorise, and such a system is small).
    pub(crate) fn new(full: &Pattern, bs: usize) -> Result<Option<Self>, LinearSolverError> {
        if full.row_idx.len() >= NONE32 as usize {
            return Ok(None);
        }
        let sym = faer::sparse::SymbolicSparseColMatRef::new_checked(
            full.n,
            full.n,
            &full.col_ptr,
            None,
            &full.row_idx,
        );
        let graph = NodeGraph::from_pattern(sym, bs);
        let selected = select(&graph);
        if selected.is_empty() {
            return Ok(None);
        }
        let n_nodes = graph.n_nodes;
        let mut is_elim = vec![false; n_nodes];
        for (nodes, _) in &selected {
            nodes.iter().for_each(|&v| is_elim[v] = true);
        }
        let kept: Vec<usize> = (0..n_nodes).filter(|&v| !is_elim[v]).collect();
        if kept.is_empty() {
            return Ok(None);
        }
        let mut reduced_of = vec![NONE; n_nodes];
        for (r, &v) in kept.iter().enumerate() {
            reduced_of[v] = r;
        }
        // Pattern of S: kept entries plus the boundary blocks of every component.
        let nr = kept.len() * bs;
        let mut cols: Vec<Vec<(usize, usize)>> = vec![Vec::new(); nr]; // (row, source)
        for (rj, &vj) in kept.iter().enumerate() {
            for d in 0..bs {
                let j = vj * bs + d;
                for k in full.col_ptr[j]..full.col_ptr[j + 1] {
                    let i = full.row_idx[k];
                    let ri = reduced_of[i / bs];
                    if ri != NONE {
                        cols[rj * bs + d].push((ri * bs + i % bs, k));
                    }
                }
            }
        }
        for (_, boundary) in &selected {
            for &p in boundary {
                for &q in boundary {
                    let (rp, rq) = (reduced_of[p], reduced_of[q]);
                    for c in 0..bs {
                        for r in 0..bs {
                            cols[rq * bs + c].push((rp * bs + r, NONE));
                        }
                    }
                }
            }
        }
        let mut col_ptr = Vec::with_capacity(nr + 1);
        let mut row_idx = Vec::new();
        let mut kept_src = Vec::new();
        col_ptr.push(0);
        for mut c in cols {
            // a kept entry wins over a fill entry at the same place
            c.sort_unstable_by_key(|&(r, s)| (r, s == NONE));
            c.dedup_by_key(|e| e.0);
            for (r, s) in c {
                row_idx.push(r);
                kept_src.push(s);
            }
            col_ptr.push(row_idx.len());
        }
        let pattern = Pattern {
            n: nr,
            col_ptr,
            row_idx,
        };
        let mut src = Vec::new();
        let mut comps = Vec::with_capacity(selected.len());
        let pos32 = |p: Option<usize>| p.map_or(NONE32, |k| k as u32);
        for (nodes, boundary) in selected {
            let offset = src.len();
            let cd = dofs(&nodes, bs);
            let bd = dofs(&boundary, bs);
            for &j in &cd {
                for &i in &cd {
                    src.push(pos32(position(full, i, j)));
                }
            }
            for &j in &bd {
                for &i in &cd {
                    src.push(pos32(position(full, i, j)));
                }
            }
            for &j in &cd {
                for &i in &bd {
                    src.push(pos32(position(full, i, j)));
                }
            }
            for &j in &bd {
                for &i in &bd {
                    let (ri, rj) = (
                        reduced_of[i / bs] * bs + i % bs,
                        reduced_of[j / bs] * bs + j % bs,
                    );
                    let k = position(&pattern, ri, rj).ok_or_else(|| LinearSolverError::Faer {
                        reason: "condensation: boundary block missing from the reduced pattern"
                            .into(),
                    })?;
                    src.push(k as u32);
                }
            }
            comps.push(Component {
                nodes,
                boundary,
                offset,
            });
        }
        Ok(Some(Reduction {
            bs,
            kept,
            comps,
            src,
            pattern,
            kept_src,
            numeric: Vec::new(),
            inertia: (0, 0, 0),
        }))
    }

    /// Number of eliminated nodes.
    pub(crate) fn eliminated_nodes(&self) -> usize {
        self.comps.iter().map(|c| c.nodes.len()).sum()
    }

    /// The full DOF of a DOF of the reduced system.
    pub(crate) fn full_dof(&self, reduced: usize) -> usize {
        self.kept[reduced / self.bs] * self.bs + reduced % self.bs
    }

    fn sizes(&self, c: &Component) -> (usize, usize) {
        (c.nodes.len() * self.bs, c.boundary.len() * self.bs)
    }

    /// Condenses the full values `a` into the values of S (`s`, in `self.pattern`), keeping each
    /// component's factors for the solves; with `inertia`, also counts the signs of the
    /// eigenvalues of the symmetric parts of the K_CC. A singular K_CC is an error naming its
    /// first DOF.
    pub(crate) fn condense(
        &mut self,
        a: &[f64],
        s: &mut [f64],
        inertia: bool,
        pivot_tolerance: f64,
    ) -> Result<(), LinearSolverError> {
        for (v, &k) in s.iter_mut().zip(&self.kept_src) {
            *v = if k == NONE { 0.0 } else { a[k] };
        }
        let get = |p: u32| if p == NONE32 { 0.0 } else { a[p as usize] };
        let this = &*self;
        let results: Vec<Result<(Numeric, Inertia), LinearSolverError>> = this
            .comps
            .par_iter()
            .map(|comp| {
                let (c, b) = this.sizes(comp);
                let src = &this.src[comp.offset..];
                let k_cc = DMatrix::from_iterator(c, c, src[..c * c].iter().map(|&p| get(p)));
                let k_cb =
                    DMatrix::from_iterator(c, b, src[c * c..c * c + c * b].iter().map(|&p| get(p)));
                let k_bc = DMatrix::from_iterator(
                    b,
                    c,
                    src[c * c + c * b..c * c + 2 * c * b]
                        .iter()
                        .map(|&p| get(p)),
                );
                let scale = k_cc.amax();
                let counts = if inertia {
                    symmetric_inertia(&k_cc)
                } else {
                    (0, 0, 0)
                };
                let lu = k_cc.lu();
                // U's diagonal against the block's scale: the condensed block must be regular;
                // the column of the smallest pivot names the dependent DOF.
                let u = lu.u();
                let (k_min, u_min) = (0..c)
                    .map(|k| (k, u[(k, k)].abs()))
                    .fold((0, f64::INFINITY), |b, x| if x.1 < b.1 { x } else { b });
                let singular = || {
                    let node = comp.nodes[k_min / this.bs];
                    LinearSolverError::Singular {
                        dof: node * this.bs + k_min % this.bs,
                        node,
                        local: k_min % this.bs,
                        reason: SingularReason::ZeroPivot {
                            relative_pivot: if scale > 0.0 { u_min / scale } else { 0.0 },
                        },
                    }
                };
                if !(scale > 0.0) || !(u_min > pivot_tolerance * scale) {
                    return Err(singular());
                }
                let z = lu.solve(&k_cb).ok_or_else(singular)?;
                if !z.iter().all(|v| v.is_finite()) {
                    return Err(singular());
                }
                Ok((Numeric { lu, z, k_bc }, counts))
            })
            .collect();
        self.numeric.clear();
        let mut counts = (0, 0, 0);
        for r in results {
            let (num, cnt) = r?;
            counts = (counts.0 + cnt.0, counts.1 + cnt.1, counts.2 + cnt.2);
            self.numeric.push(num);
        }
        self.inertia = counts;
        for (comp, num) in self.comps.iter().zip(&self.numeric) {
            let (c, b) = (comp.nodes.len() * self.bs, comp.boundary.len() * self.bs);
            let dst =
                &self.src[comp.offset + c * c + 2 * c * b..comp.offset + c * c + 2 * c * b + b * b];
            let update = &num.k_bc * &num.z;
            for (k, &p) in dst.iter().enumerate() {
                s[p as usize] -= update[k];
            }
        }
        Ok(())
    }

    /// Right-hand side `out` of the reduced system for the full right-hand side in `x`:
    /// b_K − Σ K_KC K_CC⁻¹ b_C; y_C = K_CC⁻¹ b_C replaces b_C in `x` for [`Self::expand`].
    pub(crate) fn reduce_rhs(&self, x: &mut [f64], out: &mut [f64]) {
        let bs = self.bs;
        for (r, &v) in self.kept.iter().enumerate() {
            out[r * bs..(r + 1) * bs].copy_from_slice(&x[v * bs..(v + 1) * bs]);
        }
        for (comp, num) in self.comps.iter().zip(&self.numeric) {
            let bc = nalgebra::DVector::from_iterator(
                comp.nodes.len() * bs,
                comp.nodes
                    .iter()
                    .flat_map(|&v| x[v * bs..(v + 1) * bs].iter().copied()),
            );
            let yc = num
                .lu
                .solve(&bc)
                .unwrap_or_else(|| nalgebra::DVector::zeros(bc.len()));
            for (k, &v) in comp.nodes.iter().enumerate() {
                x[v * bs..(v + 1) * bs].copy_from_slice(&yc.as_slice()[k * bs..(k + 1) * bs]);
            }
            let upd = &num.k_bc * yc;
            for (k, &u) in comp.boundary.iter().enumerate() {
                let r = self.reduced_index(u);
                for d in 0..bs {
                    out[r * bs + d] -= upd[k * bs + d];
                }
            }
        }
    }

    fn reduced_index(&self, node: usize) -> usize {
        // `kept` is sorted
        self.kept.binary_search(&node).unwrap_or(0)
    }

    /// The full solution into `x` from the reduced one `xk` and the y_C that
    /// [`Self::reduce_rhs`] left in `x`: x_K = xk, x_C = y_C − K_CC⁻¹ K_CK x_K.
    pub(crate) fn expand(&self, xk: &[f64], x: &mut [f64]) {
        let bs = self.bs;
        for (r, &v) in self.kept.iter().enumerate() {
            x[v * bs..(v + 1) * bs].copy_from_slice(&xk[r * bs..(r + 1) * bs]);
        }
        for (comp, num) in self.comps.iter().zip(&self.numeric) {
            let xb = nalgebra::DVector::from_iterator(
                comp.boundary.len() * bs,
                comp.boundary.iter().flat_map(|&u| {
                    let r = self.reduced_index(u);
                    xk[r * bs..(r + 1) * bs].iter().copied()
                }),
            );
            let corr = &num.z * xb;
            for (k, &v) in comp.nodes.iter().enumerate() {
                for d in 0..bs {
                    x[v * bs + d] -= corr[k * bs + d];
                }
            }
        }
    }
}

/// Signs of the eigenvalues of ½(A+Aᵀ): (positive, negative, zero); Cholesky first (the usual
/// positive definite case costs one small factorisation), eigenvalues otherwise.
fn symmetric_inertia(a: &DMatrix<f64>) -> Inertia {
    let s = (a + a.transpose()) * 0.5;
    let n = s.nrows();
    if s.clone().cholesky().is_some() {
        return (n, 0, 0);
    }
    let scale = s.amax();
    let eig = nalgebra::SymmetricEigen::new(s).eigenvalues;
    let tol = 1e-12 * scale;
    let neg = eig.iter().filter(|&&e| e < -tol).count();
    let zero = eig.iter().filter(|&&e| e.abs() <= tol).count();
    (n - neg - zero, neg, zero)
}
