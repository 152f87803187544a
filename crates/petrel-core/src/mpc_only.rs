//! `mpc-only` (DESIGN §2): the MPC projection of paper eq. (2) alone, no
//! diffusion, from a straight-line reference. The baseline that shows what
//! the diffusion prior adds.

use crate::anytime::{self, AnytimeSettings};
use crate::global_guide::{geodesic_reference, GeodesicGuide, GlobalGuideSettings};
use crate::planner::{prepare_problem, Observation, Plan, Planner, PlannerError, Stage, StageTimes};
use crate::problem::{MarginSettings, MissionSpec};
use crate::projection::{ClarabelProjector, ProjectionSettings, Projector};
use crate::settings::{check, SettingsError};
use crate::trajectory::Trajectory;
use serde::{Deserialize, Serialize};

/// Settings of `mpc-only`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MpcOnlySettings {
    pub horizon: usize,
    pub margins: MarginSettings,
    pub projection: ProjectionSettings,
    /// The global guide: with `kind = "geodesic"` the reference follows the
    /// geodesic path instead of the straight line.
    pub guide: GlobalGuideSettings,
    /// The deadline per call and the evasive fallback (`anytime.rs`).
    pub anytime: AnytimeSettings,
}

impl MpcOnlySettings {
    /// A positive horizon, valid margins and projection settings.
    pub fn validate(&self) -> Result<(), SettingsError> {
        check(self.horizon > 0, "horizon", self.horizon, "at least 1")?;
        self.margins.validate().map_err(|e| e.within("margins"))?;
        self.guide.validate().map_err(|e| e.within("guide"))?;
        self.anytime.validate().map_err(|e| e.within("anytime"))?;
        self.projection.validate().map_err(|e| e.within("projection"))
    }
}

impl Default for MpcOnlySettings {
    fn default() -> Self {
        MpcOnlySettings {
            horizon: 32,
            margins: MarginSettings::default(),
            projection: ProjectionSettings::default(),
            guide: GlobalGuideSettings::default(),
            anytime: AnytimeSettings::default(),
        }
    }
}

/// `mpc-only`: the projection alone, no diffusion. The reference is the
/// straight line toward the goal; the linearisation point is the previous plan
/// shifted by one step (which keeps the side of each obstacle), or the
/// rollout of the line's controls (the projection's cold start).
pub struct MpcOnly {
    name: String,
    settings: MpcOnlySettings,
    projector: Box<dyn Projector>,
    previous: Option<Trajectory>,
    geodesic: GeodesicGuide,
}

impl MpcOnly {
    pub fn new(settings: MpcOnlySettings) -> Self {
        Self::with_projector(settings, Box::new(ClarabelProjector::new()))
    }

    /// The same planner under another name (a variant of the config).
    pub fn named(self, name: &str) -> Self {
        MpcOnly {
            name: name.to_string(),
            ..self
        }
    }

    pub fn with_projector(settings: MpcOnlySettings, projector: Box<dyn Projector>) -> Self {
        MpcOnly {
            name: "mpc-only".into(),
            settings,
            projector,
            previous: None,
            geodesic: GeodesicGuide::default(),
        }
    }
}

impl Planner for MpcOnly {
    fn name(&self) -> &str {
        &self.name
    }

    fn horizon(&self) -> usize {
        self.settings.horizon
    }

    fn reset(&mut self, _seed: u64) {
        self.previous = None;
        self.geodesic.reset();
    }

    fn plan(&mut self, mission: &MissionSpec, obs: &Observation) -> Result<Plan, PlannerError> {
        let started = std::time::Instant::now();
        let h = self.settings.horizon;
        let mut times = StageTimes::default();
        let builds = self.geodesic.builds;
        let s = &self.settings;
        let problem = prepare_problem(mission, obs, h, &s.margins, &s.guide, &mut self.geodesic, &mut times)?;
        let cost_to_go = problem.cost_to_go.as_ref().map(|c| c.0.clone());
        let deadline = self.settings.anytime.deadline(started, mission.dt);
        let settings = ProjectionSettings {
            deadline,
            ..self.settings.projection.clone()
        };
        let report = times.time(Stage::Projection, || {
            let line = match &cost_to_go {
                Some(c) => geodesic_reference(c, obs.position, h, mission.dt, mission.u_max, mission.u_max),
                None => Trajectory::straight_line(obs.position, obs.goal, h, mission.dt, mission.u_max),
            };
            let warm = self.previous.as_ref().map(|p| p.shifted(obs.position));
            let report = self.projector.project(&problem, &settings, &line, warm.as_ref());
            if !report.safe && warm.is_some() && !settings.past_deadline() {
                // The shifted plan may have led into a dead end: try the line.
                let again = self.projector.project(&problem, &settings, &line, None);
                if again.safe || again.max_violation < report.max_violation {
                    return again;
                }
            }
            report
        });
        let (mut trajectory, mut safe) = (report.trajectory, report.safe);
        let mut candidates = vec![trajectory.clone()];
        let evasive = !safe && self.settings.anytime.evasive;
        let mut backup = false;
        if evasive {
            let (scale, projector) = (self.settings.anytime.evasion_scale, self.projector.as_mut());
            let evasion = ProjectionSettings {
                deadline: self.settings.anytime.evasion_deadline(started, mission.dt),
                ..settings.clone()
            };
            let previous = self.previous.as_ref().filter(|_| self.settings.anytime.backup);
            let f = times.time(Stage::Projection, || {
                anytime::evade(&problem, &evasion, scale, projector, &candidates, previous)
            });
            candidates.push(f.trajectory.clone());
            (trajectory, safe, backup) = (f.trajectory, f.safe, f.backup);
        }
        self.previous = Some(trajectory.clone());
        Ok(Plan {
            command: trajectory.control(0).to_vec(),
            safe,
            candidates,
            trajectory,
            times,
            at_deadline: settings.past_deadline(),
            evasive,
            backup,
            guide_built: self.geodesic.builds != builds,
        })
    }
}
