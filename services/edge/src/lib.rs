//! `petrel-edge`: the drone's binary. It tracks the latest plan
//! (`petrel/<d>/plan`) at the control rate and publishes velocity commands
//! (`petrel/<d>/cmd`); it brakes to a hover when the plan is older than the
//! limit (default 0.3 s), marked unsafe, or the link is gone (no plan comes:
//! the held one goes stale). The core's last-resort CBF safety filter runs on
//! every command, on the latest obstacle forecast (`petrel/<d>/obstacles`) and
//! state estimate (`petrel/<d>/state`). This crate links neither the model
//! nor candle.
//!
//! Its clock: on a vehicle, wall time. In a lockstep simulation (the
//! simulator waits for each command, so simulated time runs slower or faster
//! than the wall), the mission's clock: the latest time stamp of a state
//! estimate or plan, so a loaded machine flies the lockstep mission as
//! `petrel eval` does (a plan is as old as the simulated time since the state
//! it answers).

/// The world frame in the autopilot's NED frame (in the core: the vehicle
/// stand-in places its start with it too).
pub use petrel_core::vehicle_frame as frame;
pub mod vehicle;

use anyhow::{anyhow, Result};
use petrel_core::edge::{CommandReason, EdgeController, EdgeSettings};
use petrel_core::prediction::ObstacleForecast;
use petrel_msgs::{keys, pb};
use petrel_service::{accept, accept_bytes, announce, lock, put_now, Shutdown, Stats, ZContext};
use std::borrow::Cow;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, oneshot, watch};
use zenoh::Session;

#[derive(Clone, Debug)]
pub struct EdgeConfig {
    pub drone: String,
    pub dim: usize,
    pub id: String,
    /// Commands per second when no plan arrives (a plan is answered at once).
    pub rate_hz: f64,
    pub settings: EdgeSettings,
    pub clock: EdgeClock,
    /// Fly an autopilot over MAVLink (`--vehicle mavlink:<address>`): its
    /// position becomes the drone's raw state, the commands its setpoints.
    pub vehicle: Option<vehicle::MavlinkConfig>,
}

/// What the edge measures a plan's age with.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum EdgeClock {
    /// Wall time since the edge started (a vehicle).
    #[default]
    Wall,
    /// The messages' time stamps: the latest state estimate's or plan's
    /// (a lockstep simulation).
    Mission,
}

fn reason_name(r: CommandReason) -> &'static str {
    match r {
        CommandReason::Tracking => "tracking",
        CommandReason::NoPlan => "no_plan",
        CommandReason::Stale => "stale",
        CommandReason::Unsafe => "unsafe",
        CommandReason::Filtered => "filtered",
    }
}

struct Edge {
    controller: EdgeController,
    clock: EdgeClock,
    started: Instant,
    /// The latest time stamp seen (the mission clock).
    stamp_time: f64,
    position: Option<Vec<f64>>,
    /// The state estimate's time stamp (mission time).
    position_time: f64,
    /// On the wall clock, the drone's motion since the estimate, dead-reckoned
    /// from the edge's own commands (see [`Edge::present`]).
    reckoning: Reckoning,
    /// The newest forecast and its time stamp (mission time).
    forecast: Option<(f64, ObstacleForecast)>,
    plan_seq: u64,
    plan_time_s: f64,
    /// The steps of the newest state estimate and forecast received.
    state_seq: u64,
    forecast_seq: u64,
    last_reason: Option<CommandReason>,
    /// The vehicle link's phase, when there is one.
    link: Option<watch::Receiver<vehicle::LinkPhase>>,
}

impl Edge {
    fn now(&self) -> f64 {
        match self.clock {
            EdgeClock::Wall => self.started.elapsed().as_secs_f64(),
            EdgeClock::Mission => self.stamp_time,
        }
    }

    /// A message stamped `t` was received: the mission clock moves on.
    fn saw(&mut self, t: f64) {
        self.stamp_time = self.stamp_time.max(t);
    }

    /// Where the drone is now, and the mission time of that: the latest
    /// state estimate moved on by the commands flown since it arrived. On a
    /// lossy link an estimate is often a step or two old, and the safety
    /// filter's condition bounds the approach over *one* step from where the
    /// drone is: judged from where it was, a drone closing on an obstacle at
    /// the filter's limit eats the whole margin in two steps. On the mission
    /// clock (lockstep: every command answers its own step's estimate) the
    /// estimate as it is.
    fn present(&mut self) -> (Vec<f64>, f64) {
        let Some(p) = &self.position else {
            return (Vec::new(), self.position_time);
        };
        if self.clock == EdgeClock::Mission {
            return (p.clone(), self.position_time);
        }
        let r = &mut self.reckoning;
        r.advance(Instant::now());
        let p = p.iter().zip(&r.offset).map(|(a, b)| a + b).collect();
        (p, self.position_time + r.seconds)
    }

    fn command(&mut self, drone: &str, stats: &Stats) -> pb::VelocityCommand {
        let now = self.now();
        let (position, position_time) = self.present();
        let forecast = forecast_at(self.forecast.as_ref(), position_time).filter(|_| !position.is_empty());
        let (u, reason) = self.controller.command(now, &position, forecast.as_deref());
        self.reckoning.velocity.clone_from(&u);
        let hover = matches!(reason, CommandReason::NoPlan | CommandReason::Stale);
        if self.last_reason != Some(reason) {
            match reason {
                CommandReason::Stale => tracing::warn!("plan {} is stale: braking to a hover", self.plan_seq),
                CommandReason::Unsafe => tracing::warn!(
                    "plan {} is marked unsafe: tracking its least-violating plan through the safety filter",
                    self.plan_seq
                ),
                _ => tracing::debug!("edge: {}", reason_name(reason)),
            }
            self.last_reason = Some(reason);
        }
        stats.add("commands", 1.0);
        stats.add(&format!("commands:{}", reason_name(reason)), 1.0);
        match self.link.as_ref().map(|l| *l.borrow()) {
            Some(vehicle::LinkPhase::Lost) => stats.set_state(
                "autopilot_lost",
                format!(
                    "plan {}; no setpoints until an operator resumes (petrel-ctl resume)",
                    self.plan_seq
                ),
            ),
            Some(p) => stats.set_state(
                reason_name(reason),
                format!("plan {}, vehicle {}", self.plan_seq, p.name()),
            ),
            None => stats.set_state(reason_name(reason), format!("plan {}", self.plan_seq)),
        }
        pb::VelocityCommand {
            header: Some(petrel_msgs::header(drone, self.plan_seq, self.plan_time_s)),
            velocity: u,
            hover,
            reason: reason_name(reason).into(),
        }
    }
}

/// The drone's displacement since its latest state estimate, integrated
/// from the edge's own commands (each held until the next), for at most
/// [`Reckoning::MAX_SECONDS`]: past that the estimate is too old to move on
/// (the plan has long gone stale and the edge brakes to a hover anyway).
#[derive(Clone, Debug)]
struct Reckoning {
    offset: Vec<f64>,
    seconds: f64,
    /// Integrated up to this instant.
    until: Instant,
    /// The command in effect since `until`.
    velocity: Vec<f64>,
}

impl Reckoning {
    const MAX_SECONDS: f64 = 1.0;

    fn new(dim: usize, now: Instant) -> Self {
        Reckoning {
            offset: vec![0.0; dim],
            seconds: 0.0,
            until: now,
            velocity: vec![0.0; dim],
        }
    }

    /// A new estimate arrived at `now`: nothing reckoned since.
    fn restart(&mut self, now: Instant) {
        self.offset.iter_mut().for_each(|x| *x = 0.0);
        self.seconds = 0.0;
        self.until = now;
    }

    fn advance(&mut self, now: Instant) {
        let dt = now
            .saturating_duration_since(self.until)
            .as_secs_f64()
            .min(Self::MAX_SECONDS - self.seconds)
            .max(0.0);
        for (o, v) in self.offset.iter_mut().zip(&self.velocity) {
            *o += v * dt;
        }
        self.seconds += dt;
        self.until = self.until.max(now);
    }
}

/// The forecast the safety filter judges a position stamped `time` by: one
/// of an older step (the newer one lost or late on the bus) moved on to the
/// position's time, as the sampler plans — on a lossy link the newest
/// forecast is often a step or two old, and the obstacles have moved since
/// (a metre a second is 0.1 m a step). One newer than the position is kept
/// as it is: the drone is in the present, not where its last estimate was
/// (with the state frozen, taking the obstacles back to the estimate's time
/// let an orbiting obstacle hit the hovering drone). Moved on by at most the
/// forecast's own span (`horizon * dt`): with the tracker silent for longer,
/// its obstacles stay where it last predicted them, not carried off along
/// their last velocity out of the filter's sight.
fn forecast_at(forecast: Option<&(f64, ObstacleForecast)>, time: f64) -> Option<Cow<'_, ObstacleForecast>> {
    let (t, f) = forecast?;
    Some(if time > *t {
        Cow::Owned(f.advanced((time - t).min(f.horizon as f64 * f.dt)))
    } else {
        Cow::Borrowed(f)
    })
}

/// A task that ends with its owner: the vehicle link must not outlive the
/// edge (an edge killed mid-flight stops streaming setpoints, so the
/// autopilot's failsafe takes over).
struct AbortOnDrop<T>(tokio::task::JoinHandle<T>);

impl<T> Drop for AbortOnDrop<T> {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// On the mission clock (lockstep) a new plan waits, up to this long, for
/// the state estimate and the forecast of its own step, so that the edge
/// filters it with what `petrel eval` would: the messages come from
/// different services and need not arrive in order. On the wall clock it
/// is flown at once.
const MISSION_WAIT: Duration = Duration::from_millis(200);

/// A plan received, not flown yet: its stamp, trajectory, verdict, and
/// until when it waits for its step.
type Pending = (petrel_msgs::Stamp, petrel_core::trajectory::Trajectory, bool, Instant);

/// What the edge's subscribers' callbacks (a plan, a state estimate, a
/// forecast: each handled on zenoh's thread as it arrives, the plan's
/// first command sent from there) and its loop (the ticks, the stale-plan
/// wake-up, the end of a plan's wait) share, under one lock.
struct Shared {
    edge: Edge,
    pending: Option<Pending>,
    /// When the held plan goes stale (just past the limit): the loop
    /// wakes then, so braking starts at the limit whatever the tick's phase.
    stale_at: Option<Instant>,
    /// Set on the way out: no command after the last hover.
    stopped: bool,
}

/// The edge's logic behind its callbacks and its loop.
struct Core {
    shared: std::sync::Mutex<Shared>,
    session: Session,
    cmd_key: String,
    /// With a vehicle: the link's slot for the latest command.
    command_tx: Option<watch::Sender<Option<Vec<f64>>>>,
    drone: String,
    dim: usize,
    stale_after: Duration,
    stats: Stats,
    /// The loop's timers changed (a plan pending or flown), or it must end.
    changed: tokio::sync::Notify,
    /// A callback panicked: the edge stops.
    failed: std::sync::atomic::AtomicBool,
}

impl Core {
    /// Every command goes on the bus and, with a vehicle, into the link's slot.
    fn emit(&self, m: &pb::VelocityCommand) {
        if let Some(tx) = &self.command_tx {
            tx.send_replace(Some(if m.hover {
                vec![0.0; self.dim]
            } else {
                m.velocity.clone()
            }));
        }
        put_now(&self.session, &self.cmd_key, m);
    }

    /// A command from what the edge holds now, sent.
    fn command(&self, sh: &mut Shared) {
        if sh.stopped {
            return;
        }
        let m = sh.edge.command(&self.drone, &self.stats);
        self.emit(&m);
    }

    /// The pending plan flown (set, and answered with its first command)
    /// if its step's estimate and forecast are in, or `due` (its wait over).
    fn fly_pending(&self, sh: &mut Shared, due: bool) {
        let Some((stamp, _, _, until)) = &sh.pending else {
            return;
        };
        let edge = &sh.edge;
        let ready = edge.clock == EdgeClock::Wall || (edge.state_seq >= stamp.seq && edge.forecast_seq >= stamp.seq);
        if !(ready || (due && Instant::now() >= *until)) {
            return;
        }
        let (stamp, traj, safe, _) = sh.pending.take().expect("checked");
        if !ready {
            self.stats.add("plans_without_their_step", 1.0);
        }
        let edge = &mut sh.edge;
        // On the mission clock the plan is as old as its state.
        let received = match edge.clock {
            EdgeClock::Wall => edge.now(),
            EdgeClock::Mission => stamp.time_s,
        };
        edge.controller.set_plan(traj, safe, received);
        sh.stale_at = Some(Instant::now() + self.stale_after);
        edge.plan_seq = stamp.seq;
        edge.plan_time_s = stamp.time_s;
        self.command(sh);
        self.changed.notify_one();
    }

    fn on_plan(&self, s: &zenoh::sample::Sample) {
        let stats = &self.stats;
        stats.add("plans", 1.0);
        let Some((stamp, traj, safe)) = accept(s, stats, "Plan", |m: pb::Plan| {
            petrel_msgs::plan(&m, &self.drone, self.dim)
        }) else {
            return;
        };
        let sh = &mut *lock(&self.shared);
        if stamp.seq < sh.edge.plan_seq {
            stats.add("out_of_order", 1.0);
            return;
        }
        sh.edge.saw(stamp.time_s);
        sh.pending = Some((stamp, traj, safe, Instant::now() + MISSION_WAIT));
        self.fly_pending(sh, false);
        // The loop wakes at the end of the wait if it is still pending.
        self.changed.notify_one();
    }

    fn on_state(&self, s: &zenoh::sample::Sample) {
        let Some(st) = accept(s, &self.stats, "StateEstimate", |m: pb::StateEstimate| {
            petrel_msgs::state_estimate(&m, &self.drone, self.dim)
        }) else {
            return;
        };
        let sh = &mut *lock(&self.shared);
        let edge = &mut sh.edge;
        edge.saw(st.stamp.time_s);
        if st.stamp.seq < edge.state_seq {
            self.stats.add("out_of_order", 1.0);
            return;
        }
        edge.state_seq = st.stamp.seq;
        // The wind observer (when the mission declares wind), on the clock
        // the commands are sent by.
        let seen = match edge.clock {
            EdgeClock::Mission => st.stamp.time_s,
            EdgeClock::Wall => edge.now(),
        };
        edge.controller.measured(seen, &st.position);
        edge.position = Some(st.position);
        edge.position_time = st.stamp.time_s;
        edge.reckoning.restart(Instant::now());
        if edge.clock == EdgeClock::Wall {
            // A command from the new estimate at once (it is the freshest
            // view of the drone), whether or not a plan answers it: its
            // plan may be lost.
            self.command(sh);
        }
        self.fly_pending(sh, false);
    }

    fn on_forecast(&self, s: &zenoh::sample::Sample) {
        let Some((st, f)) = accept(s, &self.stats, "ObstacleForecast", |m: pb::ObstacleForecast| {
            petrel_msgs::forecast(&m, &self.drone, self.dim)
        }) else {
            return;
        };
        let sh = &mut *lock(&self.shared);
        if st.seq < sh.edge.forecast_seq {
            self.stats.add("out_of_order", 1.0);
            return;
        }
        sh.edge.forecast_seq = st.seq;
        sh.edge.forecast = Some((st.time_s, f));
        self.fly_pending(sh, false);
    }
}

/// Answers an operator's resume query (`petrel-ctl resume`) with what the
/// vehicle link says.
async fn answer_resume(
    q: zenoh::query::Query,
    has_vehicle: bool,
    resume_tx: mpsc::Sender<oneshot::Sender<Result<(), String>>>,
) {
    let (tx, rx) = oneshot::channel();
    let answer = if !has_vehicle {
        Err("this edge flies no vehicle (no --vehicle)".to_string())
    } else if resume_tx.send(tx).await.is_err() {
        Err("the vehicle link has ended".to_string())
    } else {
        rx.await
            .unwrap_or_else(|_| Err("the vehicle link has ended".to_string()))
    };
    let key = q.key_expr().clone();
    let r = match answer {
        Ok(()) => q.reply(key, "resumed").await,
        Err(why) => q.reply_err(why).await,
    };
    if let Err(e) = r {
        tracing::warn!("answering a resume query: {e}");
    }
}

pub async fn run(session: Session, config: EdgeConfig, shutdown: Shutdown) -> Result<()> {
    let stats = Stats::default();
    stats.set_state("no_plan", "");
    let d = &config.drone;
    // The vehicle link: the latest command in a slot it streams from, the
    // operator's resume queries through a channel.
    let (command_tx, command_rx) = watch::channel(None::<Vec<f64>>);
    let (resume_tx, resume_rx) = mpsc::channel::<oneshot::Sender<Result<(), String>>>(4);
    let (phase_tx, phase_rx) = watch::channel(vehicle::LinkPhase::Streaming);
    let mut link_task = match config.vehicle.clone() {
        Some(v) => {
            let (s, drone, dim, stats, stop) =
                (session.clone(), d.clone(), config.dim, stats.clone(), shutdown.clone());
            Some(AbortOnDrop(tokio::spawn(async move {
                vehicle::run(s, drone, dim, v, command_rx, resume_rx, phase_tx, stats, stop).await
            })))
        }
        None => None,
    };
    let edge = Edge {
        controller: EdgeController::new(config.settings.clone(), config.dim),
        clock: config.clock,
        started: Instant::now(),
        stamp_time: f64::NEG_INFINITY,
        position: None,
        position_time: f64::NAN,
        reckoning: Reckoning::new(config.dim, Instant::now()),
        forecast: None,
        plan_seq: 0,
        plan_time_s: 0.0,
        state_seq: 0,
        forecast_seq: 0,
        last_reason: None,
        link: config.vehicle.is_some().then_some(phase_rx),
    };
    let core = Arc::new(Core {
        shared: std::sync::Mutex::new(Shared {
            edge,
            pending: None,
            stale_at: None,
            stopped: false,
        }),
        session: session.clone(),
        cmd_key: keys::cmd(d),
        command_tx: config.vehicle.is_some().then_some(command_tx),
        drone: d.clone(),
        dim: config.dim,
        stale_after: Duration::from_secs_f64(config.settings.stale_after) + Duration::from_millis(1),
        stats: stats.clone(),
        changed: tokio::sync::Notify::new(),
        failed: std::sync::atomic::AtomicBool::new(false),
    });
    // A plan is flown from its subscriber's callback, on zenoh's thread
    // (no hop through the async runtime between the plan and its command).
    let subscribe = |key: String, on: fn(&Core, &zenoh::sample::Sample)| {
        let (s, core) = (session.clone(), core.clone());
        async move {
            s.declare_subscriber(key.clone())
                .callback(move |sample| {
                    // A panic here would otherwise end only the callback,
                    // on zenoh's thread, and the loop fly on from a state
                    // half changed: it ends the edge instead (its vehicle
                    // link aborted, the autopilot's failsafe takes over).
                    let handled = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| on(&core, &sample)));
                    if handled.is_err() {
                        lock(&core.shared).stopped = true;
                        core.failed.store(true, std::sync::atomic::Ordering::SeqCst);
                        core.changed.notify_one();
                    }
                })
                .await
                .zctx(|| format!("subscribing to {key}"))
        }
    };
    let plans = subscribe(keys::plan(d), Core::on_plan).await?;
    let states = subscribe(keys::state(d), Core::on_state).await?;
    let obstacles = subscribe(keys::obstacles(d), Core::on_forecast).await?;
    // Alive only once it hears its plans, estimates and forecasts (the
    // simulator starts stepping when it sees the edge).
    let _presence = announce(&session, "edge", &config.id, d, keys::status(d, "edge"), stats.clone()).await?;
    // The goal the sampler plans to, kept for a sampler that starts later.
    let active_goals = session
        .declare_subscriber(keys::goal_active(d))
        .await
        .zctx(|| "subscribing to the active goal".into())?;
    let active_goal_queries = session
        .declare_queryable(keys::goal_active(d))
        .await
        .zctx(|| "declaring the active goal queryable".into())?;
    let mut active_goal: Option<Vec<u8>> = None;
    let resume_queries = session
        .declare_queryable(keys::edge_resume(d))
        .await
        .zctx(|| "declaring the resume queryable".into())?;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / config.rate_hz.max(1.0)));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let sleep_until = |t: Option<Instant>| async move {
        match t {
            Some(t) => tokio::time::sleep_until(tokio::time::Instant::from_std(t)).await,
            None => std::future::pending().await,
        }
    };
    let result = loop {
        if core.failed.load(std::sync::atomic::Ordering::SeqCst) {
            break Err(anyhow!(
                "handling a plan, state estimate or forecast panicked (logged above)"
            ));
        }
        // The timers as the callbacks left them; a change wakes the loop
        // to set them again (a change made meanwhile leaves its permit).
        let (pending_until, stale_at) = {
            let sh = lock(&core.shared);
            (sh.pending.as_ref().map(|p| p.3), sh.stale_at)
        };
        tokio::select! {
            _ = shutdown.wait() => break Ok(()),
            _ = core.changed.notified() => {}
            _ = tick.tick() => core.command(&mut lock(&core.shared)),
            _ = sleep_until(pending_until) => core.fly_pending(&mut lock(&core.shared), true),
            _ = sleep_until(stale_at) => {
                let sh = &mut *lock(&core.shared);
                if sh.stale_at.is_some_and(|t| Instant::now() >= t) {
                    sh.stale_at = None;
                    core.command(sh);
                }
            }
            r = async { (&mut link_task.as_mut().expect("guarded").0).await }, if link_task.is_some() => {
                link_task = None;
                match r {
                    Ok(Ok(())) => break Ok(()),
                    Ok(Err(e)) => {
                        tracing::error!("vehicle link: {e:#}");
                        break Err(e.context("the vehicle link failed"));
                    }
                    Err(e) => break Err(anyhow!("the vehicle link panicked: {e}")),
                }
            }
            s = active_goals.recv_async() => {
                let Ok(s) = s else { break Ok(()) };
                let bytes = s.payload().to_bytes().into_owned();
                if accept_bytes(s.key_expr().as_str(), &bytes, &stats, "Goal", |m: pb::Goal| petrel_msgs::goal(&m, d, config.dim)).is_some() {
                    active_goal = Some(bytes);
                }
            }
            q = active_goal_queries.recv_async() => {
                let Ok(q) = q else { continue };
                let key = q.key_expr().clone();
                let r = match &active_goal {
                    Some(bytes) => q.reply(key, bytes.clone()).await,
                    None => q.reply_err("no active goal yet").await,
                };
                if let Err(e) = r {
                    tracing::warn!("answering an active goal query: {e}");
                }
            }
            q = resume_queries.recv_async() => {
                let Ok(q) = q else { continue };
                // Answered in a task of its own: the link may take seconds
                // (offboard, then arming), and the ticks and the stale-plan
                // brake must not wait for it.
                tokio::spawn(answer_resume(q, config.vehicle.is_some(), resume_tx.clone()));
            }
        }
    };
    // No plan flown after this: the subscribers gone, the state stopped.
    drop((plans, states, obstacles));
    {
        let sh = &mut *lock(&core.shared);
        sh.stopped = true;
        if result.is_ok() {
            // A last hover command on the way out.
            let mut stop = sh.edge.command(d, &stats);
            stop.velocity = vec![0.0; config.dim];
            stop.hover = true;
            stop.reason = "shutdown".into();
            core.emit(&stop);
        }
    }
    result?;
    // The link leaves offboard (hold) on the shutdown it shares.
    if let Some(mut t) = link_task {
        match tokio::time::timeout(Duration::from_secs(5), &mut t.0).await {
            Ok(Ok(Err(e))) => tracing::warn!("vehicle link: {e:#}"),
            Err(_) => tracing::warn!("the vehicle link did not stop within 5 s"),
            _ => {}
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use petrel_core::prediction::PredictedObstacle;

    #[test]
    fn the_drone_is_dead_reckoned_from_its_commands_for_at_most_a_second() {
        let t0 = Instant::now();
        let at = |s: f64| t0 + Duration::from_secs_f64(s);
        let mut r = Reckoning::new(2, t0);
        r.velocity = vec![1.0, -0.5];
        r.advance(at(0.1));
        r.velocity = vec![0.0, 1.0];
        r.advance(at(0.3));
        assert!(
            (r.offset[0] - 0.1).abs() < 1e-9 && (r.offset[1] - 0.15).abs() < 1e-9,
            "{r:?}"
        );
        assert!((r.seconds - 0.3).abs() < 1e-9);
        // Held for 5 s more: counted for 0.7 s only (1 s in all).
        r.advance(at(5.3));
        assert!(
            (r.seconds - 1.0).abs() < 1e-9 && (r.offset[1] - 0.85).abs() < 1e-9,
            "{r:?}"
        );
        // A new estimate: nothing reckoned, the command still in effect.
        r.restart(at(5.3));
        r.advance(at(5.4));
        assert!(r.offset[0].abs() < 1e-12 && (r.offset[1] - 0.1).abs() < 1e-9, "{r:?}");
        // A clock that goes back counts nothing.
        r.advance(at(5.35));
        assert!((r.offset[1] - 0.1).abs() < 1e-9, "{r:?}");
    }

    #[test]
    fn the_filter_judges_a_position_by_the_forecast_moved_to_its_time() {
        // An obstacle at x = 0 moving +x at 1 m/s, forecast at t = 1.0.
        let f = ObstacleForecast {
            dim: 2,
            horizon: 2,
            dt: 0.1,
            obstacles: vec![PredictedObstacle {
                id: 0,
                radius: 0.3,
                centers: vec![0.0, 0.0, 0.1, 0.0, 0.2, 0.0],
                sigma: vec![0.0; 3],
            }],
        };
        let held = (1.0, f.clone());
        assert!(matches!(forecast_at(Some(&held), 1.0), Some(Cow::Borrowed(_))));
        assert!(forecast_at(None, 1.0).is_none());
        // A position older than the forecast (the state frozen): the newest
        // forecast as it is, never taken back; no position yet: the same.
        assert!(matches!(forecast_at(Some(&held), 0.5), Some(Cow::Borrowed(_))));
        assert!(matches!(forecast_at(Some(&held), f64::NAN), Some(Cow::Borrowed(_))));
        // Two steps later (both newer forecasts lost): 0.2 m on.
        let later = forecast_at(Some(&held), 1.2).unwrap();
        assert!((later.obstacles[0].centers[0] - 0.2).abs() < 1e-12);
        // Ten seconds later: moved on by the forecast's span only (0.2 s).
        let silent = forecast_at(Some(&held), 11.0).unwrap();
        assert!((silent.obstacles[0].centers[0] - 0.2).abs() < 1e-12, "{silent:?}");
        // The filter stops a command that holds the drone in the obstacle's
        // way there, which the stale forecast would have let through: the
        // drone 0.75 m ahead of the forecast's centre, 0.55 m of the moved
        // one (radius 0.3 + robot 0.2 + margin 0.1 + moving 0.02 = 0.62).
        let edge = EdgeController::new(EdgeSettings::default(), 2);
        let p = [0.75, 0.0];
        let stale = edge.safety_filter(&p, &[0.0, 0.0], &f);
        let moved = edge.safety_filter(&p, &[0.0, 0.0], &later);
        assert!(stale[0] < 1.0 && moved[0] > stale[0] + 0.2, "{stale:?} {moved:?}");
    }
}
