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

use nalgebra::{DMatrix, Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::beam::{BeamElement, BeamSection, ElementOutput, ElementPoint, Interpolation};
use crate::effects::spring::{self, End};
use crate::effects::Assembly;
use crate::model::{add_shifts, RveModel};
use crate::newton::ProblemError;
use crate::state::RveState;

/// Step of the central differences of the spin Jacobians (rad).
const SPIN_STEP: f64 = 1e-5;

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
    fn beam(&self, l: &Linker) -> Result<BeamElement, ProblemError> {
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
                let beam = self.beam(l)?;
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
        let beam = self.beam(l)?;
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
        let m = 6 * nodes.len();
        // J: the hosts' nodal variations → the linker's end variations (12 × m).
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
