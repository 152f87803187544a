//! Faults injected into the embedded mission (`petrel run --fault`), over
//! real zenoh sessions in real time: what each must give — no collision and
//! no margin violation, the edge braking while the plan is stale, plans
//! resuming, the services reconnecting by themselves after a router
//! restart, a restarted sampler taking the goal back, the goal reached on a
//! lossy bus — each on dynamic-1 and on the swarm scenario of our own
//! (`scenarios/own/swarm-2d.toml`: six orbiting obstacles of mixed speeds).

use petrel_mission::faults::{FaultEvent, FaultSpec};
use petrel_mission::{fly_recorded, MissionConfig};
use petrel_sim::Pace;
use petrel_system_tests::{scenario, within};

/// Every fault is flown on both.
const SCENARIOS: [&str; 2] = ["dynamic-1", "own/swarm-2d"];

fn mission(name: &str, faults: &[&str]) -> MissionConfig {
    let mut m = MissionConfig::new(scenario(name), "mpc-only", 0, 0);
    m.pace = Pace::Realtime;
    for f in faults {
        match f.parse::<FaultSpec>().unwrap() {
            FaultSpec::Timed(f) => m.faults.push(f),
            FaultSpec::Loss(p) => m.loss = Some(p),
        }
    }
    m
}

/// The first event saying `what` at or after `after` seconds.
fn first<'a>(events: &'a [FaultEvent], what: &str, after: f64) -> Option<&'a FaultEvent> {
    events.iter().find(|e| e.t >= after && e.what.contains(what))
}

async fn fly(name: &str, faults: &[&str]) -> (petrel_core::eval::TrialSummary, Vec<FaultEvent>) {
    let f = within(120, "the mission with faults", fly_recorded(&mission(name, faults)))
        .await
        .unwrap();
    let s = f.result.summary;
    assert!(
        s.goal_reached && !s.collision && !s.safety_violation,
        "{name} {faults:?}: {s:?}\n{:#?}",
        f.fault_events
    );
    (s, f.fault_events)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_killed_replica_frozen_state_and_dropped_detections_are_survived() {
    for name in SCENARIOS {
        let (_, events) = fly(name, &["kill-projector@2", "freeze-state@4+1", "drop-detections@6.5+1"]).await;
        let show = format!("{name}: {events:#?}");
        assert!(first(&events, "projection replica 0 killed", 2.0).is_some(), "{show}");
        // Frozen state: the relay publishes no estimate, the sampler no plan,
        // and the edge brakes on the stale plan before the state comes back.
        let brake = first(&events, "edge braked: stale", 4.0).expect(&show);
        assert!(
            brake.t < 5.1,
            "the edge braked at {:.2} s, after the state came back: {show}",
            brake.t
        );
        assert!(first(&events, "plans resumed", 5.0).is_some(), "{show}");
        assert!(first(&events, "plans resumed", 7.5).is_some(), "{show}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn after_a_router_restart_every_service_reconnects_by_itself() {
    for name in SCENARIOS {
        let (_, events) = fly(name, &["restart-router@3+1"]).await;
        let show = format!("{name}: {events:#?}");
        let up = first(&events, "router up again", 3.9).expect(&show);
        let resumed = first(&events, "plans resumed", up.t).expect(&show);
        assert!(
            resumed.t - up.t < 5.0,
            "plans resumed {:.2} s after the router: {show}",
            resumed.t - up.t
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_bus_losing_a_fifth_of_its_messages_still_reaches_the_goal() {
    for name in SCENARIOS {
        let (_, events) = fly(name, &["loss=0.2"]).await;
        let dropped = events
            .iter()
            .find(|e| e.what.contains("messages dropped"))
            .unwrap_or_else(|| panic!("nothing was dropped: {events:#?}"));
        assert!(!dropped.what.starts_with("0 "), "{dropped:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_sampler_restarted_mid_mission_takes_the_goal_back_from_the_edge() {
    for name in SCENARIOS {
        let (_, events) = fly(name, &["restart-sampler@4"]).await;
        let show = format!("{name}: {events:#?}");
        let restarted = first(&events, "a new sampler started", 4.0).expect(&show);
        let resumed = first(&events, "plans resumed", restarted.t).expect(&show);
        assert!(resumed.t - restarted.t < 5.0, "{show}");
    }
}
