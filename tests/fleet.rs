//! A fleet on one bus (`petrel run --drones N`), over real zenoh sessions:
//! each drone's own relay, tracker, sampler and edge, sharing one
//! projection replica, every drone's estimate an obstacle for the others'
//! trackers; each drone judged with the others as obstacles.

use petrel_core::scenario::Scenario;
use petrel_mission::{fly_fleet, FleetMission, MissionConfig};
use petrel_system_tests::{scenario, within};

/// An empty 10 m square: drones on lanes 0.61 m apart meet head-on with
/// their bodies 0.21 m apart — just off the margin — if neither gives way.
fn open_square() -> Scenario {
    Scenario::parse(
        r#"
name = "open-square"
dim = 2
dt = 0.1
max_steps = 200
[robot]
radius = 0.2
u_max = 1.0
[task]
start = [1.0, 5.0]
goal = [9.0, 5.0]
goal_tolerance = 0.3
[safety]
margin = 0.2
bounds_min = [0.0, 0.0]
bounds_max = [10.0, 10.0]
[sensing]
position_noise = 0.0
"#,
        "open-square.toml",
    )
    .unwrap()
}

fn fleet(sc: Scenario, planner: &str, drones: usize, spacing: f64) -> FleetMission {
    FleetMission {
        mission: MissionConfig::new(sc, planner, 0, 0),
        drones,
        spacing,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn two_drones_meeting_head_on_give_way_to_each_other() {
    let f = fleet(open_square(), "mpc-only", 2, 0.61);
    let flight = within(120, "the fleet", fly_fleet(&f)).await.unwrap();
    let r = &flight.result;
    for (d, t) in &r.drones {
        let s = &t.summary;
        assert!(s.goal_reached && !s.collision && !s.safety_violation, "{d}: {s:?}");
    }
    // The straight lanes pass just off the margin; each drone sees the
    // other's estimate, forecast with its uncertainty, and keeps off it.
    assert!(
        r.min_separation > 0.2 + 0.02,
        "the drones passed {:.3} m apart: they did not give way",
        r.min_separation
    );
    assert!(flight.plans.iter().all(|p| *p > 10.0), "{:?}", flight.plans);
    assert_eq!(r.latencies_ms.len(), 2);
    assert!(
        r.missed.iter().all(|m| *m == 0),
        "lockstep misses nothing: {:?}",
        r.missed
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_fleet_of_three_crosses_the_orbiting_obstacles_without_touching() {
    let f = fleet(scenario("dynamic-1"), "mpc-only", 3, 1.2);
    let flight = within(180, "the fleet", fly_fleet(&f)).await.unwrap();
    let r = &flight.result;
    for (d, t) in &r.drones {
        let s = &t.summary;
        assert!(!s.collision && !s.safety_violation, "{d}: {s:?}");
    }
    assert!(r.min_separation > 0.2, "{:.3}", r.min_separation);
    // The middle drone flies the trial's own lane; the others flank it, the
    // second one the other way.
    let starts: Vec<&Vec<f64>> = r.drones.iter().map(|(_, t)| &t.log.start).collect();
    assert!(starts[1][0] > 5.0 && starts[0][0] < 5.0, "{starts:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_fleet_that_does_not_fit_is_refused_before_anything_starts() {
    let e = fly_fleet(&fleet(scenario("dynamic-1"), "mpc-only", 12, 1.0))
        .await
        .err()
        .expect("12 lanes 1 m apart leave the 10 m workspace");
    assert!(e.to_string().contains("outside the workspace"), "{e:#}");
}
