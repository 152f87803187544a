//! The global guide in the planners (DESIGN §1, "Beyond the paper: the
//! global guide"; issue 11): which obstacles build the cost-to-go (the
//! static tracks of the forecast), when it is rebuilt (the static set or the
//! goal moved beyond a tolerance), the subgoal at the horizon's reach, and
//! the warm start along the geodesic path. `guide = "euclidean"` (every
//! paper preset) leaves all of it off: the planners then use the straight
//! line exactly as before.

use crate::guide::{CostToGo, GuideError, GuideSettings, GuideSolver, Unreachable};
use crate::planner::{Observation, PlannerError};
use crate::prediction::ObstacleForecast;
use crate::problem::MissionSpec;
use crate::settings::{non_negative, positive, SettingsError};
use crate::trajectory::Trajectory;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Instant;

/// Which distance to the goal the planner steers by.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GuideKind {
    /// The straight line (the paper).
    #[default]
    Euclidean,
    /// The geodesic distance around the static structure (`guide.rs`).
    Geodesic,
}

/// The global guide's settings inside a planner's: a table
/// (`[petrel.guide]`, every field optional) or just the kind
/// (`guide = "geodesic"`, the other fields their defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, remote = "Self")]
pub struct GlobalGuideSettings {
    pub kind: GuideKind,
    /// Grid spacing (m); unset: 0.05 in 2D, 0.2 in 3D (a 3D build at 0.1 m
    /// takes 0.4-0.8 s, too long for a control period even when cached).
    pub resolution: Option<f64>,
    pub solver: GuideSolver,
    pub max_cells: usize,
    /// The subgoal lies `reach * u_max * H * dt` along the geodesic path.
    pub reach: f64,
    /// A track is static when its predicted centre moves less than this over
    /// the horizon (m) ...
    pub static_displacement: f64,
    /// ... and its predicted position std at step 0 is below this (m).
    pub static_sigma: f64,
    /// The cost-to-go is rebuilt when a static centre, radius or the goal
    /// moved by more than this (m), or the static set changed.
    pub rebuild_tolerance: f64,
    /// How long (s) the static tracks may enclose the goal (or cover it)
    /// before the planner refuses with the guide's error. Until then it plans
    /// on the straight line: a new track has no velocity yet and looks
    /// static — a rotor blade across a passage, a boat in a gap — and a
    /// transient closure must not end the mission.
    pub enclosed_patience: f64,
}

impl Default for GlobalGuideSettings {
    fn default() -> Self {
        GlobalGuideSettings {
            kind: GuideKind::Euclidean,
            resolution: None,
            solver: GuideSolver::FastMarching2,
            max_cells: 20_000_000,
            reach: 0.8,
            static_displacement: 0.05,
            static_sigma: 0.2,
            rebuild_tolerance: 0.05,
            enclosed_patience: 2.0,
        }
    }
}

impl Serialize for GlobalGuideSettings {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        GlobalGuideSettings::serialize(self, s)
    }
}

impl<'de> Deserialize<'de> for GlobalGuideSettings {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Either;
        impl<'de> serde::de::Visitor<'de> for Either {
            type Value = GlobalGuideSettings;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(r#""euclidean", "geodesic" or a table of the guide's settings"#)
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Self::Value, E> {
                let kind = GuideKind::deserialize(serde::de::value::StrDeserializer::<E>::new(v))?;
                Ok(GlobalGuideSettings {
                    kind,
                    ..GlobalGuideSettings::default()
                })
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, m: A) -> Result<Self::Value, A::Error> {
                GlobalGuideSettings::deserialize(serde::de::value::MapAccessDeserializer::new(m))
            }
        }
        d.deserialize_any(Either)
    }
}

/// The planner's default grid spacing in `dim` dimensions (m).
pub fn planner_resolution(dim: usize) -> f64 {
    if dim == 2 {
        0.05
    } else {
        0.2
    }
}

impl GlobalGuideSettings {
    pub fn validate(&self) -> Result<(), SettingsError> {
        if let Some(r) = self.resolution {
            positive("resolution", r)?;
        }
        crate::settings::check(self.max_cells >= 8, "max_cells", self.max_cells, "at least 8")?;
        positive("reach", self.reach)?;
        non_negative("static_displacement", self.static_displacement)?;
        non_negative("static_sigma", self.static_sigma)?;
        non_negative("rebuild_tolerance", self.rebuild_tolerance)?;
        non_negative("enclosed_patience", self.enclosed_patience)
    }

    /// The grid settings for `dim` dimensions.
    pub fn grid(&self, dim: usize) -> GuideSettings {
        GuideSettings {
            resolution: Some(self.resolution.unwrap_or_else(|| planner_resolution(dim))),
            solver: self.solver,
            max_cells: self.max_cells,
        }
    }

    pub fn is_geodesic(&self) -> bool {
        self.kind == GuideKind::Geodesic
    }
}

/// The static tracks of a forecast as `(centre now, radius)`: those whose
/// predicted centre moves less than `max_displacement` over the horizon with
/// a step-0 std below `max_sigma`; never another drone of the fleet.
pub fn static_obstacles(forecast: &ObstacleForecast, max_displacement: f64, max_sigma: f64) -> Vec<(Vec<f64>, f64)> {
    let d = forecast.dim;
    forecast
        .obstacles
        .iter()
        .filter(|o| {
            // Another drone hovering is not part of the structure.
            if crate::peers::is_peer(o.id) {
                return false;
            }
            let steps = o.sigma.len();
            let first = &o.centers[..d];
            let still =
                (1..steps).all(|k| crate::geometry::dist(first, &o.centers[k * d..(k + 1) * d]) < max_displacement);
            still && o.sigma.first().is_some_and(|s| *s < max_sigma)
        })
        .map(|o| (o.centers[..d].to_vec(), o.radius))
        .collect()
}

/// The cost-to-go a planner holds, built lazily and cached.
#[derive(Default)]
pub struct GeodesicGuide {
    cache: Option<Arc<CostToGo>>,
    /// How many builds, and the wall time of the last one (ms).
    pub builds: usize,
    pub last_build_ms: f64,
    /// Calls planned on the straight line because the static tracks
    /// enclosed or covered the goal, and since when (observation time) that
    /// has lasted.
    pub fallbacks: usize,
    enclosed_since: Option<f64>,
    /// Added to the obstacles' inflation: the planner's allowance for what
    /// the mission declares it cannot plan ([`crate::problem::MarginSettings::drift`]),
    /// so that the guide routes where the keep-outs leave room. The planner
    /// sets it before each update.
    pub drift: f64,
}

impl GeodesicGuide {
    /// Forgets the cached cost-to-go.
    pub fn reset(&mut self) {
        self.cache = None;
        self.enclosed_since = None;
    }

    /// The cost-to-go for this observation: the cached one when it was built
    /// for the same static set and goal (within the tolerance), else a new
    /// build. When the static tracks enclose the goal or cover it, `None`
    /// (plan on the straight line) for up to `enclosed_patience` seconds,
    /// then the error naming why; any other failure is an error at once.
    pub fn update(
        &mut self,
        settings: &GlobalGuideSettings,
        mission: &MissionSpec,
        obs: &Observation,
    ) -> Result<Option<Arc<CostToGo>>, PlannerError> {
        match self.try_update(settings, mission, obs) {
            Ok(c) => {
                self.enclosed_since = None;
                Ok(Some(c))
            }
            Err(
                e @ (GuideError::StartUnreachable {
                    reason: Unreachable::Enclosed { .. },
                    ..
                }
                | GuideError::GoalInObstacle { .. }),
            ) => {
                let since = *self.enclosed_since.get_or_insert(obs.time);
                if obs.time - since >= settings.enclosed_patience {
                    return Err(PlannerError::Guide(e));
                }
                self.fallbacks += 1;
                Ok(None)
            }
            Err(e) => Err(PlannerError::Guide(e)),
        }
    }

    fn try_update(
        &mut self,
        settings: &GlobalGuideSettings,
        mission: &MissionSpec,
        obs: &Observation,
    ) -> Result<Arc<CostToGo>, GuideError> {
        let obstacles = static_obstacles(obs.forecast, settings.static_displacement, settings.static_sigma);
        let inflation = mission.robot_radius + mission.safety_margin + self.drift;
        let fresh = self
            .cache
            .as_ref()
            .is_some_and(|c| c.is_built_for(&obstacles, inflation, obs.goal, settings.rebuild_tolerance));
        if !fresh {
            let start = Instant::now();
            let built = CostToGo::build(
                &mission.bounds_min,
                &mission.bounds_max,
                &obstacles,
                inflation,
                obs.goal,
                &settings.grid(mission.dim),
            )?;
            self.last_build_ms = start.elapsed().as_secs_f64() * 1e3;
            self.builds += 1;
            self.cache = Some(Arc::new(built));
        }
        let c = self.cache.clone().expect("built above");
        match c.distance_from(obs.position) {
            // Enclosed: no path exists. Inside an inflated obstacle, outside
            // the box or narrower than the grid: the extended field still
            // leads out, the local planner handles it.
            Err(
                e @ GuideError::StartUnreachable {
                    reason: Unreachable::Enclosed { .. },
                    ..
                },
            ) => Err(e),
            _ => Ok(c),
        }
    }
}

/// The subgoal: the point `reach` along the geodesic path from `p0`, or the
/// goal itself when it is within reach.
pub fn subgoal(c: &CostToGo, p0: &[f64], reach: f64) -> Vec<f64> {
    if c.value(p0) <= reach {
        c.goal().to_vec()
    } else {
        c.point_along(p0, reach)
    }
}

/// The reach of the subgoal for a horizon `h` (m).
pub fn reach(settings: &GlobalGuideSettings, mission: &MissionSpec, h: usize) -> f64 {
    settings.reach * mission.u_max * h as f64 * mission.dt
}

/// A reference along the geodesic path from `p0`: the path resampled at
/// `speed` per step (`speed <= u_max`), each step's control clipped to the
/// per-axis bound, stopping at the goal.
pub fn geodesic_reference(c: &CostToGo, p0: &[f64], h: usize, dt: f64, u_max: f64, speed: f64) -> Trajectory {
    let path = c.path(p0, speed * dt * h as f64 + 1e-9);
    let d = p0.len();
    // Cumulative arc length of the path.
    let mut s = vec![0.0];
    for w in path.windows(2) {
        s.push(s.last().expect("non-empty") + crate::geometry::dist(&w[0], &w[1]));
    }
    let at = |arc: f64| -> Vec<f64> {
        let j = s.partition_point(|x| *x <= arc);
        if j == 0 {
            return path[0].clone();
        }
        if j >= s.len() {
            return path[path.len() - 1].clone();
        }
        let (a, b) = (s[j - 1], s[j]);
        let t = if b > a { (arc - a) / (b - a) } else { 0.0 };
        (0..d)
            .map(|i| path[j - 1][i] + t * (path[j][i] - path[j - 1][i]))
            .collect()
    };
    let mut controls = Vec::with_capacity(h * d);
    let mut p = p0.to_vec();
    for k in 1..=h {
        let target = at(speed * dt * k as f64);
        for a in 0..d {
            let u = ((target[a] - p[a]) / dt).clamp(-u_max, u_max);
            controls.push(u);
            p[a] += dt * u;
        }
    }
    Trajectory::from_controls(p0, controls, dt)
}
