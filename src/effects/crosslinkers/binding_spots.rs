//! Crosslinker binding spots (docs/MODEL.md §5): every `spot_spacing` µm of fiber arc length
//! (0.8 µm by default, after 4C; the paper gives no value), keyed like the cells' integrin spots
//! (fiber · 2³² + index, [`crate::effects::cells::spots`]). Eligible pairs: two spots on different
//! fibers whose elements share no network node, at a current periodic distance in
//! [min_length, max_length]; no angle criterion between the fibers.

use nalgebra::Vector3;

use crate::effects::cells::spots::ElementSpan;
use crate::model::RveModel;
use crate::search::PeriodicSearch;
use crate::state::RveState;

/// Every spot of the network at a state: key, element, ξ and current position (µm, the element
/// seen without an extra image), in element order.
#[derive(Clone, Debug, Default)]
pub struct SpotSet {
    /// Keys (fiber · 2³² + index).
    pub keys: Vec<u64>,
    /// Element of each spot.
    pub elements: Vec<u32>,
    /// Parent coordinate on it.
    pub xi: Vec<f64>,
    /// Current position (µm).
    pub positions: Vec<Vector3<f64>>,
}

/// The spots of `model` at `state`.
pub fn spots(model: &RveModel, state: &RveState, spans: &[ElementSpan], spacing: f64) -> SpotSet {
    let mut set = SpotSet::default();
    for (e, span) in spans.iter().enumerate() {
        let el = &model.elements[e];
        let n = el.nodes.len();
        let mut x = [Vector3::zeros(); 3];
        let mut r = [nalgebra::UnitQuaternion::identity(); 3];
        model.gather(el, state, &[0, 0, 0], &mut x, &mut r);
        let interp = el.beam.interpolation();
        for (k, xi) in span.spots(spacing) {
            let shape = interp.shape_functions(xi);
            let p: Vector3<f64> = (0..n).map(|i| x[i] * shape[i]).sum();
            set.keys.push(span.key(k));
            set.elements.push(e as u32);
            set.xi.push(xi);
            set.positions.push(p);
        }
    }
    set
}

/// An eligible pair: spot indices into the [`SpotSet`] (a: the smaller key), the image of b seen
/// from a, and the distance (µm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pair {
    /// Spot of end a.
    pub a: usize,
    /// Spot of end b.
    pub b: usize,
    /// Image of b seen from a.
    pub shift: [i32; 3],
    /// Current distance (µm).
    pub distance: f64,
}

/// The eligible pairs at `state` (sorted by spot keys, then image).
pub fn eligible_pairs(
    model: &RveModel,
    state: &RveState,
    set: &SpotSet,
    min_length: f64,
    max_length: f64,
) -> Vec<Pair> {
    let mut search = PeriodicSearch::new(model.box_lengths, max_length, 0.0);
    search.update(&state.f, &set.positions);
    let mut out = Vec::new();
    for (i, j, n) in search.pairs(max_length) {
        let (ei, ej) = (set.elements[i] as usize, set.elements[j] as usize);
        let (el_i, el_j) = (&model.elements[ei], &model.elements[ej]);
        if el_i.fiber == el_j.fiber || el_i.nodes.iter().any(|v| el_j.nodes.contains(v)) {
            continue;
        }
        let d = (set.positions[j] + model.image_offset(&state.f, &n) - set.positions[i]).norm();
        if !(d >= min_length && d <= max_length) {
            continue;
        }
        let (a, b, shift) = if set.keys[i] < set.keys[j] {
            (i, j, n)
        } else {
            (j, i, [-n[0], -n[1], -n[2]])
        };
        out.push(Pair {
            a,
            b,
            shift,
            distance: d,
        });
    }
    out.sort_by(|p, q| {
        (set.keys[p.a], set.keys[p.b], p.shift).cmp(&(set.keys[q.a], set.keys[q.b], q.shift))
    });
    out
}
