//! The evaluation harness (DESIGN §3, `scenarios/FORMAT.md` "Outcomes"): runs a
//! planner closed-loop on seeded trials and judges collision, safety
//! violation, GR and SCGR; per-seed fractions give the mean and population
//! standard deviation, as Table I of the paper.

use crate::edge::{EdgeController, EdgeSettings};
use crate::geometry::dist;
use crate::planner::{Observation, Plan, Planner, PlannerError, StageTimes};
use crate::prediction::{KalmanTracker, ObstaclePredictor, TrackerSettings};
use crate::problem::MissionSpec;
use crate::scenario::Scenario;
use crate::sim::Simulator;
use crate::tracker::AssociatingTracker;
use crate::trajectory::Trajectory;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Sub-steps per control period at which the judge checks clearance between
/// knot points: every integration sub-step of the simulator's obstacles, so
/// the obstacle positions judged are exactly the simulated ones
/// (`scenarios/FORMAT.md`, "Outcomes of a trial").
pub const JUDGE_SUBSTEPS: usize = crate::sim::OBSTACLE_SUBSTEPS;
const _: () = assert!(JUDGE_SUBSTEPS >= 10, "the judge needs at least 10 sub-steps per dt");

/// Why a step was a safety violation or a collision.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Event {
    /// The worst clearance to `obstacle` over the period ending at knot
    /// `step`, at its sub-step `substep` (of [`JUDGE_SUBSTEPS`]; the knot
    /// itself is `substep == JUDGE_SUBSTEPS`, and step 0 is its knot only).
    Collision {
        step: usize,
        obstacle: usize,
        clearance: f64,
        #[serde(default)]
        substep: usize,
    },
    MarginViolation {
        step: usize,
        obstacle: usize,
        clearance: f64,
        #[serde(default)]
        substep: usize,
    },
    ControlBound {
        step: usize,
        command: Vec<f64>,
    },
    OutOfBounds {
        step: usize,
        position: Vec<f64>,
    },
    UnsafePlan {
        step: usize,
    },
}

/// The one cause a trial failed for, by precedence: `collision` > `margin` >
/// `control_bound` > `workspace` > `timeout`; `none` iff the goal was
/// reached with no safety violation (the trial counts for SCGR).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    None,
    Collision,
    Margin,
    ControlBound,
    Workspace,
    Timeout,
}

impl Failure {
    pub const ALL: [Failure; 6] = [
        Failure::None,
        Failure::Collision,
        Failure::Margin,
        Failure::ControlBound,
        Failure::Workspace,
        Failure::Timeout,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Failure::None => "none",
            Failure::Collision => "collision",
            Failure::Margin => "margin",
            Failure::ControlBound => "control_bound",
            Failure::Workspace => "workspace",
            Failure::Timeout => "timeout",
        }
    }
}

/// One trial's outcome, as written in the result JSON. The fields marked
/// "absent from older results" load as `None` from results written before
/// the judge checked between knots.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialSummary {
    pub seed: u64,
    pub trial: u64,
    pub goal_reached: bool,
    pub collision: bool,
    pub safety_violation: bool,
    pub steps: usize,
    /// Smallest clearance over every judged sub-step (knots included).
    pub min_clearance: f64,
    /// Plans the planner itself flagged unsafe.
    pub unsafe_plans: usize,
    /// Wall time of each planner call that produced an executed control.
    pub time_per_action_ms: Vec<f64>,
    /// The one cause of failure (absent from older results).
    #[serde(default)]
    pub failure: Option<Failure>,
    /// Smallest clearance at the knot points only, for comparison with
    /// `min_clearance` (absent from older results).
    #[serde(default)]
    pub min_clearance_at_knots: Option<f64>,
    /// Length of the flown path, m (absent from older results).
    #[serde(default)]
    pub path_length: Option<f64>,
    /// `steps * dt` when the goal was reached, s; null otherwise.
    #[serde(default)]
    pub time_to_goal: Option<f64>,
    /// Mean `|u[k] - u[k-1]|` over consecutive executed commands, m/s; null
    /// with fewer than two commands (absent from older results).
    #[serde(default)]
    pub smoothness: Option<f64>,
    /// Planner calls that stopped refining at their deadline, that found no
    /// feasible candidate (the fallbacks: the backup, the evasive plan) and,
    /// of those, that flew the backup (counted by `petrel eval`; null from
    /// the services, whose plans do not say, and in older results).
    #[serde(default)]
    pub deadline_plans: Option<usize>,
    #[serde(default)]
    pub evasive_plans: Option<usize>,
    #[serde(default)]
    pub backup_plans: Option<usize>,
    /// Planner calls that (re)built the global guide's cost-to-go (counted
    /// by `petrel eval`; null from the services and in older results).
    #[serde(default)]
    pub guide_builds: Option<usize>,
    /// The median wall time of each stage over the planner's calls, ms
    /// (`petrel eval`; null from the services and in older results).
    #[serde(default)]
    pub stage_ms: Option<StageTimes>,
}

/// Everything that happened in a trial, for plots.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialLog {
    pub start: Vec<f64>,
    pub goal: Vec<f64>,
    /// Drone positions at steps 0..=steps.
    pub positions: Vec<Vec<f64>>,
    /// True obstacle centres per step.
    pub obstacles: Vec<Vec<Vec<f64>>>,
    pub radii: Vec<f64>,
    pub commands: Vec<Vec<f64>>,
    pub events: Vec<Event>,
    /// The candidates and the selected plan of each step (when asked for).
    pub plans: Vec<(Vec<Trajectory>, Trajectory)>,
    /// The planner's own stage timings of each step.
    pub stage_times: Vec<StageTimes>,
}

#[derive(Clone, Debug)]
pub struct TrialResult {
    pub summary: TrialSummary,
    pub log: TrialLog,
}

/// Which obstacle predictor a trial's planner sees.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackerChoice {
    /// The deployed tracker service's: anonymous detections, gated
    /// association, births and deaths, circle fits.
    #[default]
    Associate,
    /// One Kalman filter per true obstacle id (the paper's setting).
    Ids,
}

/// When a plan's command takes effect.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Latency {
    /// At once: the command computed from the state at step k flies from
    /// step k (Table I).
    #[default]
    None,
    /// After the wall time the planner actually took: the edge keeps
    /// tracking the previous plan meanwhile, and the planner's next call
    /// starts at the first step after it finished.
    Measured,
    /// After this many seconds, whatever the planner took.
    Fixed(f64),
}

impl std::str::FromStr for Latency {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Latency::None),
            "measured" => Ok(Latency::Measured),
            ms => match ms.trim_end_matches("ms").parse::<f64>() {
                Ok(v) if v.is_finite() && v >= 0.0 => Ok(Latency::Fixed(v / 1e3)),
                _ => Err(format!(
                    "latency `{s}`: expected `none`, `measured` or milliseconds (e.g. `50`)"
                )),
            },
        }
    }
}

/// Options of a trial run.
#[derive(Clone, Debug, Default)]
pub struct TrialOptions {
    pub tracker: TrackerSettings,
    pub predictor: TrackerChoice,
    pub association: crate::tracker::AssociationSettings,
    pub latency: Latency,
    /// Keep every step's candidates in the log (memory heavy).
    pub record_plans: bool,
}

/// What the judge has seen so far of a trial.
#[derive(Clone, Debug)]
struct Verdict {
    min_clearance: f64,
    min_clearance_at_knots: f64,
    collision: bool,
    margin: bool,
    control_bound: bool,
    workspace: bool,
}

/// Judges the motion of the control period that ends at knot `step`: the
/// drone at `drone[s]` and the obstacles' true centres at `path[s]`, at
/// sub-step `s = 0..=n` (`[0]` at the previous knot, already judged, `[n]` at
/// this knot). With one entry only (`n = 0`, step 0), just the knot is judged.
fn judge_period(
    scenario: &Scenario,
    radii: &[f64],
    step: usize,
    drone: &[Vec<f64>],
    path: &[Vec<Vec<f64>>],
    events: &mut Vec<Event>,
    v: &mut Verdict,
) {
    assert_eq!(
        drone.len(),
        path.len(),
        "the drone's and the obstacles' sub-steps differ"
    );
    let n = path.len() - 1;
    let first = if n == 0 { 0 } else { 1 };
    // The worst clearance (and its sub-step) to each obstacle.
    let mut worst = vec![(f64::INFINITY, 0usize); radii.len()];
    for (s, (centres, p)) in path.iter().zip(drone).enumerate().skip(first) {
        for (j, (c, r)) in centres.iter().zip(radii).enumerate() {
            let d = dist(p, c) - scenario.robot.radius - r;
            if d < worst[j].0 {
                worst[j] = (d, s);
            }
            if s == n {
                v.min_clearance_at_knots = v.min_clearance_at_knots.min(d);
            }
        }
    }
    for (j, &(d, s)) in worst.iter().enumerate() {
        v.min_clearance = v.min_clearance.min(d);
        let substep = (s * JUDGE_SUBSTEPS).checked_div(n).unwrap_or(JUDGE_SUBSTEPS);
        if d < 0.0 {
            v.collision = true;
            events.push(Event::Collision {
                step,
                obstacle: j,
                clearance: d,
                substep,
            });
        } else if d < scenario.safety.margin {
            v.margin = true;
            events.push(Event::MarginViolation {
                step,
                obstacle: j,
                clearance: d,
                substep,
            });
        }
    }
    // The workspace box is convex: on a line between knots the knots decide;
    // with a latency's switch the corner is a sub-step, so every sub-step is
    // checked.
    let outside = |p: &Vec<f64>| {
        (0..scenario.dim).any(|a| p[a] < scenario.safety.bounds_min[a] || p[a] > scenario.safety.bounds_max[a])
    };
    if let Some(p) = drone[first..].iter().find(|p| outside(p)) {
        v.workspace = true;
        events.push(Event::OutOfBounds {
            step,
            position: p.clone(),
        });
    }
}

/// The planner's seed of trial `(seed, trial)`: the same in `petrel eval` and
/// in a mission flown through the services.
pub fn planner_seed(seed: u64, trial: u64) -> u64 {
    crate::rng::splitmix(seed.wrapping_mul(1_000_003).wrapping_add(trial))
}

/// Records and judges a trial step by step, whoever runs the loop: the
/// in-process harness ([`run_trial`]) or the simulator service on the bus.
/// The `*_state` methods take the states themselves, for trajectories made
/// by hand; the others read them off a [`Simulator`].
pub struct TrialRecorder {
    scenario: Scenario,
    seed: u64,
    trial: u64,
    pub log: TrialLog,
    verdict: Verdict,
    steps: usize,
    path_length: f64,
    reached: bool,
    times: Vec<f64>,
    unsafe_plans: usize,
    record_plans: bool,
    /// Deadline, fallback, backup and guide-building calls, when the
    /// planner's flags are known.
    flags: Option<[usize; 4]>,
}

impl TrialRecorder {
    /// Starts recording `sim`, judging its first state.
    pub fn new(scenario: &Scenario, sim: &Simulator, seed: u64, trial: u64, record_plans: bool) -> Self {
        let radii: Vec<f64> = sim.world.obstacles.iter().map(|o| o.radius).collect();
        Self::new_state(
            scenario,
            (&sim.world.start, &sim.world.goal),
            sim.drone_position(),
            &sim.obstacle_positions(),
            &radii,
            (seed, trial),
            record_plans,
        )
    }

    /// Starts recording a trial from its first state: the drone at `drone`,
    /// the obstacles (radii `radii`) centred at `obstacles`.
    pub fn new_state(
        scenario: &Scenario,
        (start, goal): (&[f64], &[f64]),
        drone: &[f64],
        obstacles: &[Vec<f64>],
        radii: &[f64],
        (seed, trial): (u64, u64),
        record_plans: bool,
    ) -> Self {
        let mut r = TrialRecorder {
            scenario: scenario.clone(),
            seed,
            trial,
            log: TrialLog {
                start: start.to_vec(),
                goal: goal.to_vec(),
                positions: vec![drone.to_vec()],
                obstacles: vec![obstacles.to_vec()],
                radii: radii.to_vec(),
                commands: Vec::new(),
                events: Vec::new(),
                plans: Vec::new(),
                stage_times: Vec::new(),
            },
            verdict: Verdict {
                min_clearance: f64::INFINITY,
                min_clearance_at_knots: f64::INFINITY,
                collision: false,
                margin: false,
                control_bound: false,
                workspace: false,
            },
            steps: 0,
            path_length: 0.0,
            reached: false,
            times: Vec::new(),
            unsafe_plans: 0,
            record_plans,
            flags: None,
        };
        judge_period(
            scenario,
            radii,
            0,
            &[drone.to_vec()],
            &[obstacles.to_vec()],
            &mut r.log.events,
            &mut r.verdict,
        );
        r
    }

    /// Whether the trial is over: a collision, the goal, or the step limit.
    pub fn done(&self, _sim: &Simulator) -> bool {
        self.over()
    }

    /// Whether the trial is over: a collision, the goal, or the step limit.
    pub fn over(&self) -> bool {
        self.verdict.collision || self.reached || self.steps >= self.scenario.max_steps
    }

    /// The command about to be executed at step `sim.steps() + 1`, the time
    /// it took to get it (ms), whether its plan was known safe, and the plan's
    /// stage times and candidates when there are any.
    pub fn command(
        &mut self,
        _sim: &Simulator,
        command: &[f64],
        time_ms: f64,
        safe: bool,
        times: StageTimes,
        plans: Option<(Vec<Trajectory>, Trajectory)>,
    ) {
        self.command_state(command, time_ms, safe, times, plans);
    }

    /// The command about to be executed over the next period (see [`TrialRecorder::command`]).
    pub fn command_state(
        &mut self,
        command: &[f64],
        time_ms: f64,
        safe: bool,
        times: StageTimes,
        plans: Option<(Vec<Trajectory>, Trajectory)>,
    ) {
        self.planned(time_ms, safe, times, plans);
        self.executed(&[command]);
    }

    /// A planner call made for the next period: its time (ms), whether its
    /// plan was known safe, its stage times and candidates.
    pub fn planned(
        &mut self,
        time_ms: f64,
        safe: bool,
        times: StageTimes,
        plans: Option<(Vec<Trajectory>, Trajectory)>,
    ) {
        let step = self.steps + 1;
        self.times.push(time_ms);
        if !safe {
            self.unsafe_plans += 1;
            self.log.events.push(Event::UnsafePlan { step });
        }
        self.log.stage_times.push(times);
        if let (true, Some(p)) = (self.record_plans, plans) {
            self.log.plans.push(p);
        }
    }

    /// The last planner call's flags: stopped at its deadline, fell back
    /// (evasive), flew the backup, (re)built the global guide.
    pub fn flags(&mut self, plan: &Plan) {
        let f = self.flags.get_or_insert([0; 4]);
        for (n, flag) in f
            .iter_mut()
            .zip([plan.at_deadline, plan.evasive, plan.backup, plan.guide_built])
        {
            *n += flag as usize;
        }
    }

    /// The commands executed over the next period, in order (two when one
    /// took effect part-way through it); the log keeps the last.
    pub fn executed(&mut self, commands: &[&[f64]]) {
        let step = self.steps + 1;
        for command in commands {
            if command
                .iter()
                .any(|u| u.abs() > self.scenario.robot.u_max + 1e-9 || !u.is_finite())
            {
                self.verdict.control_bound = true;
                self.log.events.push(Event::ControlBound {
                    step,
                    command: command.to_vec(),
                });
            }
        }
        if let Some(last) = commands.last() {
            self.log.commands.push(last.to_vec());
        }
    }

    /// Judges the period just simulated by `sim.step`, up to its new state,
    /// along the drone's and the obstacles' sub-steps.
    pub fn stepped(&mut self, sim: &Simulator) {
        self.stepped_path(sim.last_step_drone_path(), sim.last_step_obstacle_path());
    }

    /// Judges one control period: the drone moved in a line from the last
    /// recorded position to `drone`, and the obstacles' true centres were
    /// `path[s]` at sub-step `s` of [`JUDGE_SUBSTEPS`] (`path[0]` at the
    /// previous knot, `path[JUDGE_SUBSTEPS]` now).
    pub fn stepped_state(&mut self, drone: &[f64], path: &[Vec<Vec<f64>>]) {
        let from = self.log.positions.last().expect("the first state is recorded").clone();
        let line: Vec<Vec<f64>> = (0..=JUDGE_SUBSTEPS)
            .map(|s| {
                let f = s as f64 / JUDGE_SUBSTEPS as f64;
                from.iter().zip(drone).map(|(a, b)| a + f * (b - a)).collect()
            })
            .collect();
        self.stepped_path(&line, path);
    }

    /// Judges one control period along the drone's positions `drone[s]` and
    /// the obstacles' true centres `path[s]` at the sub-steps `s` of
    /// [`JUDGE_SUBSTEPS`] (`[0]` at the previous knot, `[JUDGE_SUBSTEPS]` now).
    pub fn stepped_path(&mut self, drone: &[Vec<f64>], path: &[Vec<Vec<f64>>]) {
        assert_eq!(
            path.len(),
            JUDGE_SUBSTEPS + 1,
            "the obstacles' path over a period needs every sub-step"
        );
        self.steps += 1;
        let to = drone[JUDGE_SUBSTEPS].clone();
        self.path_length += drone.windows(2).map(|w| dist(&w[0], &w[1])).sum::<f64>();
        judge_period(
            &self.scenario,
            &self.log.radii,
            self.steps,
            drone,
            path,
            &mut self.log.events,
            &mut self.verdict,
        );
        self.log.obstacles.push(path[JUDGE_SUBSTEPS].clone());
        if !self.verdict.collision && dist(&to, &self.log.goal) <= self.scenario.task.goal_tolerance {
            self.reached = true;
        }
        self.log.positions.push(to);
    }

    pub fn finish(self, _sim: &Simulator) -> TrialResult {
        self.finish_state()
    }

    pub fn finish_state(self) -> TrialResult {
        let v = &self.verdict;
        let goal_reached = self.reached && !v.collision;
        let safety_violation = v.collision || v.margin || v.control_bound || v.workspace;
        let failure = if v.collision {
            Failure::Collision
        } else if v.margin {
            Failure::Margin
        } else if v.control_bound {
            Failure::ControlBound
        } else if v.workspace {
            Failure::Workspace
        } else if !goal_reached {
            Failure::Timeout
        } else {
            Failure::None
        };
        let c = &self.log.commands;
        let smoothness =
            (c.len() >= 2).then(|| c.windows(2).map(|w| dist(&w[1], &w[0])).sum::<f64>() / (c.len() - 1) as f64);
        TrialResult {
            summary: TrialSummary {
                seed: self.seed,
                trial: self.trial,
                goal_reached,
                collision: v.collision,
                safety_violation,
                steps: self.steps,
                min_clearance: v.min_clearance,
                unsafe_plans: self.unsafe_plans,
                time_per_action_ms: self.times,
                failure: Some(failure),
                min_clearance_at_knots: Some(v.min_clearance_at_knots),
                path_length: Some(self.path_length),
                time_to_goal: goal_reached.then_some(self.steps as f64 * self.scenario.dt),
                smoothness,
                deadline_plans: self.flags.map(|f| f[0]),
                evasive_plans: self.flags.map(|f| f[1]),
                backup_plans: self.flags.map(|f| f[2]),
                guide_builds: self.flags.map(|f| f[3]),
                stage_ms: self.flags.map(|_| StageTimes::medians(&self.log.stage_times)),
            },
            log: self.log,
        }
    }
}

/// Runs trial `(seed, trial)` of `scenario` with `planner`, closed-loop
/// through the deployed edge logic: each plan goes to an [`EdgeController`]
/// (the edge binary's), whose command, through its CBF safety filter on the
/// same forecast, is what the simulated drone flies.
pub fn run_trial(
    scenario: &Scenario,
    planner: &mut dyn Planner,
    seed: u64,
    trial: u64,
    options: &TrialOptions,
) -> Result<TrialResult, PlannerError> {
    let mission = MissionSpec::from(scenario);
    let mut sim = Simulator::new(scenario, seed, trial);
    let noise = scenario.sensing.position_noise;
    let mut tracker: Box<dyn ObstaclePredictor> = match options.predictor {
        TrackerChoice::Ids => Box::new(KalmanTracker::new(options.tracker.clone(), noise)),
        TrackerChoice::Associate => Box::new(AssociatingTracker::new(options.association.clone(), noise)),
    };
    let mut edge = EdgeController::new(EdgeSettings::for_mission(&mission), scenario.dim);
    planner.reset(planner_seed(seed, trial));
    let goal = sim.world.goal.clone();
    let horizon = planner.horizon();
    let dt = scenario.dt;
    let mut rec = TrialRecorder::new(scenario, &sim, seed, trial, options.record_plans);
    // With a latency: the plan on its way and when it lands (the planner is
    // busy until then, so it is called again only once nothing is pending).
    let mut pending: Option<(f64, Plan)> = None;
    while !rec.done(&sim) {
        let t = sim.time();
        let measurements = sim.measure();
        tracker.observe(t, &measurements);
        let forecast = tracker.forecast(t, horizon, dt);
        let position = sim.drone_position().to_vec();
        edge.measured(t, &position);
        if pending.is_none() {
            let obs = Observation {
                time: t,
                position: &position,
                goal: &goal,
                forecast: &forecast,
            };
            let started = Instant::now();
            let plan = planner.plan(&mission, &obs)?;
            let ms = started.elapsed().as_secs_f64() * 1e3;
            let delay = match options.latency {
                Latency::None => 0.0,
                Latency::Measured => ms / 1e3,
                Latency::Fixed(s) => s,
            };
            rec.flags(&plan);
            rec.planned(
                ms,
                plan.safe,
                plan.times,
                Some((plan.candidates.clone(), plan.trajectory.clone())),
            );
            pending = Some((t + delay, plan));
        }
        // The plan that lands within this period takes effect when it
        // lands; until then the edge flies the one it holds.
        let lands = pending.as_ref().map(|(at, _)| *at).filter(|at| *at < t + dt - 1e-9);
        match lands {
            Some(at) => {
                let (_, plan) = pending.take().expect("a plan is pending");
                let switch = (at - t).max(0.0);
                let before = (switch > 1e-9).then(|| edge.command(t, &position, Some(&forecast)).0);
                // The plan answers the state at `t`: it is that old when it lands.
                edge.set_plan(plan.trajectory, plan.safe, t.min(at));
                let here: Vec<f64> = match &before {
                    Some(u) => position.iter().zip(u).map(|(p, v)| p + switch * v).collect(),
                    None => position.clone(),
                };
                let (after, _) = edge.command(at, &here, Some(&forecast));
                match before {
                    Some(u) => {
                        rec.executed(&[&u, &after]);
                        sim.step_split(&u, &after, switch);
                    }
                    None => {
                        rec.executed(&[&after]);
                        sim.step(&after);
                    }
                }
            }
            None => {
                let (u, _) = edge.command(t, &position, Some(&forecast));
                rec.executed(&[&u]);
                sim.step(&u);
            }
        }
        rec.stepped(&sim);
    }
    Ok(rec.finish(&sim))
}

/// Mean and population standard deviation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    pub mean: f64,
    pub std: f64,
}

impl MeanStd {
    pub fn of(xs: &[f64]) -> Self {
        if xs.is_empty() {
            return MeanStd {
                mean: f64::NAN,
                std: f64::NAN,
            };
        }
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        MeanStd { mean, std: var.sqrt() }
    }

    /// Of the finite values; `None` when there are none.
    pub fn of_finite(xs: impl IntoIterator<Item = f64>) -> Option<Self> {
        let v: Vec<f64> = xs.into_iter().filter(|x| x.is_finite()).collect();
        (!v.is_empty()).then(|| MeanStd::of(&v))
    }
}

/// Trials per failure cause ([`Failure`]); they add up to all trials.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FailureCounts {
    pub none: usize,
    pub collision: usize,
    pub margin: usize,
    pub control_bound: usize,
    pub workspace: usize,
    pub timeout: usize,
}

impl FailureCounts {
    pub fn get(&self, f: Failure) -> usize {
        match f {
            Failure::None => self.none,
            Failure::Collision => self.collision,
            Failure::Margin => self.margin,
            Failure::ControlBound => self.control_bound,
            Failure::Workspace => self.workspace,
            Failure::Timeout => self.timeout,
        }
    }

    fn add(&mut self, f: Failure) {
        let c = match f {
            Failure::None => &mut self.none,
            Failure::Collision => &mut self.collision,
            Failure::Margin => &mut self.margin,
            Failure::ControlBound => &mut self.control_bound,
            Failure::Workspace => &mut self.workspace,
            Failure::Timeout => &mut self.timeout,
        };
        *c += 1;
    }
}

/// Quality of flight over the trials that reached the goal (`goal_reached`,
/// safety violations or not): mean and population std of each trial's value;
/// `None` when no such trial has one.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlightQuality {
    /// Trials that reached the goal, the ones averaged.
    pub trials: usize,
    /// m.
    pub path_length: Option<MeanStd>,
    /// s.
    pub time_to_goal: Option<MeanStd>,
    /// Mean |Δu| per step, m/s.
    pub smoothness: Option<MeanStd>,
}

/// Mean, median, 95th and 99th percentiles and maximum (the last two are
/// NaN when read from results written before they were kept).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimeStats {
    pub mean: f64,
    pub median: f64,
    pub p95: f64,
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub p99: f64,
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub max: f64,
}

fn nan() -> f64 {
    f64::NAN
}

/// NaN is written as JSON null; read it back as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

impl TimeStats {
    pub fn of(xs: &[f64]) -> Self {
        if xs.is_empty() {
            return TimeStats {
                mean: f64::NAN,
                median: f64::NAN,
                p95: f64::NAN,
                p99: f64::NAN,
                max: f64::NAN,
            };
        }
        let mut v = xs.to_vec();
        v.sort_by(f64::total_cmp);
        TimeStats {
            mean: v.iter().sum::<f64>() / v.len() as f64,
            median: percentile(&v, 0.5),
            p95: percentile(&v, 0.95),
            p99: percentile(&v, 0.99),
            max: v[v.len() - 1],
        }
    }
}

/// Linear-interpolated percentile of sorted data.
fn percentile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// The result of one (scenario, planner) evaluation, DESIGN §3.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    pub scenario: String,
    pub planner: String,
    pub seeds: u64,
    pub trials_per_seed: u64,
    pub gr: MeanStd,
    pub scgr: MeanStd,
    pub collisions: usize,
    pub safety_violations: usize,
    pub time_per_action_ms: TimeStats,
    /// Trials per failure cause; `None` in results written before causes
    /// were judged (or when any trial lacks its cause).
    #[serde(default)]
    pub failures: Option<FailureCounts>,
    /// Path length, time to goal and smoothness over the trials that
    /// reached the goal; `None` in results written before they were measured.
    #[serde(default)]
    pub quality: Option<FlightQuality>,
    /// The obstacle predictor and the latency the trials were flown with
    /// (`None` in results written before they were options: `ids`, `none`).
    #[serde(default)]
    pub tracker: Option<TrackerChoice>,
    #[serde(default)]
    pub latency: Option<Latency>,
    pub trials: Vec<TrialSummary>,
}

impl EvalResult {
    /// Aggregates trial summaries (seeds `0..seeds`, `trials_per_seed` each).
    pub fn aggregate(
        scenario: &str,
        planner: &str,
        seeds: u64,
        trials_per_seed: u64,
        trials: Vec<TrialSummary>,
    ) -> Self {
        let per_seed = |f: &dyn Fn(&TrialSummary) -> bool| -> Vec<f64> {
            (0..seeds)
                .map(|s| {
                    let of_seed: Vec<&TrialSummary> = trials.iter().filter(|t| t.seed == s).collect();
                    of_seed.iter().filter(|t| f(t)).count() as f64 / of_seed.len().max(1) as f64
                })
                .collect()
        };
        let gr = MeanStd::of(&per_seed(&|t| t.goal_reached));
        let scgr = MeanStd::of(&per_seed(&|t| t.goal_reached && !t.safety_violation));
        let all_times: Vec<f64> = trials
            .iter()
            .flat_map(|t| t.time_per_action_ms.iter().copied())
            .collect();
        let failures = trials.iter().try_fold(FailureCounts::default(), |mut c, t| {
            c.add(t.failure?);
            Some(c)
        });
        let reached: Vec<&TrialSummary> = trials.iter().filter(|t| t.goal_reached).collect();
        let quality = trials.iter().all(|t| t.path_length.is_some()).then(|| FlightQuality {
            trials: reached.len(),
            path_length: MeanStd::of_finite(reached.iter().filter_map(|t| t.path_length)),
            time_to_goal: MeanStd::of_finite(reached.iter().filter_map(|t| t.time_to_goal)),
            smoothness: MeanStd::of_finite(reached.iter().filter_map(|t| t.smoothness)),
        });
        EvalResult {
            scenario: scenario.to_string(),
            planner: planner.to_string(),
            seeds,
            trials_per_seed,
            gr,
            scgr,
            collisions: trials.iter().filter(|t| t.collision).count(),
            safety_violations: trials.iter().filter(|t| t.safety_violation).count(),
            time_per_action_ms: TimeStats::of(&all_times),
            failures,
            quality,
            tracker: None,
            latency: None,
            trials,
        }
    }

    /// Says which predictor and latency the trials were flown with.
    pub fn with_options(mut self, o: &TrialOptions) -> Self {
        self.tracker = Some(o.predictor);
        self.latency = Some(o.latency);
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(seed: u64, gr: bool, viol: bool) -> TrialSummary {
        TrialSummary {
            seed,
            trial: 0,
            goal_reached: gr,
            collision: false,
            safety_violation: viol,
            steps: 10,
            min_clearance: 0.3,
            unsafe_plans: 0,
            time_per_action_ms: vec![1.0, 2.0, 3.0],
            failure: Some(match (gr, viol) {
                (true, false) => Failure::None,
                (_, true) => Failure::Margin,
                (false, false) => Failure::Timeout,
            }),
            min_clearance_at_knots: Some(0.3),
            path_length: Some(if gr { 10.0 + seed as f64 } else { 1.0 }),
            time_to_goal: gr.then_some(5.0),
            smoothness: Some(0.1),
            deadline_plans: None,
            evasive_plans: None,
            backup_plans: None,
            guide_builds: None,
            stage_ms: None,
        }
    }

    #[test]
    fn per_seed_statistics_are_population_std() {
        let trials = vec![
            summary(0, true, false),
            summary(0, true, true),
            summary(1, false, false),
            summary(1, true, false),
        ];
        let r = EvalResult::aggregate("s", "p", 2, 2, trials);
        // GR per seed: 1.0 and 0.5 -> mean 0.75, population std 0.25.
        assert!((r.gr.mean - 0.75).abs() < 1e-12 && (r.gr.std - 0.25).abs() < 1e-12);
        // SCGR per seed: 0.5 and 0.5.
        assert!((r.scgr.mean - 0.5).abs() < 1e-12 && r.scgr.std.abs() < 1e-12);
        assert_eq!(r.safety_violations, 1);
        assert!((r.time_per_action_ms.median - 2.0).abs() < 1e-12);
    }

    #[test]
    fn failures_are_counted_by_cause_and_quality_is_over_trials_that_reached() {
        let trials = vec![
            summary(0, true, false),
            summary(0, true, true),
            summary(1, false, false),
            summary(1, true, false),
        ];
        let r = EvalResult::aggregate("s", "p", 2, 2, trials);
        let f = r.failures.unwrap();
        assert_eq!((f.none, f.margin, f.timeout), (2, 1, 1));
        assert_eq!(Failure::ALL.iter().map(|&c| f.get(c)).sum::<usize>(), 4);
        let q = r.quality.unwrap();
        // The three trials that reached: path lengths 10, 10 and 11.
        assert_eq!(q.trials, 3);
        assert!((q.path_length.unwrap().mean - 31.0 / 3.0).abs() < 1e-12);
        assert!((q.time_to_goal.unwrap().mean - 5.0).abs() < 1e-12);
        // Round trip, with a null time to goal.
        let back: EvalResult = serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
        assert_eq!(back, r);
        // No trial reached: no quality numbers, and still a JSON that loads.
        let r = EvalResult::aggregate("s", "p", 1, 1, vec![summary(0, false, false)]);
        let q = r.quality.unwrap();
        assert!(q.trials == 0 && q.path_length.is_none() && q.smoothness.is_none());
        let back: EvalResult = serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
        assert_eq!(back, r);
    }

    #[test]
    fn results_written_before_the_failure_causes_still_load() {
        let file = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../docs/results/table-10x4/dynamic-1--dsafempc.json"
        );
        let r: EvalResult = serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
        assert!(r.failures.is_none() && r.quality.is_none());
        assert!(r.trials.iter().all(|t| t.failure.is_none() && t.path_length.is_none()));
        // Aggregating old trials again keeps the causes unknown.
        let again = EvalResult::aggregate(&r.scenario, &r.planner, r.seeds, r.trials_per_seed, r.trials);
        assert!(again.failures.is_none() && again.quality.is_none());
    }

    #[test]
    fn percentile_interpolates() {
        let t = TimeStats::of(&(1..=101).map(|x| x as f64).collect::<Vec<_>>());
        assert!((t.p95 - 96.0).abs() < 1e-12 && (t.median - 51.0).abs() < 1e-12);
    }
}
