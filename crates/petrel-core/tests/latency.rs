//! `--latency`: a plan that lands after its latency takes effect part-way
//! through a period (the edge tracks the previous plan meanwhile), and a
//! planner busy past a period is called only once it is free.

use petrel_core::eval::{run_trial, Latency, TrialOptions};
use petrel_core::mpc_only::{MpcOnly, MpcOnlySettings};
use petrel_core::scenario::Scenario;

fn scenario() -> Scenario {
    let mut s = Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenarios/dynamic-1.toml")).unwrap();
    s.max_steps = 40;
    s
}

fn fly(latency: Latency) -> petrel_core::eval::TrialResult {
    // The wall-clock deadline off: the comparison must not depend on load.
    let mut settings = MpcOnlySettings::default();
    settings.anytime.deadline_fraction = f64::INFINITY;
    let mut p = MpcOnly::new(settings);
    let options = TrialOptions {
        latency,
        ..TrialOptions::default()
    };
    run_trial(&scenario(), &mut p, 0, 0, &options).unwrap()
}

#[test]
fn latency_parses_and_names_what_it_wants() {
    assert_eq!("none".parse::<Latency>(), Ok(Latency::None));
    assert_eq!("measured".parse::<Latency>(), Ok(Latency::Measured));
    assert_eq!("50".parse::<Latency>(), Ok(Latency::Fixed(0.05)));
    assert_eq!("80ms".parse::<Latency>(), Ok(Latency::Fixed(0.08)));
    let e = "-3".parse::<Latency>().unwrap_err();
    assert!(e.contains("milliseconds"), "{e}");
}

#[test]
fn a_late_plan_flies_later_and_a_busy_planner_is_called_less() {
    let now = fly(Latency::None);
    let half = fly(Latency::Fixed(0.05));
    let slow = fly(Latency::Fixed(0.15));
    // No latency: a call per step; 50 ms: still one per step (it lands within
    // the period); 150 ms: busy over the next step, so one call every two.
    assert_eq!(now.summary.time_per_action_ms.len(), now.summary.steps);
    assert_eq!(half.summary.time_per_action_ms.len(), half.summary.steps);
    let calls = slow.summary.time_per_action_ms.len();
    assert_eq!(
        calls,
        slow.summary.steps.div_ceil(2),
        "{calls} calls in {} steps",
        slow.summary.steps
    );
    // With 50 ms of latency the first period is flown half with the hover the
    // edge starts from, half with the plan: the drone is half as far.
    let p0 = &now.log.positions[0];
    let moved = |r: &petrel_core::eval::TrialResult| petrel_core::geometry::dist(&r.log.positions[1], p0);
    assert!(
        (moved(&half) - 0.5 * moved(&now)).abs() < 1e-9,
        "{} vs {}",
        moved(&half),
        moved(&now)
    );
}
