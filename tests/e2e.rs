//! End-to-end over real zenoh sessions on loopback: every service on its own
//! session through an in-process router. Every await is under a timeout.

use petrel_core::eval::{run_trial, TrialOptions};
use petrel_core::registry;
use petrel_mission::{fly_recorded, sim_config, MissionConfig, Services};
use petrel_msgs::{keys, pb};
use petrel_service::Shutdown;
use petrel_sim::{self as sim, Pace};
use petrel_system_tests::{scenario, within};
use std::time::Duration;
use zenoh::Session;

fn first_difference(a: &[Vec<f64>], b: &[Vec<f64>], tol: f64) -> Option<usize> {
    (0..a.len().max(b.len())).find(|&k| match (a.get(k), b.get(k)) {
        (Some(x), Some(y)) => x.iter().zip(y).any(|(p, q)| (p - q).abs() > tol),
        _ => true,
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_mission_through_the_services_flies_as_petrel_eval_does() {
    // The anytime deadline is wall time: off on both sides, so that a loaded
    // machine cannot make one side stop early and not the other.
    // `dsafempc`: each call's candidates sent whole to the replica, every
    // denoising step run there (the default). `dsafempc-lanes`, one
    // projection batch a step sent to the replica, the candidates in two
    // lanes, each lane's batch in flight while the sampler denoises the
    // other; it flies as `dsafempc` itself does. `petrel`: the global
    // guide's cost-to-go built again on the replica from its inputs.
    let config: registry::PlannerConfig = toml::from_str(
        "[mpc-only.anytime]\ndeadline_fraction = inf\n[dsafempc.anytime]\ndeadline_fraction = inf\n\
         [petrel.anytime]\ndeadline_fraction = inf\n\
         [dsafempc-lanes]\nbase = \"dsafempc\"\nlanes = 2\n[dsafempc-lanes.anytime]\ndeadline_fraction = inf",
    )
    .unwrap();
    let mut one_lane = None;
    for planner_name in ["mpc-only", "dsafempc", "petrel", "dsafempc-lanes"] {
        let sc = scenario("dynamic-1");
        let mut p = registry::build(planner_name, &config).unwrap();
        let local = run_trial(&sc, p.as_mut(), 0, 0, &TrialOptions::default()).unwrap();
        let mut m = MissionConfig::new(sc.clone(), planner_name, 0, 0);
        m.planner_config = config.clone();
        m.remote_reverse = planner_name != "dsafempc-lanes";
        let flight = within(120, "the mission", fly_recorded(&m))
            .await
            .expect("the mission flies");
        let bus = flight.result;
        let count = |k: &str| flight.sampler.get(k).copied().unwrap_or(0.0);
        match planner_name {
            "dsafempc" | "petrel" => {
                // Every call's reverse process ran on the replica, none
                // here, and no batch went one step at a time.
                assert!(
                    count("reverse_shares") >= bus.summary.steps as f64,
                    "{:?}",
                    flight.sampler
                );
                assert_eq!(count("fallback_shares"), 0.0, "{:?}", flight.sampler);
                assert_eq!(count("remote_batches"), 0.0, "{:?}", flight.sampler);
                assert_eq!(count("remote_unverified"), 0.0, "{:?}", flight.sampler);
            }
            "dsafempc-lanes" => {
                // The batches went to the replica, none fell back to the sampler.
                assert!(count("remote_shards") > 0.0, "{:?}", flight.sampler);
                assert_eq!(count("reverse_calls"), 0.0, "{:?}", flight.sampler);
                assert_eq!(count("fallback_shards"), 0.0, "{:?}", flight.sampler);
            }
            _ => {}
        }
        let k = first_difference(&local.log.commands, &bus.log.commands, 1e-6);
        if let Some(k) = k {
            panic!(
                "{planner_name}: commands differ first at step {k}: eval {:?}, services {:?}",
                local.log.commands.get(k),
                bus.log.commands.get(k)
            );
        }
        assert_eq!(local.summary.steps, bus.summary.steps);
        assert_eq!(local.summary.goal_reached, bus.summary.goal_reached);
        assert!(bus.summary.goal_reached && !bus.summary.collision);
        match planner_name {
            "dsafempc" => one_lane = Some(local.log.commands),
            "dsafempc-lanes" => {
                let one = one_lane.as_ref().expect("dsafempc flew first");
                assert_eq!(
                    first_difference(one, &bus.log.commands, 1e-6),
                    None,
                    "two lanes through the services fly otherwise than one"
                );
            }
            _ => {}
        }
    }
}

/// The status of `service` of drone d1, over the bus.
async fn status(session: &Session, service: &str) -> pb::Status {
    let all = within(
        10,
        "a status query",
        petrel_ctl::statuses(session, "d1", Duration::from_secs(2)),
    )
    .await
    .unwrap();
    let names: Vec<String> = all.iter().map(|s| s.service.clone()).collect();
    all.into_iter()
        .find(|s| s.service == service)
        .unwrap_or_else(|| panic!("no status from {service} (answers from {names:?})"))
}

fn stat(s: &pb::Status, key: &str) -> f64 {
    s.stats.get(key).copied().unwrap_or(0.0)
}

/// Waits (polling its status, at most 10 s) until `service` counts `key` at least `n` times.
async fn counted(session: &Session, service: &str, key: &str, n: f64) {
    within(10, &format!("{service} counting {key} >= {n}"), async {
        loop {
            let s = status(session, service).await;
            if stat(&s, key) >= n {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
}

/// Waits until the sampler has made `n` plans.
async fn plans_made(services: &Services, n: f64) {
    let stats = services.sampler_stats().unwrap();
    within(60, "the first plans", async {
        while stats.get("plans") < n {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_projection_replica_killed_mid_mission_does_not_stop_it() {
    let mut m = MissionConfig::new(scenario("dynamic-2"), "dsafempc", 1, 0);
    m.projectors = 2;
    let mut services = within(30, "starting", Services::new(None)).await.unwrap();
    within(30, "starting the services", services.start_all(&m))
        .await
        .unwrap();
    let session = services.session().await.unwrap();
    let (_t, shutdown) = Shutdown::new();
    let flight = tokio::spawn(sim::run(session.clone(), sim_config(&m), shutdown));
    plans_made(&services, 10.0).await;
    let stats = services.sampler_stats().unwrap();
    let remote_before = stats.get("reverse_shares");
    assert!(remote_before > 0.0, "the replicas took no share before the kill");
    // Where the remote calls' time went: the replicas say how long they
    // ran, within the sampler's wait for them (two shares a call, at once).
    let (calls, waited, ran) = (
        stats.get("reverse_calls"),
        stats.get("reverse_call_ms"),
        stats.get("reverse_replica_ms"),
    );
    assert!(calls > 0.0 && ran > 0.0, "{:?}", stats.counters());
    assert!(waited > ran / 4.0, "{:?}", stats.counters());
    services.take("projector-0").unwrap().kill().await;
    let r = within(180, "the rest of the mission", flight)
        .await
        .unwrap()
        .expect("the mission completes");
    assert!(r.summary.goal_reached && !r.summary.collision, "{:?}", r.summary);
    assert!(
        stats.get("reverse_shares") > remote_before,
        "the surviving replica took no share after the kill"
    );
    // The survivor is the only projector alive.
    let live = petrel_service::alive(&session, Duration::from_secs(2)).await.unwrap();
    let projectors: Vec<_> = live.iter().filter(|(s, _)| s == "projector").collect();
    assert_eq!(projectors.len(), 1, "{live:?}");
    within(30, "stopping", services.shutdown()).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_sampler_that_stops_publishing_makes_the_edge_brake_within_the_limit() {
    let mut sc = scenario("dynamic-1");
    sc.max_steps = 45;
    let mut m = MissionConfig::new(sc, "mpc-only", 0, 0);
    m.pace = Pace::Realtime;
    m.projectors = 0;
    let limit = m.edge.stale_after;
    let mut services = within(30, "starting", Services::new(None)).await.unwrap();
    within(30, "starting the services", services.start_all(&m))
        .await
        .unwrap();
    let session = services.session().await.unwrap();
    let plans = session.declare_subscriber(keys::plan("d1")).await.unwrap();
    let cmds = session.declare_subscriber(keys::cmd("d1")).await.unwrap();
    let (_t, shutdown) = Shutdown::new();
    let flight = tokio::spawn(sim::run(session.clone(), sim_config(&m), shutdown));
    plans_made(&services, 15.0).await;
    within(10, "stopping the sampler", services.take("sampler").unwrap().stop())
        .await
        .unwrap();
    // The last plan's stamp, then the first braking command after it.
    let mut last_plan_us = 0;
    while let Ok(Some(s)) = plans.try_recv() {
        let p: pb::Plan = petrel_msgs::decode(&s.payload().to_bytes()).unwrap();
        last_plan_us = p.header.unwrap().stamp_us;
    }
    assert!(last_plan_us > 0);
    let brake_us = within(5, "a braking command", async {
        loop {
            let s = cmds.recv_async().await.unwrap();
            let c: pb::VelocityCommand = petrel_msgs::decode(&s.payload().to_bytes()).unwrap();
            let h = c.header.unwrap();
            if c.hover && c.reason == "stale" && h.stamp_us > last_plan_us {
                return h.stamp_us;
            }
        }
    })
    .await;
    let waited = (brake_us - last_plan_us) as f64 * 1e-6;
    eprintln!("the edge braked {waited:.3} s after the last plan (limit {limit} s)");
    // The edge wakes up at the limit; 50 ms is left for the scheduling of a
    // loaded machine.
    assert!(
        waited <= limit + 0.05,
        "the edge braked {waited:.3} s after the last plan (limit {limit} s)"
    );
    let r = within(60, "the rest of the flight", flight).await.unwrap().unwrap();
    assert!(!r.summary.collision, "{:?}", r.summary);
    // Braked to a hover: the last commands are zero.
    let last = r.log.commands.last().unwrap();
    assert!(last.iter().all(|u| u.abs() < 1e-9), "still moving: {last:?}");
    let edge = status(&session, "edge").await;
    assert!(stat(&edge, "commands:stale") > 0.0);
    within(30, "stopping", services.shutdown()).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn malformed_payloads_on_every_key_are_logged_counted_and_survived() {
    let m = MissionConfig::new(scenario("static"), "mpc-only", 0, 0);
    let mut services = within(30, "starting", Services::new(None)).await.unwrap();
    within(30, "starting the services", services.start_all(&m))
        .await
        .unwrap();
    let session = services.session().await.unwrap();
    within(
        30,
        "the services",
        petrel_service::wait_for_services(
            &session,
            &sim_config(&m).wait_for,
            Duration::from_secs(20),
            &Shutdown::new().1,
        ),
    )
    .await
    .unwrap();
    let garbage = vec![0xff, 0x01, 0xfe, 0x07, 0x80];
    let subscribed = [
        keys::state_raw("d1"),
        keys::detections("d1"),
        keys::state("d1"),
        keys::obstacles("d1"),
        keys::goal("d1"),
        keys::plan("d1"),
    ];
    for k in &subscribed {
        session.put(k, garbage.clone()).await.unwrap();
    }
    // Valid protobuf, invalid content: a NaN, the wrong dimension, another drone.
    let nan = pb::DroneState {
        header: Some(petrel_msgs::header("d1", 1, 0.0)),
        position: vec![f64::NAN, 1.0],
        velocity: vec![],
    };
    session
        .put(keys::state_raw("d1"), petrel_msgs::encode(&nan))
        .await
        .unwrap();
    let wrong_dim = pb::Goal {
        header: Some(petrel_msgs::header("d1", 1, 0.0)),
        position: vec![1.0, 2.0, 3.0],
    };
    session
        .put(keys::goal("d1"), petrel_msgs::encode(&wrong_dim))
        .await
        .unwrap();
    let other = pb::Goal {
        header: Some(petrel_msgs::header("d7", 1, 0.0)),
        position: vec![1.0, 2.0],
    };
    session
        .put(keys::goal("d1"), petrel_msgs::encode(&other))
        .await
        .unwrap();
    // A goal outside the workspace is refused by the sampler, which says why.
    let refused = petrel_ctl::set_goal(&session, "d1", &[-100.0, 5.0], Duration::from_secs(5)).await;
    let why = format!("{:#}", refused.expect_err("a goal outside the workspace was accepted"));
    assert!(why.contains("outside the workspace"), "{why}");
    let wrong = petrel_ctl::set_goal(&session, "d1", &[1.0, 2.0, 3.0], Duration::from_secs(5)).await;
    let why = format!("{:#}", wrong.expect_err("a 3D goal was accepted by a 2D sampler"));
    assert!(why.contains("expected 2"), "{why}");
    // Garbage to a projection replica gets an error reply, not silence.
    let replies = session
        .get(keys::projector("0"))
        .payload(garbage.clone())
        .timeout(Duration::from_secs(5))
        .await
        .unwrap();
    let reply = within(10, "the projector's reply", replies.recv_async()).await.unwrap();
    let r: pb::ProjectReply = petrel_msgs::decode(&reply.result().unwrap().payload().to_bytes()).unwrap();
    assert!(!r.error.is_empty());
    // Every service counts what it refused (polled: the puts are asynchronous).
    for (service, key, at_least) in [
        ("relay", "malformed", 2.0),
        ("tracker", "malformed", 1.0),
        ("sampler", "malformed", 5.0),
        ("sampler", "refused_goals", 2.0),
        ("edge", "malformed", 3.0),
        ("projector", "malformed", 1.0),
    ] {
        counted(&session, service, key, at_least).await;
    }
    // ... and every service still works: the mission flies, and the
    // simulator survives garbage on its own keys in flight.
    let (_t, shutdown) = Shutdown::new();
    let flight = tokio::spawn(sim::run(session.clone(), sim_config(&m), shutdown));
    plans_made(&services, 3.0).await;
    session.put(keys::cmd("d1"), garbage.clone()).await.unwrap();
    counted(&session, "sim", "malformed", 1.0).await;
    let r = within(120, "the mission", flight).await.unwrap().unwrap();
    assert!(r.summary.goal_reached && !r.summary.collision, "{:?}", r.summary);
    within(30, "stopping", services.shutdown()).await.unwrap();
}

/// A drone hovering at the bottom of an orbit: one obstacle (radius 0.4)
/// orbiting (5, 6) at 1 m clockwise from angle 0 at 0.6 rad/s passes through
/// (5, 5) about 2.6 s in. (A file may not start the drone in an orbit's
/// annulus; the test moves the start there after loading.)
const IN_THE_PATH: &str = include_str!("../crates/petrel-core/tests/data/in-the-path.toml");

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_edge_moves_a_hovering_drone_out_of_an_orbiting_obstacles_way() {
    let mut sc = petrel_core::scenario::Scenario::parse(IN_THE_PATH, "in-the-path.toml").unwrap();
    sc.task.start = vec![5.0, 5.0];
    let mut m = MissionConfig::new(sc.clone(), "mpc-only", 0, 0);
    // No sampler: no plan ever comes, the edge hovers and filters.
    m.pace = Pace::Realtime;
    m.projectors = 0;
    let mut services = within(30, "starting", Services::new(None)).await.unwrap();
    within(30, "starting the services", services.start_all(&m))
        .await
        .unwrap();
    within(10, "stopping the sampler", services.take("sampler").unwrap().stop())
        .await
        .unwrap();
    let session = services.session().await.unwrap();
    let mut config = sim_config(&m);
    config.wait_for.retain(|s| s != "sampler");
    // No sampler to take a goal.
    config.publish_goal = false;
    let (_t, shutdown) = Shutdown::new();
    let r = within(60, "the flight", sim::run(session.clone(), config, shutdown))
        .await
        .unwrap();
    let s = &r.summary;
    let moved = petrel_core::geometry::dist(r.log.positions.last().unwrap(), &[5.0, 5.0]);
    assert!(
        !s.collision && !s.safety_violation,
        "min clearance {:.3} m against a margin of {} m (moved {moved:.2} m)",
        s.min_clearance,
        sc.safety.margin
    );
    assert!(moved > 0.3, "the drone was not moved out of the way: {moved:.2} m");
    let edge = status(&session, "edge").await;
    assert!(stat(&edge, "commands:no_plan") > 0.0);
    within(30, "stopping", services.shutdown()).await.unwrap();
}

/// One projection through `remote` off the async runtime's threads; whether
/// a replica took it (else the sampler projected it locally).
async fn projected_remotely(remote: &mut petrel_sampler::RemoteProjector, stats: &petrel_service::Stats) -> bool {
    use petrel_core::projection::{ProjectionSettings, Projector};
    let s = scenario("static");
    let mission = petrel_core::problem::MissionSpec::from(&s);
    let none = petrel_core::prediction::ObstacleForecast {
        dim: 2,
        horizon: 32,
        dt: s.dt,
        obstacles: vec![],
    };
    let problem = petrel_core::problem::PlanningProblem::new(
        &mission,
        &s.task.start,
        &s.task.goal,
        &none,
        &petrel_core::problem::MarginSettings::default(),
    );
    let target = petrel_core::trajectory::Trajectory::straight_line(&s.task.start, &s.task.goal, 32, s.dt, 1.0);
    let before = stats.get("remote_shards");
    let reports = tokio::task::block_in_place(|| {
        remote.project_batch(&problem, &ProjectionSettings::default(), &[target], &[None])
    })
    .unwrap();
    assert!(reports[0].safe, "{:?}", reports[0].status);
    stats.get("remote_shards") > before
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_samplers_queries_reach_a_replica_over_its_direct_link() {
    // With direct links (the default) the sampler's session is connected to
    // the replica's own port: its queries still reach the replica with the
    // router gone. Through the router alone (direct links off) they do not,
    // and the shard is projected locally.
    for direct in [true, false] {
        let mut services = within(30, "starting", Services::new(None)).await.unwrap();
        services.direct_projection = direct;
        within(30, "starting a replica", services.start_projector("0"))
            .await
            .unwrap();
        let session = within(30, "the sampler's session", services.sampler_session(true))
            .await
            .unwrap();
        let stats = petrel_service::Stats::default();
        let mut remote =
            petrel_sampler::RemoteProjector::new(&session, "d1", Duration::from_millis(500), 1, stats.clone()).unwrap();
        within(10, "the replica's liveliness", async {
            while stats.get("projectors") < 1.0 {
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        })
        .await;
        assert!(
            projected_remotely(&mut remote, &stats).await,
            "direct {direct}: no replica took the shard"
        );
        services.stop_router().await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let remote_now = projected_remotely(&mut remote, &stats).await;
        assert_eq!(
            remote_now,
            direct,
            "direct {direct}: with the router down the replica took the shard: {remote_now} ({:?})",
            stats.counters()
        );
        drop(remote);
        let _ = session.close().await;
        within(30, "stopping", services.shutdown()).await.unwrap();
    }
}

/// An executor that keeps the job it is given and runs it here.
struct Keep(std::sync::Arc<std::sync::Mutex<Option<petrel_core::diffusion::shard::ReverseJob>>>);

impl petrel_core::diffusion::shard::ReverseExecutor for Keep {
    fn run(
        &mut self,
        job: &petrel_core::diffusion::shard::ReverseJob,
        local: &mut dyn FnMut(
            &petrel_core::diffusion::shard::ReverseJob,
        ) -> Result<
            petrel_core::diffusion::shard::ShardOutcome,
            petrel_core::planner::PlannerError,
        >,
    ) -> Result<petrel_core::diffusion::shard::ShardOutcome, petrel_core::planner::PlannerError> {
        *self.0.lock().unwrap() = Some(job.clone());
        local(job)
    }
}

/// The reverse job of D-SafeMPC's first call on `static` (the deadline
/// off), and the model it was drawn for.
fn first_reverse_job() -> (
    petrel_core::diffusion::shard::ReverseJob,
    std::sync::Arc<petrel_core::diffusion::DiffusionModel>,
) {
    let (mut jobs, model) = reverse_jobs(1);
    (jobs.remove(0), model)
}

/// The reverse jobs of D-SafeMPC's first `calls` calls on `static` from
/// the same state (the deadline off), and the model they were drawn for.
fn reverse_jobs(
    calls: usize,
) -> (
    Vec<petrel_core::diffusion::shard::ReverseJob>,
    std::sync::Arc<petrel_core::diffusion::DiffusionModel>,
) {
    use petrel_core::diffusion::planner::{load_model, DiffusionPlanner};
    use petrel_core::planner::{Observation, Planner};
    let s = scenario("static");
    let model = std::sync::Arc::new(load_model(2, None).unwrap());
    let mut settings = petrel_core::diffusion::presets::preset("dsafempc").unwrap();
    settings.anytime.deadline_fraction = f64::INFINITY;
    let mut planner = DiffusionPlanner::new("dsafempc", settings).unwrap();
    planner.set_model(model.clone());
    let kept = std::sync::Arc::new(std::sync::Mutex::new(None));
    planner.set_executor(Box::new(Keep(kept.clone())));
    planner.reset(3);
    // A disc halfway, a little off the straight line.
    let mid: Vec<f64> = (0..2)
        .map(|a| 0.5 * (s.task.start[a] + s.task.goal[a]) + if a == 1 { 0.05 } else { 0.0 })
        .collect();
    let forecast = petrel_core::prediction::ObstacleForecast {
        dim: 2,
        horizon: 32,
        dt: s.dt,
        obstacles: vec![petrel_core::prediction::PredictedObstacle {
            id: 0,
            radius: 0.6,
            centers: (0..=32).flat_map(|_| mid.clone()).collect(),
            sigma: vec![0.0; 33],
        }],
    };
    let obs = Observation {
        time: 0.0,
        position: &s.task.start,
        goal: &s.task.goal,
        forecast: &forecast,
    };
    let jobs = (0..calls)
        .map(|_| {
            planner
                .plan(&petrel_core::problem::MissionSpec::from(&s), &obs)
                .unwrap();
            planner.catch_up();
            kept.lock().unwrap().take().expect("the call went to the executor")
        })
        .collect();
    (jobs, model)
}

#[test]
fn a_replica_expects_the_draw_the_planners_next_call_makes() {
    // After a share, a replica draws the noise of the draw it expects next
    // (petrel-projector's Predraw): the planner's next call must make that
    // draw, or the replica's guess is never right and buys nothing.
    let (jobs, model) = reverse_jobs(3);
    let d = model.layout().len();
    for pair in jobs.windows(2) {
        let draw = pair[0].noise_draw.as_ref().expect("a call sent with its draw");
        let (noise, next) = draw.rows_and_next(&pair[0].settings, d, 0..pair[0].rows);
        assert_eq!(noise, pair[0].noise, "the call's own noise drawn again");
        assert_eq!(Some(&next), pair[1].noise_draw.as_ref(), "the draw of the next call");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_replica_runs_a_share_of_the_reverse_process_as_the_sampler_would() {
    // A call's candidates sent whole to a replica come back as the sampler's
    // own run of them would give them, to the bit; a share the replica
    // refuses (drawn for another model) is run by the sampler, and the
    // replica keeps serving.
    use petrel_core::diffusion::planner::run_job;
    use petrel_core::diffusion::shard::ReverseExecutor;
    use petrel_core::diffusion::shard::ShardOutcome;
    let (job, model) = first_reverse_job();
    let mut here = petrel_core::projection::ParallelProjector::new(1);
    let expected = run_job(&job, &model, &mut here, None).unwrap();
    let mut services = within(30, "starting", Services::new(None)).await.unwrap();
    within(30, "starting a replica", services.start_projector("0"))
        .await
        .unwrap();
    let session = within(30, "the sampler's session", services.sampler_session(true))
        .await
        .unwrap();
    let stats = petrel_service::Stats::default();
    let replicas = petrel_sampler::Replicas::watch(&session, &stats).unwrap();
    within(10, "the replica's liveliness", async {
        while stats.get("projectors") < 1.0 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    let mut remote =
        petrel_sampler::RemoteReverse::new(&session, "d1", replicas, Duration::from_secs(5), stats.clone());
    let same = |a: &ShardOutcome, b: &ShardOutcome| {
        (&a.x, &a.distance, &a.safe, &a.last, &a.projected_last)
            == (&b.x, &b.distance, &b.safe, &b.last, &b.projected_last)
    };
    let mut locals = 0;
    let mut other = job.clone();
    other.model_sha256 = "00ff00ff00ff00ff".into();
    let (got, refused) = tokio::task::block_in_place(|| {
        let got = remote.run(&job, &mut |_| {
            locals += 1;
            Ok(expected.clone())
        });
        let refused = remote.run(&other, &mut |j| {
            locals += 1;
            assert_eq!(j.rows, 8, "the whole refused share is run here");
            Ok(expected.clone())
        });
        (got.unwrap(), refused.unwrap())
    });
    // The same, the noise not drawn yet: the shares go with the draw, the
    // noise is not drawn here, and a refused share runs here with its rows
    // drawn again from the draw. (The replica that refused is left out for
    // a second.)
    tokio::time::sleep(Duration::from_millis(1100)).await;
    let (mut undrawn, mut undrawn_other) = (job.clone(), other.clone());
    undrawn.noise.clear();
    undrawn_other.noise.clear();
    let mut draws = 0;
    let (got_drawing, refused_drawing) = tokio::task::block_in_place(|| {
        let mut draw = || {
            draws += 1;
            job.noise.clone()
        };
        let got = remote.run_drawing(&mut undrawn, &mut draw, &mut |_| {
            locals += 1;
            Ok(expected.clone())
        });
        let refused = remote.run_drawing(&mut undrawn_other, &mut draw, &mut |j| {
            locals += 1;
            assert_eq!(j.noise, job.noise, "the refused share runs with its noise drawn again");
            Ok(expected.clone())
        });
        (got.unwrap(), refused.unwrap())
    });
    assert_eq!(draws, 0, "the noise was drawn here");
    assert!(undrawn.noise.is_empty());
    assert!(
        same(&got_drawing, &expected),
        "the replica's share, sent before the draw, differs"
    );
    assert!(same(&refused_drawing, &expected));
    assert!(
        same(&got, &expected),
        "the replica's share differs from the sampler's own run"
    );
    assert!(got.safe.iter().any(|s| *s));
    assert!(same(&refused, &expected));
    assert_eq!(locals, 2, "{:?}", stats.counters());
    assert_eq!(stats.get("reverse_shares"), 2.0, "{:?}", stats.counters());
    assert_eq!(stats.get("fallback_shares"), 2.0, "{:?}", stats.counters());
    within(30, "stopping", services.shutdown()).await.unwrap();
}
