//! `petrel-sim`: plays a scenario's drone and obstacles over the bus, so a
//! whole mission runs closed-loop with no hardware. Each step it publishes
//! the obstacles' noisy detections (`petrel/<d>/obstacles/detections`) and the
//! drone's raw state (`petrel/<d>/state/raw`), takes the edge's velocity
//! command (`petrel/<d>/cmd`), and steps the core's [`Simulator`]; the core's
//! [`TrialRecorder`] judges every step exactly as `petrel eval` does.
//!
//! Pacing: `lockstep` (default) steps as soon as the command answering the
//! step's state arrives (its header carries the state's sequence number), or
//! after `step_timeout` with the latest command received, so a mission is
//! reproducible whatever the machine's speed; `realtime` steps every `dt` of
//! wall time with the latest command, as a vehicle would.
//!
//! With a vehicle ([`run_vehicle`], `petrel run --vehicle mavlink`) the
//! simulator does not fly the drone: the vehicle does (a MAVLink autopilot
//! or its stand-in, through the edge, which publishes its position as the
//! raw state). The simulator plays the obstacles in step with that raw
//! state — each raw state moves them one control period on, and their
//! detections go out with its sequence number and stamp — and judges the
//! measured path as `petrel eval` judges a flown one.

use anyhow::{bail, Result};
use petrel_core::eval::{TrialRecorder, TrialResult};
use petrel_core::planner::StageTimes;
use petrel_core::scenario::Scenario;
use petrel_core::sim::Simulator;
use petrel_msgs::{keys, pb};
use petrel_service::{accept, announce, ask_once, put, wait_for_services, Answer, Shutdown, Stats, ZContext};
use std::collections::HashMap;
use std::time::{Duration, Instant};
use zenoh::Session;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Pace {
    #[default]
    Lockstep,
    Realtime,
}

/// Lockstep: how long the simulator waits, by default, for the command
/// answering a state before it steps with the latest command.
pub const DEFAULT_STEP_TIMEOUT: Duration = Duration::from_secs(5);

#[derive(Clone, Debug)]
pub struct SimConfig {
    pub drone: String,
    pub scenario: Scenario,
    pub seed: u64,
    pub trial: u64,
    pub pace: Pace,
    /// Lockstep: how long to wait for the command answering a state before
    /// stepping with the latest command.
    pub step_timeout: Duration,
    /// Services that must be alive before the first step (names of
    /// `petrel/alive/<service>/<id>`), and how long to wait for them.
    pub wait_for: Vec<String>,
    pub wait_timeout: Duration,
    /// Publish the trial's goal before the first step (as an operator would).
    pub publish_goal: bool,
}

impl SimConfig {
    pub fn new(drone: &str, scenario: Scenario, seed: u64, trial: u64) -> Self {
        SimConfig {
            drone: drone.into(),
            scenario,
            seed,
            trial,
            pace: Pace::Lockstep,
            step_timeout: DEFAULT_STEP_TIMEOUT,
            wait_for: ["relay", "tracker", "sampler", "edge"].map(String::from).to_vec(),
            wait_timeout: Duration::from_secs(60),
            publish_goal: true,
        }
    }
}

/// The obstacles' detections now, stamped `(seq, t)`.
fn detections(sim: &mut Simulator, d: &str, seq: u64, t: f64) -> pb::Detections {
    pb::Detections {
        header: Some(petrel_msgs::header(d, seq, t)),
        detections: sim
            .measure()
            .into_iter()
            .map(|m| pb::Detection {
                id: m.id as u32,
                position: m.position,
                radius: m.radius,
            })
            .collect(),
    }
}

/// Sets drone `d`'s goal as an operator does, by the sampler's
/// `petrel/<d>/goal/set` query, asking again until the sampler answers (a
/// lossy link can lose the query or its answer; a goal that was only put
/// on the bus once and lost left the drone waiting for the whole mission).
/// A refusal, or no answer within `limit`, is an error naming why.
async fn set_goal(session: &Session, d: &str, goal: &[f64], limit: Duration, shutdown: &Shutdown) -> Result<()> {
    let m = pb::Goal {
        header: Some(petrel_msgs::header(d, 0, 0.0)),
        position: goal.to_vec(),
    };
    let key = keys::goal_set(d);
    let started = Instant::now();
    let mut asked = 0;
    while started.elapsed() < limit && !shutdown.is_set() {
        asked += 1;
        let asking = Instant::now();
        match ask_once(session, &key, Some(petrel_msgs::encode(&m)), GOAL_ANSWER_WAIT).await? {
            Answer::Replied(_) => {
                if asked > 1 {
                    tracing::warn!("{d}: the sampler took the goal at asking {asked}");
                }
                return Ok(());
            }
            Answer::Refused(why) => bail!("the sampler of {d} refused the goal {goal:?}: {why}"),
            Answer::Nothing => {}
        }
        tracing::warn!("{d}: no answer to the goal within {GOAL_ANSWER_WAIT:?}, asking again");
        // No sampler matched (zenoh ends the query at once) or the answer
        // was lost: wait out the asking's time before the next, so that a
        // missing sampler is not asked in a busy loop.
        let rest = GOAL_ANSWER_WAIT.saturating_sub(asking.elapsed());
        tokio::select! {
            _ = shutdown.wait() => {}
            _ = tokio::time::sleep(rest) => {}
        }
    }
    if shutdown.is_set() {
        bail!("stopped while setting the goal of {d}");
    }
    bail!("the sampler of {d} did not answer the goal {goal:?} in {asked} askings over {limit:?} ({key})")
}

/// How long one asking of the goal waits for the sampler's answer.
const GOAL_ANSWER_WAIT: Duration = Duration::from_millis(500);

/// Subscribes to the commands and the plans, announces the simulator, waits
/// for the services and sets the goal: a mission's common start.
async fn start(
    session: &Session,
    config: &SimConfig,
    stats: &Stats,
    shutdown: &Shutdown,
) -> Result<(Simulator, TrialRecorder, Subscribers)> {
    let d = &config.drone;
    let cmds = session
        .declare_subscriber(keys::cmd(d))
        .await
        .zctx(|| "subscribing to the commands".into())?;
    let plans = session
        .declare_subscriber(keys::plan(d))
        .await
        .zctx(|| "subscribing to the plans".into())?;
    let presence = announce(session, "sim", "0", d, keys::status(d, "sim"), stats.clone()).await?;
    wait_for_services(session, &config.wait_for, config.wait_timeout, shutdown).await?;
    let sim = Simulator::new(&config.scenario, config.seed, config.trial);
    let rec = TrialRecorder::new(&config.scenario, &sim, config.seed, config.trial, false);
    if config.publish_goal {
        set_goal(session, d, &sim.world.goal, config.wait_timeout, shutdown).await?;
    }
    tracing::info!(
        "flying {} seed {} trial {}: start {:?}, goal {:?}",
        config.scenario.name,
        config.seed,
        config.trial,
        sim.world.start,
        sim.world.goal
    );
    stats.set_state("flying", "");
    Ok((
        sim,
        rec,
        Subscribers {
            cmds,
            plans,
            _presence: presence,
        },
    ))
}

type Sub = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

struct Subscribers {
    cmds: Sub,
    plans: Sub,
    _presence: petrel_service::Presence,
}

/// The command and the stage times a message carries, if it is one.
fn command_of(s: &zenoh::sample::Sample, stats: &Stats, d: &str, dim: usize) -> Option<(u64, Vec<f64>, String)> {
    accept(s, stats, "VelocityCommand", |m: pb::VelocityCommand| {
        petrel_msgs::velocity_command(&m, d, dim).map(|(st, u)| (st.seq, u, m.reason))
    })
}

fn plan_times_of(s: &zenoh::sample::Sample, stats: &Stats, d: &str, dim: usize) -> Option<(u64, StageTimes)> {
    accept(s, stats, "Plan", |m: pb::Plan| {
        petrel_msgs::plan(&m, d, dim).map(|(st, _, _)| {
            (
                st.seq,
                StageTimes {
                    denoise: m.denoise_ms,
                    guidance: m.guidance_ms,
                    projection: m.projection_ms,
                    selection: m.selection_ms,
                },
            )
        })
    })
}

/// The trial judged, and the status saying how it ended.
fn judged(rec: TrialRecorder, sim: &Simulator, stats: &Stats) -> TrialResult {
    let result = rec.finish(sim);
    let s = &result.summary;
    stats.set_state(
        "done",
        format!(
            "goal reached {}, collision {}, {} steps",
            s.goal_reached, s.collision, s.steps
        ),
    );
    result
}

/// How long the vehicle may send no raw state before the mission stops.
pub const VEHICLE_SILENCE: Duration = Duration::from_secs(5);

/// Plays the obstacles to a vehicle's measured flight and judges it (the
/// module's header); returns the trial.
pub async fn run_vehicle(session: Session, config: SimConfig, shutdown: Shutdown) -> Result<TrialResult> {
    let stats = Stats::default();
    stats.set_state("waiting", "for the services");
    let d = config.drone.clone();
    let dim = config.scenario.dim;
    let raw = session
        .declare_subscriber(keys::state_raw(&d))
        .await
        .zctx(|| "subscribing to the raw state".into())?;
    let (mut sim, mut rec, subs) = start(&session, &config, &stats, &shutdown).await?;
    let det_key = keys::detections(&d);
    let mut latest: Vec<f64> = vec![0.0; dim];
    let mut latest_reason = String::from("none");
    let mut stages: HashMap<u64, StageTimes> = HashMap::new();
    let mut published: Option<(u64, Instant)> = None;
    let mut answered: Option<f64> = None;
    let mut first = true;
    while !rec.done(&sim) {
        let state = tokio::select! {
            _ = shutdown.wait() => bail!("stopped at step {}", sim.steps()),
            _ = tokio::time::sleep(VEHICLE_SILENCE) => bail!(
                "no raw state from the vehicle for {:.0} s (at step {})", VEHICLE_SILENCE.as_secs_f64(), sim.steps()
            ),
            s = raw.recv_async() => {
                let Ok(s) = s else { bail!("the raw state subscriber closed") };
                accept(&s, &stats, "DroneState", |m: pb::DroneState| petrel_msgs::raw_state(&m, &d, dim))
            }
            s = subs.cmds.recv_async() => {
                let Ok(s) = s else { bail!("the command subscriber closed") };
                if let Some((seq, u, reason)) = command_of(&s, &stats, &d, dim) {
                    if let Some((p, at)) = published {
                        if seq == p && answered.is_none() {
                            answered = Some(at.elapsed().as_secs_f64() * 1e3);
                        }
                    }
                    latest = u;
                    latest_reason = reason;
                }
                continue;
            }
            s = subs.plans.recv_async() => {
                let Ok(s) = s else { bail!("the plan subscriber closed") };
                if let Some((seq, times)) = plan_times_of(&s, &stats, &d, dim) {
                    stages.insert(seq, times);
                }
                continue;
            }
        };
        let Some(state) = state else { continue };
        if first {
            let off = petrel_core::geometry::dist(&state.position, sim.drone_position());
            if off > 0.5 {
                bail!(
                    "the vehicle is at {:?}, {off:.2} m from the trial's start {:?}: start it there",
                    state.position,
                    sim.drone_position()
                );
            }
            first = false;
        } else {
            let ms = answered.take().unwrap_or_else(|| {
                stats.add("steps_without_answer", 1.0);
                published.map_or(0.0, |(_, at)| at.elapsed().as_secs_f64() * 1e3)
            });
            let times = published.and_then(|(p, _)| stages.remove(&p)).unwrap_or_default();
            rec.command(&sim, &latest, ms, latest_reason != "unsafe", times, None);
            sim.step_to(&state.position);
            rec.stepped(&sim);
            stats.set("step", sim.steps() as f64);
            if sim.steps().is_multiple_of(50) {
                tracing::info!("step {}: drone at {:?}", sim.steps(), sim.drone_position());
            }
        }
        let seq = state.stamp.seq;
        put(&session, &det_key, &detections(&mut sim, &d, seq, state.stamp.time_s)).await;
        published = Some((seq, Instant::now()));
    }
    Ok(judged(rec, &sim, &stats))
}

/// Flies the mission to its end and returns the trial, judged as `petrel eval` judges.
pub async fn run(session: Session, config: SimConfig, shutdown: Shutdown) -> Result<TrialResult> {
    let stats = Stats::default();
    stats.set_state("waiting", "for the services");
    let d = &config.drone;
    let scenario = &config.scenario;
    let dim = scenario.dim;
    let (mut sim, mut rec, subs) = start(&session, &config, &stats, &shutdown).await?;
    let (cmds, plans) = (&subs.cmds, &subs.plans);
    let (det_key, raw_key) = (keys::detections(d), keys::state_raw(d));
    let mut latest: Vec<f64> = vec![0.0; dim];
    let mut latest_reason = String::from("none");
    let mut stages: HashMap<u64, StageTimes> = HashMap::new();
    while !rec.done(&sim) {
        if shutdown.is_set() {
            bail!("stopped at step {}", sim.steps());
        }
        let seq = sim.steps() as u64 + 1;
        let t = sim.time();
        put(&session, &det_key, &detections(&mut sim, d, seq, t)).await;
        let state = pb::DroneState {
            header: Some(petrel_msgs::header(d, seq, t)),
            position: sim.drone_position().to_vec(),
            velocity: latest.clone(),
        };
        put(&session, &raw_key, &state).await;
        let published = Instant::now();
        let deadline = match config.pace {
            Pace::Lockstep => published + config.step_timeout,
            Pace::Realtime => published + Duration::from_secs_f64(scenario.dt),
        };
        let mut answered: Option<f64> = None;
        loop {
            if config.pace == Pace::Lockstep && answered.is_some() {
                break;
            }
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            tokio::select! {
                _ = shutdown.wait() => break,
                _ = tokio::time::sleep(deadline - now) => break,
                s = cmds.recv_async() => {
                    let Ok(s) = s else { break };
                    if let Some((st, u, reason)) = command_of(&s, &stats, d, dim) {
                        latest = u;
                        latest_reason = reason;
                        if st == seq && answered.is_none() {
                            answered = Some(published.elapsed().as_secs_f64() * 1e3);
                        }
                    }
                }
                s = plans.recv_async() => {
                    let Ok(s) = s else { break };
                    if let Some((st, times)) = plan_times_of(&s, &stats, d, dim) {
                        stages.insert(st, times);
                    }
                }
            }
        }
        let ms = match answered {
            Some(ms) => ms,
            None => {
                stats.add("steps_without_answer", 1.0);
                published.elapsed().as_secs_f64() * 1e3
            }
        };
        let safe = latest_reason != "unsafe";
        let times = stages.remove(&seq).unwrap_or_default();
        rec.command(&sim, &latest, ms, safe, times, None);
        sim.step(&latest);
        rec.stepped(&sim);
        stats.set("step", sim.steps() as f64);
        if sim.steps().is_multiple_of(50) {
            tracing::info!("step {}: drone at {:?}", sim.steps(), sim.drone_position());
        }
    }
    Ok(judged(rec, &sim, &stats))
}

/// Writes `result.json` (the format of `petrel eval`, one trial) and
/// `log.json` (every step, for plots) into `dir`.
pub fn write_report(dir: &std::path::Path, scenario: &str, planner: &str, result: &TrialResult) -> Result<()> {
    use anyhow::Context;
    std::fs::create_dir_all(dir).with_context(|| format!("while creating {}", dir.display()))?;
    let eval = petrel_core::eval::EvalResult::aggregate(scenario, planner, 1, 1, vec![result.summary.clone()]);
    for (name, text) in [
        ("result.json", serde_json::to_string_pretty(&eval)?),
        ("log.json", serde_json::to_string(&result.log)?),
    ] {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("while writing {}", p.display()))?;
    }
    Ok(())
}

/// One drone of a fleet flown by [`run_fleet`]: its id, start and goal.
#[derive(Clone, Debug)]
pub struct FleetDrone {
    pub drone: String,
    pub start: Vec<f64>,
    pub goal: Vec<f64>,
}

/// A fleet on one scenario's trial: every drone in the same obstacles.
#[derive(Clone, Debug)]
pub struct FleetConfig {
    pub scenario: Scenario,
    pub seed: u64,
    pub trial: u64,
    pub pace: Pace,
    pub step_timeout: Duration,
    /// As [`SimConfig::wait_for`] (`service` or `service/id`).
    pub wait_for: Vec<String>,
    pub wait_timeout: Duration,
    pub drones: Vec<FleetDrone>,
}

/// How a fleet flew: each drone's trial, judged with the other drones as
/// obstacles (a drone touching another is a collision, inside the margin a
/// margin violation), and how the services kept up.
#[derive(Clone, Debug)]
pub struct FleetResult {
    pub drones: Vec<(String, TrialResult)>,
    /// Per drone: ms from each state published to the first command
    /// answering it, late answers included.
    pub latencies_ms: Vec<Vec<f64>>,
    /// Per drone: control periods flown without the command answering
    /// their state (realtime: not within the period; lockstep: not within
    /// the step timeout), while its trial ran.
    pub missed: Vec<usize>,
    /// Steps of the fleet (the longest trial's).
    pub steps: usize,
    /// Wall time from the first step to the last (s).
    pub wall_s: f64,
    /// The smallest distance between two drones' bodies over every judged
    /// sub-step (m; infinite for one drone).
    pub min_separation: f64,
}

/// Flies a fleet: each step every drone's detections and raw state go out,
/// then (lockstep) the simulator waits until every drone's command answering
/// its state came or the step timeout passed, (realtime) one period; every
/// drone steps together. A drone whose trial is over (goal, collision) stays
/// in the air under its planner, an obstacle for the others, until every
/// trial is over.
pub async fn run_fleet(session: Session, config: FleetConfig, shutdown: Shutdown) -> Result<FleetResult> {
    use petrel_core::eval::JUDGE_SUBSTEPS;
    let stats = Stats::default();
    stats.set_state("waiting", "for the services");
    let sc = &config.scenario;
    let (dim, n, r) = (sc.dim, config.drones.len(), sc.robot.radius);
    if n == 0 {
        bail!("a fleet needs at least one drone");
    }
    let names: Vec<String> = config.drones.iter().map(|d| d.drone.clone()).collect();
    let index = |d: &str| names.iter().position(|x| x == d);
    let cmds = session
        .declare_subscriber("petrel/*/cmd")
        .await
        .zctx(|| "subscribing to the fleet's commands".into())?;
    let plans = session
        .declare_subscriber("petrel/*/plan")
        .await
        .zctx(|| "subscribing to the fleet's plans".into())?;
    let _presence = announce(
        &session,
        "sim",
        "0",
        &names[0],
        keys::status(&names[0], "sim"),
        stats.clone(),
    )
    .await?;
    wait_for_services(&session, &config.wait_for, config.wait_timeout, &shutdown).await?;
    let mut sims: Vec<Simulator> = config
        .drones
        .iter()
        .map(|fd| {
            let (mut world, rng) = sc.draw_trial(config.seed, config.trial);
            world.start = fd.start.clone();
            world.goal = fd.goal.clone();
            Simulator::from_world(sc, world, rng)
        })
        .collect();
    let radii: Vec<f64> = sims[0]
        .world
        .obstacles
        .iter()
        .map(|o| o.radius)
        .chain(std::iter::repeat_n(r, n - 1))
        .collect();
    let mut recs: Vec<TrialRecorder> = (0..n)
        .map(|i| {
            let mut obstacles = sims[i].obstacle_positions();
            obstacles.extend((0..n).filter(|j| *j != i).map(|j| sims[j].drone_position().to_vec()));
            let w = &sims[i].world;
            TrialRecorder::new_state(
                sc,
                (&w.start, &w.goal),
                sims[i].drone_position(),
                &obstacles,
                &radii,
                (config.seed, config.trial),
                false,
            )
        })
        .collect();
    for (d, s) in names.iter().zip(&sims) {
        set_goal(&session, d, &s.world.goal, config.wait_timeout, &shutdown).await?;
        tracing::info!("{d}: from {:?} to {:?}", s.world.start, s.world.goal);
    }
    stats.set_state("flying", format!("{n} drones"));
    let mut latest: Vec<(Vec<f64>, String)> = vec![(vec![0.0; dim], "none".into()); n];
    let mut stages: Vec<HashMap<u64, StageTimes>> = vec![HashMap::new(); n];
    let mut latencies: Vec<Vec<f64>> = vec![Vec::new(); n];
    let mut missed = vec![0usize; n];
    // Per drone: the state's sequence number out and when, until answered.
    let mut waiting: Vec<HashMap<u64, Instant>> = vec![HashMap::new(); n];
    let mut min_separation = f64::INFINITY;
    let t0 = Instant::now();
    let mut steps = 0usize;
    while recs.iter().any(|rec| !rec.over()) {
        if shutdown.is_set() {
            bail!("stopped at step {steps}");
        }
        let seq = steps as u64 + 1;
        let t = sims[0].time();
        for i in 0..n {
            let d = &names[i];
            put(&session, &keys::detections(d), &detections(&mut sims[i], d, seq, t)).await;
            let state = pb::DroneState {
                header: Some(petrel_msgs::header(d, seq, t)),
                position: sims[i].drone_position().to_vec(),
                velocity: latest[i].0.clone(),
            };
            put(&session, &keys::state_raw(d), &state).await;
            waiting[i].retain(|s, _| seq - s < 100);
            waiting[i].insert(seq, Instant::now());
        }
        let published = Instant::now();
        let deadline = published
            + match config.pace {
                Pace::Lockstep => config.step_timeout,
                Pace::Realtime => Duration::from_secs_f64(sc.dt),
            };
        // Per drone: ms to the command answering this step's state.
        let mut answered: Vec<Option<f64>> = vec![None; n];
        loop {
            if config.pace == Pace::Lockstep && (0..n).all(|i| answered[i].is_some() || recs[i].over()) {
                break;
            }
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            tokio::select! {
                _ = shutdown.wait() => break,
                _ = tokio::time::sleep(deadline - now) => break,
                s = cmds.recv_async() => {
                    let Ok(s) = s else { break };
                    let Some(i) = keys::parse_drone_key(s.key_expr().as_str()).and_then(|(_, d)| index(&d)) else { continue };
                    if let Some((st, u, reason)) = command_of(&s, &stats, &names[i], dim) {
                        latest[i] = (u, reason);
                        if let Some(at) = waiting[i].remove(&st) {
                            let ms = at.elapsed().as_secs_f64() * 1e3;
                            latencies[i].push(ms);
                            if st == seq {
                                answered[i] = Some(ms);
                            }
                        }
                    }
                }
                s = plans.recv_async() => {
                    let Ok(s) = s else { break };
                    let Some(i) = keys::parse_drone_key(s.key_expr().as_str()).and_then(|(_, d)| index(&d)) else { continue };
                    if let Some((st, times)) = plan_times_of(&s, &stats, &names[i], dim) {
                        stages[i].insert(st, times);
                    }
                }
            }
        }
        for i in 0..n {
            let times = stages[i].remove(&seq).unwrap_or_default();
            stages[i].retain(|s, _| *s > seq);
            if recs[i].over() {
                continue;
            }
            let ms = match answered[i] {
                Some(ms) => ms,
                None => {
                    missed[i] += 1;
                    published.elapsed().as_secs_f64() * 1e3
                }
            };
            let (u, reason) = &latest[i];
            recs[i].command_state(u, ms, reason != "unsafe", times, None);
        }
        for (i, s) in sims.iter_mut().enumerate() {
            s.step(&latest[i].0);
        }
        // Every drone judged along the sub-steps, the others' bodies among
        // its obstacles.
        for i in 0..n {
            for sub in 0..=JUDGE_SUBSTEPS {
                for j in i + 1..n {
                    let d = petrel_core::geometry::dist(
                        &sims[i].last_step_drone_path()[sub],
                        &sims[j].last_step_drone_path()[sub],
                    ) - 2.0 * r;
                    min_separation = min_separation.min(d);
                }
            }
            if recs[i].over() {
                continue;
            }
            let path: Vec<Vec<Vec<f64>>> = (0..=JUDGE_SUBSTEPS)
                .map(|sub| {
                    let mut p = sims[i].last_step_obstacle_path()[sub].clone();
                    p.extend(
                        (0..n)
                            .filter(|j| *j != i)
                            .map(|j| sims[j].last_step_drone_path()[sub].clone()),
                    );
                    p
                })
                .collect();
            recs[i].stepped_path(sims[i].last_step_drone_path(), &path);
        }
        steps += 1;
        stats.set("step", steps as f64);
        if steps.is_multiple_of(50) {
            let done = recs.iter().filter(|r| r.over()).count();
            tracing::info!("step {steps}: {done} of {n} trials over");
        }
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let drones: Vec<(String, TrialResult)> = names
        .iter()
        .cloned()
        .zip(recs.into_iter().map(|r| r.finish_state()))
        .collect();
    let reached = drones.iter().filter(|(_, r)| r.summary.goal_reached).count();
    stats.set_state("done", format!("{reached} of {n} goals reached, {steps} steps"));
    Ok(FleetResult {
        drones,
        latencies_ms: latencies,
        missed,
        steps,
        wall_s,
        min_separation,
    })
}
