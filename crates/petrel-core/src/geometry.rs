//! Small vector helpers over `&[f64]` slices of length `dim` (2 or 3).
//!
//! The slices are the planner's storage everywhere (trajectories and
//! forecasts are flat `(H+1) x dim` arrays), so the helpers keep their slice
//! signatures and dispatch on the length to nalgebra's fixed-size
//! `Vector2`/`Vector3` (copied from the slice, no allocation); any other
//! length, or two slices of different lengths, goes through a `DVectorView`
//! of the common prefix, which is what the old `zip` loops did. For lengths
//! 2 and 3 nalgebra sums in the same order as the old loops, so the results
//! are bit for bit the same (the `nalgebra_equivalence` test checks it; the
//! `kalman` bench's `geometry/*` rows time both); so they are for any length
//! under 8, from which nalgebra's dynamic `dot` sums in 8 lanes (a
//! rounding-level difference no caller sees: every caller passes `dim`).

use nalgebra::{DVectorView, Vector2, Vector3};

fn view(v: &[f64]) -> DVectorView<'_, f64> {
    DVectorView::from_slice(v, v.len())
}

/// The common prefix of `a` and `b` (the whole of both when of equal length).
fn common<'a>(a: &'a [f64], b: &'a [f64]) -> (DVectorView<'a, f64>, DVectorView<'a, f64>) {
    let n = a.len().min(b.len());
    (view(&a[..n]), view(&b[..n]))
}

/// Euclidean norm.
#[inline]
pub fn norm(v: &[f64]) -> f64 {
    match v.len() {
        2 => Vector2::from_column_slice(v).norm(),
        3 => Vector3::from_column_slice(v).norm(),
        _ => view(v).norm(),
    }
}

/// `|a - b|`.
#[inline]
pub fn dist(a: &[f64], b: &[f64]) -> f64 {
    match (a.len(), b.len()) {
        (2, 2) => Vector2::from_column_slice(a).metric_distance(&Vector2::from_column_slice(b)),
        (3, 3) => Vector3::from_column_slice(a).metric_distance(&Vector3::from_column_slice(b)),
        _ => {
            let (a, b) = common(a, b);
            a.metric_distance(&b)
        }
    }
}

/// `|a - b|^2`, without the square root (for comparisons against a squared
/// radius).
#[inline]
pub fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Dot product.
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    match (a.len(), b.len()) {
        (2, 2) => Vector2::from_column_slice(a).dot(&Vector2::from_column_slice(b)),
        (3, 3) => Vector3::from_column_slice(a).dot(&Vector3::from_column_slice(b)),
        _ => {
            let (a, b) = common(a, b);
            a.dot(&b)
        }
    }
}

/// A unit vector perpendicular to the unit vector `t` (2D: rotated by +90°;
/// 3D: the cross product with the world axis least aligned with `t`).
pub fn perpendicular(t: &[f64]) -> Vec<f64> {
    match t.len() {
        2 => vec![-t[1], t[0]],
        3 => {
            let t = Vector3::from_column_slice(t);
            let k = t.iamin();
            let c = t.cross(&Vector3::ith(k, 1.0));
            let n = c.norm().max(1e-12);
            (c / n).as_slice().to_vec()
        }
        d => {
            let mut v = vec![0.0; d];
            if d > 0 {
                v[0] = 1.0;
            }
            v
        }
    }
}
