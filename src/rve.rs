//! The periodic representative volume element (MODEL.md §3–4, paper §2.5 and Appendix A2).
//!
//! A reference box [0, L₁)×[0, L₂)×[0, L₃) holds the network nodes; each fiber runs from node
//! a to the periodic image of node b, and is discretised into beam elements whose interior
//! nodes are unknowns of their own. An element end that refers to a node across a periodic face
//! stores the integer image shift n ∈ Z³; under the macroscopic deformation gradient F the image
//! sits at x_b + F·(L∘n), with the same triad as node b. This is "stretch or shear the RVE as a
//! whole" for any multiaxial F at large strains: the fluctuation w = x − F·X is periodic.
//!
//! The unknowns are the nodal positions and triads at a given F. Everything beyond the fiber
//! network is an [effect](crate::effects) the RVE holds only when a scene enables it. Without a
//! dissipative effect the RVE is quasi-static: r_int(x; F) = 0, the three rigid translations
//! removed by holding the translation of node 0 (P does not depend on it). With the viscous
//! background ([`crate::effects::drag`], MODEL.md §4) it is overdamped:
//! C·(w − w_n)/Δt + r_int = 0, backward Euler, no node held.

use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};

use crate::assembly::{self, BlockPattern, LocalContribution, DOFS_PER_NODE};
use crate::beam::{BeamElement, BeamError, BeamSection, ElementOutput, Interpolation};
use crate::effects::Effect;
use crate::homogenize::{voigt9, TangentChain};
use crate::linear_solver::LinearSolver;
use crate::newton::{NonlinearProblem, ProblemError};
use crate::rotation;
use crate::structure::{beam_contribution, element_order, BeamState};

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
        Self { interpolation: Interpolation::Quadratic, elements_per_fiber: 1 }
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
    Assembly(#[from] assembly::AssemblyError),
}

/// The image vector L∘n of an integer shift n in a box with edge lengths L (µm).
pub fn lattice_vector(box_lengths: &Vector3<f64>, shift: &[i32; 3]) -> Vector3<f64> {
    Vector3::new(shift[0] as f64 * box_lengths.x, shift[1] as f64 * box_lengths.y, shift[2] as f64 * box_lengths.z)
}

/// Polar decomposition F = R·U of a deformation gradient with det F > 0: R a rotation, U
/// symmetric positive definite (from the SVD F = W Σ Vᵀ: R = W Vᵀ, U = V Σ Vᵀ).
pub fn polar_decomposition(f: &Matrix3<f64>) -> (Matrix3<f64>, Matrix3<f64>) {
    let svd = f.svd(true, true);
    let (w, vt) = (svd.u.unwrap_or_else(Matrix3::identity), svd.v_t.unwrap_or_else(Matrix3::identity));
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
    Ok(())
}

/// One element of the RVE: its nodes in the element's order and the image shift of each.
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
    pub(crate) fn has_image(&self) -> bool {
        self.shifts.iter().any(|s| *s != [0, 0, 0])
    }
}

/// The state of the RVE: nodal positions and triads, the deformation gradient they are in
/// equilibrium with, and the time.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RveState {
    /// Positions and triads of all nodes (network nodes first, then fiber-interior nodes).
    pub nodes: BeamState,
    /// Macroscopic deformation gradient F.
    pub f: Matrix3<f64>,
    /// Time (s).
    pub time: f64,
}

/// Start of the current step (the problem's memory between `begin_step` and the iterations).
#[derive(Clone, Debug, Default)]
pub(crate) struct StepStart {
    /// F at the end of the step.
    pub(crate) f: Matrix3<f64>,
    /// Step duration (s).
    pub(crate) dt: f64,
    /// An effect's failure at the start of the step, reported by the first evaluation.
    pub(crate) effect_error: Option<ProblemError>,
    /// Path parameter at the end of the step.
    pub(crate) lambda: f64,
}

/// A [`TangentChain`] carried through the steps of a path, with dF/dF_T of the path's start.
#[derive(Clone, Debug)]
pub(crate) struct PathChain {
    pub(crate) chain: TangentChain,
    /// Steps the chain went through.
    pub(crate) steps: usize,
    path_start_df: SMatrix<f64, 9, 9>,
}

/// The periodic RVE as a nonlinear problem: path parameter λ ∈ [0, 1] runs the deformation
/// gradient from `f_start` to `f_end` (set with [`Rve::set_path`]) and the time over
/// `duration`.
pub struct Rve {
    /// Box edge lengths (µm).
    pub box_lengths: Vector3<f64>,
    /// Cross-section of the fibers.
    pub section: BeamSection,
    /// Discretisation used.
    pub discretisation: Discretisation,
    /// The effects this RVE simulates (only those a scene enabled), in assembly order.
    pub effects: Vec<Box<dyn Effect>>,
    /// Reference positions X of all nodes (interior nodes may lie outside the box).
    pub reference_positions: Vec<Vector3<f64>>,
    /// Number of network nodes (they come first).
    pub num_network_nodes: usize,
    /// Elements.
    pub elements: Vec<RveElement>,
    pub(crate) pattern: BlockPattern,
    pub(crate) f_start: Matrix3<f64>,
    pub(crate) f_end: Matrix3<f64>,
    pub(crate) duration: f64,
    pub(crate) step: StepStart,
    /// A first iterate for the next single-step solve (mixed control re-solving the same time
    /// step with an updated F): used once, instead of the affine predictor from the step start.
    pub(crate) warm_start: Option<RveState>,
    /// When set, every converged step carries the tangent chain on (see [`Rve::begin_chain`]).
    pub(crate) chain: Option<PathChain>,
}

impl Rve {
    /// Builds the RVE from a periodic geometry.
    pub fn new(
        geometry: &RveGeometry,
        section: BeamSection,
        discretisation: Discretisation,
        effects: Vec<Box<dyn Effect>>,
    ) -> Result<Self, RveError> {
        let l = geometry.box_lengths;
        if !(l.iter().all(|v| v.is_finite() && *v > 0.0)) {
            return Err(RveError::Invalid(format!("box lengths must be finite and positive, got {l:?}")));
        }
        if discretisation.elements_per_fiber == 0 {
            return Err(RveError::Invalid("elements per fiber must be at least 1".into()));
        }
        let nn = geometry.nodes.len();
        let mut reference_positions = geometry.nodes.clone();
        let per = discretisation.interpolation.num_nodes() - 1;
        let sub = discretisation.elements_per_fiber * per;
        let mut elements = Vec::with_capacity(geometry.fibers.len() * discretisation.elements_per_fiber);
        let identity = UnitQuaternion::identity();
        for (fi, &(a, b, shift)) in geometry.fibers.iter().enumerate() {
            for &node in &[a, b] {
                if node >= nn {
                    return Err(RveError::NodeOutOfRange { fiber: fi, node, num_nodes: nn });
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
                let length = (pos[0] - pos[pos.len() - 1]).norm().max((pos[0] - pos[1]).norm());
                elements.push(RveElement { nodes, shifts, beam, fiber: fi, length });
            }
        }
        let pattern = BlockPattern::new(reference_positions.len(), elements.iter().map(|e| e.nodes.clone()).collect())?;
        Ok(Self {
            box_lengths: l,
            section,
            discretisation,
            effects,
            reference_positions,
            num_network_nodes: nn,
            elements,
            pattern,
            f_start: Matrix3::identity(),
            f_end: Matrix3::identity(),
            duration: 0.0,
            step: StepStart::default(),
            warm_start: None,
            chain: None,
        })
    }

    /// Reference volume V₀ = L₁L₂L₃ (µm³).
    pub fn volume(&self) -> f64 {
        self.box_lengths.x * self.box_lengths.y * self.box_lengths.z
    }

    /// Number of nodes (network and fiber-interior).
    pub fn num_nodes(&self) -> usize {
        self.reference_positions.len()
    }

    /// The stress-free reference state (F = I, t = 0).
    pub fn reference_state(&self) -> RveState {
        RveState {
            nodes: BeamState {
                positions: self.reference_positions.clone(),
                triads: vec![UnitQuaternion::identity(); self.num_nodes()],
            },
            f: Matrix3::identity(),
            time: 0.0,
        }
    }

    /// The tangent's sparsity pattern.
    pub fn block_pattern(&self) -> &BlockPattern {
        &self.pattern
    }

    /// Whether the RVE is quasi-static (no dissipative effect): then steps take no time and
    /// node 0's translation is held.
    pub fn is_quasi_static(&self) -> bool {
        !self.effects.iter().any(|e| e.is_dissipative())
    }

    /// The effect called `name`, if this RVE simulates it.
    pub fn effect(&self, name: &str) -> Option<&dyn Effect> {
        self.effects.iter().find(|e| e.name() == name).map(|e| e.as_ref())
    }

    /// F at the end of the current step (what the effects' `begin_step` sees as the target).
    pub fn step_f_end(&self) -> Matrix3<f64> {
        self.step.f
    }

    /// Sets the path of the next solve: F from `f_start` to `f_end` linearly in λ, over
    /// `duration` seconds (may be 0 when quasi-static).
    pub fn set_path(&mut self, f_start: Matrix3<f64>, f_end: Matrix3<f64>, duration: f64) -> Result<(), RveError> {
        check_deformation_gradient(&f_end)?;
        check_deformation_gradient(&f_start)?;
        if !self.is_quasi_static() && !(duration.is_finite() && duration > 0.0) {
            return Err(RveError::Invalid(format!("overdamped step needs a positive duration, got {duration}")));
        }
        if !(duration.is_finite() && duration >= 0.0) {
            return Err(RveError::Invalid(format!("step duration must be finite and ≥ 0, got {duration}")));
        }
        self.f_start = f_start;
        self.f_end = f_end;
        self.duration = duration;
        if let Some(c) = &mut self.chain {
            c.path_start_df = c.chain.df;
        }
        Ok(())
    }

    /// Starts a tangent chain at the current converged state: from here on every converged
    /// step updates dP/dF_T and du/dF_T, F_T being the `f_end` of the paths that follow (one
    /// or several, each starting where the last ended). Costs one tangent (a factorisation and
    /// nine solves) per step; `Rve::take_chain` ends it.
    pub(crate) fn begin_chain(&mut self) {
        self.chain = Some(PathChain { chain: TangentChain::start(self.pattern.num_dofs()), steps: 0, path_start_df: SMatrix::zeros() });
    }

    /// Ends the tangent chain and returns it (None if none was started).
    pub(crate) fn take_chain(&mut self) -> Option<PathChain> {
        self.chain.take()
    }

    /// dF(λ)/dF_T along the current path, where F(λ) = [`Self::f_at`] with the path's start
    /// depending on F_T through `start_df` and its end being F_T: exact at λ = 1 (the identity);
    /// inside a path (a cut step), central differences of the smooth polar interpolation
    /// (relative error ~1e-10).
    fn path_df(&self, lambda: f64, start_df: &SMatrix<f64, 9, 9>) -> SMatrix<f64, 9, 9> {
        if lambda == 1.0 {
            return SMatrix::identity();
        }
        let eps = 1e-5;
        let mut j = SMatrix::<f64, 9, 9>::zeros();
        for c in 0..9 {
            let d0 = Matrix3::from_fn(|i, k| start_df[(voigt9(i, k), c)]);
            let d1 = Matrix3::from_fn(|i, k| if voigt9(i, k) == c { 1.0 } else { 0.0 });
            let plus = path_f(&(self.f_start + d0 * eps), &(self.f_end + d1 * eps), lambda);
            let minus = path_f(&(self.f_start - d0 * eps), &(self.f_end - d1 * eps), lambda);
            let col = (plus - minus) / (2.0 * eps);
            for i in 0..3 {
                for k in 0..3 {
                    j[(voigt9(i, k), c)] = col[(i, k)];
                }
            }
        }
        j
    }

    /// F along the path: rotation interpolated along the geodesic, stretch linearly
    /// (F = R·U, polar decomposition), so det F > 0 all the way even for large rotations,
    /// where the straight line between F₀ and F₁ may pass through singular F.
    pub fn f_at(&self, lambda: f64) -> Matrix3<f64> {
        path_f(&self.f_start, &self.f_end, lambda)
    }

    fn image_offset(&self, f: &Matrix3<f64>, s: &[i32; 3]) -> Vector3<f64> {
        f * self.lattice(s)
    }

    /// Reference image vector L∘n (µm).
    pub(crate) fn lattice(&self, s: &[i32; 3]) -> Vector3<f64> {
        lattice_vector(&self.box_lengths, s)
    }

    /// Positions and triads of an element's nodes at `state` (images placed by F).
    pub(crate) fn gather(&self, el: &RveElement, state: &RveState, x: &mut [Vector3<f64>; 3], r: &mut [UnitQuaternion<f64>; 3]) {
        for (k, (&node, s)) in el.nodes.iter().zip(&el.shifts).enumerate() {
            x[k] = state.nodes.positions[node] + self.image_offset(&state.f, s);
            r[k] = state.nodes.triads[node];
        }
    }

    /// Evaluates one element into a local contribution.
    pub(crate) fn eval_element(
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
        self.gather(el, state, &mut x, &mut r);
        if !beam_contribution(&el.beam, &self.section, &x[..n], &r[..n], scratch, out, want, false) {
            return Err(ProblemError(format!("element {e} (fiber {}): non-finite energy", el.fiber)));
        }
        Ok(())
    }

    /// Internal forces (and tangent) of all elements; returns the strain energy (pN·µm).
    pub fn assemble_internal(
        &self,
        state: &RveState,
        residual: &mut [f64],
        tangent: Option<&mut [f64]>,
    ) -> Result<f64, ProblemError> {
        assembly::assemble_with(
            &self.pattern,
            ElementOutput::default,
            |scratch, e, out, want| self.eval_element(scratch, e, state, out, want),
            residual,
            tangent,
        )
    }

    /// Strain energy of the network (pN·µm).
    pub fn energy(&self, state: &RveState) -> Result<f64, ProblemError> {
        let mut r = vec![0.0; self.pattern.num_dofs()];
        self.assemble_internal(state, &mut r, None)
    }

    /// Homogenised first Piola–Kirchhoff stress P = (1/V₀) Σ_images f_img ⊗ (L∘n) (Pa), from
    /// the internal forces of the elements that reach across the periodic faces.
    pub fn stress(&self, state: &RveState) -> Result<Matrix3<f64>, ProblemError> {
        let mut p = Matrix3::zeros();
        let mut scratch = ElementOutput::default();
        let mut out = LocalContribution::new_empty();
        for (e, el) in self.elements.iter().enumerate() {
            if !el.has_image() {
                continue;
            }
            self.eval_element(&mut scratch, e, state, &mut out, false)?;
            for (k, s) in el.shifts.iter().enumerate() {
                if *s == [0, 0, 0] {
                    continue;
                }
                let f = Vector3::new(out.residual[6 * k], out.residual[6 * k + 1], out.residual[6 * k + 2]);
                p += f * self.lattice(s).transpose();
            }
        }
        Ok(p / self.volume())
    }

    /// Fiber diameter implied by the section (from EA and EI: I/A = D²/16).
    pub fn section_diameter(&self) -> f64 {
        4.0 * (self.section.ei2 / self.section.ea).sqrt()
    }
}

impl NonlinearProblem for Rve {
    type State = RveState;

    fn pattern(&self) -> &BlockPattern {
        &self.pattern
    }

    fn begin_step(&mut self, state: &mut RveState, lambda0: f64, lambda1: f64) {
        let f0 = self.f_at(lambda0);
        let f1 = self.f_at(lambda1);
        self.step.dt = (lambda1 - lambda0) * self.duration;
        self.step.f = f1;
        self.step.effect_error = None;
        self.step.lambda = lambda1;
        // Effects see the converged state of the last step (before the predictor), so what
        // they freeze does not depend on the new F and the step's tangent stays exact.
        let mut effects = std::mem::take(&mut self.effects);
        for e in effects.iter_mut() {
            if let Err(err) = e.begin_step(self, state, self.step.dt) {
                self.step.effect_error.get_or_insert(ProblemError(format!("{}: {}", e.name(), err.0)));
            }
        }
        self.effects = effects;
        if !self.is_quasi_static() {
            state.time += self.step.dt;
        }
        // Affine predictor: keep the fluctuation w = x − F·X (of the warm start if one is set
        // for this whole-path step, else of the step start).
        let warm = if lambda0 == 0.0 && lambda1 == 1.0 { self.warm_start.take() } else { None };
        match warm.filter(|w| w.nodes.positions.len() == state.nodes.positions.len()) {
            Some(w) => {
                let df = f1 - w.f;
                for ((x, xw), xr) in state.nodes.positions.iter_mut().zip(&w.nodes.positions).zip(&self.reference_positions) {
                    *x = xw + df * xr;
                }
                state.nodes.triads.clone_from(&w.nodes.triads);
            }
            None => {
                let df = f1 - f0;
                for (x, xr) in state.nodes.positions.iter_mut().zip(&self.reference_positions) {
                    *x += df * xr;
                }
            }
        }
        state.f = f1;
    }

    fn end_step(&mut self, state: &mut RveState, linear: &mut LinearSolver) -> Result<(), ProblemError> {
        // The chain first: it needs the effects' data of the step just converged.
        if let Some(mut c) = self.chain.take() {
            let df = self.path_df(self.step.lambda, &c.path_start_df);
            let result = self.chained_tangent(state, linear, &df, Some(&c.chain));
            match result {
                Ok(next) => {
                    c.chain = next;
                    c.steps += 1;
                    self.chain = Some(c);
                }
                Err(e) => {
                    self.chain = Some(c);
                    return Err(ProblemError(format!("tangent chain: {}", e.0)));
                }
            }
        }
        let mut effects = std::mem::take(&mut self.effects);
        let mut result = Ok(());
        for e in effects.iter_mut() {
            if let Err(err) = e.after_step(self, state) {
                result = Err(ProblemError(format!("{}: {}", e.name(), err.0)));
                break;
            }
        }
        self.effects = effects;
        result
    }

    fn evaluate(
        &mut self,
        state: &RveState,
        _lambda: f64,
        residual: &mut [f64],
        mut tangent: Option<&mut [f64]>,
    ) -> Result<f64, ProblemError> {
        if let Some(e) = &self.step.effect_error {
            return Err(e.clone());
        }
        let energy = self.assemble_internal(state, residual, tangent.as_deref_mut())?;
        for e in &self.effects {
            e.assemble(self, state, residual, tangent.as_deref_mut())?;
        }
        if self.is_quasi_static() {
            for d in 0..3 {
                residual[d] = 0.0;
                if let Some(t) = tangent.as_deref_mut() {
                    self.pattern.constrain_dof(t, d);
                }
            }
        }
        Ok(energy)
    }

    fn apply_increment(&self, state: &mut RveState, du: &[f64]) {
        for (node, d) in du.chunks_exact(DOFS_PER_NODE).enumerate() {
            state.nodes.positions[node] += Vector3::new(d[0], d[1], d[2]);
            state.nodes.triads[node] =
                rotation::rotate_spatial(&state.nodes.triads[node], &Vector3::new(d[3], d[4], d[5]));
        }
    }
}

/// F at λ on the path from `f0` to `f1`: rotation along the geodesic, stretch linearly (see
/// [`Rve::f_at`]).
fn path_f(f0: &Matrix3<f64>, f1: &Matrix3<f64>, lambda: f64) -> Matrix3<f64> {
    if lambda == 0.0 {
        return *f0;
    }
    if lambda == 1.0 {
        return *f1;
    }
    let (r0, u0) = polar_decomposition(f0);
    let (r1, u1) = polar_decomposition(f1);
    // Robust to R slightly off orthogonal (round-off of the SVD).
    let rel = UnitQuaternion::from_matrix(&(r1 * r0.transpose()));
    let r = rotation::exp_map(&(rotation::log_map(&rel) * lambda)).to_rotation_matrix().into_inner() * r0;
    r * (u0 * (1.0 - lambda) + u1 * lambda)
}

/// A random periodic network for tests and benchmarks (not the paper's generator, see
/// [`crate::network`]): `num_nodes` uniform random nodes in the box, each joined to its
/// `neighbours` nearest periodic neighbours (duplicates merged), so every node has valency ≥
/// `neighbours`. Neighbour search on a periodic cell grid: O(N).
pub fn random_geometry(num_nodes: usize, box_lengths: Vector3<f64>, neighbours: usize, seed: u64) -> RveGeometry {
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
    let spacing = (box_lengths.x * box_lengths.y * box_lengths.z / num_nodes.max(1) as f64).cbrt();
    let cells = box_lengths.map(|l| ((l / (1.5 * spacing)).floor() as usize).max(1));
    let cell_of = |x: &Vector3<f64>| -> [usize; 3] {
        let mut c = [0; 3];
        for d in 0..3 {
            c[d] = ((x[d] / box_lengths[d] * cells[d] as f64) as usize).min(cells[d] - 1);
        }
        c
    };
    let mut grid: Vec<Vec<usize>> = vec![Vec::new(); cells.x * cells.y * cells.z];
    let index = |c: [usize; 3]| (c[2] * cells.y + c[1]) * cells.x + c[0];
    for (i, x) in nodes.iter().enumerate() {
        grid[index(cell_of(x))].push(i);
    }
    let mut fibers = std::collections::BTreeSet::new();
    for (i, x) in nodes.iter().enumerate() {
        let c = cell_of(x);
        let mut candidates: Vec<(f64, usize, [i32; 3])> = Vec::new();
        let mut reach = 1i64;
        loop {
            candidates.clear();
            let mut seen = std::collections::HashSet::new();
            for dz in -reach..=reach {
                for dy in -reach..=reach {
                    for dx in -reach..=reach {
                        let d = [dx, dy, dz];
                        let mut cc = [0usize; 3];
                        for k in 0..3 {
                            cc[k] = (c[k] as i64 + d[k]).rem_euclid(cells[k] as i64) as usize;
                        }
                        if !seen.insert(cc) {
                            continue;
                        }
                        for &j in &grid[index(cc)] {
                            // Nearest periodic image of j from i.
                            let mut shift = [0i32; 3];
                            let mut v = nodes[j] - x;
                            for k in 0..3 {
                                let s = -(v[k] / box_lengths[k]).round();
                                shift[k] = s as i32;
                                v[k] += s * box_lengths[k];
                            }
                            if j != i {
                                candidates.push((v.norm(), j, shift));
                            }
                        }
                    }
                }
            }
            let enough = candidates.len() >= neighbours;
            let max_reach = cells.iter().map(|&n| (n as i64 + 1) / 2).max().unwrap_or(1);
            if enough || reach >= max_reach {
                break;
            }
            reach += 1;
        }
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for &(_, j, shift) in candidates.iter().take(neighbours) {
            let key = if i < j { (i, j, shift) } else { (j, i, [-shift[0], -shift[1], -shift[2]]) };
            fibers.insert(key);
        }
    }
    RveGeometry { box_lengths, nodes, fibers: fibers.into_iter().collect() }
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
                nodes.push(Vector3::new((i as f64 + 0.5) * spacing, (j as f64 + 0.5) * spacing, (k as f64 + 0.5) * spacing));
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
    RveGeometry { box_lengths: Vector3::new(l, l, l), nodes, fibers }
}
