//! Planners: one interface for `petrel eval` and the services. A planner takes
//! the measured position, the goal and the obstacle forecast, and returns a
//! plan whose first control is executed (receding horizon). The planners are
//! in `mpc_only` and `diffusion`; `registry` builds them by name.

use crate::global_guide::{GeodesicGuide, GlobalGuideSettings};
use crate::prediction::ObstacleForecast;
use crate::problem::{MarginSettings, MissionSpec, PlanningProblem, SharedCostToGo};
use crate::projection::ProjectionError;
use crate::settings::SettingsError;
use crate::trajectory::Trajectory;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// What a planner is given at one control step.
#[derive(Clone, Copy, Debug)]
pub struct Observation<'a> {
    pub time: f64,
    pub position: &'a [f64],
    pub goal: &'a [f64],
    pub forecast: &'a ObstacleForecast,
}

/// Wall time of each stage of one planning call (ms).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    pub denoise: f64,
    pub guidance: f64,
    pub projection: f64,
    pub selection: f64,
}

impl StageTimes {
    /// Adds `other`'s time to each stage.
    pub fn add(&mut self, other: &StageTimes) {
        self.denoise += other.denoise;
        self.guidance += other.guidance;
        self.projection += other.projection;
        self.selection += other.selection;
    }

    /// The median of each stage over `calls` (zero for none).
    pub fn medians(calls: &[StageTimes]) -> StageTimes {
        let median = |f: fn(&StageTimes) -> f64| {
            let mut v: Vec<f64> = calls.iter().map(f).collect();
            v.sort_by(f64::total_cmp);
            match v.len() {
                0 => 0.0,
                n if n % 2 == 1 => v[n / 2],
                n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
            }
        };
        StageTimes {
            denoise: median(|t| t.denoise),
            guidance: median(|t| t.guidance),
            projection: median(|t| t.projection),
            selection: median(|t| t.selection),
        }
    }
}

/// A stage of a planning call (the fields of [`StageTimes`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    Denoise,
    Guidance,
    Projection,
    Selection,
}

impl StageTimes {
    /// Runs `f` and adds its wall time to `stage`.
    pub fn time<R>(&mut self, stage: Stage, f: impl FnOnce() -> R) -> R {
        let start = Instant::now();
        let r = f();
        let ms = start.elapsed().as_secs_f64() * 1e3;
        *match stage {
            Stage::Denoise => &mut self.denoise,
            Stage::Guidance => &mut self.guidance,
            Stage::Projection => &mut self.projection,
            Stage::Selection => &mut self.selection,
        } += ms;
        r
    }
}

/// A plan: the selected trajectory, its first control, whether it is known
/// safe, and the candidates it was chosen from.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    pub trajectory: Trajectory,
    pub command: Vec<f64>,
    pub safe: bool,
    pub candidates: Vec<Trajectory>,
    pub times: StageTimes,
    /// The call stopped refining at its deadline (`anytime.rs`): this is
    /// the best plan found by then.
    pub at_deadline: bool,
    /// No candidate was feasible: this is a fallback's plan (the backup's
    /// or the evasive one's, [`crate::anytime::evade`]).
    pub evasive: bool,
    /// Of those, the backup: the previous plan shifted to a hold, feasible
    /// as it was or after its projection.
    pub backup: bool,
    /// The global guide's cost-to-go was (re)built for this call.
    pub guide_built: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum PlannerError {
    #[error("unknown planner `{name}` (known: {known})")]
    Unknown { name: String, known: String },
    #[error("invalid observation: {0}")]
    InvalidObservation(String),
    #[error("invalid planner settings: {0}")]
    InvalidSettings(String),
    #[error("invalid planner settings: {0}")]
    Settings(#[from] SettingsError),
    #[error(transparent)]
    Projection(#[from] ProjectionError),
    #[error("diffusion model: {0}")]
    Model(String),
    /// A share of a reverse process (`diffusion::shard::ReverseJob`) that
    /// does not fit the model or the settings it came with.
    #[error("invalid reverse job: {0}")]
    InvalidJob(String),
    /// The global guide cannot be built, or the goal cannot be reached.
    #[error("global guide: {0}")]
    Guide(crate::guide::GuideError),
}

/// The planner interface.
pub trait Planner: Send {
    fn name(&self) -> &str;
    /// The horizon `H` the forecast must cover.
    fn horizon(&self) -> usize;
    /// Starts a new mission; `seed` seeds the planner's own sampling.
    fn reset(&mut self, seed: u64);
    fn plan(&mut self, mission: &MissionSpec, obs: &Observation) -> Result<Plan, PlannerError>;
    /// Work left from the last call that the next needs done first, done
    /// now: the services call it once a plan is published, between calls,
    /// off the control loop's path (`plan` does it too, if it is still to
    /// do). Nothing by default.
    fn catch_up(&mut self) {}
}

/// Checks an observation before planning on it: finite numbers, the right
/// dimensions, a goal inside the workspace.
pub fn validate_observation(mission: &MissionSpec, obs: &Observation, horizon: usize) -> Result<(), PlannerError> {
    let bad = |m: String| Err(PlannerError::InvalidObservation(m));
    if obs.position.len() != mission.dim || obs.goal.len() != mission.dim {
        return bad(format!(
            "position has {} and goal {} entries, the mission has dim = {}",
            obs.position.len(),
            obs.goal.len(),
            mission.dim
        ));
    }
    if !obs.position.iter().chain(obs.goal).all(|x| x.is_finite()) {
        return bad(format!(
            "position {:?} or goal {:?} is not finite",
            obs.position, obs.goal
        ));
    }
    for a in 0..mission.dim {
        if obs.goal[a] < mission.bounds_min[a] || obs.goal[a] > mission.bounds_max[a] {
            return bad(format!(
                "goal {:?} is outside the workspace [{:?}, {:?}]",
                obs.goal, mission.bounds_min, mission.bounds_max
            ));
        }
    }
    let f = obs.forecast;
    if f.horizon < horizon {
        return bad(format!(
            "forecast covers {} steps, the planner needs {horizon}",
            f.horizon
        ));
    }
    for o in &f.obstacles {
        if o.centers.len() != (f.horizon + 1) * mission.dim || o.sigma.len() != f.horizon + 1 {
            return bad(format!("obstacle {} forecast has the wrong size", o.id));
        }
        if !(o.centers.iter().chain(&o.sigma).all(|x| x.is_finite()) && o.radius.is_finite() && o.radius > 0.0) {
            return bad(format!(
                "obstacle {} forecast has a non-finite number or a bad radius",
                o.id
            ));
        }
    }
    Ok(())
}

/// What every planner does first: the observation checked against the
/// mission, the forecast cut to the horizon, the problem built with the
/// margins, and under the global guide the cost-to-go updated (its time
/// counted as guidance) and set on the problem (none, the straight line,
/// while the static tracks enclose the goal).
pub fn prepare_problem(
    mission: &MissionSpec,
    obs: &Observation,
    horizon: usize,
    margins: &MarginSettings,
    guide: &GlobalGuideSettings,
    geodesic: &mut GeodesicGuide,
    times: &mut StageTimes,
) -> Result<PlanningProblem, PlannerError> {
    validate_observation(mission, obs, horizon)?;
    let forecast = truncate_forecast(obs.forecast, horizon);
    let mut problem = PlanningProblem::new(mission, obs.position, obs.goal, &forecast, margins);
    if guide.is_geodesic() {
        geodesic.drift = margins.drift(mission);
        let c = times.time(Stage::Guidance, || geodesic.update(guide, mission, obs))?;
        problem.cost_to_go = c.map(SharedCostToGo);
    }
    Ok(problem)
}

/// The forecast cut to the planner's horizon.
pub fn truncate_forecast(f: &ObstacleForecast, horizon: usize) -> ObstacleForecast {
    let mut out = f.clone();
    out.horizon = horizon;
    for o in &mut out.obstacles {
        o.centers.truncate((horizon + 1) * f.dim);
        o.sigma.truncate(horizon + 1);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_medians_are_taken_stage_by_stage() {
        let t = |d, g, p, s| StageTimes {
            denoise: d,
            guidance: g,
            projection: p,
            selection: s,
        };
        assert_eq!(StageTimes::medians(&[]), StageTimes::default());
        // Odd count: the middle one of each stage, whichever call it was.
        let m = StageTimes::medians(&[t(1.0, 9.0, 5.0, 0.0), t(3.0, 1.0, 4.0, 0.0), t(2.0, 2.0, 6.0, 1.0)]);
        assert_eq!(m, t(2.0, 2.0, 5.0, 0.0));
        // Even count: the mean of the middle two.
        let m = StageTimes::medians(&[t(1.0, 0.0, 0.0, 0.0), t(4.0, 0.0, 0.0, 0.0)]);
        assert_eq!(m.denoise, 2.5);
    }
}
