//! One crosslinker: its two binding spots, the image between them, the configuration it formed
//! in, and its element — a short Simo–Reissner beam rigidly joined to both spots, or a truss
//! pinned to them (docs/MODEL.md §5).
//!
//! Rigid joint. Each end of the linker is the material point at ξ of a fiber's beam element:
//! its position x(ξ) = Σ Nᵢ xᵢ and its triad Λ(ξ) from the element's own rotation interpolation
//! ([`crate::beam::BeamElement::point_at`]), which moves with the element's nodes as
//! δx = Σ Nᵢ δxᵢ, δθ = Σ Tᵢ(q) δθᵢ. The linker is a 2-node Crisfield–Jelenić element whose nodes
//! are these two points and whose node triads are Λₐ(ξₐ), Λ_b(ξ_b); its reference positions and
//! triads are those at formation, so it is stress free when it forms. With J the map of the
//! hosts' nodal variations to the linker's end variations, the nodal forces are Jᵀr and the
//! tangent is JᵀKJ + G, where G = ∂(Tᵢᵀ m)/∂θⱼ at fixed end moment m is the change of the spin
//! Jacobians. G is formed by central differences of Tᵢ (step 10⁻⁵ rad; relative error ~10⁻⁹,
//! docs/MODEL.md §5): the spin Jacobian is itself a first derivative in dual numbers, and its
//! derivative would need nested duals the beam code does not have.
//!
//! Pin joint (the truss option). An axial bar W = ½ EA (ℓ − L₀)²/L₀ between the two points,
//! L₀ the distance at formation (exact tangent, [`crate::effects::spring`]).
//!
//! The reference as a function of the state it formed in ([`ReferenceMap`]): d = x_b − x_a
//! moves with the hosts' nodes and, through the image shifts, with F, δd = Σ N_b(δx + δF·L∘n) −
//! Σ Nₐ(δx + δF·L∘n); the triads turn by δφ = Σ Tᵢ δθᵢ. How the forces at the current state
//! change with it: for the truss exactly, ∂W′/∂L₀ = −EAℓ/L₀², δL₀ = d·δd/L₀; for the beam by
//! central differences of its end forces over the reference (relative step 10⁻⁶; error ~10⁻⁹
//! against the exact directional derivatives of the unit test, docs/MODEL.md §5), as the
//! reference enters the beam through its construction, which has no dual numbers.

use nalgebra::{DMatrix, Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::beam::{BeamElement, BeamSection, ElementOutput, ElementPoint, Interpolation};
use crate::effects::spring::{self, End};
use crate::effects::Assembly;
use crate::model::{add_shifts, RveModel};
use crate::newton::ProblemError;
use crate::state::RveState;

/// Step of the central differences of the spin Jacobians (rad).
const SPIN_STEP: f64 = 1e-5;

/// Relative step of the central differences over a rigid linker's reference: the largest of
/// |δd|/|d|, |δφₐ|, |δφ_b| (rad) of the perturbation.
const REFERENCE_STEP: f64 = 1e-6;

/// The components of a linker's reference variation: δd (µm, 3), then δφₐ and δφ_b (rad, 3 each).
pub const REFERENCE_COMPONENTS: usize = 9;

/// A bound crosslinker (persistent state).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Linker {
    /// Keys of its two spots (fiber · 2³² + index), end a first (the smaller key).
    pub spots: [u64; 2],
    /// The beam elements holding them.
    pub elements: [u32; 2],
    /// Parent coordinates ξ of the spots on them.
    pub xi: [f64; 2],
    /// Image of end b's element seen from end a's, in box lengths.
    pub shift: [i32; 3],
    /// x_b − x_a at formation (µm): the truss's rest length is its norm.
    pub reference: [f64; 3],
    /// Triads Λₐ, Λ_b of the two spots at formation (unit quaternions w, i, j, k).
    pub triads: [[f64; 4]; 2],
}

/// Which element joins the two spots.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Joint {
    /// A Simo–Reissner beam rigidly joined to both spots (position and triad).
    Rigid,
    /// A truss pinned to both spots (position only).
    Pin,
}

/// An end of a linker: the spot as a material point of its element, with the element's nodes.
struct Host {
    point: ElementPoint,
    nodes: Vec<(usize, [i32; 3])>,
    x: [Vector3<f64>; 3],
    r: [UnitQuaternion<f64>; 3],
    element: usize,
    xi: f64,
}

fn host(model: &RveModel, state: &RveState, element: usize, xi: f64, shift: &[i32; 3]) -> Host {
    let el = &model.elements[element];
    let n = el.nodes.len();
    let mut x = [Vector3::zeros(); 3];
    let mut r = [UnitQuaternion::identity(); 3];
    model.gather(el, state, shift, &mut x, &mut r);
    let point = el.beam.point_at(xi, &x[..n], &r[..n]);
    let nodes = (0..n)
        .map(|k| (el.nodes[k], add_shifts(&el.shifts[k], shift)))
        .collect();
    Host {
        point,
        nodes,
        x,
        r,
        element,
        xi,
    }
}

/// J: the hosts' nodal variations → the linker's end variations (12 × 6·nodes), δx = Σ Nᵢ δxᵢ,
/// δθ = Σ Tᵢ δθᵢ per end.
fn jacobian(hosts: [&Host; 2]) -> DMatrix<f64> {
    let m = 6 * hosts.iter().map(|h| h.nodes.len()).sum::<usize>();
    let mut jac = DMatrix::<f64>::zeros(12, m);
    let mut col = 0;
    for (e, h) in hosts.iter().enumerate() {
        for k in 0..h.nodes.len() {
            let t = h.point.spin_jacobian[k];
            for i in 0..3 {
                jac[(6 * e + i, col + i)] = h.point.shape[k];
                for j in 0..3 {
                    jac[(6 * e + 3 + i, col + 3 + j)] = t[(i, j)];
                }
            }
            col += 6;
        }
    }
    jac
}

/// A host node of a linker's end as its reference sees it: node, image shift (end b's through
/// the linker's), shape function Nᵢ and spin Jacobian Tᵢ at the spot.
type ReferenceNode = (usize, [i32; 3], f64, Matrix3<f64>);

/// How a linker's reference depends on the state it formed in: the host nodes of each end.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceMap {
    ends: [Vec<ReferenceNode>; 2],
}

impl ReferenceMap {
    /// The reference variation (δd µm, δφₐ, δφ_b rad; [`REFERENCE_COMPONENTS`] values) for the
    /// nodal variation `du` (µm, rad as spatial spins; the RVE's DOF layout) and `df` of F.
    pub fn variation(&self, model: &RveModel, du: &[f64], df: &Matrix3<f64>) -> [f64; 9] {
        let mut v = [0.0; REFERENCE_COMPONENTS];
        for (e, (end, sign)) in self.ends.iter().zip([-1.0, 1.0]).enumerate() {
            for &(node, shift, n, t) in end {
                let dof = |off: usize| Vector3::from_fn(|i, _| du[6 * node + off + i]);
                let dx = (dof(0) + df * model.lattice(&shift)) * (sign * n);
                let dphi = t * dof(3);
                for i in 0..3 {
                    v[i] += dx[i];
                    v[3 + 3 * e + i] += dphi[i];
                }
            }
        }
        v
    }
}

/// The linker with its reference moved by `h`·`dref` (δd, δφₐ, δφ_b: d + hδd, exp(hδφ)·Λ).
fn moved_reference(l: &Linker, h: f64, dref: &[f64; 9]) -> Linker {
    let mut moved = l.clone();
    for i in 0..3 {
        moved.reference[i] += h * dref[i];
    }
    for e in 0..2 {
        let spin = Vector3::from_fn(|i, _| h * dref[3 + 3 * e + i]);
        moved.triads[e] = coeffs(&(UnitQuaternion::from_scaled_axis(spin) * quat(&l.triads[e])));
    }
    moved
}

/// The directional derivative of a rigid linker's 12 end forces (pN, pN·µm) at end positions
/// `x` and triads `r` along the reference variation `dref`, by central differences.
fn reference_derivative(
    section: &BeamSection,
    l: &Linker,
    x: &[Vector3<f64>; 2],
    r: &[UnitQuaternion<f64>; 2],
    dref: &[f64; 9],
) -> Result<[f64; 12], ProblemError> {
    let d = Vector3::from(l.reference);
    let size = |k: usize| Vector3::new(dref[k], dref[k + 1], dref[k + 2]).norm();
    let scale = (size(0) / d.norm()).max(size(3)).max(size(6));
    let mut out = [0.0; 12];
    if !(scale > 0.0) {
        return Ok(out);
    }
    let h = REFERENCE_STEP / scale;
    let mut eo = ElementOutput::new(12);
    for sign in [1.0, -1.0] {
        let beam = LinkerElement::beam(&moved_reference(l, sign * h, dref))?;
        beam.evaluate(section, x, r, &mut eo, false);
        for (o, v) in out.iter_mut().zip(eo.residual.iter()) {
            *o += sign * v / (2.0 * h);
        }
    }
    Ok(out)
}

/// The key of a linker's reference component `c` among the chain variables: its end a's spot
/// (a spot holds at most one linker) times 16 (more than the components) plus the component.
pub fn reference_key(l: &Linker, c: usize) -> u64 {
    l.spots[0].wrapping_mul(16).wrapping_add(c as u64)
}

fn quat(q: &[f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(Quaternion::new(q[0], q[1], q[2], q[3]))
}

fn coeffs(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// The linker elements of an effect: the model, the linkers' section and the joint.
pub struct LinkerElement<'a> {
    /// The RVE's description.
    pub model: &'a RveModel,
    /// Cross-section of the linkers.
    pub section: &'a BeamSection,
    /// Rigid or pin joints.
    pub joint: Joint,
}

impl LinkerElement<'_> {
    /// A stress-free linker between the spot at ξₐ of element `ea` and the one at ξ_b of element
    /// `eb` seen through image `shift`, at `state`.
    #[allow(clippy::too_many_arguments)]
    pub fn form(
        &self,
        state: &RveState,
        spots: [u64; 2],
        ea: usize,
        xa: f64,
        eb: usize,
        xb: f64,
        shift: [i32; 3],
    ) -> Linker {
        let a = self.model.element_point(ea, xa, state, &[0, 0, 0]);
        let b = self.model.element_point(eb, xb, state, &shift);
        let d = b.position - a.position;
        Linker {
            spots,
            elements: [ea as u32, eb as u32],
            xi: [xa, xb],
            shift,
            reference: [d.x, d.y, d.z],
            triads: [coeffs(&a.triad), coeffs(&b.triad)],
        }
    }

    fn hosts(&self, state: &RveState, l: &Linker) -> (Host, Host) {
        (
            host(
                self.model,
                state,
                l.elements[0] as usize,
                l.xi[0],
                &[0, 0, 0],
            ),
            host(self.model, state, l.elements[1] as usize, l.xi[1], &l.shift),
        )
    }

    /// The linker's own beam element (reference: its configuration at formation).
    fn beam(l: &Linker) -> Result<BeamElement, ProblemError> {
        BeamElement::new(
            Interpolation::Linear,
            &[Vector3::zeros(), Vector3::from(l.reference)],
            &[quat(&l.triads[0]), quat(&l.triads[1])],
        )
        .map_err(|e| ProblemError(format!("crosslinker {:?}: {e}", l.spots)))
    }

    fn rest_length(l: &Linker) -> f64 {
        Vector3::from(l.reference).norm()
    }

    fn ends(&self, state: &RveState, l: &Linker) -> (End, End) {
        (
            End::on_element(
                self.model,
                state,
                l.elements[0] as usize,
                l.xi[0],
                &[0, 0, 0],
            ),
            End::on_element(self.model, state, l.elements[1] as usize, l.xi[1], &l.shift),
        )
    }

    /// The current length of the linker (µm).
    pub fn length(&self, state: &RveState, l: &Linker) -> f64 {
        let (a, b) = self.ends(state, l);
        spring::length(&a, &b)
    }

    /// The end positions of the linker (µm; end b through its image).
    pub fn positions(&self, state: &RveState, l: &Linker) -> (Vector3<f64>, Vector3<f64>) {
        let (a, b) = self.ends(state, l);
        (a.position, b.position)
    }

    /// The linker's axial force at `state` (pN; tension positive): N₁ of the beam, or
    /// EA(ℓ − L₀)/L₀ of the truss.
    pub fn tension(&self, state: &RveState, l: &Linker) -> Result<f64, ProblemError> {
        match self.joint {
            Joint::Pin => {
                let l0 = Self::rest_length(l);
                Ok(self.section.ea * (self.length(state, l) - l0) / l0)
            }
            Joint::Rigid => {
                let beam = Self::beam(l)?;
                let (a, b) = self.hosts(state, l);
                let x = [a.point.position, b.point.position];
                let r = [a.point.triad, b.point.triad];
                Ok(beam.stress_resultants(self.section, &x, &r)[0].0.x)
            }
        }
    }

    /// Adds the linker's forces and, when wanted, its tangent to `out`; returns its energy (pN·µm).
    pub fn assemble(
        &self,
        state: &RveState,
        l: &Linker,
        out: &mut Assembly,
    ) -> Result<f64, ProblemError> {
        match self.joint {
            Joint::Pin => {
                let (a, b) = self.ends(state, l);
                let l0 = Self::rest_length(l);
                let len = spring::length(&a, &b);
                let k = self.section.ea / l0;
                spring::add_axial(out, &a, &b, k * (len - l0), k)?;
                Ok(0.5 * k * (len - l0).powi(2))
            }
            Joint::Rigid => self.assemble_rigid(state, l, out),
        }
    }

    fn assemble_rigid(
        &self,
        state: &RveState,
        l: &Linker,
        out: &mut Assembly,
    ) -> Result<f64, ProblemError> {
        let beam = Self::beam(l)?;
        let (a, b) = self.hosts(state, l);
        let x = [a.point.position, b.point.position];
        let r = [a.point.triad, b.point.triad];
        let want = out.wants_tangent();
        let mut eo = ElementOutput::new(12);
        let energy = beam.evaluate(self.section, &x, &r, &mut eo, want);
        if !energy.is_finite() {
            return Err(ProblemError(format!(
                "crosslinker {:?}: non-finite energy",
                l.spots
            )));
        }
        let hosts = [&a, &b];
        let nodes: Vec<(usize, [i32; 3])> = a.nodes.iter().chain(&b.nodes).copied().collect();
        let jac = jacobian(hosts);
        let rl = nalgebra::DVector::from_column_slice(&eo.residual.as_slice()[..12]);
        let residual = jac.transpose() * &rl;
        let tangent = if want {
            let kl = DMatrix::from_column_slice(12, 12, &eo.tangent.as_slice()[..144]);
            let mut kh = jac.transpose() * kl * &jac;
            // G: the change of the spin Jacobians at fixed end moments.
            let mut offset = 0;
            for (e, h) in hosts.iter().enumerate() {
                let moment = Vector3::new(rl[6 * e + 3], rl[6 * e + 4], rl[6 * e + 5]);
                let g = self.spin_geometric(h, &moment);
                let nh = h.nodes.len();
                for p in 0..nh {
                    for q in 0..nh {
                        let block = g[p * nh + q];
                        for i in 0..3 {
                            for j in 0..3 {
                                kh[(offset + 6 * p + 3 + i, offset + 6 * q + 3 + j)] +=
                                    block[(i, j)];
                            }
                        }
                    }
                }
                offset += 6 * nh;
            }
            Some(kh)
        } else {
            None
        };
        let ids: Vec<usize> = nodes.iter().map(|n| n.0).collect();
        let shifts: Vec<[i32; 3]> = nodes.iter().map(|n| n.1).collect();
        out.add_element(
            &ids,
            &shifts,
            residual.as_slice(),
            tangent.as_ref().map(|k| k.as_slice()),
        )
        .map_err(|e| ProblemError(format!("crosslinker {:?}: {e}", l.spots)))?;
        Ok(energy)
    }

    /// Blocks G_pq = ∂(T_pᵀ m)/∂θ_q (p, q nodes of the host element, row-major p·n + q) by
    /// central differences of the spin Jacobians under nodal spins exp(±h eⱼ)·R_q.
    fn spin_geometric(&self, h: &Host, moment: &Vector3<f64>) -> Vec<Matrix3<f64>> {
        let el = &self.model.elements[h.element];
        let n = h.nodes.len();
        let mut g = vec![Matrix3::zeros(); n * n];
        for q in 0..n {
            for j in 0..3 {
                let mut axis = Vector3::zeros();
                axis[j] = SPIN_STEP;
                let mut plus = h.r;
                plus[q] = UnitQuaternion::from_scaled_axis(axis) * h.r[q];
                let mut minus = h.r;
                minus[q] = UnitQuaternion::from_scaled_axis(-axis) * h.r[q];
                let tp = el.beam.point_at(h.xi, &h.x[..n], &plus[..n]).spin_jacobian;
                let tm = el.beam.point_at(h.xi, &h.x[..n], &minus[..n]).spin_jacobian;
                for p in 0..n {
                    let d = (tp[p] - tm[p]).transpose() * moment / (2.0 * SPIN_STEP);
                    for i in 0..3 {
                        g[p * n + q][(i, j)] = d[i];
                    }
                }
            }
        }
        g
    }

    /// How the reference of linker `l` depends on `state` (the state it forms in).
    pub fn reference_map(&self, state: &RveState, l: &Linker) -> ReferenceMap {
        let (a, b) = self.hosts(state, l);
        let end = |h: &Host| {
            h.nodes
                .iter()
                .enumerate()
                .map(|(k, &(node, shift))| {
                    (node, shift, h.point.shape[k], h.point.spin_jacobian[k])
                })
                .collect()
        };
        ReferenceMap {
            ends: [end(&a), end(&b)],
        }
    }

    /// Adds the change of linker `l`'s nodal forces at `state` (at fixed unknowns) for the
    /// reference variation `dref` (see [`ReferenceMap::variation`]) to `out`, and its change of
    /// Σ r ⊗ (L∘n) over the image nodes to `stress` (pN·µm).
    pub fn add_reference_change(
        &self,
        state: &RveState,
        l: &Linker,
        dref: &[f64; 9],
        out: &mut [f64],
        stress: &mut Matrix3<f64>,
    ) -> Result<(), ProblemError> {
        match self.joint {
            Joint::Pin => {
                // W′ = EA(ℓ − L₀)/L₀: ∂W′/∂L₀ = −EAℓ/L₀², δL₀ = d·δd/L₀.
                let (a, b) = self.ends(state, l);
                let d = Vector3::from(l.reference);
                let l0 = d.norm();
                let dl0 = d.dot(&Vector3::new(dref[0], dref[1], dref[2])) / l0;
                let len = spring::length(&a, &b);
                if !(len > 0.0) {
                    return Err(ProblemError(format!(
                        "crosslinker {:?}: length {len} µm",
                        l.spots
                    )));
                }
                let t = (b.position - a.position) / len;
                let g = t * (-self.section.ea * len / (l0 * l0) * dl0);
                spring::add_force_change(self.model, &a, &b, &g, out, stress);
            }
            Joint::Rigid => {
                let (a, b) = self.hosts(state, l);
                let x = [a.point.position, b.point.position];
                let r = [a.point.triad, b.point.triad];
                let de = reference_derivative(self.section, l, &x, &r, dref)?;
                let nodal = jacobian([&a, &b]).transpose() * nalgebra::DVector::from_row_slice(&de);
                for (k, (node, shift)) in a.nodes.iter().chain(&b.nodes).enumerate() {
                    for c in 0..6 {
                        out[6 * node + c] += nodal[6 * k + c];
                    }
                    if *shift != [0, 0, 0] {
                        let f = Vector3::new(nodal[6 * k], nodal[6 * k + 1], nodal[6 * k + 2]);
                        *stress += f * self.model.lattice(shift).transpose();
                    }
                }
            }
        }
        Ok(())
    }

    /// Checks a decoded linker against the model (a message naming what is wrong).
    pub fn check(&self, l: &Linker) -> Result<(), String> {
        let ne = self.model.elements.len();
        if l.elements.iter().any(|&e| e as usize >= ne) {
            return Err(format!("elements {:?} of {ne}", l.elements));
        }
        if l.xi.iter().any(|x| !(x.abs() <= 1.0)) || l.shift.iter().any(|s| s.abs() > 1 << 20) {
            return Err(format!("ξ = {:?}, shift {:?}", l.xi, l.shift));
        }
        let len = Self::rest_length(l);
        if !(len > 0.0 && len.is_finite()) {
            return Err(format!("rest length {len} µm"));
        }
        for q in &l.triads {
            let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
            if !((norm - 1.0).abs() < 1e-6) {
                return Err(format!("triad {q:?} is not a unit quaternion"));
            }
        }
        if l.spots[0] >= l.spots[1] {
            return Err(format!("spots {:?} not in increasing order", l.spots));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The central differences over a rigid linker's reference against its exact directional
    /// derivative, from three identities of the element: a spin δφ of a reference triad Λ₀ᵢ acts
    /// as the current spin −RᵢΛ₀ᵢᵀδφ of that end (its element triad is Rᵢ Λ₀ᵢᵀ Oᵢ); turning d
    /// turns the element's reference frame by ω = e₁ × δd/L, which acts as the spins RᵢΛ₀ᵢᵀω of
    /// both ends (the spin about e₁ changes nothing for a circular section); and the end forces
    /// are affine in 1/L (one Gauss point, W = L·w(a/L − Γ₀, k/L)), so ∂r/∂L = −2(r(L) − r(2L))/L.
    #[test]
    fn reference_differences_match_the_exact_derivative_of_the_end_forces() {
        let section = BeamSection::collagen();
        let rot = |v: [f64; 3]| UnitQuaternion::from_scaled_axis(Vector3::from(v));
        let (qa, qb) = (rot([0.3, -0.5, 0.2]), rot([-0.1, 0.4, 0.7]));
        let d = Vector3::new(0.42, 0.17, -0.21);
        let l = Linker {
            spots: [1, 2],
            elements: [0, 1],
            xi: [0.0, 0.0],
            shift: [0, 0, 0],
            reference: [d.x, d.y, d.z],
            triads: [coeffs(&qa), coeffs(&qb)],
        };
        // A strained current configuration: stretched, sheared, both ends turned.
        let x = [
            Vector3::new(0.1, -0.2, 0.05),
            Vector3::new(0.55, 0.0, -0.12),
        ];
        let r = [rot([0.05, 0.02, -0.04]) * qa, rot([-0.03, 0.06, 0.01]) * qb];
        let beam = LinkerElement::beam(&l).unwrap();
        let mut eo = ElementOutput::new(12);
        beam.evaluate(&section, &x, &r, &mut eo, true);
        let k = eo.tangent.clone();
        let residual = |reference: Vector3<f64>| {
            let mut m = l.clone();
            m.reference = [reference.x, reference.y, reference.z];
            let mut o = ElementOutput::new(12);
            LinkerElement::beam(&m)
                .unwrap()
                .evaluate(&section, &x, &r, &mut o, false);
            o.residual
        };
        let dref = [0.03, -0.05, 0.02, 0.4, -0.3, 0.2, -0.1, 0.5, 0.3];
        let (dd, dphi) = (
            Vector3::new(dref[0], dref[1], dref[2]),
            [
                Vector3::new(dref[3], dref[4], dref[5]),
                Vector3::new(dref[6], dref[7], dref[8]),
            ],
        );
        let len = d.norm();
        let e1 = d / len;
        let omega = e1.cross(&dd) / len;
        let mut spins = nalgebra::DVector::<f64>::zeros(12);
        for (i, q0) in [qa, qb].iter().enumerate() {
            let turn = (r[i] * q0.inverse()).to_rotation_matrix();
            let s = turn * (omega - dphi[i]);
            for c in 0..3 {
                spins[6 * i + 3 + c] = s[c];
            }
        }
        let exact = &k * spins - (residual(d) - residual(2.0 * d)) * (2.0 / len * e1.dot(&dd));
        let fd = reference_derivative(&section, &l, &x, &r, &dref).unwrap();
        let err = (nalgebra::DVector::from_row_slice(&fd) - &exact).amax() / exact.amax();
        assert!(exact.amax() > 0.0 && err < 1e-7, "relative error {err:.3e}");
    }
}
