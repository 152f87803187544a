//! One planning problem: the drone, its goal, the workspace box and, for every
//! predicted obstacle, a keep-out over the horizon (DESIGN §1: the clearance
//! `d_j(p, k) = |p - c_j(k)| - (r_robot + r_j + m)`).

use crate::prediction::ObstacleForecast;
use crate::scenario::Scenario;
use crate::settings::{non_negative, SettingsError};
use serde::{Deserialize, Serialize};

/// What a planner knows of the mission besides the obstacles: the vehicle,
/// the required margin and the workspace.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MissionSpec {
    pub dim: usize,
    pub dt: f64,
    pub u_max: f64,
    pub robot_radius: f64,
    pub safety_margin: f64,
    pub bounds_min: Vec<f64>,
    pub bounds_max: Vec<f64>,
    pub goal_tolerance: f64,
}

impl From<&Scenario> for MissionSpec {
    fn from(s: &Scenario) -> Self {
        MissionSpec {
            dim: s.dim,
            dt: s.dt,
            u_max: s.robot.u_max,
            robot_radius: s.robot.radius,
            safety_margin: s.safety.margin,
            bounds_min: s.safety.bounds_min.clone(),
            bounds_max: s.safety.bounds_max.clone(),
            goal_tolerance: s.task.goal_tolerance,
        }
    }
}

/// How the planning margin is built from the scenario's margin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MarginSettings {
    /// Added to the scenario margin for moving obstacles (predicted faster
    /// than 0.05 m/s): the plan holds at the knot points, and they move
    /// within a control period.
    pub extra: f64,
    /// The tightening `delta` of the `*-tight` variants (success is still
    /// judged on the nominal radii).
    pub tightening: f64,
    /// The prediction's position uncertainty enters the margin as
    /// `min(cap, sigmas * sigma_j(k))`.
    pub uncertainty_sigmas: f64,
    pub uncertainty_cap: f64,
    /// The workspace box is shrunk by this much while planning.
    pub bounds_inset: f64,
}

impl Default for MarginSettings {
    fn default() -> Self {
        MarginSettings {
            extra: 0.03,
            tightening: 0.0,
            uncertainty_sigmas: 2.0,
            uncertainty_cap: 0.25,
            bounds_inset: 0.02,
        }
    }
}

impl MarginSettings {
    /// Every margin is a finite length `>= 0`.
    pub fn validate(&self) -> Result<(), SettingsError> {
        non_negative("extra", self.extra)?;
        non_negative("tightening", self.tightening)?;
        non_negative("uncertainty_sigmas", self.uncertainty_sigmas)?;
        non_negative("uncertainty_cap", self.uncertainty_cap)?;
        non_negative("bounds_inset", self.bounds_inset)
    }
}

/// One obstacle's keep-out: its predicted centre at every horizon step and the
/// smallest allowed distance from it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Keepout {
    /// `(H+1) x dim`, step 0 is now.
    pub centers: Vec<f64>,
    /// `H+1` required distances `r_robot + r_j + m(k)`.
    pub required: Vec<f64>,
}

impl Keepout {
    pub fn center(&self, k: usize) -> &[f64] {
        let dim = self.centers.len() / self.required.len();
        &self.centers[k * dim..(k + 1) * dim]
    }
}

/// Everything the projection and the guidance need for one planning call.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanningProblem {
    pub dim: usize,
    pub horizon: usize,
    pub dt: f64,
    pub u_max: f64,
    pub p0: Vec<f64>,
    pub goal: Vec<f64>,
    pub bounds_min: Vec<f64>,
    pub bounds_max: Vec<f64>,
    pub keepouts: Vec<Keepout>,
    /// The global guide's cost-to-go to `goal` (`guide = "geodesic"`): the
    /// CLF and the selection cost then use the geodesic distance instead of
    /// `|p - goal|`. Local to the planner: not sent to remote projectors
    /// (the projection does not use the goal).
    #[serde(skip)]
    pub cost_to_go: Option<SharedCostToGo>,
}

/// A shared cost-to-go in a problem; equal when it is the same build.
#[derive(Clone, Debug)]
pub struct SharedCostToGo(pub std::sync::Arc<crate::guide::CostToGo>);

impl PartialEq for SharedCostToGo {
    fn eq(&self, other: &Self) -> bool {
        std::sync::Arc::ptr_eq(&self.0, &other.0)
    }
}

impl PlanningProblem {
    /// The distance to the goal the CLF and the selection use: the
    /// geodesic one when the problem has a cost-to-go, else `|p - goal|`.
    pub fn goal_distance(&self, p: &[f64]) -> f64 {
        match &self.cost_to_go {
            Some(c) => c.0.value(p),
            None => crate::geometry::dist(p, &self.goal),
        }
    }

    /// Builds the problem from the mission, the measured position, the goal and
    /// the obstacle forecast (whose horizon sets `H`).
    pub fn new(
        mission: &MissionSpec,
        p0: &[f64],
        goal: &[f64],
        forecast: &ObstacleForecast,
        margins: &MarginSettings,
    ) -> Self {
        let dim = mission.dim;
        let dt = forecast.dt.max(1e-9);
        let keepouts = forecast
            .obstacles
            .iter()
            .map(|o| {
                let steps = o.sigma.len();
                let required = (0..steps)
                    .map(|k| {
                        let (a, b) = (k.min(steps.saturating_sub(2)), (k + 1).min(steps - 1));
                        let speed = crate::geometry::dist(
                            &o.centers[a * dim..(a + 1) * dim],
                            &o.centers[b * dim..(b + 1) * dim],
                        ) / dt;
                        let extra = if speed > 0.05 { margins.extra } else { 0.0 };
                        mission.robot_radius
                            + o.radius
                            + mission.safety_margin
                            + extra
                            + margins.tightening
                            + (margins.uncertainty_sigmas * o.sigma[k]).min(margins.uncertainty_cap)
                    })
                    .collect();
                Keepout {
                    centers: o.centers.clone(),
                    required,
                }
            })
            .collect();
        let inset = margins.bounds_inset;
        PlanningProblem {
            dim: mission.dim,
            horizon: forecast.horizon,
            dt: mission.dt,
            u_max: mission.u_max,
            p0: p0.to_vec(),
            goal: goal.to_vec(),
            bounds_min: mission.bounds_min.iter().map(|b| b + inset).collect(),
            bounds_max: mission.bounds_max.iter().map(|b| b - inset).collect(),
            keepouts,
            cost_to_go: None,
        }
    }

    /// `d_j(p, k)` for every keep-out.
    pub fn clearances<'a>(&'a self, p: &'a [f64], k: usize) -> impl Iterator<Item = f64> + 'a {
        self.keepouts
            .iter()
            .map(move |o| crate::geometry::dist(p, o.center(k)) - o.required[k])
    }
}
