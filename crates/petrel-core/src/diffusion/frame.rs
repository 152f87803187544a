//! The canonical frame of one planning step, and the trajectory windows the
//! model is trained on. The model sees trajectories with the origin at the
//! current position and the x axis toward the goal (turned about z in 3D, so
//! that up stays up): what it learns carries over to any workspace.
//!
//! A sample vector holds the window's positions `p_0..p_H` then its controls
//! `u_0..u_{H-1}`, in that frame; `p_0` is the current position (0), in-painted.

use crate::collect::Episode;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    origin: Vec<f64>,
    cos: f64,
    sin: f64,
}

impl Frame {
    pub fn new(position: &[f64], goal: &[f64]) -> Self {
        let (dx, dy) = (goal[0] - position[0], goal[1] - position[1]);
        let r = (dx * dx + dy * dy).sqrt();
        let (cos, sin) = if r > 1e-9 { (dx / r, dy / r) } else { (1.0, 0.0) };
        Frame {
            origin: position.to_vec(),
            cos,
            sin,
        }
    }

    /// A world vector (velocity) in the frame.
    pub fn vec_to_local(&self, v: &[f64], out: &mut [f64]) {
        out[0] = self.cos * v[0] + self.sin * v[1];
        out[1] = -self.sin * v[0] + self.cos * v[1];
        if v.len() == 3 {
            out[2] = v[2];
        }
    }

    pub fn vec_to_world(&self, v: &[f64], out: &mut [f64]) {
        out[0] = self.cos * v[0] - self.sin * v[1];
        out[1] = self.sin * v[0] + self.cos * v[1];
        if v.len() == 3 {
            out[2] = v[2];
        }
    }

    pub fn point_to_local(&self, p: &[f64], out: &mut [f64]) {
        let d: Vec<f64> = p.iter().zip(&self.origin).map(|(a, b)| a - b).collect();
        self.vec_to_local(&d, out);
    }

    pub fn point_to_world(&self, p: &[f64], out: &mut [f64]) {
        self.vec_to_world(p, out);
        for (o, c) in out.iter_mut().zip(&self.origin) {
            *o += c;
        }
    }
}

/// Layout of a sample vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Layout {
    pub dim: usize,
    pub horizon: usize,
}

impl Layout {
    pub fn len(&self) -> usize {
        (2 * self.horizon + 1) * self.dim
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn position(&self, k: usize) -> std::ops::Range<usize> {
        k * self.dim..(k + 1) * self.dim
    }
    pub fn control(&self, k: usize) -> std::ops::Range<usize> {
        let base = (self.horizon + 1) * self.dim;
        base + k * self.dim..base + (k + 1) * self.dim
    }
    /// Indices of the in-painted current position.
    pub fn inpainted(&self) -> std::ops::Range<usize> {
        self.position(0)
    }
    /// The conditioning vector's length: the goal in the frame.
    pub fn cond_len(&self) -> usize {
        self.dim
    }
}

/// The window of an episode starting at step `t`, in the frame of its first
/// position, padded past the end by hovering on the last position.
pub fn episode_window(e: &Episode, t: usize, layout: Layout, x: &mut [f64], cond: &mut [f64]) {
    let dim = layout.dim;
    let steps = e.steps();
    let pos = |k: usize| &e.positions[k.min(steps) * dim..(k.min(steps) + 1) * dim];
    let frame = Frame::new(pos(t), &e.goal);
    for k in 0..=layout.horizon {
        frame.point_to_local(pos(t + k), &mut x[layout.position(k)]);
    }
    let zero = vec![0.0; dim];
    for k in 0..layout.horizon {
        let j = t + k;
        let u = if j < steps {
            &e.controls[j * dim..(j + 1) * dim]
        } else {
            &zero[..]
        };
        frame.vec_to_local(u, &mut x[layout.control(k)]);
    }
    frame.point_to_local(&e.goal, cond);
}

/// Per-feature normalisation `(x - mean) / std` and the conditioning scale.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub cond_scale: f64,
}

impl Normalizer {
    /// Statistics of a set of sample vectors; constant features (the
    /// in-painted `p_0`) get a unit std.
    pub fn fit(samples: &[Vec<f64>], cond_scale: f64) -> Self {
        let n = samples.len().max(1) as f64;
        let d = samples.first().map(|s| s.len()).unwrap_or(0);
        let mut mean = vec![0.0; d];
        for s in samples {
            for (m, x) in mean.iter_mut().zip(s) {
                *m += x / n;
            }
        }
        let mut std = vec![0.0; d];
        for s in samples {
            for ((v, x), m) in std.iter_mut().zip(s).zip(&mean) {
                *v += (x - m) * (x - m) / n;
            }
        }
        for v in std.iter_mut() {
            *v = if *v > 1e-10 { v.sqrt() } else { 1.0 };
        }
        Normalizer { mean, std, cond_scale }
    }

    pub fn normalize(&self, x: &mut [f64]) {
        for ((v, m), s) in x.iter_mut().zip(&self.mean).zip(&self.std) {
            *v = (*v - m) / s;
        }
    }

    pub fn denormalize(&self, x: &mut [f64]) {
        for ((v, m), s) in x.iter_mut().zip(&self.mean).zip(&self.std) {
            *v = *v * s + m;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_round_trips_and_puts_the_goal_on_x() {
        for dim in [2, 3] {
            let p: Vec<f64> = (0..dim).map(|a| 1.0 + a as f64).collect();
            let g: Vec<f64> = (0..dim).map(|a| 4.0 - 2.0 * a as f64).collect();
            let f = Frame::new(&p, &g);
            let mut l = vec![0.0; dim];
            f.point_to_local(&g, &mut l);
            assert!(l[0] > 0.0 && l[1].abs() < 1e-12);
            let mut w = vec![0.0; dim];
            f.point_to_world(&l, &mut w);
            for a in 0..dim {
                assert!((w[a] - g[a]).abs() < 1e-12);
            }
        }
    }
}
