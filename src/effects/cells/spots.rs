//! Integrin binding spots (paper §2.4): every d = 0.05 µm of fiber arc length. At paper scale the
//! fibers hold ~10⁷ of them, so they are never stored: the spots a cell can reach are enumerated
//! from the beam elements the periodic search finds near its shell, at the current configuration.
//!
//! A spot is identified by its fiber and its index k along it (arc length s = k·d from the fiber's
//! first node, 0 ≤ s < L): key = fiber · 2³² + k. On the element covering [s₀, s₀ + Lₑ) of the fiber
//! (reference arc lengths; the reference elements are straight) it sits at ξ = 2(s − s₀)/Lₑ − 1.

use nalgebra::{UnitQuaternion, Vector3};

use crate::effects::ElementSearch;
use crate::model::{add_shifts, RveModel};
use crate::state::RveState;

/// Where each beam element lies along its fiber.
#[derive(Clone, Debug, PartialEq)]
pub struct ElementSpan {
    /// The fiber.
    pub fiber: u32,
    /// Arc length of the element's first end along the fiber (µm, reference).
    pub start: f64,
    /// Reference length of the element (µm).
    pub length: f64,
}

impl ElementSpan {
    /// The spots every `spacing` (µm) of fiber arc length on this element: (index k along the
    /// fiber, ξ on the element) for start ≤ k·spacing < start + length.
    pub fn spots(&self, spacing: f64) -> impl Iterator<Item = (u64, f64)> + '_ {
        let k0 = (self.start / spacing - 1e-9).ceil().max(0.0) as u64;
        let k1 = ((self.start + self.length) / spacing - 1e-9).ceil() as u64;
        (k0..k1).map(move |k| {
            let s = k as f64 * spacing;
            let xi = (2.0 * (s - self.start) / self.length - 1.0).clamp(-1.0, 1.0);
            (k, xi)
        })
    }

    /// The key of spot `k` of this element's fiber: fiber · 2³² + k.
    pub fn key(&self, k: u64) -> u64 {
        (u64::from(self.fiber) << 32) | k
    }
}

/// The spans of all elements of `model` (elements of a fiber are consecutive, in fiber order).
pub fn element_spans(model: &RveModel) -> Vec<ElementSpan> {
    let mut out = Vec::with_capacity(model.elements.len());
    let mut start = 0.0;
    let mut previous = usize::MAX;
    for el in &model.elements {
        if el.fiber != previous {
            start = 0.0;
            previous = el.fiber;
        }
        out.push(ElementSpan {
            fiber: el.fiber as u32,
            start,
            length: el.length,
        });
        start += el.length;
    }
    out
}

/// A spot a cell can bind: its key, element, ξ, the element's image seen from the cell, and its
/// distance from the cell centre (µm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spot {
    /// Key (fiber · 2³² + index).
    pub key: u64,
    /// Element.
    pub element: u32,
    /// Parent coordinate on the element.
    pub xi: f64,
    /// Image of the element seen from the cell.
    pub shift: [i32; 3],
    /// Distance from the cell centre (µm).
    pub distance: f64,
}

/// Visits every spot whose distance from `centre` lies in [inner, outer] (µm), over the elements
/// the search finds (each element image once); returns how many spots were tested.
#[allow(clippy::too_many_arguments)]
pub fn for_each_in_shell(
    model: &RveModel,
    state: &RveState,
    spans: &[ElementSpan],
    search: &ElementSearch,
    spacing: f64,
    centre: &Vector3<f64>,
    inner: f64,
    outer: f64,
    mut visit: impl FnMut(Spot),
) -> u64 {
    let mut tested = 0u64;
    let mut candidates: Vec<(usize, [i32; 3])> = Vec::new();
    search
        .search
        .for_each_within(centre, outer + search.max_radius, |n| {
            let r = search.radii[n.index];
            if n.distance <= outer + r && n.distance + r >= inner {
                candidates.push((n.index, n.shift));
            }
        });
    candidates.sort();
    for (e, shift) in candidates {
        let el = &model.elements[e];
        let span = &spans[e];
        let nn = el.nodes.len();
        let mut x = [Vector3::zeros(); 3];
        let mut r = [UnitQuaternion::identity(); 3];
        model.gather(el, state, &shift, &mut x, &mut r);
        let interp = el.beam.interpolation();
        for (k, xi) in span.spots(spacing) {
            let n = interp.shape_functions(xi);
            let mut p = Vector3::zeros();
            for i in 0..nn {
                p += x[i] * n[i];
            }
            tested += 1;
            let d = (p - centre).norm();
            if d >= inner && d <= outer {
                visit(Spot {
                    key: span.key(k),
                    element: e as u32,
                    xi,
                    shift,
                    distance: d,
                });
            }
        }
    }
    tested
}

/// The image of an element seen from a cell through an FA's shift, combined with the element's
/// own node shifts (for tests and the VTK output).
pub fn node_shift(model: &RveModel, element: usize, node: usize, shift: &[i32; 3]) -> [i32; 3] {
    add_shifts(&model.elements[element].shifts[node], shift)
}
