//! The tangent of a material point's communication step against central finite differences of
//! the whole step, each perturbed step started again from a snapshot (a rollback).

use nalgebra::Matrix3;

use homeostat::material_point::{MaterialPoint, RveMaterialPoint};

/// The largest |A − finite differences| / max |A| over the given columns of the tangent `a` of a
/// 1 s step from `saved` at time `t` under `f`, by central rollback differences (ε = 1e-5).
pub fn rollback_difference_error(
    m: &mut RveMaterialPoint,
    saved: &dyn homeostat::material_point::ModelSnapshot,
    f: &Matrix3<f64>,
    t: f64,
    a: &homeostat::material_point::Tangent,
    columns: impl IntoIterator<Item = usize>,
) -> f64 {
    let eps = 1e-5;
    let mut worst: f64 = 0.0;
    for col in columns {
        let mut ps = [Matrix3::zeros(); 2];
        for (i, sign) in [1.0, -1.0].iter().enumerate() {
            m.restore(saved).unwrap();
            let mut fp = *f;
            fp[(col / 3, col % 3)] += sign * eps;
            m.do_step(&fp, t, 1.0).unwrap();
            ps[i] = m.stress_pk1();
        }
        let fd = (ps[0] - ps[1]) / (2.0 * eps);
        for row in 0..9 {
            worst = worst.max((fd[(row / 3, row % 3)] - a[(row, col)]).abs() / a.amax());
        }
    }
    worst
}
