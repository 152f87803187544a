//! Selection of one candidate among B (DESIGN §1 "Select one candidate",
//! §2's last column): candidate 0, feasible first then the lowest cost, the
//! least accumulated projection distance, or the closest to the previous plan.

use super::settings::{CostWeights, Selection};
use crate::problem::PlanningProblem;
use crate::trajectory::Trajectory;

/// The candidates of one planning call and what the projection said of them.
pub struct Candidates<'a> {
    pub trajectories: &'a [Trajectory],
    pub safe: &'a [bool],
    /// `sum_i ||tau_i - tau~_i||^2_Q` over the reverse steps.
    pub projection_distance: &'a [f64],
}

/// `J = goal * mean_k D(p_k) + projection * distance / K` of a candidate (lower is
/// better), `D` the problem's goal distance (Euclidean, or geodesic with the guide).
pub fn selection_cost(
    problem: &PlanningProblem,
    cost: &CostWeights,
    steps: usize,
    t: &Trajectory,
    projection_distance: f64,
) -> f64 {
    let h = problem.horizon;
    let progress = (1..=h).map(|k| problem.goal_distance(t.position(k))).sum::<f64>() / h as f64;
    cost.goal * progress + cost.projection * projection_distance / steps as f64
}

/// The index of the chosen candidate. `previous` is the last plan already
/// shifted by one step.
pub fn select(
    selection: Selection,
    problem: &PlanningProblem,
    cost: &CostWeights,
    steps: usize,
    c: &Candidates,
    previous: Option<&Trajectory>,
) -> usize {
    let b = c.trajectories.len();
    match selection {
        Selection::First => 0,
        Selection::LeastProjection => (0..b)
            .min_by(|&x, &y| c.projection_distance[x].total_cmp(&c.projection_distance[y]))
            .unwrap_or(0),
        Selection::ClosestToPrevious => match previous {
            Some(shifted) => (0..b)
                .min_by(|&x, &y| {
                    let dx = c.trajectories[x].weighted_distance2(shifted, 1.0, 0.0);
                    let dy = c.trajectories[y].weighted_distance2(shifted, 1.0, 0.0);
                    dx.total_cmp(&dy)
                })
                .unwrap_or(0),
            None => 0,
        },
        Selection::FeasibleLowestCost => (0..b)
            .min_by(|&x, &y| {
                let kx = (
                    !c.safe[x],
                    selection_cost(problem, cost, steps, &c.trajectories[x], c.projection_distance[x]),
                );
                let ky = (
                    !c.safe[y],
                    selection_cost(problem, cost, steps, &c.trajectories[y], c.projection_distance[y]),
                );
                kx.0.cmp(&ky.0).then(kx.1.total_cmp(&ky.1))
            })
            .unwrap_or(0),
    }
}
