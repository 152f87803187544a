//! What every planner does when time or feasibility runs out: a deadline per
//! call (the planner is *anytime*: past the deadline it stops its SCP and
//! fallback work and returns the best plan found so far, flagged), and the
//! evasive fallback when no candidate is feasible.
//!
//! The first fallback is the backup: the previous plan shifted one step on
//! to a hold (its controls from the second on, then zero), rolled out from
//! the measured position. Where the world moved as forecast, a feasible
//! plan's backup is feasible again — the recursive feasibility of MPC — so
//! a call cut short by its deadline (a slow or loaded machine) flies on
//! along a plan that keeps the margins rather than on the least-violating
//! one. It is judged as it is against the new forecast, with the margins;
//! if it violates (the forecast or the measured position moved), it is
//! projected from itself, and it is the plan only if its projection is
//! feasible.
//!
//! Braking to a hover is not safe among moving obstacles: an obstacle on a
//! collision course keeps coming. The evasive fallback builds a target that
//! backs away along the barrier's gradient — from each knot, the control of
//! norm `u_max` (then clipped to the per-axis bound) along the sum of the
//! unit normals away from the obstacles' *predicted* centres at the next knot
//! and from the workspace's walls, each weighted by how close it is — and
//! projects it like any candidate. If that projection is feasible, the plan
//! is safe; if not, the least-violating plan of all (the one whose first
//! violated knot comes latest, then the smallest violation) is returned as
//! unsafe, and the edge's CBF filter keeps the margin on its first command.

use crate::geometry::{dist, norm};
use crate::problem::PlanningProblem;
use crate::projection::{true_violation, ProjectionSettings, Projector};
use crate::settings::{check, SettingsError};
use crate::trajectory::Trajectory;
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

/// The deadline and the fallback, with their defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AnytimeSettings {
    /// The deadline of a planning call as a fraction of the control period
    /// (`inf`: none). Past it the planner stops refining and returns the best
    /// plan so far; what is already running finishes its current QP.
    pub deadline_fraction: f64,
    /// Try the fallbacks when no candidate is feasible.
    pub evasive: bool,
    /// Of the fallbacks, try the backup (the previous plan shifted to a
    /// hold) before the evasive plan.
    pub backup: bool,
    /// The evasive fallback's own deadline, as a fraction of the control
    /// period from the call's start (at least `deadline_fraction`): it runs
    /// after the candidates, often past their deadline, and it is the plan
    /// that keeps the drone clear, so it gets QPs of its own rather than
    /// none.
    pub evasion_deadline_fraction: f64,
    /// Length scale (m) of the closeness weights of the evasive direction:
    /// an obstacle or wall `g` metres beyond its required distance weighs
    /// `exp(-g / scale)`.
    pub evasion_scale: f64,
}

impl Default for AnytimeSettings {
    fn default() -> Self {
        AnytimeSettings {
            deadline_fraction: 0.6,
            evasive: true,
            backup: true,
            evasion_deadline_fraction: 0.85,
            evasion_scale: 0.3,
        }
    }
}

impl AnytimeSettings {
    pub fn validate(&self) -> Result<(), SettingsError> {
        check(
            self.deadline_fraction > 0.0,
            "deadline_fraction",
            self.deadline_fraction,
            "positive (inf for no deadline)",
        )?;
        check(
            self.evasion_deadline_fraction > 0.0,
            "evasion_deadline_fraction",
            self.evasion_deadline_fraction,
            "positive (inf for no deadline)",
        )?;
        check(
            self.evasion_scale.is_finite() && self.evasion_scale > 0.0,
            "evasion_scale",
            self.evasion_scale,
            "positive",
        )
    }

    /// The deadline of a call that started at `started`, with period `dt`.
    pub fn deadline(&self, started: Instant, dt: f64) -> Option<Instant> {
        at_fraction(self.deadline_fraction, started, dt)
    }

    /// The evasive fallback's deadline of that call: never before the
    /// candidates' one, none when they have none.
    pub fn evasion_deadline(&self, started: Instant, dt: f64) -> Option<Instant> {
        at_fraction(self.evasion_deadline_fraction.max(self.deadline_fraction), started, dt)
    }
}

fn at_fraction(fraction: f64, started: Instant, dt: f64) -> Option<Instant> {
    let s = fraction * dt;
    (s.is_finite() && s < 1e6).then(|| started + Duration::from_secs_f64(s))
}

/// Whether `deadline` (none: no deadline) has passed: the one test the
/// planners and the projection share.
pub fn past(deadline: Option<Instant>) -> bool {
    deadline.is_some_and(|d| Instant::now() >= d)
}

/// The first knot (1..=H) whose true constraints are violated beyond `tol`,
/// `H + 1` when none is.
pub fn first_violated_knot(problem: &PlanningProblem, t: &Trajectory, tol: f64) -> usize {
    for k in 1..=problem.horizon {
        let p = t.position(k);
        let outside =
            (0..problem.dim).any(|a| p[a] < problem.bounds_min[a] - tol || p[a] > problem.bounds_max[a] + tol);
        let inside = problem
            .keepouts
            .iter()
            .any(|o| dist(p, o.center(k)) < o.required[k] - tol);
        if outside || inside {
            return k;
        }
    }
    problem.horizon + 1
}

/// The evasive target (see the module docs).
pub fn evasive_target(problem: &PlanningProblem, scale: f64) -> Trajectory {
    let (dim, h) = (problem.dim, problem.horizon);
    let mut p = problem.p0.clone();
    let mut controls = Vec::with_capacity(h * dim);
    for k in 0..h {
        let mut g = vec![0.0; dim];
        for o in &problem.keepouts {
            let c = o.center(k + 1);
            let r = dist(&p, c);
            if r < 1e-9 {
                continue;
            }
            let w = (-(r - o.required[k + 1]) / scale).exp().min(1e6);
            for a in 0..dim {
                g[a] += w * (p[a] - c[a]) / r;
            }
        }
        for a in 0..dim {
            g[a] += (-(p[a] - problem.bounds_min[a]) / scale).exp() - (-(problem.bounds_max[a] - p[a]) / scale).exp();
        }
        let n = norm(&g);
        let u: Vec<f64> = if n > 1e-6 {
            g.iter()
                .map(|x| (problem.u_max * x / n).clamp(-problem.u_max, problem.u_max))
                .collect()
        } else {
            vec![0.0; dim]
        };
        for a in 0..dim {
            p[a] += problem.dt * u[a];
        }
        controls.extend(u);
    }
    Trajectory::from_controls(&problem.p0, controls, problem.dt)
}

/// Which of `plans` is least violating: the latest first violated knot, then
/// the smallest largest violation.
pub fn least_violating(problem: &PlanningProblem, plans: &[Trajectory], tol: f64) -> usize {
    let scores: Vec<(usize, f64)> = plans
        .iter()
        .map(|t| (first_violated_knot(problem, t, tol), -true_violation(problem, t, true)))
        .collect();
    (0..plans.len())
        .max_by(|&a, &b| scores[a].0.cmp(&scores[b].0).then(scores[a].1.total_cmp(&scores[b].1)))
        .unwrap_or(0)
}

/// What a fallback flies.
#[derive(Clone, Debug)]
pub struct Fallback {
    pub trajectory: Trajectory,
    /// Feasible (with the margins).
    pub safe: bool,
    /// It is the backup (the previous plan shifted to a hold).
    pub backup: bool,
}

/// The fallbacks when none of `plans` is feasible (see the module docs), in
/// turn: the backup of `previous` (the plan flown last, if any) as it is,
/// then projected from itself; the projection of the evasive target; else
/// the least violating of all these and `plans`, unsafe.
pub fn evade(
    problem: &PlanningProblem,
    settings: &ProjectionSettings,
    scale: f64,
    projector: &mut dyn Projector,
    plans: &[Trajectory],
    previous: Option<&Trajectory>,
) -> Fallback {
    let tol = settings.feasibility_tolerance;
    let mut all = plans.to_vec();
    if let Some(previous) = previous.filter(|p| p.dim == problem.dim && p.horizon == problem.horizon) {
        let backup = previous.shifted_to_hold(&problem.p0);
        if true_violation(problem, &backup, true) <= tol {
            return Fallback {
                trajectory: backup,
                safe: true,
                backup: true,
            };
        }
        let report = projector.project(problem, settings, &backup, Some(&backup));
        if report.safe {
            return Fallback {
                trajectory: report.trajectory,
                safe: true,
                backup: true,
            };
        }
        all.push(report.trajectory);
    }
    let target = evasive_target(problem, scale);
    let report = projector.project(problem, settings, &target, None);
    if report.safe {
        return Fallback {
            trajectory: report.trajectory,
            safe: true,
            backup: false,
        };
    }
    all.push(report.trajectory);
    let i = least_violating(problem, &all, tol);
    Fallback {
        trajectory: all.swap_remove(i),
        safe: false,
        backup: false,
    }
}
