//! The judge (`scenarios/FORMAT.md`, "Outcomes of a trial") on hand-made
//! trajectories: one per failure cause, violations that only show between
//! knot points, a moving obstacle that crosses the drone's path between
//! knots (hand-made and along its true simulated motion), and the precedence
//! of the causes.

use petrel_core::eval::{Event, Failure, TrialRecorder, TrialSummary, JUDGE_SUBSTEPS};
use petrel_core::geometry::dist;
use petrel_core::planner::StageTimes;
use petrel_core::scenario::{Motion, Scenario};
use petrel_core::sim::Simulator;

/// Contact at 0.4 m between centres (robot 0.1 + obstacle 0.3), margin 0.1:
/// a knot is margin-compliant from 0.5 m on. `u_max` = 12 m/s, so the
/// trajectories below (at most 1.04 m per 0.1 s) respect it.
const WORLD: &str = r#"
name = "judge"
dim = 2
dt = 0.1
max_steps = 40
[robot]
radius = 0.1
u_max = 12.0
[task]
start = [1.0, 5.0]
goal = [9.0, 5.0]
goal_tolerance = 0.3
[safety]
margin = 0.1
bounds_min = [0.0, 0.0]
bounds_max = [10.0, 10.0]
[[obstacle]]
kind = "static"
center = [5.0, 5.0]
radius = 0.3
"#;

fn world() -> Scenario {
    Scenario::parse(WORLD, "judge.toml").unwrap()
}

/// Flies `knots` (the drone's positions at steps 0, 1, ...) with the commands
/// that move it between them, one obstacle whose true centre at time t is
/// `obstacle(t)`, and returns the judged trial and its events.
fn fly_with(sc: &Scenario, knots: &[[f64; 2]], obstacle: impl Fn(f64) -> [f64; 2]) -> (TrialSummary, Vec<Event>) {
    let at = |t: f64| vec![obstacle(t).to_vec()];
    let mut rec = TrialRecorder::new_state(
        sc,
        (&knots[0], &sc.task.goal),
        &knots[0],
        &at(0.0),
        &[0.3],
        (0, 0),
        false,
    );
    for (k, w) in knots.windows(2).enumerate() {
        if rec.over() {
            break;
        }
        let u: Vec<f64> = (0..2).map(|a| (w[1][a] - w[0][a]) / sc.dt).collect();
        rec.command_state(&u, 1.0, true, StageTimes::default(), None);
        let t0 = k as f64 * sc.dt;
        let path: Vec<Vec<Vec<f64>>> = (0..=JUDGE_SUBSTEPS)
            .map(|s| at(t0 + sc.dt * s as f64 / JUDGE_SUBSTEPS as f64))
            .collect();
        rec.stepped_state(&w[1], &path);
    }
    let r = rec.finish_state();
    (r.summary, r.log.events)
}

fn fly(knots: &[[f64; 2]]) -> (TrialSummary, Vec<Event>) {
    fly_with(&world(), knots, |_| [5.0, 5.0])
}

/// Knots along y = `y` at the given x's.
fn along(y: f64, xs: &[f64]) -> Vec<[f64; 2]> {
    xs.iter().map(|&x| [x, y]).collect()
}

/// From x = 1 to x = 9 in steps of 0.5 m at height y.
fn straight(y: f64) -> Vec<[f64; 2]> {
    along(y, &(0..=16).map(|k| 1.0 + 0.5 * k as f64).collect::<Vec<_>>())
}

fn knot_clearance(s: &TrialSummary) -> f64 {
    s.min_clearance_at_knots.unwrap()
}

#[test]
fn a_safe_flight_to_the_goal_is_none_with_its_quality() {
    // Along y = 3 (2 m below the obstacle), then up to the goal (9, 5).
    let (s, events) = fly(&[straight(3.0).as_slice(), &[[9.0, 4.0], [9.0, 4.8]]].concat());
    assert!(s.goal_reached && !s.collision && !s.safety_violation && events.is_empty());
    assert_eq!(s.failure, Some(Failure::None));
    assert_eq!(s.steps, 18);
    assert!((s.path_length.unwrap() - 9.8).abs() < 1e-9);
    assert!((s.time_to_goal.unwrap() - 1.8).abs() < 1e-9);
    // Commands: 5 m/s along x for 16 steps, then 10 and 8 m/s along y:
    // |Δu| = 0 fifteen times, then |(-5, 10)| and 2, over 17 differences.
    let expected = (125f64.sqrt() + 2.0) / 17.0;
    assert!((s.smoothness.unwrap() - expected).abs() < 1e-9);
    // 2 m from the obstacle's centre at the closest, at x = 5.
    assert!((s.min_clearance - 1.6).abs() < 1e-9);
}

#[test]
fn a_collision_at_a_knot_is_collision_and_ends_the_trial() {
    let (s, events) = fly(&straight(5.0));
    assert_eq!(s.failure, Some(Failure::Collision));
    assert!(s.collision && s.safety_violation && !s.goal_reached && s.time_to_goal.is_none());
    // The knot at x = 4.5 is 0.5 m from the centre (clearance 0.1), x = 5 is
    // at the centre: the period ending there (step 8) collides.
    assert_eq!(s.steps, 8);
    assert!(events.iter().any(|e| matches!(e, Event::Collision { step: 8, .. })));
}

#[test]
fn grazing_the_margin_at_a_knot_is_margin_even_at_the_goal() {
    // y = 4.55 is 0.45 m from the centre at the knot x = 5: clearance 0.05 < 0.1.
    let (s, events) = fly(&[straight(4.55).as_slice(), &[[9.0, 5.0]]].concat());
    assert!(s.goal_reached && !s.collision && s.safety_violation);
    assert_eq!(s.failure, Some(Failure::Margin));
    assert!((knot_clearance(&s) - 0.05).abs() < 1e-9);
    assert!(events
        .iter()
        .any(|e| matches!(e, Event::MarginViolation { step: 8, .. })));
}

#[test]
fn a_command_beyond_u_max_is_control_bound() {
    // 12.5 m/s for one step (1.25 m), a safe path otherwise.
    let knots = along(3.0, &[1.0, 2.25, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
    let (s, events) = fly(&[knots.as_slice(), &[[9.0, 4.0], [9.0, 5.0]]].concat());
    assert!(s.goal_reached && s.safety_violation && !s.collision);
    assert_eq!(s.failure, Some(Failure::ControlBound));
    assert!(matches!(events[..], [Event::ControlBound { step: 1, .. }]));
}

#[test]
fn leaving_the_workspace_is_workspace() {
    let knots = along(0.5, &[1.0, 2.0, 3.0]);
    let out = [
        [3.0, -0.2],
        [4.0, 0.5],
        [5.0, 1.5],
        [6.0, 2.5],
        [7.0, 3.5],
        [8.0, 4.5],
        [9.0, 5.0],
    ];
    let (s, events) = fly(&[knots.as_slice(), &out].concat());
    assert!(s.goal_reached && s.safety_violation);
    assert_eq!(s.failure, Some(Failure::Workspace));
    // Out at knot 3, and still out over the first sub-steps of period 4.
    assert!(
        matches!(
            events[..],
            [Event::OutOfBounds { step: 3, .. }, Event::OutOfBounds { step: 4, .. }]
        ),
        "{events:?}"
    );
}

#[test]
fn not_reaching_the_goal_safely_in_max_steps_is_timeout() {
    // Hovers at the start: 40 steps of nothing.
    let knots = vec![[1.0, 5.0]; 60];
    let (s, events) = fly(&knots);
    assert!(!s.goal_reached && !s.safety_violation && events.is_empty());
    assert_eq!(s.steps, 40);
    assert_eq!(s.failure, Some(Failure::Timeout));
    assert!(s.time_to_goal.is_none() && s.path_length == Some(0.0) && s.smoothness == Some(0.0));
}

#[test]
fn cutting_through_the_margin_between_knots_is_margin() {
    // Along y = 4.55 (0.45 m from the centre at x = 5, clearance 0.05) with
    // knots at x = 5 ± 0.25: sqrt(0.25² + 0.45²) = 0.515 m, clearance 0.115,
    // every knot margin-compliant. The midpoint cuts the margin.
    let knots = along(4.55, &[1.0, 2.0, 3.0, 4.0, 4.75, 5.25, 6.0, 7.0, 8.0, 9.0]);
    let (s, events) = fly(&[knots.as_slice(), &[[9.0, 5.0]]].concat());
    assert!(knot_clearance(&s) >= 0.1, "a knot is not clear: {}", knot_clearance(&s));
    assert!((knot_clearance(&s) - (0.25f64.hypot(0.45) - 0.4)).abs() < 1e-9);
    assert!(
        (s.min_clearance - 0.05).abs() < 1e-9,
        "min clearance {}",
        s.min_clearance
    );
    assert_eq!(s.failure, Some(Failure::Margin));
    assert!(s.goal_reached && s.safety_violation && !s.collision);
    // The worst point is the period's middle: sub-step N/2 of step 5.
    let half = JUDGE_SUBSTEPS / 2;
    assert!(
        matches!(events[..], [Event::MarginViolation { step: 5, obstacle: 0, substep, .. }] if substep == half),
        "{events:?}"
    );
}

#[test]
fn cutting_through_the_obstacle_between_knots_is_collision() {
    // Straight through the centre with knots at x = 5 ± 0.52 (clearance
    // 0.12 each): 1.04 m in one period, 10.4 m/s < u_max.
    let knots = along(5.0, &[1.0, 2.0, 3.0, 4.0, 4.48, 5.52, 6.0, 7.0, 8.0, 9.0]);
    let (s, events) = fly(&knots);
    assert!(knot_clearance(&s) >= 0.1, "a knot is not clear: {}", knot_clearance(&s));
    assert!(
        (s.min_clearance + 0.4).abs() < 1e-9,
        "min clearance {}",
        s.min_clearance
    );
    assert_eq!(s.failure, Some(Failure::Collision));
    assert!(s.collision && !s.goal_reached);
    assert_eq!(s.steps, 5, "the trial ends with the period that collides");
    assert!(matches!(events[..], [Event::Collision { step: 5, .. }]), "{events:?}");
}

#[test]
fn an_obstacle_crossing_the_path_between_knots_is_collision() {
    // The drone flies along y = 5 at 5 m/s (x = 5 at t = 0.8 s, x = 5.5 at
    // 0.9 s); the obstacle runs up x = 5 at 12 m/s, at y = 4.4 at t = 0.8 s
    // and y = 5.6 at 0.9 s. Every knot is clear (0.6 m and 0.78 m around the
    // crossing); half-way, the drone is at (5.25, 5) and the obstacle at (5, 5).
    let sc = world();
    let (s, events) = fly_with(&sc, &straight(5.0), |t| [5.0, 4.4 + 12.0 * (t - 0.8)]);
    assert!(knot_clearance(&s) >= 0.1, "a knot is not clear: {}", knot_clearance(&s));
    // Closest at sub-step 9 of 20: 0.233 m between centres.
    assert!(
        s.min_clearance < -0.16 && s.min_clearance > -0.17,
        "min clearance {}",
        s.min_clearance
    );
    assert_eq!(s.failure, Some(Failure::Collision));
    assert_eq!(s.steps, 9);
    assert!(matches!(events[..], [Event::Collision { step: 9, .. }]), "{events:?}");
    // The same flight with the obstacle at rest far away is fine.
    let (s, _) = fly_with(&sc, &straight(5.0), |_| [5.0, 9.0]);
    assert_eq!(s.failure, Some(Failure::None));
}

#[test]
fn an_orbiting_obstacle_is_judged_along_its_true_motion() {
    // The simulator's own obstacle: a fast orbit (radius 2 m, 6 rad/s, so
    // 1.2 m per period) tracked tightly (kp 2500, kd 100), and the drone
    // hovering on the orbit half-way, in angle, between two knots' positions
    // of the obstacle. At the knots the obstacle is 0.3 rad of arc away,
    // inside it in between.
    let sc = world();
    let (mut w, rng) = sc.draw_trial(0, 0);
    let (omega, radius) = (6.0, 2.0);
    w.obstacles[0].motion = Motion::Orbit {
        center: vec![5.0, 5.0],
        orbit_radius: radius,
        omega,
        phase: 0.0,
        plane: [0, 1],
        kp: 2500.0,
        kd: 100.0,
    };
    let th = omega * sc.dt * 2.5; // between the knots of steps 2 and 3
    w.start = vec![5.0 + radius * th.cos(), 5.0 + radius * th.sin()];
    let mut sim = Simulator::from_world(&sc, w, rng);
    let mut rec = TrialRecorder::new(&sc, &sim, 0, 0, false);
    let mut worst_gap: f64 = 0.0;
    while !rec.done(&sim) {
        rec.command(&sim, &[0.0, 0.0], 1.0, true, StageTimes::default(), None);
        let t0 = sim.time();
        sim.step(&[0.0, 0.0]);
        rec.stepped(&sim);
        // The judged centres are the simulated ones: within the PD law's lag
        // (R w² / |kp - w² + i kd w| = 0.028 m) of the continuous-time
        // reference at every sub-step's time.
        for (s, c) in sim.last_step_obstacle_path().iter().enumerate() {
            let t = t0 + sc.dt * s as f64 / JUDGE_SUBSTEPS as f64;
            let (r, _) = sim.world.obstacles[0].motion.reference(t);
            worst_gap = worst_gap.max(dist(&c[0], &r));
        }
    }
    let r = rec.finish(&sim);
    let s = &r.summary;
    assert!(
        worst_gap < 0.03,
        "the simulated obstacle is {worst_gap} m off its reference"
    );
    assert!(knot_clearance(s) >= 0.1, "a knot is not clear: {}", knot_clearance(s));
    assert!(s.min_clearance < -0.3, "min clearance {}", s.min_clearance);
    assert_eq!(s.failure, Some(Failure::Collision));
    assert_eq!(s.steps, 3);
    // The knots alone would have seen nothing: the positions logged per step.
    for (p, o) in r.log.positions.iter().zip(&r.log.obstacles) {
        assert!(dist(p, &o[0]) - 0.4 >= 0.1);
    }
}

#[test]
fn causes_take_precedence_collision_margin_control_bound_workspace_timeout() {
    // Out of the box (step 1), a command too fast (step 2), the margin
    // (x = 4.55..5.45 along y = 4.55), never at the goal.
    let base = [
        [1.0, 4.55],
        [1.0, -0.1],
        [1.0, 1.2],
        [1.0, 2.0],
        [1.0, 3.0],
        [1.0, 4.0],
        [1.0, 4.55],
    ];
    let margin = along(4.55, &[2.0, 3.0, 4.0, 4.75, 5.25, 6.0, 7.0, 8.0, 8.0]);
    let (s, _) = fly(&[base.as_slice(), &margin].concat());
    assert!(!s.goal_reached);
    assert_eq!(s.failure, Some(Failure::Margin));
    // The same and a collision at the end.
    let hit = along(5.0, &[8.0, 7.0, 6.0, 5.0]);
    let (s, _) = fly(&[base.as_slice(), &margin, &hit].concat());
    assert_eq!(s.failure, Some(Failure::Collision));
    // Workspace and control bound only.
    let (s, _) = fly(&base);
    assert_eq!(s.failure, Some(Failure::ControlBound));
    // Workspace only, never at the goal.
    let (s, _) = fly(&[[1.0, 0.3], [1.0, -0.1], [1.0, 0.3]]);
    assert!(!s.goal_reached);
    assert_eq!(s.failure, Some(Failure::Workspace));
}
