//! End-to-end over real zenoh sessions on loopback: every service on its own
//! session through an in-process router. Every await is under a timeout.

use petrel_core::eval::{run_trial, TrialOptions};
use petrel_core::planner;
use petrel_core::scenario::Scenario;
use petrel_sampler::mission::{fly, MissionConfig};
use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

fn scenario(name: &str) -> Scenario {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../scenarios")
        .join(format!("{name}.toml"));
    Scenario::load(p).expect("a public scenario")
}

async fn within<T>(secs: u64, what: &str, f: impl Future<Output = T>) -> T {
    tokio::time::timeout(Duration::from_secs(secs), f)
        .await
        .unwrap_or_else(|_| panic!("{what} did not finish within {secs} s"))
}

fn first_difference(a: &[Vec<f64>], b: &[Vec<f64>], tol: f64) -> Option<usize> {
    (0..a.len().max(b.len())).find(|&k| match (a.get(k), b.get(k)) {
        (Some(x), Some(y)) => x.iter().zip(y).any(|(p, q)| (p - q).abs() > tol),
        _ => true,
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_mission_through_the_services_flies_as_petrel_eval_does() {
    for planner_name in ["mpc-only", "dsafempc"] {
        let sc = scenario("dynamic-1");
        let mut p = planner::build(planner_name, &Default::default()).unwrap();
        let local = run_trial(&sc, p.as_mut(), 0, 0, &TrialOptions::default()).unwrap();
        let m = MissionConfig::new(sc.clone(), planner_name, 0, 0);
        let bus = within(120, "the mission", fly(&m)).await.expect("the mission flies");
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
    }
}
