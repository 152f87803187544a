//! Scenario files (`scenarios/FORMAT.md`): the world, the drone, the task and
//! what counts as safe, with every check of "What a valid file is", and the
//! seeded draw of one trial's world.

use crate::geometry::dist;
use crate::rng::trial_rng;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What is wrong with a scenario file: the file, and where there is one the
/// obstacle index and the field.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{file}: cannot read the file")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: not a valid scenario: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: {}field `{field}`: {problem}", obstacle.map(|i| format!("obstacle {i}: ")).unwrap_or_default())]
    Invalid {
        file: String,
        obstacle: Option<usize>,
        field: String,
        problem: String,
    },
}

impl ScenarioError {
    fn invalid(file: &str, obstacle: Option<usize>, field: &str, problem: impl Into<String>) -> Self {
        ScenarioError::Invalid {
            file: file.to_string(),
            obstacle,
            field: field.to_string(),
            problem: problem.into(),
        }
    }
}

/// A number, or a range `[lo, hi]` drawn uniformly per trial.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Range {
    pub lo: f64,
    pub hi: f64,
}

impl Range {
    pub fn fixed(x: f64) -> Self {
        Range { lo: x, hi: x }
    }
    /// Draws from `U(lo, hi)`; a fixed number consumes no randomness.
    pub fn draw(&self, rng: &mut ChaCha8Rng) -> f64 {
        if self.hi > self.lo {
            rng.random_range(self.lo..=self.hi)
        } else {
            self.lo
        }
    }
}

/// Direction of an orbit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    Ccw,
    Cw,
    Random,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Robot {
    pub radius: f64,
    pub u_max: f64,
    /// Time constant (s) of the drone's first-order velocity response: it
    /// reaches a commanded velocity `u` as `v' = (u - v) / tau`. 0: at once
    /// (the single integrator the planners assume).
    pub tau: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Task {
    pub start: Vec<f64>,
    pub goal: Vec<f64>,
    pub start_jitter: f64,
    pub goal_jitter: f64,
    pub goal_tolerance: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Safety {
    pub margin: f64,
    pub bounds_min: Vec<f64>,
    pub bounds_max: Vec<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Sensing {
    pub position_noise: f64,
}

/// Wind that carries the drone: a mean (m/s, per axis) plus a gust, an
/// Ornstein–Uhlenbeck process per axis with stationary standard deviation
/// `gust` (m/s) and correlation time `gust_time` (s). All zero by default.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Disturbance {
    pub wind_mean: Vec<f64>,
    pub gust: f64,
    pub gust_time: f64,
}

impl Disturbance {
    /// No wind at all.
    pub fn is_calm(&self) -> bool {
        self.gust == 0.0 && self.wind_mean.iter().all(|w| *w == 0.0)
    }
}

/// An orbiting sphere: a double integrator tracking its orbit with a PD law.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OrbitSpec {
    pub center: Vec<f64>,
    pub orbit_radius: Range,
    pub angular_speed: Range,
    pub direction: Direction,
    pub phase: Range,
    pub plane: [usize; 2],
    pub kp: f64,
    pub kd: f64,
    pub group: Option<String>,
    pub phase_offset: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum ObstacleKind {
    Static { center: Vec<f64> },
    Orbit(OrbitSpec),
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ObstacleSpec {
    pub kind: ObstacleKind,
    pub radius: f64,
}

/// A validated scenario.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    pub dim: usize,
    pub dt: f64,
    pub max_steps: usize,
    pub robot: Robot,
    pub task: Task,
    pub safety: Safety,
    pub sensing: Sensing,
    pub disturbance: Disturbance,
    pub obstacles: Vec<ObstacleSpec>,
}

// ---- the file as written ------------------------------------------------

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: String,
    #[serde(default)]
    description: String,
    dim: i64,
    dt: f64,
    max_steps: i64,
    robot: RawRobot,
    task: RawTask,
    safety: RawSafety,
    #[serde(default)]
    sensing: Option<RawSensing>,
    #[serde(default)]
    disturbance: Option<RawDisturbance>,
    #[serde(default, rename = "obstacle")]
    obstacles: Vec<toml::Table>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    radius: f64,
    u_max: f64,
    #[serde(default)]
    tau: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTask {
    start: Vec<f64>,
    goal: Vec<f64>,
    #[serde(default)]
    start_jitter: f64,
    #[serde(default)]
    goal_jitter: f64,
    goal_tolerance: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSafety {
    margin: f64,
    bounds_min: Vec<f64>,
    bounds_max: Vec<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSensing {
    #[serde(default)]
    position_noise: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDisturbance {
    #[serde(default)]
    wind_mean: Option<Vec<f64>>,
    #[serde(default)]
    gust: f64,
    #[serde(default = "default_gust_time")]
    gust_time: f64,
}

/// The gust's correlation time when a scenario does not give one (s).
fn default_gust_time() -> f64 {
    2.0
}

const STATIC_FIELDS: &[&str] = &["kind", "center", "radius"];
const ORBIT_FIELDS: &[&str] = &[
    "kind",
    "center",
    "orbit_radius",
    "angular_speed",
    "direction",
    "phase",
    "radius",
    "plane",
    "kp",
    "kd",
    "group",
    "phase_offset",
];

/// Reads one obstacle table, naming the obstacle and field in every error.
struct ObstacleReader<'a> {
    file: &'a str,
    index: usize,
    table: &'a toml::Table,
    dim: usize,
}

impl ObstacleReader<'_> {
    fn err(&self, field: &str, problem: impl Into<String>) -> ScenarioError {
        ScenarioError::invalid(self.file, Some(self.index), field, problem)
    }

    fn number(v: &toml::Value) -> Option<f64> {
        match v {
            toml::Value::Float(x) => Some(*x),
            toml::Value::Integer(i) => Some(*i as f64),
            _ => None,
        }
    }

    fn get_f64(&self, field: &str) -> Result<Option<f64>, ScenarioError> {
        match self.table.get(field) {
            None => Ok(None),
            Some(v) => Self::number(v)
                .filter(|x| x.is_finite())
                .map(Some)
                .ok_or_else(|| self.err(field, format!("expected a finite number, got {v}"))),
        }
    }

    fn req_f64(&self, field: &str) -> Result<f64, ScenarioError> {
        self.get_f64(field)?.ok_or_else(|| self.err(field, "missing"))
    }

    fn positive(&self, field: &str) -> Result<f64, ScenarioError> {
        let x = self.req_f64(field)?;
        if x <= 0.0 {
            return Err(self.err(field, format!("must be positive, got {x}")));
        }
        Ok(x)
    }

    fn vector(&self, field: &str) -> Result<Vec<f64>, ScenarioError> {
        let v = self.table.get(field).ok_or_else(|| self.err(field, "missing"))?;
        let arr = v
            .as_array()
            .ok_or_else(|| self.err(field, format!("expected a vector of {} numbers, got {v}", self.dim)))?;
        let out: Option<Vec<f64>> = arr.iter().map(Self::number).collect();
        let out = out
            .filter(|o| o.iter().all(|x| x.is_finite()))
            .ok_or_else(|| self.err(field, format!("expected finite numbers, got {v}")))?;
        if out.len() != self.dim {
            return Err(self.err(field, format!("has {} entries but dim = {}", out.len(), self.dim)));
        }
        Ok(out)
    }

    fn range(&self, field: &str, default: Option<Range>) -> Result<Range, ScenarioError> {
        let Some(v) = self.table.get(field) else {
            return default.ok_or_else(|| self.err(field, "missing"));
        };
        if let Some(x) = Self::number(v) {
            if !x.is_finite() {
                return Err(self.err(field, format!("expected a finite number, got {x}")));
            }
            return Ok(Range::fixed(x));
        }
        let arr = v
            .as_array()
            .ok_or_else(|| self.err(field, format!("expected a number or a range [lo, hi], got {v}")))?;
        let nums: Option<Vec<f64>> = arr.iter().map(Self::number).collect();
        match nums.as_deref() {
            Some([lo, hi]) if lo.is_finite() && hi.is_finite() => {
                if lo > hi {
                    Err(self.err(field, format!("range has lo > hi: [{lo}, {hi}]")))
                } else {
                    Ok(Range { lo: *lo, hi: *hi })
                }
            }
            _ => Err(self.err(field, format!("expected a number or a range [lo, hi], got {v}"))),
        }
    }

    fn check_fields(&self, allowed: &[&str], kind: &str) -> Result<(), ScenarioError> {
        for key in self.table.keys() {
            if !allowed.contains(&key.as_str()) {
                return Err(self.err(
                    key,
                    format!("unknown field for kind = \"{kind}\" (allowed: {})", allowed.join(", ")),
                ));
            }
        }
        Ok(())
    }

    fn read(&self) -> Result<ObstacleSpec, ScenarioError> {
        let kind = match self.table.get("kind") {
            Some(toml::Value::String(s)) => s.as_str(),
            Some(v) => return Err(self.err("kind", format!("expected a string, got {v}"))),
            None => return Err(self.err("kind", "missing (\"static\" or \"orbit\")")),
        };
        match kind {
            "static" => {
                self.check_fields(STATIC_FIELDS, kind)?;
                Ok(ObstacleSpec {
                    kind: ObstacleKind::Static {
                        center: self.vector("center")?,
                    },
                    radius: self.positive("radius")?,
                })
            }
            "orbit" => {
                self.check_fields(ORBIT_FIELDS, kind)?;
                let center = self.vector("center")?;
                let radius = self.positive("radius")?;
                let orbit_radius = self.range("orbit_radius", None)?;
                if orbit_radius.lo <= 0.0 {
                    return Err(self.err("orbit_radius", format!("must be positive, got {}", orbit_radius.lo)));
                }
                let angular_speed = self.range("angular_speed", None)?;
                if angular_speed.lo < 0.0 {
                    return Err(self.err(
                        "angular_speed",
                        format!("is a magnitude and must not be negative, got {}", angular_speed.lo),
                    ));
                }
                let direction = match self.table.get("direction") {
                    None => Direction::Ccw,
                    Some(toml::Value::String(s)) => match s.as_str() {
                        "ccw" => Direction::Ccw,
                        "cw" => Direction::Cw,
                        "random" => Direction::Random,
                        other => {
                            return Err(self.err(
                                "direction",
                                format!("unknown direction \"{other}\" (\"ccw\", \"cw\" or \"random\")"),
                            ))
                        }
                    },
                    Some(v) => return Err(self.err("direction", format!("expected a string, got {v}"))),
                };
                let phase = self.range("phase", Some(Range::fixed(0.0)))?;
                let plane = match self.table.get("plane") {
                    None => [0, 1],
                    Some(v) => {
                        let arr = v
                            .as_array()
                            .filter(|a| a.len() == 2)
                            .ok_or_else(|| self.err("plane", format!("expected two axis indices, got {v}")))?;
                        let mut axes = [0usize; 2];
                        for (i, a) in arr.iter().enumerate() {
                            axes[i] = a
                                .as_integer()
                                .filter(|&x| x >= 0 && (x as usize) < self.dim)
                                .ok_or_else(|| self.err("plane", format!("axis {a} is not in 0..{}", self.dim)))?
                                as usize;
                        }
                        if axes[0] == axes[1] {
                            return Err(self.err("plane", format!("names axis {} twice", axes[0])));
                        }
                        axes
                    }
                };
                let group = match self.table.get("group") {
                    None => None,
                    Some(toml::Value::String(s)) => Some(s.clone()),
                    Some(v) => return Err(self.err("group", format!("expected a string, got {v}"))),
                };
                Ok(ObstacleSpec {
                    kind: ObstacleKind::Orbit(OrbitSpec {
                        center,
                        orbit_radius,
                        angular_speed,
                        direction,
                        phase,
                        plane,
                        kp: self.positive("kp")?,
                        kd: self.positive("kd")?,
                        group,
                        phase_offset: self.get_f64("phase_offset")?.unwrap_or(0.0),
                    }),
                    radius,
                })
            }
            other => Err(self.err("kind", format!("unknown kind \"{other}\" (\"static\" or \"orbit\")"))),
        }
    }
}

impl Scenario {
    /// Reads and validates a scenario file.
    pub fn load(path: impl AsRef<Path>) -> Result<Scenario, ScenarioError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            file: file.clone(),
            source,
        })?;
        Scenario::parse(&text, &file)
    }

    /// Parses and validates scenario text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Scenario, ScenarioError> {
        let raw: RawScenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            file: file.to_string(),
            message: e.to_string().trim().replace('\n', " | "),
        })?;
        let inv = |field: &str, problem: String| ScenarioError::invalid(file, None, field, problem);
        if raw.dim != 2 && raw.dim != 3 {
            return Err(inv("dim", format!("must be 2 or 3, got {}", raw.dim)));
        }
        let dim = raw.dim as usize;
        let positive = |field: &str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(x)
            } else {
                Err(inv(field, format!("must be positive, got {x}")))
            }
        };
        let non_negative = |field: &str, x: f64| {
            if x.is_finite() && x >= 0.0 {
                Ok(x)
            } else {
                Err(inv(field, format!("must not be negative, got {x}")))
            }
        };
        let vector = |field: &str, v: Vec<f64>| {
            if v.len() != dim {
                Err(inv(field, format!("has {} entries but dim = {dim}", v.len())))
            } else if v.iter().any(|x| !x.is_finite()) {
                Err(inv(field, format!("must be finite, got {v:?}")))
            } else {
                Ok(v)
            }
        };
        let dt = positive("dt", raw.dt)?;
        if raw.max_steps <= 0 {
            return Err(inv("max_steps", format!("must be positive, got {}", raw.max_steps)));
        }
        let robot = Robot {
            radius: positive("robot.radius", raw.robot.radius)?,
            u_max: positive("robot.u_max", raw.robot.u_max)?,
            tau: non_negative("robot.tau", raw.robot.tau)?,
        };
        let task = Task {
            start: vector("task.start", raw.task.start)?,
            goal: vector("task.goal", raw.task.goal)?,
            start_jitter: non_negative("task.start_jitter", raw.task.start_jitter)?,
            goal_jitter: non_negative("task.goal_jitter", raw.task.goal_jitter)?,
            goal_tolerance: positive("task.goal_tolerance", raw.task.goal_tolerance)?,
        };
        let safety = Safety {
            margin: non_negative("safety.margin", raw.safety.margin)?,
            bounds_min: vector("safety.bounds_min", raw.safety.bounds_min)?,
            bounds_max: vector("safety.bounds_max", raw.safety.bounds_max)?,
        };
        for a in 0..dim {
            if safety.bounds_min[a] >= safety.bounds_max[a] {
                return Err(inv(
                    "safety.bounds_max",
                    format!(
                        "axis {a}: bounds_max {} is not above bounds_min {}",
                        safety.bounds_max[a], safety.bounds_min[a]
                    ),
                ));
            }
        }
        let sensing = Sensing {
            position_noise: non_negative(
                "sensing.position_noise",
                raw.sensing.map(|s| s.position_noise).unwrap_or(0.0),
            )?,
        };
        let disturbance = match raw.disturbance {
            None => Disturbance {
                wind_mean: vec![0.0; dim],
                gust: 0.0,
                gust_time: default_gust_time(),
            },
            Some(d) => Disturbance {
                wind_mean: match d.wind_mean {
                    Some(w) => vector("disturbance.wind_mean", w)?,
                    None => vec![0.0; dim],
                },
                gust: non_negative("disturbance.gust", d.gust)?,
                gust_time: positive("disturbance.gust_time", d.gust_time)?,
            },
        };
        let obstacles = raw
            .obstacles
            .iter()
            .enumerate()
            .map(|(index, table)| {
                ObstacleReader {
                    file,
                    index,
                    table,
                    dim,
                }
                .read()
            })
            .collect::<Result<Vec<_>, _>>()?;
        let scenario = Scenario {
            name: raw.name,
            description: raw.description,
            dim,
            dt,
            max_steps: raw.max_steps as usize,
            robot,
            task,
            safety,
            sensing,
            disturbance,
            obstacles,
        };
        scenario.check_room(file)?;
        Ok(scenario)
    }

    /// The checks at t = 0: both boxes inside the bounds by the robot radius,
    /// and clear of every obstacle by `robot.radius + r_j + margin` (for an
    /// orbit, over the whole annulus its draws can give).
    fn check_room(&self, file: &str) -> Result<(), ScenarioError> {
        let boxes = [
            ("task.start", &self.task.start, self.task.start_jitter),
            ("task.goal", &self.task.goal, self.task.goal_jitter),
        ];
        for (field, centre, jitter) in boxes {
            for a in 0..self.dim {
                let lo = centre[a] - jitter;
                let hi = centre[a] + jitter;
                if lo < self.safety.bounds_min[a] + self.robot.radius
                    || hi > self.safety.bounds_max[a] - self.robot.radius
                {
                    return Err(ScenarioError::invalid(
                        file,
                        None,
                        field,
                        format!(
                            "axis {a}: the box [{lo}, {hi}] (with jitter {jitter}) is not inside the bounds [{}, {}] by the robot radius {}",
                            self.safety.bounds_min[a], self.safety.bounds_max[a], self.robot.radius
                        ),
                    ));
                }
            }
            for (j, obs) in self.obstacles.iter().enumerate() {
                let need = self.robot.radius + obs.radius + self.safety.margin;
                let room = box_to_obstacle_distance(centre, jitter, obs);
                if room < need {
                    return Err(ScenarioError::invalid(
                        file,
                        Some(j),
                        field,
                        format!(
                            "the {} box (±{jitter}) comes within {room:.3} m of the obstacle's centre{}, but needs {need:.3} m (robot radius + obstacle radius + margin)",
                            if field == "task.start" { "start" } else { "goal" },
                            if matches!(obs.kind, ObstacleKind::Orbit(_)) { " over its whole orbit annulus" } else { "" }
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The world of trial `(seed, trial)` and the generator that goes on to
    /// drive the sensors: the same arguments always give the same draws.
    pub fn draw_trial(&self, seed: u64, trial: u64) -> (TrialWorld, ChaCha8Rng) {
        let mut rng = trial_rng(&self.name, seed, trial, 0);
        let jitter = |rng: &mut ChaCha8Rng, c: &[f64], j: f64| -> Vec<f64> {
            c.iter()
                .map(|x| if j > 0.0 { x + rng.random_range(-j..=j) } else { *x })
                .collect()
        };
        let start = jitter(&mut rng, &self.task.start, self.task.start_jitter);
        let goal = jitter(&mut rng, &self.task.goal, self.task.goal_jitter);
        // Groups share one draw of (angular speed, direction, phase), made at
        // the group's first obstacle from that obstacle's ranges.
        let mut groups: Vec<(String, f64, f64)> = Vec::new();
        let mut obstacles = Vec::with_capacity(self.obstacles.len());
        for spec in &self.obstacles {
            let motion = match &spec.kind {
                ObstacleKind::Static { center } => Motion::Static { center: center.clone() },
                ObstacleKind::Orbit(o) => {
                    let orbit_radius = o.orbit_radius.draw(&mut rng);
                    let shared = o
                        .group
                        .as_ref()
                        .and_then(|g| groups.iter().find(|(name, _, _)| name == g))
                        .map(|(_, w, ph)| (*w, *ph));
                    let (omega, phase) = match shared {
                        Some(s) => s,
                        None => {
                            let speed = o.angular_speed.draw(&mut rng);
                            let sign = match o.direction {
                                Direction::Ccw => 1.0,
                                Direction::Cw => -1.0,
                                Direction::Random => {
                                    if rng.random_bool(0.5) {
                                        1.0
                                    } else {
                                        -1.0
                                    }
                                }
                            };
                            let phase = o.phase.draw(&mut rng);
                            if let Some(g) = &o.group {
                                groups.push((g.clone(), sign * speed, phase));
                            }
                            (sign * speed, phase)
                        }
                    };
                    Motion::Orbit {
                        center: o.center.clone(),
                        orbit_radius,
                        omega,
                        phase: phase + o.phase_offset,
                        plane: o.plane,
                        kp: o.kp,
                        kd: o.kd,
                    }
                }
            };
            obstacles.push(ObstacleInstance {
                radius: spec.radius,
                motion,
            });
        }
        (TrialWorld { start, goal, obstacles }, rng)
    }
}

/// Smallest distance between the box `centre ± jitter` and the positions the
/// obstacle's centre can take (a point, or the annulus of its orbit radii).
fn box_to_obstacle_distance(centre: &[f64], jitter: f64, obs: &ObstacleSpec) -> f64 {
    let to_box = |p: &[f64]| -> f64 {
        p.iter()
            .zip(centre)
            .map(|(x, c)| {
                let d = ((x - c).abs() - jitter).max(0.0);
                d * d
            })
            .sum::<f64>()
            .sqrt()
    };
    match &obs.kind {
        ObstacleKind::Static { center } => to_box(center),
        ObstacleKind::Orbit(o) => {
            // Dense sampling of the annulus, made conservative by half the
            // largest gap between neighbouring samples.
            const ANGLES: usize = 2048;
            const RADII: usize = 16;
            let mut best = f64::INFINITY;
            let (lo, hi) = (o.orbit_radius.lo, o.orbit_radius.hi);
            let mut p = o.center.clone();
            for ri in 0..=RADII {
                let r = lo + (hi - lo) * ri as f64 / RADII as f64;
                for ai in 0..ANGLES {
                    let th = std::f64::consts::TAU * ai as f64 / ANGLES as f64;
                    p[o.plane[0]] = o.center[o.plane[0]] + r * th.cos();
                    p[o.plane[1]] = o.center[o.plane[1]] + r * th.sin();
                    best = best.min(to_box(&p));
                }
            }
            let gap = 0.5 * (hi * std::f64::consts::TAU / ANGLES as f64).max((hi - lo) / RADII as f64);
            (best - gap).max(0.0)
        }
    }
}

/// How one obstacle of a drawn trial moves.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum Motion {
    Static {
        center: Vec<f64>,
    },
    /// Reference `c + R (cos(phase + omega t), sin(phase + omega t))` in the
    /// two `plane` axes (`omega` signed), tracked with `a = kp (r - p) + kd (r' - v)`.
    Orbit {
        center: Vec<f64>,
        orbit_radius: f64,
        omega: f64,
        phase: f64,
        plane: [usize; 2],
        kp: f64,
        kd: f64,
    },
}

impl Motion {
    /// The reference position and velocity at time `t`.
    pub fn reference(&self, t: f64) -> (Vec<f64>, Vec<f64>) {
        match self {
            Motion::Static { center } => (center.clone(), vec![0.0; center.len()]),
            Motion::Orbit {
                center,
                orbit_radius,
                omega,
                phase,
                plane,
                ..
            } => {
                let th = phase + omega * t;
                let mut p = center.clone();
                let mut v = vec![0.0; center.len()];
                p[plane[0]] += orbit_radius * th.cos();
                p[plane[1]] += orbit_radius * th.sin();
                v[plane[0]] = -orbit_radius * omega * th.sin();
                v[plane[1]] = orbit_radius * omega * th.cos();
                (p, v)
            }
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ObstacleInstance {
    pub radius: f64,
    pub motion: Motion,
}

/// One trial's world: start, goal and the obstacles' drawn motions.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrialWorld {
    pub start: Vec<f64>,
    pub goal: Vec<f64>,
    pub obstacles: Vec<ObstacleInstance>,
}

impl TrialWorld {
    /// Smallest clearance `|p - c_j| - (r_robot + r_j)` at the reference positions at t.
    pub fn reference_clearance(&self, p: &[f64], robot_radius: f64, t: f64) -> f64 {
        self.obstacles
            .iter()
            .map(|o| dist(p, &o.motion.reference(t).0) - robot_radius - o.radius)
            .fold(f64::INFINITY, f64::min)
    }
}
