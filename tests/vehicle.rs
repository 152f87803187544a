//! The edge against the vehicle stand-in over MAVLink on UDP loopback: the
//! offboard entry, arming, the stand-in's failsafe when the edge dies, the
//! edge's stop when the autopilot's heartbeat goes, a refused mode switch,
//! and a whole mission flown by the stand-in (`petrel run --vehicle mavlink`).

use petrel_edge::vehicle::MavlinkConfig;
use petrel_edge::{EdgeClock, EdgeConfig};
use petrel_mission::{fly, free_udp_port, mavlink_for, MissionConfig, Services, StandIn, VehicleMission};
use petrel_msgs::{keys, pb};
use petrel_system_tests::{scenario, within};
use petrel_vehicle::{FlightMode, VehicleStatus};
use std::time::Duration;
use tokio::sync::watch;
use zenoh::Session;

/// The edge of mission `m` flying over `link`, on the wall clock.
fn edge_config(m: &MissionConfig, link: MavlinkConfig) -> EdgeConfig {
    EdgeConfig {
        drone: m.drone.clone(),
        dim: m.scenario.dim,
        id: "0".into(),
        rate_hz: 20.0,
        settings: m.edge.clone(),
        clock: EdgeClock::Wall,
        vehicle: Some(link),
    }
}

/// A router and an edge flying a stand-in on a fresh UDP port (no planner:
/// the edge has no plan, so it streams hover setpoints).
async fn edge_and_stand_in(
    v: &VehicleMission,
    tune: impl FnOnce(&mut MavlinkConfig),
) -> (Services, StandIn, MissionConfig, u16) {
    let m = MissionConfig::new(scenario("dynamic-1"), "mpc-only", 0, 0);
    let port = free_udp_port().unwrap();
    let mut link = mavlink_for(&m, v, port);
    tune(&mut link);
    let mut services = within(30, "a router", Services::new(None)).await.unwrap();
    let edge = edge_config(&m, link);
    services
        .spawn("edge", |s, stop| petrel_edge::run(s, edge, stop))
        .await
        .unwrap();
    let stand_in = StandIn::start(&m, v, port);
    (services, stand_in, m, port)
}

/// Waits until the stand-in's status satisfies `f`.
async fn until(
    status: &mut watch::Receiver<VehicleStatus>,
    what: &str,
    secs: u64,
    f: impl Fn(&VehicleStatus) -> bool,
) -> VehicleStatus {
    within(secs, what, async {
        loop {
            if f(&status.borrow()) {
                return status.borrow().clone();
            }
            if status.changed().await.is_err() {
                panic!("the stand-in stopped while waiting for {what}");
            }
        }
    })
    .await
}

/// The edge's status (asked until it answers, at most 10 s).
async fn edge_status(session: &Session) -> pb::Status {
    within(10, "the edge's status", async {
        loop {
            let all = petrel_ctl::statuses(session, "d1", Duration::from_secs(1))
                .await
                .unwrap();
            if let Some(s) = all.into_iter().find(|s| s.service == "edge") {
                return s;
            }
        }
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn offboard_comes_after_a_second_of_setpoints_and_arming_is_acknowledged() {
    let v = VehicleMission::default();
    let (services, stand_in, _m, _) = edge_and_stand_in(&v, |_| {}).await;
    let mut status = stand_in.status.clone();
    let started = std::time::Instant::now();
    let s = until(&mut status, "offboard and armed", 20, |s| {
        s.mode == FlightMode::Offboard && s.armed
    })
    .await;
    // The stand-in refuses offboard before 1 s of setpoints: the edge asked
    // once, after streaming (no refusal), with at least 10 setpoints flown.
    assert_eq!(
        s.offboard_refusals, 0,
        "the edge asked for offboard before the stream: {s:?}"
    );
    assert!(s.setpoints_accepted >= 10, "{s:?}");
    assert_eq!(s.setpoints_refused, 0, "setpoints refused: {:?}", s.last_refusal);
    assert!(started.elapsed() >= Duration::from_secs(1));
    // Hover setpoints: the drone stays where it started.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let s = status.borrow().clone();
    let speed = s.velocity_ned.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(speed < 0.05, "hovering, yet moving at {speed} m/s");
    // The edge's raw state is the stand-in's position in the world frame.
    let session = services.session().await.unwrap();
    let sub = session.declare_subscriber(keys::state_raw("d1")).await.unwrap();
    let sample = within(5, "a raw state", sub.recv_async()).await.unwrap();
    let raw: pb::DroneState = petrel_msgs::decode(&sample.payload().to_bytes()).unwrap();
    let expected = v.frame.point_from_ned(s.position_ned, 2);
    for (a, b) in raw.position.iter().zip(&expected) {
        assert!(
            (a - b).abs() < 1e-3,
            "raw state {:?}, stand-in at {:?} (world {expected:?})",
            raw.position,
            s.position_ned
        );
    }
    // On stop the edge asks for hold.
    services.shutdown().await.unwrap();
    until(&mut status, "hold after the edge stopped", 5, |s| {
        s.mode == FlightMode::Hold
    })
    .await;
    assert_eq!(
        status.borrow().failsafes,
        0,
        "hold came from the edge, not from the failsafe"
    );
    stand_in.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_stand_in_holds_when_the_edge_is_killed() {
    let (mut services, stand_in, _, _) = edge_and_stand_in(&VehicleMission::default(), |_| {}).await;
    let mut status = stand_in.status.clone();
    until(&mut status, "offboard and armed", 20, |s| {
        s.mode == FlightMode::Offboard && s.armed
    })
    .await;
    // Killed the hard way: no hold request, the setpoints just stop.
    services.take("edge").unwrap().kill().await;
    let killed = std::time::Instant::now();
    let s = until(&mut status, "the failsafe", 5, |s| s.mode == FlightMode::Hold).await;
    let after = killed.elapsed();
    assert_eq!(s.failsafes, 1, "{s:?}");
    // COM_OF_LOSS_T is 1 s (plus a 20 ms tick; slack for a loaded machine).
    assert!(
        after >= Duration::from_millis(900) && after < Duration::from_millis(2000),
        "hold after {after:?}"
    );
    services.shutdown().await.unwrap();
    stand_in.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_edge_stops_commanding_when_the_heartbeat_goes_and_resumes_on_an_operators_query() {
    let v = VehicleMission::default();
    let (services, stand_in, m, port) = edge_and_stand_in(&v, |_| {}).await;
    let mut status = stand_in.status.clone();
    until(&mut status, "offboard and armed", 20, |s| {
        s.mode == FlightMode::Offboard && s.armed
    })
    .await;
    stand_in.kill();
    let session = services.session().await.unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    loop {
        let s = edge_status(&session).await;
        if s.state == "autopilot_lost" {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "no autopilot_lost within 10 s: {} ({}) {:?}",
            s.state,
            s.message,
            s.stats
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    // A resume with no heartbeat is refused, with the reason.
    let refusal = petrel_ctl::resume(&session, "d1", Duration::from_secs(2))
        .await
        .unwrap_err();
    assert!(
        format!("{refusal:#}").contains("heartbeat is still missing"),
        "{refusal:#}"
    );
    // The autopilot comes back (a new stand-in on the same port): the edge
    // sends it nothing until an operator resumes.
    let back = StandIn::start(&m, &v, port);
    let mut status = back.status.clone();
    until(&mut status, "the edge hearing the stand-in", 10, |s| {
        s.companion.is_some()
    })
    .await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert_eq!(
        status.borrow().setpoints_accepted,
        0,
        "setpoints flowed before the operator resumed"
    );
    assert_eq!(edge_status(&session).await.state, "autopilot_lost");
    let answer = petrel_ctl::resume(&session, "d1", Duration::from_secs(2))
        .await
        .unwrap();
    assert_eq!(answer, "resumed");
    until(&mut status, "offboard again", 20, |s| {
        s.mode == FlightMode::Offboard && s.armed
    })
    .await;
    services.shutdown().await.unwrap();
    back.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_refused_mode_switch_ends_the_edge_with_an_error_naming_it() {
    let m = MissionConfig::new(scenario("dynamic-1"), "mpc-only", 0, 0);
    let v = VehicleMission::default();
    let port = free_udp_port().unwrap();
    let link = mavlink_for(&m, &v, port);
    let mut config = petrel_vehicle::VehicleConfig {
        connect: std::net::SocketAddr::from(([127, 0, 0, 1], port)),
        refuse_offboard: true,
        ..Default::default()
    };
    config.start_ned = v.frame.point_to_ned(&[0.0, 0.0]);
    let (tx, status) = petrel_vehicle::status_channel(config.start_ned);
    let (stop_vehicle, vehicle_shutdown) = petrel_service::Shutdown::new();
    let vehicle = tokio::spawn(petrel_vehicle::run(config, vehicle_shutdown, tx));
    let services = within(30, "a router", Services::new(None)).await.unwrap();
    let session = services.session().await.unwrap();
    let edge = edge_config(&m, link);
    let (_trigger, shutdown) = petrel_service::Shutdown::new();
    let err = within(20, "the edge's refusal", petrel_edge::run(session, edge, shutdown))
        .await
        .expect_err("a refused offboard ends the edge");
    let text = format!("{err:#}");
    assert!(
        text.contains("refused offboard mode") && text.contains("MAV_RESULT_DENIED"),
        "{text}"
    );
    assert_eq!(status.borrow().mode, FlightMode::Hold);
    assert!(status.borrow().offboard_refusals >= 1);
    stop_vehicle.trigger();
    vehicle.await.unwrap().unwrap();
    services.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_mission_flown_by_the_stand_in_over_mavlink_reaches_the_goal() {
    let mut m = MissionConfig::new(scenario("dynamic-1"), "petrel", 0, 0);
    m.vehicle = Some(VehicleMission::default());
    m.pace = petrel_sim::Pace::Realtime;
    let r = within(180, "the MAVLink mission", fly(&m))
        .await
        .expect("the mission flies");
    let s = &r.summary;
    assert!(s.goal_reached, "goal not reached: {s:?}");
    assert!(!s.collision && !s.safety_violation, "{s:?}");
    assert!(s.min_clearance > 0.0);
}
