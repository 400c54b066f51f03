//! The RVE's fixed description (docs/MODEL.md §3): the periodic box, the fiber network
//! discretised into beam elements, the reference positions of every node, and the layout of the
//! unknowns — what does not change while the RVE is simulated, and what every effect may read.
//!
//! A reference box [0, L₁)×[0, L₂)×[0, L₃) holds the network nodes; each fiber runs from node
//! a to the periodic image of node b, and is discretised into beam elements whose interior
//! nodes are unknowns of their own. An element end that refers to a node across a periodic face
//! stores the integer image shift n ∈ Z³; under the macroscopic deformation gradient F the image
//! sits at x_b + F·(L∘n), with the same triad as node b ("stretch or shear the RVE as a whole",
//! for any multiaxial F at large strains: the fluctuation w = x − F·X is periodic).
//!
//! Unknowns, 6 per node (displacement µm, spatial spin rad), in this order: network nodes, fiber
//! interior nodes, then the *points* effects declare (cell centres, tethered particles: 3
//! translational unknowns each, stored as nodes whose rotational unknowns are held fixed so that
//! every block of the tangent stays 6×6).

use std::ops::Range;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::assembly::LocalContribution;
use crate::beam::{
    BeamElement, BeamError, BeamSection, ElementOutput, ElementPoint, Interpolation,
};
use crate::newton::ProblemError;
use crate::state::RveState;
use crate::structure::{beam_contribution, element_order};

/// Periodic network geometry: the box and the fibers between nodes (what a network file holds).
#[derive(Clone, Debug, PartialEq)]
pub struct RveGeometry {
    /// Box edge lengths L₁, L₂, L₃ (µm).
    pub box_lengths: Vector3<f64>,
    /// Network node positions in the reference box (µm).
    pub nodes: Vec<Vector3<f64>>,
    /// Fibers: node a, node b, image shift of b.
    pub fibers: Vec<(usize, usize, [i32; 3])>,
}

impl RveGeometry {
    /// The geometry of a network file (its box, nodes and fibers).
    pub fn from_network(network: &crate::network::Network) -> Self {
        Self {
            box_lengths: Vector3::from(network.box_size),
            nodes: network.nodes.iter().map(|x| Vector3::from(*x)).collect(),
            fibers: network.fibers.iter().map(|f| (f.a, f.b, f.shift)).collect(),
        }
    }
}

/// How the fibers are discretised: the accuracy knob of the beam mechanics.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Discretisation {
    /// Element type.
    pub interpolation: Interpolation,
    /// Elements per fiber (≥ 1).
    pub elements_per_fiber: usize,
}

impl Default for Discretisation {
    /// One quadratic element per fiber: exact for the clamped–clamped S-mode that dominates
    /// networks (see `docs/BENCHMARKS.md`, beam verification).
    fn default() -> Self {
        Self {
            interpolation: Interpolation::Quadratic,
            elements_per_fiber: 1,
        }
    }
}

/// Errors while building an RVE or imposing a deformation.
#[derive(Debug, thiserror::Error)]
pub enum RveError {
    /// A fiber refers to a node that does not exist.
    #[error("fiber {fiber} refers to node {node}, but there are {num_nodes} nodes")]
    NodeOutOfRange {
        /// Fiber index.
        fiber: usize,
        /// Offending node.
        node: usize,
        /// Number of nodes.
        num_nodes: usize,
    },
    /// A beam element could not be built.
    #[error("fiber {fiber}: {source}")]
    Element {
        /// Fiber index.
        fiber: usize,
        /// Cause.
        source: BeamError,
    },
    /// A bad parameter.
    #[error("{0}")]
    Invalid(String),
    /// The deformation gradient is not admissible.
    #[error("inadmissible deformation gradient: {0}")]
    BadDeformation(String),
    /// Pattern construction failed.
    #[error(transparent)]
    Assembly(#[from] crate::assembly::AssemblyError),
    /// An effect could not be set up on this RVE.
    #[error("effect {effect}: {message}")]
    Effect {
        /// The effect's scene name.
        effect: String,
        /// What went wrong.
        message: String,
    },
}

/// The image vector L∘n of an integer shift n in a box with edge lengths L (µm).
pub fn lattice_vector(box_lengths: &Vector3<f64>, shift: &[i32; 3]) -> Vector3<f64> {
    Vector3::new(
        shift[0] as f64 * box_lengths.x,
        shift[1] as f64 * box_lengths.y,
        shift[2] as f64 * box_lengths.z,
    )
}

/// The sum of two image shifts.
pub fn add_shifts(a: &[i32; 3], b: &[i32; 3]) -> [i32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// Polar decomposition F = R·U of a deformation gradient with det F > 0: R a rotation, U
/// symmetric positive definite (from the SVD F = W Σ Vᵀ: R = W Vᵀ, U = V Σ Vᵀ).
pub fn polar_decomposition(f: &Matrix3<f64>) -> (Matrix3<f64>, Matrix3<f64>) {
    let svd = f.svd(true, true);
    let (w, vt) = (
        svd.u.unwrap_or_else(Matrix3::identity),
        svd.v_t.unwrap_or_else(Matrix3::identity),
    );
    let r = w * vt;
    let u = vt.transpose() * Matrix3::from_diagonal(&svd.singular_values) * vt;
    (r, 0.5 * (u + u.transpose()))
}

/// Checks that F is a finite deformation gradient with det F > 0.
pub fn check_deformation_gradient(f: &Matrix3<f64>) -> Result<(), RveError> {
    if let Some((k, v)) = f.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(RveError::BadDeformation(format!(
            "entry F[{},{}] = {v} is not finite",
            k % 3 + 1,
            k / 3 + 1
        )));
    }
    let det = f.determinant();
    if !(det > 0.0) {
        return Err(RveError::BadDeformation(format!("det F = {det:.6e} ≤ 0")));
    }
    // Principal stretches far outside any tissue's range (F₁₃ = 1e160 has det F = 1) would send
    // the Newton solver on a hopeless, very long search: refuse them up front.
    // Every |F_ij| is at most the largest principal stretch: huge entries are refused before an
    // SVD that would overflow.
    if let Some((k, v)) = f.iter().enumerate().find(|(_, v)| v.abs() > MAX_STRETCH) {
        return Err(RveError::BadDeformation(format!(
            "entry F[{},{}] = {v:.3e}: a principal stretch above the accepted {MAX_STRETCH}",
            k % 3 + 1,
            k / 3 + 1
        )));
    }
    let stretches = f.singular_values();
    let (lo, hi) = (stretches.min(), stretches.max());
    if !(lo >= 1.0 / MAX_STRETCH && hi <= MAX_STRETCH) {
        return Err(RveError::BadDeformation(format!(
            "the principal stretches of F lie in [{lo:.3e}, {hi:.3e}]; accepted: [{}, {MAX_STRETCH}]",
            1.0 / MAX_STRETCH
        )));
    }
    Ok(())
}

/// Largest principal stretch of F (and the inverse of the smallest) a material point accepts.
pub const MAX_STRETCH: f64 = 100.0;

/// One beam element of the RVE: its nodes in the element's order and the image shift of each.
#[derive(Clone, Debug)]
pub struct RveElement {
    /// Node indices (element order).
    pub nodes: Vec<usize>,
    /// Image shift of each node, in box lengths.
    pub shifts: Vec<[i32; 3]>,
    /// Beam element with reference data.
    pub beam: BeamElement,
    /// The fiber it discretises.
    pub fiber: usize,
    /// Reference length (µm), for drag lumping.
    pub length: f64,
}

impl RveElement {
    /// Whether an end of the element lies across a periodic face (it then carries stress).
    pub fn has_image(&self) -> bool {
        self.shifts.iter().any(|s| *s != [0, 0, 0])
    }
}

/// The unknown points an effect declared: a range of node indices.
#[derive(Clone, Debug, PartialEq)]
pub struct EffectPoints {
    /// The effect's scene name.
    pub effect: String,
    /// Its nodes (after the fiber nodes).
    pub nodes: Range<usize>,
}

/// The RVE's fixed description (see the module documentation).
#[derive(Clone, Debug)]
pub struct RveModel {
    /// Box edge lengths (µm).
    pub box_lengths: Vector3<f64>,
    /// Cross-section of the fibers.
    pub section: BeamSection,
    /// Discretisation used.
    pub discretisation: Discretisation,
    /// Reference positions X of all nodes (µm; interior nodes and points may lie outside the box).
    pub reference_positions: Vec<Vector3<f64>>,
    /// Number of network nodes (they come first).
    pub num_network_nodes: usize,
    /// Number of fiber nodes, network and interior (the effects' points follow).
    pub num_fiber_nodes: usize,
    /// Beam elements.
    pub elements: Vec<RveElement>,
    /// The effects' unknown points, in effect order.
    pub points: Vec<EffectPoints>,
}

/// Beam nodes an RVE may have (network, fiber-interior and effect nodes): about 10 GB of
/// solver memory at [`BYTES_PER_BEAM_NODE`], far beyond the paper's 245 µm RVE (≈ 2.2·10⁵).
pub const MAX_BEAM_NODES: usize = 5_000_000;

/// Rough solver memory per beam node (bytes): 6 DOFs, the block-sparse tangent (≈ 3 neighbour
/// blocks of 36 entries), its factor with fill, residuals and states. Used to size a request
/// before allocating it.
pub const BYTES_PER_BEAM_NODE: f64 = 2000.0;

impl RveModel {
    /// Discretises a periodic geometry into beam elements.
    pub fn new(
        geometry: &RveGeometry,
        section: BeamSection,
        discretisation: Discretisation,
    ) -> Result<Self, RveError> {
        let l = geometry.box_lengths;
        if !(l.iter().all(|v| v.is_finite() && *v > 0.0)) {
            return Err(RveError::Invalid(format!(
                "box lengths must be finite and positive, got {l:?}"
            )));
        }
        if discretisation.elements_per_fiber == 0 {
            return Err(RveError::Invalid(
                "elements per fiber must be at least 1".into(),
            ));
        }
        let nn = geometry.nodes.len();
        if nn == 0 || geometry.fibers.is_empty() {
            return Err(RveError::Invalid(format!(
                "the network has {nn} nodes and {} fibers: an RVE needs at least one fiber",
                geometry.fibers.len()
            )));
        }
        let per = discretisation.interpolation.num_nodes() - 1;
        // Size the model before allocating it: a request far beyond any machine (e.g.
        // elements_per_fiber = 100000) is an error naming the parameter, not an abort.
        let interior = (discretisation.elements_per_fiber as f64 * per as f64 - 1.0).max(0.0);
        let beam_nodes = nn as f64 + geometry.fibers.len() as f64 * interior;
        if !(beam_nodes <= MAX_BEAM_NODES as f64) {
            return Err(RveError::Invalid(format!(
                "elements_per_fiber = {} gives {beam_nodes:.3e} beam nodes on {} fibers \
                 (≈ {:.0} GB for the solver); the limit is {MAX_BEAM_NODES} beam nodes",
                discretisation.elements_per_fiber,
                geometry.fibers.len(),
                beam_nodes * BYTES_PER_BEAM_NODE / 1e9
            )));
        }
        let mut reference_positions = geometry.nodes.clone();
        let sub = discretisation.elements_per_fiber * per;
        let mut elements =
            Vec::with_capacity(geometry.fibers.len() * discretisation.elements_per_fiber);
        let identity = UnitQuaternion::identity();
        for (fi, &(a, b, shift)) in geometry.fibers.iter().enumerate() {
            for &node in &[a, b] {
                if node >= nn {
                    return Err(RveError::NodeOutOfRange {
                        fiber: fi,
                        node,
                        num_nodes: nn,
                    });
                }
            }
            let xa = geometry.nodes[a];
            let xb = geometry.nodes[b] + lattice_vector(&l, &shift);
            // Nodes along the fiber with their shifts: a, interior (unshifted, positions
            // unwrapped from a), image of b.
            let mut along = Vec::with_capacity(sub + 1);
            along.push((a, [0, 0, 0]));
            for k in 1..sub {
                reference_positions.push(xa + (xb - xa) * (k as f64 / sub as f64));
                along.push((reference_positions.len() - 1, [0, 0, 0]));
            }
            along.push((b, shift));
            for e in 0..discretisation.elements_per_fiber {
                let chunk = &along[e * per..=(e + 1) * per];
                let ids: Vec<usize> = (0..chunk.len()).collect();
                let order = element_order(discretisation.interpolation, &ids);
                let nodes: Vec<usize> = order.iter().map(|&k| chunk[k].0).collect();
                let shifts: Vec<[i32; 3]> = order.iter().map(|&k| chunk[k].1).collect();
                let pos: Vec<Vector3<f64>> = order
                    .iter()
                    .map(|&k| {
                        let (node, s) = chunk[k];
                        reference_positions[node] + lattice_vector(&l, &s)
                    })
                    .collect();
                let tri = vec![identity; nodes.len()];
                let beam = BeamElement::new(discretisation.interpolation, &pos, &tri)
                    .map_err(|source| RveError::Element { fiber: fi, source })?;
                let length = (pos[0] - pos[pos.len() - 1])
                    .norm()
                    .max((pos[0] - pos[1]).norm());
                elements.push(RveElement {
                    nodes,
                    shifts,
                    beam,
                    fiber: fi,
                    length,
                });
            }
        }
        let num_fiber_nodes = reference_positions.len();
        Ok(Self {
            box_lengths: l,
            section,
            discretisation,
            reference_positions,
            num_network_nodes: nn,
            num_fiber_nodes,
            elements,
            points: Vec::new(),
        })
    }

    /// Appends the unknown points of effect `effect` at reference positions `positions` (µm);
    /// returns their node indices.
    pub fn add_points(&mut self, effect: &str, positions: &[Vector3<f64>]) -> Range<usize> {
        let start = self.reference_positions.len();
        self.reference_positions.extend_from_slice(positions);
        let nodes = start..self.reference_positions.len();
        self.points.push(EffectPoints {
            effect: effect.to_string(),
            nodes: nodes.clone(),
        });
        nodes
    }

    /// Reference volume V₀ = L₁L₂L₃ (µm³).
    pub fn volume(&self) -> f64 {
        self.box_lengths.x * self.box_lengths.y * self.box_lengths.z
    }

    /// Number of nodes: fiber nodes and effect points.
    pub fn num_nodes(&self) -> usize {
        self.reference_positions.len()
    }

    /// Number of unknowns (6 per node).
    pub fn num_dofs(&self) -> usize {
        6 * self.num_nodes()
    }

    /// Reference image vector L∘n (µm).
    pub fn lattice(&self, s: &[i32; 3]) -> Vector3<f64> {
        lattice_vector(&self.box_lengths, s)
    }

    /// Current offset F·(L∘n) of the image n (µm).
    pub fn image_offset(&self, f: &Matrix3<f64>, s: &[i32; 3]) -> Vector3<f64> {
        f * self.lattice(s)
    }

    /// Current position of node `node` seen through image `shift` (µm).
    pub fn position(&self, state: &RveState, node: usize, shift: &[i32; 3]) -> Vector3<f64> {
        state.nodes.positions[node] + self.image_offset(&state.f, shift)
    }

    /// Positions and triads of an element's nodes at `state` (images placed by F), seen through
    /// the extra image `extra` (use [0, 0, 0] for the element itself).
    pub fn gather(
        &self,
        el: &RveElement,
        state: &RveState,
        extra: &[i32; 3],
        x: &mut [Vector3<f64>; 3],
        r: &mut [UnitQuaternion<f64>; 3],
    ) {
        for (k, (&node, s)) in el.nodes.iter().zip(&el.shifts).enumerate() {
            x[k] = self.position(state, node, &add_shifts(s, extra));
            r[k] = state.nodes.triads[node];
        }
    }

    /// The material point at parent coordinate ξ of element `e` seen through image `extra`
    /// (position, triad and their dependence on the element's nodes, see
    /// [`BeamElement::point_at`]).
    pub fn element_point(
        &self,
        e: usize,
        xi: f64,
        state: &RveState,
        extra: &[i32; 3],
    ) -> ElementPoint {
        let el = &self.elements[e];
        let n = el.nodes.len();
        let mut x = [Vector3::zeros(); 3];
        let mut r = [UnitQuaternion::identity(); 3];
        self.gather(el, state, extra, &mut x, &mut r);
        el.beam.point_at(xi, &x[..n], &r[..n])
    }

    /// Centre (µm) of element `e` at `state` and a radius (µm) that bounds the distance of every
    /// material point of the element from it: 1.25·max |xᵢ − c| (Σ|Nᵢ(ξ)| ≤ 1.25 for the
    /// quadratic interpolation, 1 for the linear one). The spatial search indexes elements so.
    pub fn element_bounds(&self, e: usize, state: &RveState) -> (Vector3<f64>, f64) {
        let el = &self.elements[e];
        let n = el.nodes.len();
        let mut x = [Vector3::zeros(); 3];
        let mut r = [UnitQuaternion::identity(); 3];
        self.gather(el, state, &[0, 0, 0], &mut x, &mut r);
        let c = x[..n].iter().sum::<Vector3<f64>>() / n as f64;
        let rho = x[..n].iter().map(|xi| (xi - c).norm()).fold(0.0, f64::max);
        let factor = match self.discretisation.interpolation {
            Interpolation::Linear => 1.0,
            Interpolation::Quadratic => 1.25,
        };
        (c, factor * rho)
    }

    /// Evaluates beam element `e` at `state` into a local contribution.
    pub fn eval_element(
        &self,
        scratch: &mut ElementOutput,
        e: usize,
        state: &RveState,
        out: &mut LocalContribution,
        want: bool,
    ) -> Result<(), ProblemError> {
        let el = &self.elements[e];
        let n = el.nodes.len();
        let mut x = [Vector3::zeros(); 3];
        let mut r = [UnitQuaternion::identity(); 3];
        self.gather(el, state, &[0, 0, 0], &mut x, &mut r);
        if !beam_contribution(
            &el.beam,
            &self.section,
            &x[..n],
            &r[..n],
            scratch,
            out,
            want,
            false,
        ) {
            return Err(ProblemError(format!(
                "element {e} (fiber {}): non-finite energy",
                el.fiber
            )));
        }
        Ok(())
    }

    /// Fiber diameter implied by the section (from EA and EI: I/A = D²/16), µm.
    pub fn section_diameter(&self) -> f64 {
        4.0 * (self.section.ei2 / self.section.ea).sqrt()
    }

    /// FNV-1a over the topology, reference geometry, section and the effects' points (bit
    /// patterns): saved states and checkpoints carry it, so that a state is only ever restored
    /// into the RVE it was taken from.
    pub fn fingerprint(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |v: u64| {
            for b in v.to_le_bytes() {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        };
        eat(self.num_nodes() as u64);
        eat(self.elements.len() as u64);
        for x in &self.reference_positions {
            x.iter().for_each(|v| eat(v.to_bits()));
        }
        for el in &self.elements {
            el.nodes.iter().for_each(|&n| eat(n as u64));
            el.shifts.iter().flatten().for_each(|&s| eat(s as u64));
        }
        self.box_lengths.iter().for_each(|v| eat(v.to_bits()));
        [
            self.section.ea,
            self.section.ga2,
            self.section.gj,
            self.section.ei2,
        ]
        .iter()
        .for_each(|v| eat(v.to_bits()));
        for p in &self.points {
            p.effect.bytes().for_each(|b| eat(u64::from(b)));
            eat(p.nodes.start as u64);
            eat(p.nodes.end as u64);
        }
        h
    }
}

/// A random periodic network for tests and benchmarks (not the paper's generator, see
/// [`crate::network`]): `num_nodes` uniform random nodes in the box, each joined to its
/// `neighbours` nearest periodic neighbours (ties by index; duplicates merged), so every node
/// has valency ≥ `neighbours`. Neighbours from the periodic search: O(N).
pub fn random_geometry(
    num_nodes: usize,
    box_lengths: Vector3<f64>,
    neighbours: usize,
    seed: u64,
) -> RveGeometry {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let nodes: Vec<Vector3<f64>> = (0..num_nodes)
        .map(|_| {
            Vector3::new(
                rng.random::<f64>() * box_lengths.x,
                rng.random::<f64>() * box_lengths.y,
                rng.random::<f64>() * box_lengths.z,
            )
        })
        .collect();
    nearest_neighbour_geometry(nodes, box_lengths, neighbours)
}

/// A periodic network on given `nodes` (in the box `box_lengths`, µm): each node joined to its
/// `neighbours` nearest periodic neighbours (ties by index; duplicates merged). Used by
/// [`random_geometry`], and to rewire a generated network's nodes (benchmarks that separate
/// the cost of a network's connectivity from that of its node positions).
pub fn nearest_neighbour_geometry(
    nodes: Vec<Vector3<f64>>,
    box_lengths: Vector3<f64>,
    neighbours: usize,
) -> RveGeometry {
    let num_nodes = nodes.len();
    let spacing = (box_lengths.x * box_lengths.y * box_lengths.z / num_nodes.max(1) as f64).cbrt();
    let search = crate::search::PeriodicSearch::at_rest(box_lengths, 1.5 * spacing, &nodes);
    let max_reach = box_lengths.norm();
    let mut fibers = std::collections::BTreeSet::new();
    for (i, x) in nodes.iter().enumerate() {
        let mut r = 1.5 * spacing;
        let candidates = loop {
            // The nearest image of every other node within r (ties by shift order).
            let mut best: std::collections::BTreeMap<usize, (f64, [i32; 3])> =
                std::collections::BTreeMap::new();
            search.for_each_within(x, r, |n| {
                if n.index != i {
                    let e = best.entry(n.index).or_insert((f64::INFINITY, n.shift));
                    if n.distance < e.0 || (n.distance == e.0 && n.shift < e.1) {
                        *e = (n.distance, n.shift);
                    }
                }
            });
            if best.len() >= neighbours.min(num_nodes.saturating_sub(1)) || r >= max_reach {
                break best;
            }
            r *= 1.5;
        };
        let mut candidates: Vec<(f64, usize, [i32; 3])> = candidates
            .into_iter()
            .map(|(j, (d, s))| (d, j, s))
            .collect();
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for &(_, j, shift) in candidates.iter().take(neighbours) {
            let key = if i < j {
                (i, j, shift)
            } else {
                (j, i, [-shift[0], -shift[1], -shift[2]])
            };
            fibers.insert(key);
        }
    }
    RveGeometry {
        box_lengths,
        nodes,
        fibers: fibers.into_iter().collect(),
    }
}

/// A simple cubic lattice of `cells`³ nodes with spacing `spacing` (µm), fibers along the
/// three axes to the next node (periodic): the reference geometry of the lattice tests.
pub fn cubic_lattice(cells: usize, spacing: f64) -> RveGeometry {
    let n = cells;
    let l = spacing * n as f64;
    let id = |i: usize, j: usize, k: usize| (k * n + j) * n + i;
    let mut nodes = Vec::with_capacity(n * n * n);
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                nodes.push(Vector3::new(
                    (i as f64 + 0.5) * spacing,
                    (j as f64 + 0.5) * spacing,
                    (k as f64 + 0.5) * spacing,
                ));
            }
        }
    }
    let mut fibers = Vec::new();
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let a = id(i, j, k);
                let next = [(i + 1, j, k), (i, j + 1, k), (i, j, k + 1)];
                for (d, &(ii, jj, kk)) in next.iter().enumerate() {
                    let mut shift = [0i32; 3];
                    let idx = [ii, jj, kk];
                    let mut wrapped = idx;
                    if idx[d] == n {
                        wrapped[d] = 0;
                        shift[d] = 1;
                    }
                    fibers.push((a, id(wrapped[0], wrapped[1], wrapped[2]), shift));
                }
            }
        }
    }
    RveGeometry {
        box_lengths: Vector3::new(l, l, l),
        nodes,
        fibers,
    }
}
