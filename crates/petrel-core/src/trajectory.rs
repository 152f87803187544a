//! A planned trajectory `tau = (p_0..p_H, u_0..u_{H-1})` of the velocity-controlled
//! point mass `p[k+1] = p[k] + dt * u[k]` (DESIGN §1), stored flat.

use serde::{Deserialize, Serialize};

/// Positions `(H+1) x dim` and controls `H x dim`, row-major.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    pub dim: usize,
    pub horizon: usize,
    pub dt: f64,
    pub positions: Vec<f64>,
    pub controls: Vec<f64>,
}

impl Trajectory {
    /// Rolls the dynamics out from `p0` under `controls` (length `H * dim`).
    pub fn from_controls(p0: &[f64], controls: Vec<f64>, dt: f64) -> Self {
        let dim = p0.len();
        let horizon = controls.len() / dim;
        let mut positions = vec![0.0; (horizon + 1) * dim];
        rollout_into(p0, &controls, dt, &mut positions);
        Trajectory {
            dim,
            horizon,
            dt,
            positions,
            controls,
        }
    }

    /// A straight line from `p0` toward `goal` at the largest speed the
    /// per-axis bound allows, stopping on the goal.
    pub fn straight_line(p0: &[f64], goal: &[f64], horizon: usize, dt: f64, u_max: f64) -> Self {
        let dim = p0.len();
        let mut controls = Vec::with_capacity(horizon * dim);
        let mut p = p0.to_vec();
        for _ in 0..horizon {
            let delta: Vec<f64> = goal.iter().zip(&p).map(|(g, x)| g - x).collect();
            let largest = delta.iter().fold(0.0f64, |m, d| m.max(d.abs()));
            // Scale so that no axis exceeds u_max and the step does not overshoot.
            let scale = if largest > 0.0 {
                (u_max * dt / largest).min(1.0) / dt
            } else {
                0.0
            };
            for a in 0..dim {
                let u = delta[a] * scale;
                controls.push(u);
                p[a] += dt * u;
            }
        }
        Trajectory::from_controls(p0, controls, dt)
    }

    pub fn position(&self, k: usize) -> &[f64] {
        &self.positions[k * self.dim..(k + 1) * self.dim]
    }

    pub fn control(&self, k: usize) -> &[f64] {
        &self.controls[k * self.dim..(k + 1) * self.dim]
    }

    /// The plan one control step later: drop the first control, repeat the
    /// last one, and roll out from `p0` (the newly measured position).
    pub fn shifted(&self, p0: &[f64]) -> Self {
        self.shifted_then(p0, self.control(self.horizon - 1))
    }

    /// The plan one control step later ending in a hold: drop the first
    /// control, stop at the last knot (a zero control), and roll out from
    /// `p0`. A feasible plan's hold-shift is feasible again where the world
    /// moved as forecast and `p0` is where the plan said (the backup of
    /// [`crate::anytime::evade`]); a hold, unlike a repeated control, does
    /// not run the last knot on into what it was heading for.
    pub fn shifted_to_hold(&self, p0: &[f64]) -> Self {
        self.shifted_then(p0, &vec![0.0; self.dim])
    }

    /// The controls from the second on, then `last`, rolled out from `p0`.
    fn shifted_then(&self, p0: &[f64], last: &[f64]) -> Self {
        let mut controls = Vec::with_capacity(self.controls.len());
        controls.extend_from_slice(&self.controls[self.dim..]);
        controls.extend_from_slice(last);
        Trajectory::from_controls(p0, controls, self.dt)
    }

    /// Largest `|p_{k+1} - p_k - dt u_k|` over steps and axes.
    pub fn dynamics_residual(&self) -> f64 {
        let d = self.dim;
        let mut worst = 0.0f64;
        for k in 0..self.horizon {
            for a in 0..d {
                let r =
                    self.positions[(k + 1) * d + a] - self.positions[k * d + a] - self.dt * self.controls[k * d + a];
                worst = worst.max(r.abs());
            }
        }
        worst
    }

    /// Largest `|u_i|` over the horizon.
    pub fn max_control(&self) -> f64 {
        self.controls.iter().fold(0.0f64, |m, u| m.max(u.abs()))
    }

    /// `||a - b||^2` over positions and controls with the given weights.
    pub fn weighted_distance2(&self, other: &Trajectory, wp: f64, wu: f64) -> f64 {
        let dp: f64 = self
            .positions
            .iter()
            .zip(&other.positions)
            .map(|(a, b)| (a - b) * (a - b))
            .sum();
        let du: f64 = self
            .controls
            .iter()
            .zip(&other.controls)
            .map(|(a, b)| (a - b) * (a - b))
            .sum();
        wp * dp + wu * du
    }

    /// True when every number is finite.
    pub fn is_finite(&self) -> bool {
        self.positions.iter().chain(&self.controls).all(|x| x.is_finite())
    }
}

/// The positions `p_0..p_H` of `p_{k+1} = p_k + dt u_k` from `p0` into
/// `positions` (`(H+1) x dim`, `H` the controls' steps), allocating nothing.
pub(crate) fn rollout_into(p0: &[f64], controls: &[f64], dt: f64, positions: &mut [f64]) {
    let dim = p0.len();
    positions[..dim].copy_from_slice(p0);
    for (k, u) in controls.chunks_exact(dim).enumerate() {
        for a in 0..dim {
            positions[(k + 1) * dim + a] = positions[k * dim + a] + dt * u[a];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rollout_satisfies_dynamics() {
        let t = Trajectory::from_controls(&[0.0, 1.0], vec![1.0, 0.0, 0.5, -0.5, 0.0, 1.0], 0.1);
        assert_eq!(t.horizon, 3);
        assert!(t.dynamics_residual() < 1e-15);
        assert!((t.position(3)[0] - 0.15).abs() < 1e-12);
        assert!((t.position(3)[1] - 1.05).abs() < 1e-12);
    }

    #[test]
    fn straight_line_respects_bound_and_stops() {
        let t = Trajectory::straight_line(&[0.0, 0.0], &[0.5, 0.2], 10, 0.1, 1.0);
        assert!(t.max_control() <= 1.0 + 1e-12);
        let end = t.position(10);
        assert!((end[0] - 0.5).abs() < 1e-9 && (end[1] - 0.2).abs() < 1e-9);
    }

    #[test]
    fn shift_keeps_horizon() {
        let t = Trajectory::straight_line(&[0.0, 0.0], &[5.0, 0.0], 8, 0.1, 1.0);
        let s = t.shifted(t.position(1));
        assert_eq!(s.horizon, 8);
        assert!((s.position(0)[0] - 0.1).abs() < 1e-12);
        assert!(s.dynamics_residual() < 1e-12);
    }
}
