//! The evaluation harness (DESIGN §3, `scenarios/FORMAT.md` "Outcomes"): runs a
//! planner closed-loop on seeded trials and judges collision, safety
//! violation, GR and SCGR; per-seed fractions give the mean and population
//! standard deviation, as Table I of the paper.

use crate::geometry::dist;
use crate::planner::{Observation, Planner, PlannerError, StageTimes};
use crate::prediction::{KalmanTracker, ObstaclePredictor, TrackerSettings};
use crate::problem::MissionSpec;
use crate::scenario::Scenario;
use crate::sim::Simulator;
use crate::trajectory::Trajectory;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Why a step was a safety violation or a collision.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Event {
    Collision {
        step: usize,
        obstacle: usize,
        clearance: f64,
    },
    MarginViolation {
        step: usize,
        obstacle: usize,
        clearance: f64,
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

/// One trial's outcome, as written in the result JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialSummary {
    pub seed: u64,
    pub trial: u64,
    pub goal_reached: bool,
    pub collision: bool,
    pub safety_violation: bool,
    pub steps: usize,
    pub min_clearance: f64,
    /// Plans the planner itself flagged unsafe.
    pub unsafe_plans: usize,
    /// Wall time of each planner call that produced an executed control.
    pub time_per_action_ms: Vec<f64>,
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

/// Options of a trial run.
#[derive(Clone, Debug, Default)]
pub struct TrialOptions {
    pub tracker: TrackerSettings,
    /// Keep every step's candidates in the log (memory heavy).
    pub record_plans: bool,
}

/// Judges the outcome of the current step; returns whether it was a collision.
fn judge(scenario: &Scenario, sim: &Simulator, step: usize, events: &mut Vec<Event>, min_clearance: &mut f64) -> bool {
    let mut collided = false;
    for (j, d) in sim.clearances(scenario.robot.radius).into_iter().enumerate() {
        *min_clearance = min_clearance.min(d);
        if d < 0.0 {
            collided = true;
            events.push(Event::Collision {
                step,
                obstacle: j,
                clearance: d,
            });
        } else if d < scenario.safety.margin {
            events.push(Event::MarginViolation {
                step,
                obstacle: j,
                clearance: d,
            });
        }
    }
    let p = sim.drone_position();
    if (0..scenario.dim).any(|a| p[a] < scenario.safety.bounds_min[a] || p[a] > scenario.safety.bounds_max[a]) {
        events.push(Event::OutOfBounds {
            step,
            position: p.to_vec(),
        });
    }
    collided
}

/// The planner's seed of trial `(seed, trial)`: the same in `petrel eval` and
/// in a mission flown through the services.
pub fn planner_seed(seed: u64, trial: u64) -> u64 {
    crate::rng::splitmix(seed.wrapping_mul(1_000_003).wrapping_add(trial))
}

/// Records and judges a trial step by step, whoever runs the loop: the
/// in-process harness ([`run_trial`]) or the simulator service on the bus.
pub struct TrialRecorder {
    scenario: Scenario,
    seed: u64,
    trial: u64,
    pub log: TrialLog,
    min_clearance: f64,
    collision: bool,
    reached: bool,
    times: Vec<f64>,
    unsafe_plans: usize,
    record_plans: bool,
}

impl TrialRecorder {
    /// Starts recording `sim`, judging its first state.
    pub fn new(scenario: &Scenario, sim: &Simulator, seed: u64, trial: u64, record_plans: bool) -> Self {
        let mut r = TrialRecorder {
            scenario: scenario.clone(),
            seed,
            trial,
            log: TrialLog {
                start: sim.world.start.clone(),
                goal: sim.world.goal.clone(),
                positions: vec![sim.drone_position().to_vec()],
                obstacles: vec![sim.obstacle_positions()],
                radii: sim.world.obstacles.iter().map(|o| o.radius).collect(),
                commands: Vec::new(),
                events: Vec::new(),
                plans: Vec::new(),
                stage_times: Vec::new(),
            },
            min_clearance: f64::INFINITY,
            collision: false,
            reached: false,
            times: Vec::new(),
            unsafe_plans: 0,
            record_plans,
        };
        r.collision = judge(scenario, sim, 0, &mut r.log.events, &mut r.min_clearance);
        r
    }

    /// Whether the trial is over: a collision, the goal, or the step limit.
    pub fn done(&self, sim: &Simulator) -> bool {
        self.collision || self.reached || sim.steps() >= self.scenario.max_steps
    }

    /// The command about to be executed at step `sim.steps() + 1`, the time
    /// it took to get it (ms), whether its plan was known safe, and the plan's
    /// stage times and candidates when there are any.
    pub fn command(
        &mut self,
        sim: &Simulator,
        command: &[f64],
        time_ms: f64,
        safe: bool,
        times: StageTimes,
        plans: Option<(Vec<Trajectory>, Trajectory)>,
    ) {
        let step = sim.steps() + 1;
        self.times.push(time_ms);
        if !safe {
            self.unsafe_plans += 1;
            self.log.events.push(Event::UnsafePlan { step });
        }
        if command
            .iter()
            .any(|u| u.abs() > self.scenario.robot.u_max + 1e-9 || !u.is_finite())
        {
            self.log.events.push(Event::ControlBound {
                step,
                command: command.to_vec(),
            });
        }
        self.log.stage_times.push(times);
        self.log.commands.push(command.to_vec());
        if let (true, Some(p)) = (self.record_plans, plans) {
            self.log.plans.push(p);
        }
    }

    /// Judges the state after `sim.step`.
    pub fn stepped(&mut self, sim: &Simulator) {
        self.log.positions.push(sim.drone_position().to_vec());
        self.log.obstacles.push(sim.obstacle_positions());
        self.collision = judge(
            &self.scenario,
            sim,
            sim.steps(),
            &mut self.log.events,
            &mut self.min_clearance,
        );
        if !self.collision && dist(sim.drone_position(), &self.log.goal) <= self.scenario.task.goal_tolerance {
            self.reached = true;
        }
    }

    pub fn finish(self, sim: &Simulator) -> TrialResult {
        let safety_violation = self.log.events.iter().any(|e| !matches!(e, Event::UnsafePlan { .. }));
        TrialResult {
            summary: TrialSummary {
                seed: self.seed,
                trial: self.trial,
                goal_reached: self.reached && !self.collision,
                collision: self.collision,
                safety_violation,
                steps: sim.steps(),
                min_clearance: self.min_clearance,
                unsafe_plans: self.unsafe_plans,
                time_per_action_ms: self.times,
            },
            log: self.log,
        }
    }
}

/// Runs trial `(seed, trial)` of `scenario` with `planner`.
pub fn run_trial(
    scenario: &Scenario,
    planner: &mut dyn Planner,
    seed: u64,
    trial: u64,
    options: &TrialOptions,
) -> Result<TrialResult, PlannerError> {
    let mission = MissionSpec::from(scenario);
    let mut sim = Simulator::new(scenario, seed, trial);
    let mut tracker = KalmanTracker::new(options.tracker.clone(), scenario.sensing.position_noise);
    planner.reset(planner_seed(seed, trial));
    let goal = sim.world.goal.clone();
    let horizon = planner.horizon();
    let mut rec = TrialRecorder::new(scenario, &sim, seed, trial, options.record_plans);
    while !rec.done(&sim) {
        let measurements = sim.measure();
        tracker.observe(sim.time(), &measurements);
        let forecast = tracker.forecast(sim.time(), horizon, scenario.dt);
        let position = sim.drone_position().to_vec();
        let obs = Observation {
            time: sim.time(),
            position: &position,
            goal: &goal,
            forecast: &forecast,
        };
        let started = Instant::now();
        let plan = planner.plan(&mission, &obs)?;
        let ms = started.elapsed().as_secs_f64() * 1e3;
        rec.command(
            &sim,
            &plan.command,
            ms,
            plan.safe,
            plan.times,
            Some((plan.candidates, plan.trajectory)),
        );
        sim.step(&plan.command);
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
}

/// Mean, median and 95th percentile.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimeStats {
    pub mean: f64,
    pub median: f64,
    pub p95: f64,
}

impl TimeStats {
    pub fn of(xs: &[f64]) -> Self {
        if xs.is_empty() {
            return TimeStats {
                mean: f64::NAN,
                median: f64::NAN,
                p95: f64::NAN,
            };
        }
        let mut v = xs.to_vec();
        v.sort_by(f64::total_cmp);
        TimeStats {
            mean: v.iter().sum::<f64>() / v.len() as f64,
            median: percentile(&v, 0.5),
            p95: percentile(&v, 0.95),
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
            trials,
        }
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
    fn percentile_interpolates() {
        let t = TimeStats::of(&(1..=101).map(|x| x as f64).collect::<Vec<_>>());
        assert!((t.p95 - 96.0).abs() < 1e-12 && (t.median - 51.0).abs() < 1e-12);
    }
}
