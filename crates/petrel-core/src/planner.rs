//! Planners: one interface for `petrel eval` and the services. A planner takes
//! the measured position, the goal and the obstacle forecast, and returns a
//! plan whose first control is executed (receding horizon).

use crate::prediction::ObstacleForecast;
use crate::problem::{MarginSettings, MissionSpec, PlanningProblem};
use crate::projection::{ClarabelProjector, ProjectionError, ProjectionSettings, Projector};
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

/// A plan: the selected trajectory, its first control, whether it is known
/// safe, and the candidates it was chosen from.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    pub trajectory: Trajectory,
    pub command: Vec<f64>,
    pub safe: bool,
    pub candidates: Vec<Trajectory>,
    pub times: StageTimes,
}

#[derive(Debug, thiserror::Error)]
pub enum PlannerError {
    #[error("unknown planner `{name}` (known: {known})")]
    Unknown { name: String, known: String },
    #[error("invalid observation: {0}")]
    InvalidObservation(String),
    #[error("invalid planner settings: {0}")]
    InvalidSettings(String),
    #[error(transparent)]
    Projection(#[from] ProjectionError),
    #[error("diffusion model: {0}")]
    Model(String),
}

/// The planner interface.
pub trait Planner: Send {
    fn name(&self) -> &str;
    /// The horizon `H` the forecast must cover.
    fn horizon(&self) -> usize;
    /// Starts a new mission; `seed` seeds the planner's own sampling.
    fn reset(&mut self, seed: u64);
    fn plan(&mut self, mission: &MissionSpec, obs: &Observation) -> Result<Plan, PlannerError>;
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

/// Settings of `mpc-only`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MpcOnlySettings {
    pub horizon: usize,
    pub margins: MarginSettings,
    pub projection: ProjectionSettings,
}

impl Default for MpcOnlySettings {
    fn default() -> Self {
        MpcOnlySettings {
            horizon: 32,
            margins: MarginSettings::default(),
            projection: ProjectionSettings::default(),
        }
    }
}

/// `mpc-only`: the projection alone, no diffusion. The reference is the
/// straight line toward the goal; the linearisation point is the previous plan
/// shifted by one step (which keeps the side of each obstacle), or the line.
pub struct MpcOnly {
    settings: MpcOnlySettings,
    projector: Box<dyn Projector>,
    previous: Option<Trajectory>,
}

impl MpcOnly {
    pub fn new(settings: MpcOnlySettings) -> Self {
        Self::with_projector(settings, Box::new(ClarabelProjector::new()))
    }

    pub fn with_projector(settings: MpcOnlySettings, projector: Box<dyn Projector>) -> Self {
        MpcOnly {
            settings,
            projector,
            previous: None,
        }
    }
}

impl Planner for MpcOnly {
    fn name(&self) -> &str {
        "mpc-only"
    }

    fn horizon(&self) -> usize {
        self.settings.horizon
    }

    fn reset(&mut self, _seed: u64) {
        self.previous = None;
    }

    fn plan(&mut self, mission: &MissionSpec, obs: &Observation) -> Result<Plan, PlannerError> {
        let h = self.settings.horizon;
        validate_observation(mission, obs, h)?;
        let forecast = truncate_forecast(obs.forecast, h);
        let problem = PlanningProblem::new(mission, obs.position, obs.goal, &forecast, &self.settings.margins);
        let start = Instant::now();
        let line = Trajectory::straight_line(obs.position, obs.goal, h, mission.dt, mission.u_max);
        let warm = self.previous.as_ref().map(|p| p.shifted(obs.position));
        let mut report = self
            .projector
            .project(&problem, &self.settings.projection, &line, warm.as_ref());
        if !report.safe && warm.is_some() {
            // The shifted plan may have led into a dead end: try the line.
            let again = self.projector.project(&problem, &self.settings.projection, &line, None);
            if again.safe || again.max_violation < report.max_violation {
                report = again;
            }
        }
        let projection = start.elapsed().as_secs_f64() * 1e3;
        let trajectory = report.trajectory;
        self.previous = Some(trajectory.clone());
        Ok(Plan {
            command: trajectory.control(0).to_vec(),
            safe: report.safe,
            candidates: vec![trajectory.clone()],
            trajectory,
            times: StageTimes {
                projection,
                ..StageTimes::default()
            },
        })
    }
}

/// The planners this build knows.
pub fn planner_names() -> Vec<&'static str> {
    let names = vec!["mpc-only"];
    #[cfg(feature = "diffusion")]
    let names = [names.as_slice(), crate::diffusion::planner::DIFFUSION_PLANNERS].concat();
    names
}

/// Settings of every planner, readable from one TOML file: a table per
/// planner name, each field optional over the planner's preset.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PlannerConfig {
    #[serde(flatten)]
    pub tables: std::collections::BTreeMap<String, toml::Table>,
}

impl PlannerConfig {
    /// The preset `base` with the table of `name` laid over it.
    pub fn settings<T: Serialize + serde::de::DeserializeOwned>(&self, name: &str, base: T) -> Result<T, PlannerError> {
        let Some(table) = self.tables.get(name) else {
            return Ok(base);
        };
        let mut merged = toml::Table::try_from(&base).map_err(|e| PlannerError::InvalidSettings(e.to_string()))?;
        merge(&mut merged, table);
        toml::Value::Table(merged)
            .try_into()
            .map_err(|e: toml::de::Error| PlannerError::InvalidSettings(format!("[{name}]: {}", e.to_string().trim())))
    }
}

fn merge(into: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (into.get_mut(k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            _ => {
                into.insert(k.clone(), v.clone());
            }
        }
    }
}

fn check_tables(config: &PlannerConfig) -> Result<(), PlannerError> {
    for key in config.tables.keys() {
        if !planner_names().contains(&key.as_str()) {
            return Err(PlannerError::InvalidSettings(format!(
                "a table for unknown planner `{key}`"
            )));
        }
    }
    Ok(())
}

/// Builds planner `name` with `projector` doing the diffusion planners'
/// batch projections (the services' remote, sharded projector); `mpc-only`
/// keeps its own local projector.
pub fn build_with_projector(
    name: &str,
    config: &PlannerConfig,
    projector: Box<dyn Projector>,
) -> Result<Box<dyn Planner>, PlannerError> {
    #[cfg(feature = "diffusion")]
    if let Some(p) = crate::diffusion::planner::preset(name) {
        check_tables(config)?;
        let settings = config.settings(name, p)?;
        return Ok(Box::new(crate::diffusion::planner::DiffusionPlanner::with_projector(
            name, settings, projector,
        )?));
    }
    let _ = projector;
    build(name, config)
}

/// Builds a planner by name.
pub fn build(name: &str, config: &PlannerConfig) -> Result<Box<dyn Planner>, PlannerError> {
    check_tables(config)?;
    if name == "mpc-only" {
        return Ok(Box::new(MpcOnly::new(
            config.settings(name, MpcOnlySettings::default())?,
        )));
    }
    #[cfg(feature = "diffusion")]
    if let Some(p) = crate::diffusion::planner::preset(name) {
        let settings = config.settings(name, p)?;
        return Ok(Box::new(crate::diffusion::planner::DiffusionPlanner::new(
            name, settings,
        )?));
    }
    Err(PlannerError::Unknown {
        name: name.to_string(),
        known: planner_names().join(", "),
    })
}
