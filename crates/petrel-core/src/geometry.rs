//! Small vector helpers over `&[f64]` slices of length `dim` (2 or 3).

/// Euclidean norm.
pub fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// `|a - b|`.
pub fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

/// Dot product.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// A unit vector perpendicular to the unit vector `t` (2D: rotated by +90°;
/// 3D: the cross product with the world axis least aligned with `t`).
pub fn perpendicular(t: &[f64]) -> Vec<f64> {
    match t.len() {
        2 => vec![-t[1], t[0]],
        3 => {
            let mut axis = [0.0; 3];
            let k = (0..3).min_by(|&a, &b| t[a].abs().total_cmp(&t[b].abs())).unwrap_or(2);
            axis[k] = 1.0;
            let c = [
                t[1] * axis[2] - t[2] * axis[1],
                t[2] * axis[0] - t[0] * axis[2],
                t[0] * axis[1] - t[1] * axis[0],
            ];
            let n = norm(&c).max(1e-12);
            c.iter().map(|x| x / n).collect()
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
