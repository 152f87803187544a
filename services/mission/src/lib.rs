//! A whole mission in one process (`petrel run`, and the end-to-end tests):
//! a zenoh router session on loopback, then every service on its own client
//! session connected to it — relay, tracker, projection replicas, sampler,
//! edge — and the simulator flying the scenario to its end. The same
//! services run as separate processes with no code change.

use anyhow::{anyhow, Context, Result};
use petrel_core::edge::EdgeSettings;
use petrel_core::eval::TrialResult;
use petrel_core::peers::{fleet_lanes, PeerSettings};
use petrel_core::problem::MissionSpec;
use petrel_core::registry::PlannerConfig;
use petrel_core::relay::RelaySettings;
use petrel_core::scenario::Scenario;
use petrel_edge::frame::VehicleFrame;
use petrel_edge::vehicle::MavlinkConfig;
use petrel_edge::{EdgeClock, EdgeConfig};
use petrel_projector::ProjectorConfig;
pub mod faults;
use faults::{Fault, FaultEvent, FaultKind};
use petrel_recorder::scene::SceneConfig;
use petrel_recorder::{RecordConfig, RecordSummary, Recorder};
use petrel_relay::RelayConfig;
use petrel_sampler::{SamplerConfig, SamplerStatsHandle};
use petrel_service::{open, Mode, Shutdown, ShutdownTrigger, ZenohArgs};
use petrel_sim::{FleetConfig, FleetDrone, FleetResult, Pace, SimConfig};
use petrel_tracker::{TrackerConfig, TrackerKind};
use std::time::Duration;
use tokio::task::JoinHandle;
use zenoh::Session;

/// What to fly, and how the services are set up.
#[derive(Clone, Debug)]
pub struct MissionConfig {
    pub drone: String,
    pub scenario: Scenario,
    pub planner: String,
    pub planner_config: PlannerConfig,
    pub seed: u64,
    pub trial: u64,
    /// Projection replicas to start (0: the sampler projects locally).
    pub projectors: usize,
    /// The sampler reaches the replicas over direct links (the default),
    /// or only through the router ([`Services::direct_projection`]).
    pub direct_projection: bool,
    /// The replicas run each call's whole reverse process for their share
    /// of the candidates (the default), or one projection batch a denoising
    /// step ([`petrel_sampler::SamplerConfig::remote_reverse`]).
    pub remote_reverse: bool,
    pub tracker: TrackerKind,
    pub pace: Pace,
    pub edge: EdgeSettings,
    /// Connect to this router instead of starting one in the process.
    pub router: Option<String>,
    pub relay: RelaySettings,
    /// Lockstep: how long the simulator waits for the command answering a
    /// state before it steps with the latest one (a planner slower than this
    /// makes the mission differ from `petrel eval`, which waits for ever).
    pub step_timeout: std::time::Duration,
    /// Fly the vehicle stand-in over MAVLink (`petrel run --vehicle mavlink`)
    /// instead of the simulator's drone.
    pub vehicle: Option<VehicleMission>,
    /// Record the bus into this MCAP file (`petrel run --record`), with
    /// the scene drawn for the scenario's drone and margin.
    pub record: Option<std::path::PathBuf>,
    /// Faults injected while it flies (`petrel run --fault`, faults.rs).
    pub faults: Vec<Fault>,
    /// Each message a service takes in is dropped with this probability.
    pub loss: Option<f64>,
}

/// The vehicle of a mission flown over MAVLink: the stand-in
/// (`petrel-vehicle-sim`) on UDP loopback, the edge's frame and response.
#[derive(Clone, Debug)]
pub struct VehicleMission {
    pub frame: VehicleFrame,
    /// The stand-in's velocity response time constant (s).
    pub tau: f64,
    /// The stand-in's COM_OF_LOSS_T (s).
    pub offboard_loss: f64,
}

impl Default for VehicleMission {
    fn default() -> Self {
        VehicleMission {
            frame: VehicleFrame::default(),
            tau: 0.15,
            offboard_loss: 1.0,
        }
    }
}

impl MissionConfig {
    pub fn new(scenario: Scenario, planner: &str, seed: u64, trial: u64) -> Self {
        let edge = EdgeSettings::for_mission(&MissionSpec::from(&scenario));
        MissionConfig {
            drone: "d1".into(),
            scenario,
            planner: planner.into(),
            planner_config: PlannerConfig::default(),
            seed,
            trial,
            projectors: 1,
            direct_projection: true,
            remote_reverse: true,
            // The deployed tracker, as `petrel eval`'s default.
            tracker: TrackerKind::Associate,
            pace: Pace::Lockstep,
            edge,
            router: None,
            relay: exact_state_relay(),
            step_timeout: petrel_sim::DEFAULT_STEP_TIMEOUT,
            vehicle: None,
            record: None,
            faults: Vec::new(),
            loss: None,
        }
    }

    /// The recorder's settings for this mission: every key of its drone,
    /// the scene drawn with the scenario's drone radius and margin.
    pub fn record_config(&self) -> RecordConfig {
        RecordConfig {
            keys: format!("petrel/{}/**", self.drone),
            scene: Some(SceneConfig {
                robot_radius: self.scenario.robot.radius,
                safety_margin: self.scenario.safety.margin,
                ..SceneConfig::default()
            }),
        }
    }
}

/// The relay's settings for the simulator, whose raw state is exact: no
/// measurement noise in the filter, so the estimate is the state itself (as
/// `petrel eval` plans from it); the gate and the rate limit stay.
pub fn exact_state_relay() -> RelaySettings {
    let mut r = RelaySettings::default();
    r.filter.measurement_noise = 0.0;
    r
}

/// One running service.
pub struct Running {
    pub name: String,
    trigger: ShutdownTrigger,
    session: Session,
    task: JoinHandle<Result<()>>,
}

impl Running {
    /// Stops the service and closes its session (its liveliness token goes).
    pub async fn stop(self) -> Result<()> {
        self.trigger.trigger();
        let r = tokio::time::timeout(Duration::from_secs(10), self.task)
            .await
            .map_err(|_| anyhow!("{} did not stop within 10 s", self.name))?;
        let _ = self.session.close().await;
        r.map_err(|e| anyhow!("{} panicked: {e}", self.name))?
            .with_context(|| format!("{} failed", self.name))
    }

    /// Kills the service the hard way: the task is aborted and the session
    /// closed, with no clean undeclaration.
    pub async fn kill(self) {
        self.task.abort();
        let _ = self.session.close().await;
    }
}

/// The services of a mission, on one router.
pub struct Services {
    pub endpoint: String,
    router: Option<Session>,
    pub running: Vec<Running>,
    /// Every drone's sampler statistics, by drone (a fleet has several).
    pub samplers: Vec<(String, SamplerStatsHandle)>,
    /// The edge's vehicle link, when the mission flies one.
    pub mavlink: Option<MavlinkConfig>,
    /// Whether the samplers reach the projection replicas over direct
    /// links (on by default; see [`Services::start_projector_with`]).
    pub direct_projection: bool,
    /// The loopback endpoint each running replica listens on, by service name.
    replica_endpoints: Vec<(String, String)>,
}

/// A router session listening on `endpoint`.
async fn open_router(endpoint: &str) -> Result<Session> {
    open(&ZenohArgs {
        mode: Some(Mode::Router),
        listen: vec![endpoint.to_string()],
        ..ZenohArgs::default()
    })
    .await
}

/// A free loopback TCP port (bound and released; the router takes it next).
fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("while looking for a free port")?;
    Ok(l.local_addr()?.port())
}

impl Services {
    /// A router on loopback, or the one at `endpoint`.
    pub async fn new(endpoint: Option<String>) -> Result<Services> {
        let (endpoint, router) = match endpoint {
            Some(e) => (e, None),
            None => {
                let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
                let router = open_router(&endpoint)
                    .await
                    .context("while starting the in-process router")?;
                (endpoint, Some(router))
            }
        };
        Ok(Services {
            endpoint,
            router,
            running: Vec::new(),
            samplers: Vec::new(),
            mavlink: None,
            direct_projection: true,
            replica_endpoints: Vec::new(),
        })
    }

    /// Closes the in-process router (a `restart-router` fault); the
    /// services' sessions stay open and try to reconnect.
    pub async fn stop_router(&mut self) {
        if let Some(r) = self.router.take() {
            let _ = r.close().await;
        }
    }

    /// Opens the in-process router again on the same endpoint.
    pub async fn start_router(&mut self) -> Result<()> {
        let router = open_router(&self.endpoint)
            .await
            .context("while restarting the in-process router")?;
        self.router = Some(router);
        Ok(())
    }

    /// The statistics of the sampler started last (a single drone's).
    pub fn sampler_stats(&self) -> Option<SamplerStatsHandle> {
        self.samplers.last().map(|(_, h)| h.clone())
    }

    /// A new client session on the router.
    pub async fn session(&self) -> Result<Session> {
        open(&ZenohArgs::client_of(&self.endpoint)).await
    }

    /// Starts `f` on its own session.
    pub async fn spawn<F, Fut>(&mut self, name: &str, f: F) -> Result<()>
    where
        F: FnOnce(Session, Shutdown) -> Fut,
        Fut: std::future::Future<Output = Result<()>> + Send + 'static,
    {
        let session = self.session().await?;
        self.spawn_on(name, session, f);
        Ok(())
    }

    /// Starts `f` on `session`.
    fn spawn_on<F, Fut>(&mut self, name: &str, session: Session, f: F)
    where
        F: FnOnce(Session, Shutdown) -> Fut,
        Fut: std::future::Future<Output = Result<()>> + Send + 'static,
    {
        let (trigger, shutdown) = Shutdown::new();
        let task = tokio::spawn(f(session.clone(), shutdown));
        self.running.push(Running {
            name: name.to_string(),
            trigger,
            session,
            task,
        });
    }

    /// A peer session on the router that listens on a free loopback port,
    /// connected to `others` too; with its endpoint.
    async fn peer_session(&self, others: &[String]) -> Result<(Session, String)> {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
        let mut connect = vec![self.endpoint.clone()];
        connect.extend(others.iter().cloned());
        let session = open(&ZenohArgs {
            mode: Some(Mode::Peer),
            connect,
            listen: vec![endpoint.clone()],
            ..ZenohArgs::default()
        })
        .await
        .context("while opening a peer session")?;
        Ok((session, endpoint))
    }

    /// Takes a running service out (to stop or kill it).
    pub fn take(&mut self, name: &str) -> Option<Running> {
        self.replica_endpoints.retain(|(n, _)| n != name);
        let i = self.running.iter().position(|r| r.name == name)?;
        Some(self.running.remove(i))
    }

    /// Starts projection replica `id` with `threads` projection threads.
    /// With [`Services::direct_projection`] the replica is a peer of the
    /// router listening on a loopback port of its own, and the samplers
    /// started after it connect to that port: their queries, one each
    /// denoising step, go straight to it instead of through the router
    /// (two loopback hops instead of four; measured 0.21-0.26 ms on the way
    /// against 0.33-0.50 through the router). Everything else, the replica's
    /// liveliness included, is still seen through the router.
    pub async fn start_projector_with(&mut self, id: &str, threads: usize) -> Result<()> {
        let config = ProjectorConfig {
            id: id.to_string(),
            threads: threads.max(1),
            model_dir: None,
        };
        let name = format!("projector-{id}");
        let session = if self.direct_projection {
            let (session, endpoint) = self.peer_session(&[]).await?;
            self.replica_endpoints.push((name.clone(), endpoint));
            session
        } else {
            self.session().await?
        };
        self.spawn_on(&name, session, |s, stop| petrel_projector::run(s, config, stop));
        Ok(())
    }

    /// Starts projection replica `id` with one thread.
    pub async fn start_projector(&mut self, id: &str) -> Result<()> {
        self.start_projector_with(id, 1).await
    }

    /// Starts every service but the simulator for `m`.
    pub async fn start_all(&mut self, m: &MissionConfig) -> Result<()> {
        self.start_projectors(m).await?;
        self.start_drone(m, None).await
    }

    /// Starts `m.projectors` replicas sharing this machine's cores.
    pub async fn start_projectors(&mut self, m: &MissionConfig) -> Result<()> {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        for i in 0..m.projectors {
            self.start_projector_with(&i.to_string(), cores / m.projectors).await?;
        }
        Ok(())
    }

    /// Starts the services of `m`'s drone: relay, tracker, edge and sampler.
    /// Alone they are named by their service with id 0; in a fleet
    /// (`peers`: the other drones, forecast from their estimates) they are
    /// `<service>/<drone>` with the drone as their id.
    pub async fn start_drone(&mut self, m: &MissionConfig, peers: Option<PeerSettings>) -> Result<()> {
        let (d, sc) = (m.drone.clone(), &m.scenario);
        let fleet = peers.is_some();
        let id = if fleet { d.clone() } else { "0".to_string() };
        let name = |service: &str| {
            if fleet {
                format!("{service}/{d}")
            } else {
                service.to_string()
            }
        };
        let relay = RelayConfig {
            drone: d.clone(),
            dim: sc.dim,
            id: id.clone(),
            settings: m.relay.clone(),
        };
        self.spawn(&name("relay"), |s, stop| petrel_relay::run(s, relay, stop))
            .await?;
        let mut tracker = TrackerConfig::new(&d, sc.dim, sc.dt, sc.sensing.position_noise);
        tracker.kind = m.tracker;
        tracker.id = id.clone();
        tracker.peers = peers;
        self.spawn(&name("tracker"), |s, stop| petrel_tracker::run(s, tracker, stop))
            .await?;
        let edge = EdgeConfig {
            drone: d.clone(),
            dim: sc.dim,
            id: id.clone(),
            rate_hz: 20.0,
            settings: m.edge.clone(),
            // Lockstep: plans age in simulated time, as in `petrel eval`.
            clock: match (m.pace, &m.vehicle) {
                (_, Some(_)) | (Pace::Realtime, _) => EdgeClock::Wall,
                (Pace::Lockstep, None) => EdgeClock::Mission,
            },
            vehicle: self.mavlink.clone(),
        };
        self.spawn(&name("edge"), |s, stop| petrel_edge::run(s, edge, stop))
            .await?;
        self.start_sampler_named(m, &name("sampler"), &id).await
    }

    /// A sampler's session: with remote projection and direct links, a peer
    /// of the router connected to every running replica's own port
    /// ([`Services::start_projector_with`]); else a client of the router.
    pub async fn sampler_session(&self, remote_projection: bool) -> Result<Session> {
        let replicas: Vec<String> = self.replica_endpoints.iter().map(|(_, e)| e.clone()).collect();
        if remote_projection && self.direct_projection && !replicas.is_empty() {
            Ok(self.peer_session(&replicas).await?.0)
        } else {
            self.session().await
        }
    }

    /// Starts the sampler for `m` (again, after a `restart-sampler` fault):
    /// it finds the projectors by their liveliness and waits for a goal.
    pub async fn start_sampler(&mut self, m: &MissionConfig) -> Result<()> {
        self.start_sampler_named(m, "sampler", "0").await
    }

    async fn start_sampler_named(&mut self, m: &MissionConfig, name: &str, id: &str) -> Result<()> {
        let (d, sc) = (m.drone.clone(), &m.scenario);
        let mut sampler = SamplerConfig::new(&d, MissionSpec::from(sc), &m.planner);
        sampler.id = id.to_string();
        sampler.planner_config = m.planner_config.clone();
        sampler.seed = m.seed;
        sampler.trial = m.trial;
        sampler.remote_projection = m.projectors > 0;
        sampler.remote_reverse = m.remote_reverse;
        let handle = SamplerStatsHandle::default();
        self.samplers.retain(|(n, _)| n != &d);
        self.samplers.push((d, handle.clone()));
        let session = self.sampler_session(sampler.remote_projection).await?;
        self.spawn_on(name, session, |s, stop| {
            petrel_sampler::run_with(s, sampler, stop, handle)
        });
        Ok(())
    }

    /// Stops every service (the router stays), the last started first.
    pub async fn stop_all(&mut self) -> Result<()> {
        let mut first_error = None;
        for r in self.running.drain(..).rev() {
            if let Err(e) = r.stop().await {
                tracing::warn!("{e:#}");
                first_error.get_or_insert(e);
            }
        }
        first_error.map_or(Ok(()), Err)
    }

    /// Stops every service and the router.
    pub async fn shutdown(mut self) -> Result<()> {
        let stopped = self.stop_all().await;
        if let Some(router) = self.router.take() {
            let _ = router.close().await;
        }
        stopped
    }
}

/// The simulator's configuration for `m`.
pub fn sim_config(m: &MissionConfig) -> SimConfig {
    let mut sim = SimConfig::new(&m.drone, m.scenario.clone(), m.seed, m.trial);
    sim.pace = m.pace;
    sim.step_timeout = m.step_timeout;
    if m.projectors > 0 {
        sim.wait_for.push("projector".into());
    }
    sim
}

/// A free loopback UDP port (bound and released; a stand-in's edge takes it next).
pub fn free_udp_port() -> Result<u16> {
    let s = std::net::UdpSocket::bind("127.0.0.1:0").context("while looking for a free UDP port")?;
    Ok(s.local_addr()?.port())
}

/// The vehicle stand-in of mission `m` running in this process, sending to
/// the edge at `edge_port`, at the trial's start.
pub struct StandIn {
    pub status: tokio::sync::watch::Receiver<petrel_vehicle::VehicleStatus>,
    trigger: ShutdownTrigger,
    task: JoinHandle<Result<()>>,
}

impl StandIn {
    pub fn start(m: &MissionConfig, v: &VehicleMission, edge_port: u16) -> StandIn {
        let (world, _) = m.scenario.draw_trial(m.seed, m.trial);
        let config = petrel_vehicle::VehicleConfig {
            connect: std::net::SocketAddr::from(([127, 0, 0, 1], edge_port)),
            start_ned: v.frame.point_to_ned(&world.start),
            tau: v.tau,
            offboard_loss: v.offboard_loss,
            ..petrel_vehicle::VehicleConfig::default()
        };
        let (tx, status) = petrel_vehicle::status_channel(config.start_ned);
        let (trigger, shutdown) = Shutdown::new();
        let task = tokio::spawn(petrel_vehicle::run(config, shutdown, tx));
        StandIn { status, trigger, task }
    }

    pub async fn stop(self) -> Result<()> {
        self.trigger.trigger();
        self.task
            .await
            .map_err(|e| anyhow!("the vehicle stand-in panicked: {e}"))?
    }

    /// Kills it: no more heartbeats or positions, at once.
    pub fn kill(self) {
        self.task.abort();
    }
}

/// The edge's MAVLink link to a stand-in on loopback port `port`.
pub fn mavlink_for(m: &MissionConfig, v: &VehicleMission, port: u16) -> MavlinkConfig {
    let mut c = MavlinkConfig::new(&format!("udpin:127.0.0.1:{port}"));
    c.arm = true;
    c.frame = v.frame.clone();
    c.state_hz = 1.0 / m.scenario.dt;
    c
}

/// Flies mission `m` with every service in this process.
pub async fn fly(m: &MissionConfig) -> Result<TrialResult> {
    Ok(fly_recorded(m).await?.result)
}

/// What a flown mission gives: the simulator's judgement, the recording's
/// summary (when one was asked for) and what happened with the faults.
pub struct Flight {
    pub result: TrialResult,
    pub recording: Option<RecordSummary>,
    pub fault_events: Vec<FaultEvent>,
    /// The sampler's statistics at the end of the mission (plans, remote
    /// batches and where their time went, ...).
    pub sampler: std::collections::BTreeMap<String, f64>,
}

/// [`fly`], and what the recording holds when `m.record` asks for one: the
/// recorder subscribes before the first service starts and stops after the
/// last one did, so it has every message of the mission.
pub async fn fly_recorded(m: &MissionConfig) -> Result<Flight> {
    let mut services = Services::new(m.router.clone()).await?;
    services.direct_projection = m.direct_projection;
    let (recorder, recorder_session) = match &m.record {
        Some(path) => {
            let session = services.session().await?;
            let r = Recorder::start(&session, path, m.record_config()).await?;
            (Some(r), Some(session))
        }
        None => (None, None),
    };
    let stand_in = match &m.vehicle {
        Some(v) => {
            let port = free_udp_port()?;
            services.mavlink = Some(mavlink_for(m, v, port));
            Some(StandIn::start(m, v, port))
        }
        None => None,
    };
    services.start_all(m).await?;
    let session = services.session().await?;
    let (_trigger, shutdown) = Shutdown::new();
    let sim = {
        let (session, config) = (session.clone(), sim_config(m));
        match stand_in {
            Some(_) => tokio::spawn(petrel_sim::run_vehicle(session, config, shutdown)),
            None => tokio::spawn(petrel_sim::run(session, config, shutdown)),
        }
    };
    let (result, fault_events) = if m.faults.is_empty() && m.loss.is_none() {
        (sim.await, Vec::new())
    } else {
        drive_faults(&mut services, m, &session, sim).await
    };
    let result = result
        .map_err(|e| anyhow!("the simulator panicked: {e}"))
        .and_then(|r| r);
    let _ = session.close().await;
    let sampler = services.sampler_stats().map(|h| h.counters()).unwrap_or_default();
    let mut stopped = services.stop_all().await;
    let recording = match recorder {
        Some(r) => {
            // What the last services sent is still on its way.
            tokio::time::sleep(Duration::from_millis(200)).await;
            let summary = r.finish().await;
            if let Some(s) = recorder_session {
                let _ = s.close().await;
            }
            Some(summary?)
        }
        None => None,
    };
    stopped = stopped.and(services.shutdown().await);
    if let Some(v) = stand_in {
        let s = v.status.borrow().clone();
        tracing::info!(
            "vehicle stand-in: {} setpoints flown, {} refused, {} failsafes",
            s.setpoints_accepted,
            s.setpoints_refused,
            s.failsafes
        );
        v.stop().await?;
    }
    let result = result?;
    stopped?;
    Ok(Flight {
        result,
        recording,
        fault_events,
        sampler,
    })
}

/// Applies `m`'s faults at their times while the simulator flies, and
/// notes what the system did (the edge's brakes, plans resuming); returns
/// the simulator's result and the events.
async fn drive_faults(
    services: &mut Services,
    m: &MissionConfig,
    session: &Session,
    mut sim: JoinHandle<Result<TrialResult>>,
) -> (
    std::result::Result<Result<TrialResult>, tokio::task::JoinError>,
    Vec<FaultEvent>,
) {
    let mut events = Vec::new();
    let note = |events: &mut Vec<FaultEvent>, t: f64, what: String| {
        tracing::info!("fault report t = {t:.2} s: {what}");
        events.push(FaultEvent { t, what });
    };
    if let Some(p) = m.loss {
        petrel_service::faults::set_loss(p, m.seed.wrapping_mul(1_000_003).wrapping_add(m.trial));
        // The commands go from the edge to the vehicle on the drone (MAVLink
        // on a serial line when deployed); only the embedded simulator takes
        // them from the bus. The loss is the bus's, not that link's.
        petrel_service::faults::exempt_from_loss(&petrel_msgs::keys::cmd(&m.drone));
        note(
            &mut events,
            0.0,
            format!("loss: each message in dropped with probability {p}"),
        );
    }
    // (time, fault index, starts): every start, and every end of a lasting fault.
    let mut actions: Vec<(f64, usize, bool)> = Vec::new();
    for (i, f) in m.faults.iter().enumerate() {
        actions.push((f.at, i, true));
        if let Some(d) = f.duration {
            actions.push((f.at + d, i, false));
        }
    }
    actions.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut next = 0;
    let (raw, cmds) = match (
        session.declare_subscriber(petrel_msgs::keys::state_raw(&m.drone)).await,
        session.declare_subscriber(petrel_msgs::keys::cmd(&m.drone)).await,
    ) {
        (Ok(r), Ok(c)) => (r, c),
        _ => return (sim.await, events),
    };
    let mut t0: Option<std::time::Instant> = None;
    let mut brakes = faults::BrakeWatch::default();
    // After a fault: the plan count then, to note when plans resume.
    let mut awaiting_plans: Option<(f64, f64)> = None;
    let plans = |s: &Services| s.sampler_stats().map_or(0.0, |h| h.get("plans"));
    let result = loop {
        tokio::select! {
            r = &mut sim => break r,
            _ = tokio::time::sleep(Duration::from_millis(20)) => {}
        }
        if t0.is_none() && raw.try_recv().ok().flatten().is_some() {
            t0 = Some(std::time::Instant::now());
        }
        let Some(start) = t0 else { continue };
        let t = start.elapsed().as_secs_f64();
        while let Ok(Some(c)) = cmds.try_recv() {
            if let Some(e) = brakes.command(&c.payload().to_bytes(), t) {
                note(&mut events, e.t, e.what);
            }
        }
        if let Some((since, count)) = awaiting_plans {
            if plans(services) > count {
                note(&mut events, t, format!("plans resumed, {:.2} s after", t - since));
                awaiting_plans = None;
            }
        }
        while next < actions.len() && actions[next].0 <= t {
            let (_, i, starts) = actions[next];
            next += 1;
            let f = m.faults[i];
            let what = match (f.kind, starts) {
                (FaultKind::KillProjector, _) => match services.take("projector-0") {
                    Some(r) => {
                        r.kill().await;
                        "projection replica 0 killed".to_string()
                    }
                    None => "no projection replica 0 to kill".to_string(),
                },
                (FaultKind::KillSampler | FaultKind::RestartSampler, _) => {
                    let killed = match services.take("sampler") {
                        Some(r) => {
                            r.kill().await;
                            "sampler killed"
                        }
                        None => "no sampler to kill",
                    };
                    if f.kind == FaultKind::RestartSampler {
                        match services.start_sampler(m).await {
                            Ok(()) => format!("{killed}; a new sampler started"),
                            Err(e) => format!("{killed}; the new sampler did not start: {e:#}"),
                        }
                    } else {
                        killed.to_string()
                    }
                }
                (FaultKind::RestartRouter, true) => {
                    services.stop_router().await;
                    "router down".to_string()
                }
                (FaultKind::RestartRouter, false) => match services.start_router().await {
                    Ok(()) => "router up again".to_string(),
                    Err(e) => format!("the router did not come back: {e:#}"),
                },
                (kind, starts) => {
                    let key = faults::blocked_key(kind, &m.drone).unwrap_or_default();
                    if starts {
                        petrel_service::faults::block(&key);
                        format!("{key}: no longer received")
                    } else {
                        petrel_service::faults::unblock(&key);
                        format!("{key}: received again")
                    }
                }
            };
            note(&mut events, t, format!("{f}: {what}"));
            let ends = f.duration.is_none() || !starts;
            if ends && f.kind != FaultKind::KillSampler {
                awaiting_plans = Some((t, plans(services)));
            }
        }
    };
    let dropped = petrel_service::faults::dropped();
    if dropped > 0 {
        let t = t0.map_or(0.0, |s| s.elapsed().as_secs_f64());
        note(
            &mut events,
            t,
            format!("{dropped} messages dropped at the services' intake"),
        );
    }
    petrel_service::faults::clear();
    (result, events)
}

/// A fleet on one scenario's trial (`petrel run --drones N`): `drones`
/// drones `d1`…`dN` on the lanes of [`fleet_lanes`], each with its own relay,
/// tracker (the other drones forecast from their estimates), edge and
/// sampler, all sharing `mission.projectors` replicas on one bus.
#[derive(Clone, Debug)]
pub struct FleetMission {
    pub mission: MissionConfig,
    pub drones: usize,
    /// Between neighbouring lanes (m).
    pub spacing: f64,
}

/// How a fleet flew, and how much its samplers planned.
pub struct FleetFlight {
    pub result: FleetResult,
    /// Per drone: the plans its sampler published.
    pub plans: Vec<f64>,
}

/// Flies a fleet with every service in this process.
pub async fn fly_fleet(f: &FleetMission) -> Result<FleetFlight> {
    let m = &f.mission;
    if m.vehicle.is_some() || !m.faults.is_empty() || m.loss.is_some() || m.record.is_some() {
        anyhow::bail!(
            "a fleet flies the simulator's drones, with no --vehicle, --fault or --record (fly one drone for those)"
        );
    }
    let (world, _) = m.scenario.draw_trial(m.seed, m.trial);
    let lanes = fleet_lanes(&m.scenario, &world, f.drones, f.spacing)?;
    let drones: Vec<FleetDrone> = lanes
        .into_iter()
        .enumerate()
        .map(|(i, (start, goal))| FleetDrone {
            drone: format!("d{}", i + 1),
            start,
            goal,
        })
        .collect();
    let mut services = Services::new(m.router.clone()).await?;
    services.direct_projection = m.direct_projection;
    let peers = PeerSettings {
        radius: m.scenario.robot.radius,
        ..PeerSettings::default()
    };
    let started = async {
        services.start_projectors(m).await?;
        for d in &drones {
            let mut one = m.clone();
            one.drone = d.drone.clone();
            services.start_drone(&one, Some(peers.clone())).await?;
        }
        anyhow::Ok(())
    }
    .await;
    if let Err(e) = started {
        let _ = services.shutdown().await;
        return Err(e);
    }
    let mut wait_for: Vec<String> = drones
        .iter()
        .flat_map(|d| ["relay", "tracker", "sampler", "edge"].map(|s| format!("{s}/{}", d.drone)))
        .collect();
    if m.projectors > 0 {
        wait_for.push("projector".into());
    }
    let config = FleetConfig {
        scenario: m.scenario.clone(),
        seed: m.seed,
        trial: m.trial,
        pace: m.pace,
        step_timeout: m.step_timeout,
        wait_for,
        wait_timeout: Duration::from_secs(60),
        drones: drones.clone(),
    };
    let session = match services.session().await {
        Ok(s) => s,
        Err(e) => {
            let _ = services.shutdown().await;
            return Err(e);
        }
    };
    let (_trigger, shutdown) = Shutdown::new();
    // On its own task, so that a panic in it still stops the services.
    let result = tokio::spawn(petrel_sim::run_fleet(session.clone(), config, shutdown))
        .await
        .map_err(|e| anyhow!("the fleet's simulator panicked: {e}"))
        .and_then(|r| r);
    let plans = drones
        .iter()
        .map(|d| {
            services
                .samplers
                .iter()
                .find(|(n, _)| n == &d.drone)
                .map_or(0.0, |(_, h)| h.get("plans"))
        })
        .collect();
    let _ = session.close().await;
    let stopped = services.shutdown().await;
    let result = result?;
    stopped?;
    Ok(FleetFlight { result, plans })
}
