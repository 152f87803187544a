//! `petrel-sampler`: holds the diffusion model and runs the core's planner
//! (D-SafeMPC by default) on the bus. It takes the state estimate
//! (`petrel/<d>/state`), the obstacle forecast (`petrel/<d>/obstacles`) and
//! the goal (`petrel/<d>/goal`), and publishes the plan (`petrel/<d>/plan`).
//! Each planning call's candidates go to the projection replicas alive on
//! the bus ([`RemoteReverse`]): sharded across them, each replica runs every
//! denoising step of its share and answers once, under the call's deadline,
//! with the sampler's own run as the fallback for a share whose replica is
//! slow, refuses, or dies. With `remote_reverse` off (and for the evasive
//! fallback) one projection batch a denoising step goes to them
//! ([`RemoteProjector`]), the same way.
//!
//! Planning runs on its own thread (it is CPU work, and the remote projector
//! blocks on zenoh's synchronous API); the async tasks only decode and hand
//! inputs over. A plan answers the state it was made from: its header carries
//! the state's sequence number.

use anyhow::{anyhow, Result};
use petrel_core::diffusion::shard::{ReverseExecutor, ReverseJob, ShardOutcome};
use petrel_core::eval::planner_seed;
use petrel_core::planner::{Observation, Planner, PlannerError};
use petrel_core::prediction::ObstacleForecast;
use petrel_core::problem::{MissionSpec, PlanningProblem};
use petrel_core::projection::{
    collect_batch, true_violation, ParallelProjector, ProjectionError, ProjectionReport, ProjectionSettings, Projector,
    Submitted,
};
use petrel_core::registry::{self, PlannerConfig};
use petrel_core::trajectory::Trajectory;
use petrel_msgs::{keys, pb, Stamp, State};
use petrel_service::{accept, announce, Shutdown, Stats, ZContext};
use std::collections::{BTreeSet, HashMap};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

/// Why a shard did not come back from its replica (it is then projected
/// locally).
#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    #[error("no reply before the deadline")]
    Deadline,
    #[error("the query ended without a reply: {0}")]
    NoReply(String),
    #[error("the query could not be sent: {0}")]
    NotSent(String),
    #[error("the replica answered an error: {0}")]
    Refused(String),
    #[error("the reply was refused")]
    Reply(#[from] petrel_msgs::MessageError),
}

/// Settings of the sampler service.
#[derive(Clone, Debug)]
pub struct SamplerConfig {
    pub drone: String,
    pub id: String,
    pub mission: MissionSpec,
    pub planner: String,
    pub planner_config: PlannerConfig,
    /// The planner's seed is `planner_seed(seed, trial)`, as in `petrel eval`.
    pub seed: u64,
    pub trial: u64,
    /// Shard projections over the live replicas (else all local).
    pub remote_projection: bool,
    /// With `remote_projection`: each call's candidates go to the replicas
    /// whole, every denoising step run there (one round trip a call); false:
    /// one projection batch a denoising step goes to them. The evasive
    /// fallback, and a share a replica failed (run by the sampler), take the
    /// per-step path either way.
    pub remote_reverse: bool,
    /// How long one shard may take before the local projection redoes it.
    pub projection_deadline: Duration,
    /// Threads of the local (fallback) projection.
    pub local_threads: usize,
    /// How long to wait for the forecast of a state's step before planning
    /// with the latest one.
    pub forecast_wait: Duration,
}

impl SamplerConfig {
    pub fn new(drone: &str, mission: MissionSpec, planner: &str) -> Self {
        SamplerConfig {
            drone: drone.into(),
            id: "0".into(),
            mission,
            planner: planner.into(),
            planner_config: PlannerConfig::default(),
            seed: 0,
            trial: 0,
            remote_projection: true,
            remote_reverse: true,
            projection_deadline: Duration::from_millis(250),
            local_threads: 2,
            forecast_wait: Duration::from_millis(200),
        }
    }
}

/// The projection replicas alive on the bus (`petrel/alive/projector/<id>`,
/// followed through a liveliness subscriber); clones share one subscriber.
#[derive(Clone)]
pub struct Replicas {
    live: Arc<Mutex<BTreeSet<String>>>,
    /// Replicas that failed a request are skipped until this time (by every
    /// clone: the per-step projector and the reverse executor alike).
    suspended: Arc<Mutex<HashMap<String, Instant>>>,
    _liveliness: Arc<zenoh::pubsub::Subscriber<()>>,
}

impl Replicas {
    /// Follows the replicas' liveliness tokens (`projectors` in `stats`
    /// counts the live ones).
    pub fn watch(session: &Session, stats: &Stats) -> Result<Self> {
        let live = Arc::new(Mutex::new(BTreeSet::new()));
        let (l, st) = (live.clone(), stats.clone());
        let sub = session
            .liveliness()
            .declare_subscriber(keys::ALIVE_PROJECTORS)
            .history(true)
            .callback(move |s| {
                let Some((_, id)) = keys::parse_alive(s.key_expr().as_str()) else {
                    return;
                };
                let mut set = l.lock().unwrap_or_else(|p| p.into_inner());
                match s.kind() {
                    SampleKind::Put => {
                        tracing::info!("projector {id} is alive");
                        set.insert(id);
                    }
                    SampleKind::Delete => {
                        tracing::warn!("projector {id} is gone");
                        set.remove(&id);
                    }
                }
                st.set("projectors", set.len() as f64);
            })
            .wait()
            .zctx(|| "subscribing to the projectors' liveliness".into())?;
        Ok(Replicas {
            live,
            suspended: Arc::new(Mutex::new(HashMap::new())),
            _liveliness: Arc::new(sub),
        })
    }

    /// The live replicas but the suspended ones (forgetting the
    /// suspensions that have ended).
    fn usable(&self) -> Vec<String> {
        let now = Instant::now();
        let mut suspended = self.suspended.lock().unwrap_or_else(|p| p.into_inner());
        suspended.retain(|_, until| *until > now);
        let live = self.live.lock().unwrap_or_else(|p| p.into_inner());
        live.iter().filter(|id| !suspended.contains_key(*id)).cloned().collect()
    }

    /// Leaves replica `id` out for a second.
    fn suspend(&self, id: String) {
        let mut suspended = self.suspended.lock().unwrap_or_else(|p| p.into_inner());
        suspended.insert(id, Instant::now() + Duration::from_secs(1));
    }
}

/// A projector that shards each batch over the projection replicas alive on
/// the bus, under a deadline, and projects locally what does not come
/// back in time. A remote report is only taken as safe when its trajectory
/// passes the core's own check of the true constraints here.
pub struct RemoteProjector {
    session: Session,
    drone: String,
    replicas: Replicas,
    local: ParallelProjector,
    deadline: Duration,
    stats: Stats,
    seq: u64,
}

impl RemoteProjector {
    pub fn new(session: &Session, drone: &str, deadline: Duration, local_threads: usize, stats: Stats) -> Result<Self> {
        let replicas = Replicas::watch(session, &stats)?;
        Ok(Self::with_replicas(
            session,
            drone,
            replicas,
            deadline,
            local_threads,
            stats,
        ))
    }

    /// The projector over replicas already followed.
    pub fn with_replicas(
        session: &Session,
        drone: &str,
        replicas: Replicas,
        deadline: Duration,
        local_threads: usize,
        stats: Stats,
    ) -> Self {
        RemoteProjector {
            session: session.clone(),
            drone: drone.into(),
            replicas,
            local: ParallelProjector::new(local_threads),
            deadline,
            stats,
            seq: 0,
        }
    }

    /// The replicas to use now.
    fn replicas(&mut self) -> Vec<String> {
        self.replicas.usable()
    }

    /// Waits for one shard's reply and checks it.
    fn receive(
        &self,
        replies: &zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>,
        until: Instant,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        expected: usize,
    ) -> Result<Vec<ProjectionReport>, ShardError> {
        let payload = reply_payload(replies, until)?;
        let received = Instant::now();
        let m: pb::ProjectReply = petrel_msgs::decode(&payload)?;
        self.stats.add("remote_replica_ms", replica_ms(&m));
        let mut reports = petrel_msgs::project_reply(&m, problem, expected)?;
        for r in &mut reports {
            if r.safe && true_violation(problem, &r.trajectory, true) > settings.feasibility_tolerance {
                self.stats.add("remote_unverified", 1.0);
                r.safe = false;
            }
        }
        self.stats
            .add("remote_check_ms", received.elapsed().as_secs_f64() * 1e3);
        Ok(reports)
    }
}

/// A query of one replica's `key`, sent: the channel its reply comes on, or
/// why it could not be sent.
fn ask(
    session: &Session,
    key: String,
    payload: Vec<u8>,
    timeout: Duration,
) -> Result<zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>, String> {
    session
        .get(key)
        .payload(payload)
        // One replica answers each query: its reply is handed over as it
        // comes, not held for consolidation until the query's end is
        // routed back.
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .wait()
        .map_err(|e| e.to_string())
}

/// The payload of a query's first reply, waited for until `until`; an
/// error reply is the replica's refusal.
fn reply_payload(
    replies: &zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>,
    until: Instant,
) -> Result<Vec<u8>, ShardError> {
    let left = until.saturating_duration_since(Instant::now());
    let reply = match replies.recv_timeout(left) {
        Ok(Some(r)) => r,
        Ok(None) => return Err(ShardError::Deadline),
        Err(e) => return Err(ShardError::NoReply(e.to_string())),
    };
    let sample = reply
        .result()
        .map_err(|e| ShardError::Refused(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()))?;
    Ok(sample.payload().to_bytes().into_owned())
}

/// The time a reply says its replica projected (ms), for the statistics
/// only; a value no replica could have taken (negative, not finite) counts 0.
fn replica_ms(m: &pb::ProjectReply) -> f64 {
    if m.compute_ms.is_finite() && m.compute_ms >= 0.0 {
        m.compute_ms
    } else {
        0.0
    }
}

impl Projector for RemoteProjector {
    fn project(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        warm: Option<&Trajectory>,
    ) -> ProjectionReport {
        self.local.project(problem, settings, target, warm)
    }

    fn project_batch(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        targets: &[Trajectory],
        warms: &[Option<Trajectory>],
    ) -> Result<Vec<ProjectionReport>, ProjectionError> {
        let submitted = self.submit_batch(problem, settings, targets, warms)?;
        collect_batch(self, problem, settings, targets, warms, submitted)
    }

    /// The requests of a batch's shards sent, one per live replica; the
    /// batch is local (done here) when none is alive.
    fn submit_batch(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        targets: &[Trajectory],
        warms: &[Option<Trajectory>],
    ) -> Result<Submitted, ProjectionError> {
        let replicas = self.replicas();
        let n = targets.len();
        if replicas.is_empty() || n == 0 {
            self.stats.add("local_batches", 1.0);
            return self
                .local
                .project_batch(problem, settings, targets, warms)
                .map(Submitted::Done);
        }
        let shards = replicas.len().min(n);
        let chunk = n.div_ceil(shards);
        let started = Instant::now();
        let until = started + self.deadline;
        let mut pending = Vec::with_capacity(shards);
        for (i, id) in replicas.iter().take(shards).enumerate() {
            let range = i * chunk..((i + 1) * chunk).min(n);
            if range.is_empty() {
                continue;
            }
            self.seq += 1;
            let w = shard_warms(warms, &range);
            let request = petrel_msgs::project_request(
                petrel_msgs::header(&self.drone, self.seq, 0.0),
                problem,
                settings,
                &targets[range.clone()],
                &w,
            );
            let sent = ask(
                &self.session,
                keys::projector(id),
                petrel_msgs::encode(&request),
                self.deadline,
            );
            pending.push((id.clone(), range, sent));
        }
        // Where a remote batch's time goes (`petrel run` prints it): the
        // requests built and sent, the wait for the replies (the replicas'
        // own time, `remote_replica_ms`, included), their decoding and check.
        let sent_at = Instant::now();
        self.stats.add("remote_batches", 1.0);
        self.stats
            .add("remote_send_ms", (sent_at - started).as_secs_f64() * 1e3);
        Ok(Submitted::Pending(Box::new(InFlight {
            n,
            until,
            sent_at,
            pending,
        })))
    }

    /// The shards' replies, checked; a shard that does not come back in
    /// time, or comes back wrong, is projected here (and its replica left
    /// out for a second).
    fn wait_batch(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        targets: &[Trajectory],
        warms: &[Option<Trajectory>],
        pending: Box<dyn std::any::Any + Send>,
    ) -> Result<Vec<ProjectionReport>, ProjectionError> {
        let Ok(flight) = pending.downcast::<InFlight>() else {
            return Err(ProjectionError::InvalidInput(
                "a batch this remote projector did not send".into(),
            ));
        };
        let InFlight {
            n,
            until,
            sent_at,
            pending,
        } = *flight;
        if n != targets.len() {
            return Err(ProjectionError::InvalidInput(format!(
                "{} targets to collect a batch of {n} with",
                targets.len()
            )));
        }
        let waiting = Instant::now();
        let mut out: Vec<Option<ProjectionReport>> = vec![None; n];
        for (id, range, sent) in pending {
            let got = match &sent {
                Ok(replies) => self.receive(replies, until, problem, settings, range.len()),
                Err(e) => Err(ShardError::NotSent(e.clone())),
            };
            match got {
                Ok(reports) => {
                    self.stats.add("remote_shards", 1.0);
                    for (slot, r) in out[range].iter_mut().zip(reports) {
                        *slot = Some(r);
                    }
                }
                Err(why) => {
                    tracing::warn!(
                        "projector {id}: {:#}; projecting its shard locally",
                        anyhow::Error::from(why)
                    );
                    self.stats.add("fallback_shards", 1.0);
                    self.replicas.suspend(id);
                    let w = shard_warms(warms, &range);
                    let reports = self
                        .local
                        .project_batch(problem, settings, &targets[range.clone()], &w)?;
                    for (slot, r) in out[range].iter_mut().zip(reports) {
                        *slot = Some(r);
                    }
                }
            }
        }
        self.stats.add("remote_batch_ms", sent_at.elapsed().as_secs_f64() * 1e3);
        self.stats
            .add("remote_blocked_ms", waiting.elapsed().as_secs_f64() * 1e3);
        // Targets past the shards (none, by construction) are projected here.
        for (k, slot) in out.iter_mut().enumerate() {
            if slot.is_none() {
                *slot = Some(
                    self.local
                        .project(problem, settings, &targets[k], warms.get(k).and_then(|w| w.as_ref())),
                );
            }
        }
        Ok(out.into_iter().map(|r| r.expect("every slot filled")).collect())
    }
}

/// The linearisation points of a shard's rows (none past the end of `warms`).
fn shard_warms(warms: &[Option<Trajectory>], range: &std::ops::Range<usize>) -> Vec<Option<Trajectory>> {
    range.clone().map(|k| warms.get(k).cloned().flatten()).collect()
}

/// A remote batch on its way: each shard's replica, rows and reply channel
/// (or why its request could not be sent).
struct InFlight {
    n: usize,
    until: Instant,
    sent_at: Instant,
    #[allow(clippy::type_complexity)]
    pending: Vec<(
        String,
        std::ops::Range<usize>,
        Result<zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>, String>,
    )>,
}

/// The reverse-process executor of the services: each planning call's
/// candidates sharded over the live replicas, each share sent whole
/// (`petrel/svc/projector/<id>/reverse`: every denoising step of its
/// candidates runs on the replica, one round trip a call), and what does
/// not come back in time, or comes back wrong, run here. Every remote
/// verdict of safe is checked again here on the true constraints.
pub struct RemoteReverse {
    session: Session,
    drone: String,
    replicas: Replicas,
    /// How long past the call's deadline a share may take (with the
    /// deadline off: this, times the denoising steps).
    grace: Duration,
    stats: Stats,
    seq: u64,
    /// The last settings sent and their TOML (written once, not every call).
    settings: Option<(petrel_core::diffusion::settings::DiffusionSettings, String)>,
}

impl RemoteReverse {
    pub fn new(session: &Session, drone: &str, replicas: Replicas, grace: Duration, stats: Stats) -> Self {
        RemoteReverse {
            session: session.clone(),
            drone: drone.into(),
            replicas,
            grace,
            stats,
            seq: 0,
            settings: None,
        }
    }

    /// The TOML of `settings` (the last settings' again when they are the same).
    fn settings_toml(&mut self, settings: &petrel_core::diffusion::settings::DiffusionSettings) -> String {
        match &self.settings {
            Some((s, text)) if s == settings => text.clone(),
            _ => {
                let text = petrel_msgs::settings_toml(settings);
                self.settings = Some((settings.clone(), text.clone()));
                text
            }
        }
    }

    /// Waits for the reply of one share of `job` (`rows` of its candidates)
    /// and checks it.
    fn receive(
        &self,
        replies: &zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>,
        until: Instant,
        job: &ReverseJob,
        rows: usize,
    ) -> Result<ShardOutcome, ShardError> {
        let payload = reply_payload(replies, until)?;
        let received = Instant::now();
        let m: pb::ReverseReply = petrel_msgs::decode(&payload)?;
        if !m.error.is_empty() {
            return Err(ShardError::Refused(m.error));
        }
        if m.compute_ms.is_finite() && m.compute_ms >= 0.0 {
            self.stats.add("reverse_replica_ms", m.compute_ms);
        }
        let mut outcome = petrel_msgs::reverse_outcome(&m, &job.problem, rows, job.len())?;
        let tolerance = job.settings.projection.feasibility_tolerance;
        for (safe, last) in outcome.safe.iter_mut().zip(&outcome.last) {
            let verified = last
                .as_ref()
                .is_some_and(|t| true_violation(&job.problem, t, true) <= tolerance);
            if *safe && !verified {
                self.stats.add("remote_unverified", 1.0);
                *safe = false;
            }
        }
        self.stats
            .add("reverse_check_ms", received.elapsed().as_secs_f64() * 1e3);
        Ok(outcome)
    }
}

/// A call's shares on their way: each replica's, its rows and the channel
/// its reply comes on; and until when they are waited for.
struct Sent {
    pending: Vec<(String, std::ops::Range<usize>, Result<Replies, String>)>,
    until: Instant,
    sent_at: Instant,
}

type Replies = zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>;

impl ReverseExecutor for RemoteReverse {
    fn run(
        &mut self,
        job: &ReverseJob,
        local: &mut dyn FnMut(&ReverseJob) -> Result<ShardOutcome, PlannerError>,
    ) -> Result<ShardOutcome, PlannerError> {
        match self.send(job) {
            Some(sent) => self.collect(job, sent, local),
            None => local(job),
        }
    }

    /// The shares carry the draw, not the noise: it is drawn here only for
    /// a call run here (a share that fails draws its own rows again from
    /// the draw).
    fn run_drawing(
        &mut self,
        job: &mut ReverseJob,
        draw: &mut dyn FnMut() -> Vec<f32>,
        local: &mut dyn FnMut(&ReverseJob) -> Result<ShardOutcome, PlannerError>,
    ) -> Result<ShardOutcome, PlannerError> {
        if job.noise_draw.is_none() {
            job.noise = draw();
            return self.run(job, local);
        }
        match self.send(job) {
            Some(sent) => self.collect(job, sent, local),
            // No replica to send to (counted once, by `send`).
            None => {
                job.noise = draw();
                local(job)
            }
        }
    }
}

impl RemoteReverse {
    /// `job`'s shares sent to the usable replicas, or none to send to
    /// (the job is then run here).
    fn send(&mut self, job: &ReverseJob) -> Option<Sent> {
        let replicas = self.replicas.usable();
        if replicas.is_empty() || job.is_empty() {
            self.stats.add("local_calls", 1.0);
            return None;
        }
        let started = Instant::now();
        let until = match job.deadline {
            Some(d) => d.max(started) + self.grace,
            None => started + self.grace * job.settings.steps.max(1) as u32,
        };
        let n = replicas.len().min(job.rows);
        let settings = self.settings_toml(&job.settings);
        let mut pending = Vec::with_capacity(n);
        for (k, id) in replicas.iter().take(n).enumerate() {
            let rows = k * job.rows / n..(k + 1) * job.rows / n;
            self.seq += 1;
            let request = petrel_msgs::reverse_request_of(
                petrel_msgs::header(&self.drone, self.seq, 0.0),
                job,
                rows.clone(),
                &settings,
            );
            let bytes = petrel_msgs::encode(&request);
            self.stats.add("reverse_request_bytes", bytes.len() as f64);
            let sent = ask(
                &self.session,
                keys::reverse(id),
                bytes,
                until.saturating_duration_since(started),
            );
            pending.push((id.clone(), rows, sent));
        }
        let sent_at = Instant::now();
        self.stats.add("reverse_calls", 1.0);
        self.stats
            .add("reverse_send_ms", (sent_at - started).as_secs_f64() * 1e3);
        Some(Sent {
            pending,
            until,
            sent_at,
        })
    }

    /// The replies of the shares `sent` of `job`, a failed share run here
    /// (its noise drawn again from the job's draw if the job has none).
    fn collect(
        &mut self,
        job: &ReverseJob,
        sent: Sent,
        local: &mut dyn FnMut(&ReverseJob) -> Result<ShardOutcome, PlannerError>,
    ) -> Result<ShardOutcome, PlannerError> {
        let Sent {
            pending,
            until,
            sent_at,
        } = sent;
        let n = pending.len();
        // Every reply first (the shares run at once), then what failed:
        // the replica that failed is left out, and by then the others are
        // free, so the fallback's own projections (the planner's projector,
        // one batch a step) go to them or, with none left, are made here.
        let mut parts: Vec<Result<ShardOutcome, ReverseJob>> = Vec::with_capacity(n);
        for (id, rows, sent) in pending {
            let got = match &sent {
                Ok(replies) => self.receive(replies, until, job, rows.len()),
                Err(e) => Err(ShardError::NotSent(e.clone())),
            };
            match got {
                Ok(outcome) => {
                    self.stats.add("reverse_shares", 1.0);
                    parts.push(Ok(outcome));
                }
                Err(why) => {
                    tracing::warn!(
                        "projector {id}: {:#}; running its {} candidates here",
                        anyhow::Error::from(why),
                        rows.len()
                    );
                    self.stats.add("fallback_shares", 1.0);
                    self.replicas.suspend(id);
                    let mut share = job.share(rows.clone());
                    if let (true, Some(draw)) = (job.noise.is_empty(), &job.noise_draw) {
                        share.noise = draw.rows(&job.settings, job.len(), rows);
                    }
                    parts.push(Err(share));
                }
            }
        }
        self.stats.add("reverse_call_ms", sent_at.elapsed().as_secs_f64() * 1e3);
        let parts = parts
            .into_iter()
            .map(|p| p.or_else(|share| local(&share)))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(ShardOutcome::concat(parts))
    }
}

/// Where the remote reverse calls' time went, per call (`petrel run` prints
/// it); None when no call went to a replica.
pub fn reverse_breakdown(c: &std::collections::BTreeMap<String, f64>) -> Option<String> {
    let n = c.get("reverse_calls").copied().unwrap_or(0.0);
    if n < 1.0 {
        return None;
    }
    let per = |k: &str| c.get(k).copied().unwrap_or(0.0) / n;
    let (call, check, replica) = (
        per("reverse_call_ms"),
        per("reverse_check_ms"),
        per("reverse_replica_ms"),
    );
    Some(format!(
        "remote reverse process, per call ({n:.0} calls, {:.1} shares a call, {:.1} KB of requests): {:.2} ms to build and send the shares, {:.2} ms from then until the replies were taken (the replicas ran {replica:.2} ms, summed; {:.2} ms on the way or in the queues with one share), {check:.2} ms to decode and check them",
        per("reverse_shares") + per("fallback_shares"),
        per("reverse_request_bytes") / 1e3,
        per("reverse_send_ms"),
        call - check,
        (call - check - replica).max(0.0),
    ))
}

/// Where a remote projection batch's time went, per batch, from the
/// sampler's statistics counters (`petrel run` prints it, the roundtrip bench
/// of one kind of request); None when no batch went to a replica.
pub fn remote_breakdown(c: &std::collections::BTreeMap<String, f64>) -> Option<String> {
    let n = c.get("remote_batches").copied().unwrap_or(0.0);
    if n < 1.0 {
        return None;
    }
    let per = |k: &str| c.get(k).copied().unwrap_or(0.0) / n;
    let (batch, check, replica) = (per("remote_batch_ms"), per("remote_check_ms"), per("remote_replica_ms"));
    let shards = per("remote_shards");
    let rest = if (shards - 1.0).abs() < 1e-9 {
        format!(
            "the replica projected {replica:.2} ms of it, {:.2} ms went on the way, in the queues or waiting to be taken",
            (batch - check - replica).max(0.0)
        )
    } else {
        format!("{shards:.1} shards a batch, the replicas projected {replica:.2} ms (summed)")
    };
    // With several lanes the planner works on another lane while a batch
    // is on its way: of the batch's time, only this much held it up.
    let blocked = per("remote_blocked_ms");
    Some(format!(
        "remote projection, per batch ({n:.0} batches): {:.2} ms to build and send the requests, {:.2} ms from then until the replies were taken ({rest}; the planner blocked {:.2} ms of it, the rest it worked on another lane), {check:.2} ms to decode and check them",
        per("remote_send_ms"),
        batch - check,
        (blocked - check).max(0.0),
    ))
}

/// What the async side hands to the planning thread.
enum Input {
    State(State),
    Forecast(Stamp, ObstacleForecast),
    Goal(Vec<f64>),
}

/// A goal the sampler takes: inside the workspace (its dimension and
/// finiteness are the decoder's), or the reason it does not.
pub fn check_goal(mission: &MissionSpec, p: &[f64]) -> Result<(), String> {
    if (0..mission.dim).all(|a| p[a] >= mission.bounds_min[a] && p[a] <= mission.bounds_max[a]) {
        Ok(())
    } else {
        Err(format!(
            "refused goal {p:?}: outside the workspace [{:?}, {:?}]",
            mission.bounds_min, mission.bounds_max
        ))
    }
}

/// The planning thread: plans on every new state once the goal and the
/// state's forecast are there, and publishes the plan.
fn plan_loop(
    inputs: mpsc::Receiver<Input>,
    mut planner: Box<dyn Planner>,
    config: SamplerConfig,
    session: Session,
    stats: Stats,
    stop: Arc<AtomicBool>,
) {
    let d = config.drone.clone();
    let mission = &config.mission;
    let plan_key = keys::plan(&d);
    let mut goal: Option<Vec<f64>> = None;
    let mut forecast: Option<(Stamp, ObstacleForecast)> = None;
    let mut state: Option<(State, Instant)> = None;
    let mut last_planned = 0u64;
    let mut durations: Vec<f64> = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let mut batch = Vec::new();
        match inputs.recv_timeout(Duration::from_millis(20)) {
            Ok(i) => batch.push(i),
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        // Take everything queued before deciding, so a plan uses the newest inputs.
        batch.extend(inputs.try_iter());
        for input in batch {
            match input {
                Input::State(s) => {
                    if s.stamp.seq > last_planned || s.stamp.seq == 0 {
                        state = Some((s, Instant::now()));
                    }
                }
                Input::Forecast(st, f) => forecast = Some((st, f)),
                Input::Goal(g) => match check_goal(mission, &g) {
                    Ok(()) => {
                        tracing::info!("new goal {g:?}");
                        stats.set_state("planning", format!("goal {g:?}"));
                        // The edge keeps it for a sampler that starts later.
                        let active = pb::Goal {
                            header: Some(petrel_msgs::header(&d, 0, 0.0)),
                            position: g.clone(),
                        };
                        if let Err(e) = session.put(keys::goal_active(&d), petrel_msgs::encode(&active)).wait() {
                            tracing::warn!("could not publish the active goal: {e}");
                        }
                        goal = Some(g);
                    }
                    Err(why) => {
                        tracing::warn!("{why}");
                        stats.add("refused_goals", 1.0);
                        stats.set_state(if goal.is_some() { "planning" } else { "waiting" }, why);
                    }
                },
            }
        }
        let (Some(g), Some((s, arrived))) = (goal.as_ref(), state.as_ref()) else {
            continue;
        };
        if s.stamp.seq != 0 && s.stamp.seq <= last_planned {
            continue;
        }
        let Some((fst, f)) = forecast.as_ref() else {
            continue;
        };
        if fst.seq < s.stamp.seq && arrived.elapsed() < config.forecast_wait {
            continue;
        }
        // A forecast of an older step (its newer one lost or late) is moved
        // on to this state's time: the obstacles have moved since.
        let moved;
        let f = if fst.time_s < s.stamp.time_s {
            stats.add("forecasts_advanced", 1.0);
            moved = f.advanced(s.stamp.time_s - fst.time_s);
            &moved
        } else {
            f
        };
        let obs = Observation {
            time: s.stamp.time_s,
            position: &s.position,
            goal: g,
            forecast: f,
        };
        let started = Instant::now();
        match planner.plan(mission, &obs) {
            Ok(plan) => {
                let ms = started.elapsed().as_secs_f64() * 1e3;
                durations.push(ms);
                let m = pb::Plan {
                    header: Some(petrel_msgs::header(&d, s.stamp.seq, s.stamp.time_s)),
                    trajectory: Some((&plan.trajectory).into()),
                    safe: plan.safe,
                    planning_ms: ms,
                    planner: config.planner.clone(),
                    denoise_ms: plan.times.denoise,
                    guidance_ms: plan.times.guidance,
                    projection_ms: plan.times.projection,
                    selection_ms: plan.times.selection,
                    candidates: plan.candidates.iter().map(Into::into).collect(),
                };
                if let Err(e) = session.put(&plan_key, petrel_msgs::encode(&m)).wait() {
                    tracing::warn!("could not publish the plan: {e}");
                }
                stats.add("plans", 1.0);
                if !plan.safe {
                    stats.add("unsafe_plans", 1.0);
                }
                stats.set("last_plan_ms", ms);
                stats.set("mean_plan_ms", durations.iter().sum::<f64>() / durations.len() as f64);
                stats.set("last_seq", s.stamp.seq as f64);
                stats.set_state("planning", format!("goal {g:?}"));
                // What the next call needs done first, done while the
                // plan is on its way and the next state not come yet.
                planner.catch_up();
            }
            Err(e) => {
                tracing::warn!("planning failed for state {}: {e}", s.stamp.seq);
                stats.add("planning_errors", 1.0);
                stats.set_state("error", e.to_string());
            }
        }
        last_planned = s.stamp.seq;
        state = None;
    }
}

/// The sampler's statistics, readable from outside (tests, `petrel run`).
pub type SamplerStatsHandle = Stats;

/// Runs the sampler until `shutdown`.
pub async fn run(session: Session, config: SamplerConfig, shutdown: Shutdown) -> Result<()> {
    run_with(session, config, shutdown, Stats::default()).await
}

/// A goal from a Goal message's bytes: decoded, validated for this drone
/// and mission, inside the workspace; or the reason it is refused.
fn goal_from(bytes: &[u8], config: &SamplerConfig) -> Result<Vec<f64>, String> {
    let (_, g) = petrel_msgs::decode::<pb::Goal>(bytes)
        .and_then(|m| petrel_msgs::goal(&m, &config.drone, config.mission.dim))
        .map_err(|e| format!("refused goal: {e}"))?;
    check_goal(&config.mission, &g)?;
    Ok(g)
}

/// An operator's goal query (`petrel/<d>/goal/set`, a Goal as payload):
/// answered `accepted goal [..]`, or refused with the reason (not a Goal,
/// another drone, a NaN, the wrong dimension, outside the workspace); the
/// goal to plan to when accepted.
async fn answer_goal(q: &zenoh::query::Query, config: &SamplerConfig, stats: &Stats) -> Option<Input> {
    let bytes = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
    let checked = goal_from(&bytes, config);
    let key = q.key_expr().clone();
    let (reply, input) = match checked {
        Ok(g) => (q.reply(key, format!("accepted goal {g:?}")).await, Some(Input::Goal(g))),
        Err(why) => {
            tracing::warn!("{why}");
            stats.add("refused_goals", 1.0);
            (q.reply_err(why).await, None)
        }
    };
    if let Err(e) = reply {
        tracing::warn!("answering a goal query: {e}");
    }
    input
}

/// The goal the edge holds as active (`petrel/<d>/goal/active`), if it
/// answers with a valid one within a second.
async fn active_goal(session: &Session, config: &SamplerConfig) -> Option<Vec<f64>> {
    let key = keys::goal_active(&config.drone);
    let replies = session.get(&key).timeout(Duration::from_secs(1)).await.ok()?;
    while let Ok(r) = replies.recv_async().await {
        let Ok(s) = r.result() else { continue };
        if let Ok(g) = goal_from(&s.payload().to_bytes(), config) {
            return Some(g);
        }
    }
    None
}

/// A subscriber on `key` whose samples `decode` reads on zenoh's own
/// thread, each input it gives sent to the planning thread at once.
async fn forward_inputs(
    session: &Session,
    key: String,
    tx: mpsc::Sender<Input>,
    decode: impl Fn(&zenoh::sample::Sample) -> Option<Input> + Send + Sync + 'static,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    session
        .declare_subscriber(key.clone())
        .callback(move |s| {
            if let Some(i) = decode(&s) {
                // (Gone only when the sampler is stopping.)
                let _ = tx.send(i);
            }
        })
        .await
        .zctx(|| format!("subscribing to {key}"))
}

/// [`run`], keeping its statistics in `stats`.
pub async fn run_with(session: Session, config: SamplerConfig, shutdown: Shutdown, stats: Stats) -> Result<()> {
    stats.set_state("waiting", "no goal yet");
    let d = config.drone.clone();
    let dim = config.mission.dim;
    let mut planner = if config.remote_projection {
        let replicas = Replicas::watch(&session, &stats)?;
        let remote = RemoteProjector::with_replicas(
            &session,
            &d,
            replicas.clone(),
            config.projection_deadline,
            config.local_threads,
            stats.clone(),
        );
        let reverse = config.remote_reverse.then(|| {
            Box::new(RemoteReverse::new(
                &session,
                &d,
                replicas,
                config.projection_deadline,
                stats.clone(),
            )) as Box<dyn ReverseExecutor>
        });
        registry::build_distributed(&config.planner, &config.planner_config, Box::new(remote), reverse)?
    } else {
        registry::build(&config.planner, &config.planner_config)?
    };
    planner.reset(planner_seed(config.seed, config.trial));
    let subscribe = |key: String| {
        let s = session.clone();
        async move {
            s.declare_subscriber(key.clone())
                .await
                .zctx(|| format!("subscribing to {key}"))
        }
    };
    let (tx, rx) = mpsc::channel();
    // The state estimates and the forecasts, which every plan waits for,
    // go from zenoh's thread straight to the planning thread: no hop
    // through the async runtime on the way (each hop a wake-up).
    let _states = {
        let (stats, d) = (stats.clone(), d.clone());
        forward_inputs(&session, keys::state(&d), tx.clone(), move |s| {
            accept(s, &stats, "StateEstimate", |m: pb::StateEstimate| {
                petrel_msgs::state_estimate(&m, &d, dim)
            })
            .map(Input::State)
        })
        .await?
    };
    let _forecasts = {
        let (stats, d) = (stats.clone(), d.clone());
        forward_inputs(&session, keys::obstacles(&d), tx.clone(), move |s| {
            accept(s, &stats, "ObstacleForecast", |m: pb::ObstacleForecast| {
                petrel_msgs::forecast(&m, &d, dim)
            })
            .map(|(st, f)| Input::Forecast(st, f))
        })
        .await?
    };
    let goals = subscribe(keys::goal(&d)).await?;
    let goal_queries = session
        .declare_queryable(keys::goal_set(&d))
        .await
        .zctx(|| "declaring the goal queryable".into())?;
    // A sampler that starts mid-mission (restarted) takes the goal its
    // predecessor planned to from the edge, which keeps it.
    if let Some(g) = active_goal(&session, &config).await {
        tracing::info!("took the active goal {g:?} from the edge");
        let _ = tx.send(Input::Goal(g));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let thread = {
        let (session, stats, stop, config) = (session.clone(), stats.clone(), stop.clone(), config.clone());
        std::thread::Builder::new()
            .name("petrel-planning".into())
            .spawn(move || plan_loop(rx, planner, config, session, stats, stop))?
    };
    let _presence = announce(
        &session,
        "sampler",
        &config.id,
        &d,
        keys::status(&d, "sampler"),
        stats.clone(),
    )
    .await?;
    tracing::info!("sampler ready: {} for drone {d}", config.planner);
    loop {
        let input = tokio::select! {
            _ = shutdown.wait() => break,
            s = goals.recv_async() => {
                let Ok(s) = s else { break };
                accept(&s, &stats, "Goal", |m: pb::Goal| petrel_msgs::goal(&m, &d, dim)).map(|(_, g)| Input::Goal(g))
            }
            q = goal_queries.recv_async() => {
                let Ok(q) = q else { break };
                answer_goal(&q, &config, &stats).await
            }
        };
        if let Some(i) = input {
            if tx.send(i).is_err() {
                break;
            }
        }
    }
    stop.store(true, Ordering::Relaxed);
    drop(tx);
    tokio::task::spawn_blocking(move || thread.join())
        .await?
        .map_err(|_| anyhow!("the planning thread panicked"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replicas_reported_time_counts_only_when_it_could_be_one() {
        let reply = |ms: f64| pb::ProjectReply {
            compute_ms: ms,
            ..Default::default()
        };
        assert_eq!(replica_ms(&reply(0.61)), 0.61);
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(replica_ms(&reply(bad)), 0.0, "{bad}");
        }
    }
}
