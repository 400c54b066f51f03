//! Axial elements between two material points — an effect's point (a cell centre, a particle) or
//! a point on a beam element seen through a periodic image — with an energy W(ℓ) of their
//! distance ℓ: the element assembly that the verification tether's springs and the cells'
//! stress fibers share.
//!
//! A material point of a beam element moves with the element's nodes through the shape
//! functions, x(ξ) = Σ Nᵢ(ξ)xᵢ (positions do not depend on the nodes' rotations), so with
//! d = x₂ − x₁, t = d/ℓ: ∂W/∂x₂ = W′t = −∂W/∂x₁, distributed to the nodes with weights ±Nᵢ, and the
//! consistent tangent is K_ab = wₐw_b·[W″ttᵀ + (W′/ℓ)(I − ttᵀ)]. Elements whose nodes are seen
//! through nonzero images count in the homogenised stress through [`Assembly::add_element`].

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::Assembly;
use crate::model::{add_shifts, RveModel};
use crate::newton::ProblemError;
use crate::state::RveState;

/// A node an end depends on: (node, image shift, weight).
pub type NodeWeight = (usize, [i32; 3], f64);

/// One end of an axial element at the current state: its position (µm) and the nodes it moves with.
#[derive(Clone, Debug, PartialEq)]
pub struct End {
    /// Position (µm).
    pub position: Vector3<f64>,
    /// Nodes, image shifts and weights: position = Σ wᵢ(xᵢ + F·(L∘nᵢ)).
    pub nodes: Vec<NodeWeight>,
}

impl End {
    /// An effect's point (node `node`, no image).
    pub fn point(state: &RveState, node: usize) -> Self {
        Self {
            position: state.nodes.positions[node],
            nodes: vec![(node, [0, 0, 0], 1.0)],
        }
    }

    /// The material point at ξ of beam element `element`, seen through image `shift`.
    pub fn on_element(
        model: &RveModel,
        state: &RveState,
        element: usize,
        xi: f64,
        shift: &[i32; 3],
    ) -> Self {
        let el = &model.elements[element];
        let n = el.nodes.len();
        let shape = el.beam.interpolation().shape_functions(xi);
        let mut x = [Vector3::zeros(); 3];
        let mut r = [UnitQuaternion::identity(); 3];
        model.gather(el, state, shift, &mut x, &mut r);
        let position = (0..n).map(|k| x[k] * shape[k]).sum();
        let nodes = (0..n)
            .map(|k| (el.nodes[k], add_shifts(&el.shifts[k], shift), shape[k]))
            .collect();
        Self { position, nodes }
    }
}

/// Node lists of an element between `a` and `b` (for the sparsity pattern).
pub fn coupled_nodes(a: &End, b: &End) -> Vec<usize> {
    a.nodes.iter().chain(&b.nodes).map(|n| n.0).collect()
}

/// Adds the axial element between `a` and `b` whose energy has slope `dw` = W′(ℓ) (pN) and
/// curvature `ddw` = W″(ℓ) (pN/µm) at the current length ℓ (µm), which the caller computed from
/// the same ends. A zero or non-finite length is an error.
pub fn add_axial(
    out: &mut Assembly,
    a: &End,
    b: &End,
    dw: f64,
    ddw: f64,
) -> Result<(), ProblemError> {
    let d = b.position - a.position;
    let len = d.norm();
    if !(len > 0.0 && len.is_finite()) {
        return Err(ProblemError(format!("axial element of length {len} µm")));
    }
    let t = d / len;
    let f = t * dw;
    let all: Vec<NodeWeight> = a
        .nodes
        .iter()
        .map(|&(n, s, w)| (n, s, -w))
        .chain(b.nodes.iter().copied())
        .collect();
    let m = 6 * all.len();
    let mut r = vec![0.0; m];
    for (k, &(_, _, w)) in all.iter().enumerate() {
        for i in 0..3 {
            r[6 * k + i] = w * f[i];
        }
    }
    let tangent = out.wants_tangent().then(|| {
        let ttt = t * t.transpose();
        let ks = ttt * ddw + (Matrix3::identity() - ttt) * (dw / len);
        let mut kk = vec![0.0; m * m];
        for (q, &(_, _, wq)) in all.iter().enumerate() {
            for (p, &(_, _, wp)) in all.iter().enumerate() {
                for j in 0..3 {
                    for i in 0..3 {
                        kk[(6 * q + j) * m + 6 * p + i] = wp * wq * ks[(i, j)];
                    }
                }
            }
        }
        kk
    });
    let nodes: Vec<usize> = all.iter().map(|n| n.0).collect();
    let shifts: Vec<[i32; 3]> = all.iter().map(|n| n.1).collect();
    out.add_element(&nodes, &shifts, &r, tangent.as_deref())
        .map_err(|e| ProblemError(e.to_string()))
}

/// Adds the change `g` (pN) of the force an axial element exerts on end `b` (−g on end `a`) at
/// fixed unknowns — from a change of an internal variable such as its rest length — to the
/// nodal residual `out` (the RVE's DOF layout), and its change of Σ r ⊗ (L∘n) over the ends'
/// image nodes to `stress` (pN·µm; see [`crate::effects::Effect::add_start_coupling`]).
pub fn add_force_change(
    model: &RveModel,
    a: &End,
    b: &End,
    g: &Vector3<f64>,
    out: &mut [f64],
    stress: &mut Matrix3<f64>,
) {
    let signed = a
        .nodes
        .iter()
        .map(|&(n, s, w)| (n, s, -w))
        .chain(b.nodes.iter().copied());
    for (node, shift, w) in signed {
        let f = g * w;
        for i in 0..3 {
            out[6 * node + i] += f[i];
        }
        if shift != [0, 0, 0] {
            *stress += f * model.lattice(&shift).transpose();
        }
    }
}

/// Distance ℓ between the ends (µm).
pub fn length(a: &End, b: &End) -> f64 {
    (b.position - a.position).norm()
}
