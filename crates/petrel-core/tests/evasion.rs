//! A drone hovering in the path of an orbiting obstacle is moved out of its
//! way with no margin violation: by the edge's CBF filter alone (no plan, the
//! edge brakes to a hover), and by a planner whose hover plan is infeasible
//! (the evasive fallback). Both judged by the eval's judge along the true
//! motion; and without the filter the same hover collides, so the tests can
//! fail.

use petrel_core::anytime::{evade, evasive_target, first_violated_knot, least_violating};
use petrel_core::edge::{CommandReason, EdgeController, EdgeSettings};
use petrel_core::eval::{TrialRecorder, TrialSummary};
use petrel_core::geometry::dist;
use petrel_core::mpc_only::{MpcOnly, MpcOnlySettings};
use petrel_core::planner::{Observation, Planner, StageTimes};
use petrel_core::prediction::{ObstaclePredictor, TrackerSettings};
use petrel_core::problem::{MarginSettings, MissionSpec, PlanningProblem};
use petrel_core::projection::{true_violation, ProjectionSettings, StructuredProjector};
use petrel_core::scenario::Scenario;
use petrel_core::sim::Simulator;
use petrel_core::trajectory::Trajectory;

/// One obstacle (radius 0.4) orbiting (5, 6) at radius 1 m, clockwise from
/// angle 0 at 0.6 rad/s: it passes through (5, 5) about 2.6 s in. The drone
/// starts at (5, 4.1), clear of the orbit's annulus as the format requires,
/// and flies up to (5, 5), the orbit's bottom, where it waits.
const WORLD: &str = include_str!("data/in-the-path.toml");

fn world() -> Scenario {
    Scenario::parse(WORLD, "in-the-path.toml").unwrap()
}

/// The simulator with the drone flown into the orbit's path (9 steps up),
/// the tracker watching the obstacle on the way.
fn in_the_path(sc: &Scenario, tracker: &mut dyn ObstaclePredictor) -> Simulator {
    let mut sim = Simulator::new(sc, 0, 0);
    for _ in 0..9 {
        tracker.observe(sim.time(), &sim.measure());
        sim.step(&[0.0, 1.0]);
    }
    assert!(dist(sim.drone_position(), &[5.0, 5.0]) < 1e-9);
    sim
}

/// Flies 40 steps (4 s: the obstacle passes) from the drone in the path, the
/// command at each step made by `command(sim time, position, forecast)`, and
/// judges them.
fn fly(
    sc: &Scenario,
    mut command: impl FnMut(f64, &[f64], &petrel_core::prediction::ObstacleForecast) -> Vec<f64>,
) -> TrialSummary {
    let mut tracker = petrel_core::prediction::KalmanTracker::new(TrackerSettings::default(), 0.0);
    let mut sim = in_the_path(sc, &mut tracker);
    let radii: Vec<f64> = sim.world.obstacles.iter().map(|o| o.radius).collect();
    let mut rec = TrialRecorder::new_state(
        sc,
        (sim.drone_position(), &sim.world.goal.clone()),
        sim.drone_position(),
        &sim.obstacle_positions(),
        &radii,
        (0, 0),
        false,
    );
    for _ in 0..40 {
        let t = sim.time();
        tracker.observe(t, &sim.measure());
        let f = tracker.forecast(t, 32, sc.dt);
        let u = command(t, sim.drone_position(), &f);
        rec.command_state(&u, 0.0, true, StageTimes::default(), None);
        sim.step(&u);
        rec.stepped(&sim);
    }
    rec.finish_state().summary
}

#[test]
fn hovering_in_the_path_without_the_filter_collides() {
    let sc = world();
    let s = fly(&sc, |_, _, _| vec![0.0, 0.0]);
    assert!(s.collision, "the obstacle passes where the drone hovers: {s:?}");
}

#[test]
fn the_edge_filter_moves_a_hovering_drone_out_of_the_way_with_the_margin() {
    let sc = world();
    let mut edge = EdgeController::new(EdgeSettings::for_mission(&MissionSpec::from(&sc)), 2);
    let mut reasons = Vec::new();
    let s = fly(&sc, |t, p, f| {
        // No plan: the edge brakes to a hover, the filter keeps the margin.
        let (u, r) = edge.command(t, p, Some(f));
        reasons.push(r);
        u
    });
    assert!(reasons.iter().all(|r| *r == CommandReason::NoPlan));
    assert!(
        !s.collision && !s.safety_violation,
        "min clearance {} m against a margin of {} m",
        s.min_clearance,
        sc.safety.margin
    );
    assert!(s.min_clearance >= sc.safety.margin - 1e-9, "{}", s.min_clearance);
}

#[test]
fn a_planner_with_no_feasible_hover_evades_and_the_edge_keeps_the_margin() {
    let sc = world();
    let mission = MissionSpec::from(&sc);
    let mut planner = MpcOnly::new(MpcOnlySettings::default());
    planner.reset(0);
    let mut edge = EdgeController::new(EdgeSettings::for_mission(&mission), 2);
    let (mut evasive, mut unsafe_plans) = (0, 0);
    // The goal is where the drone hovers: the straight line is the hover.
    let goal = vec![5.0, 5.0];
    let s = fly(&sc, |t, p, f| {
        let obs = Observation {
            time: t,
            position: p,
            goal: &goal,
            forecast: f,
        };
        let plan = planner.plan(&mission, &obs).unwrap();
        evasive += plan.evasive as usize;
        unsafe_plans += !plan.safe as usize;
        edge.set_plan(plan.trajectory, plan.safe, t);
        edge.command(t, p, Some(f)).0
    });
    assert!(
        !s.collision && !s.safety_violation,
        "min clearance {} m against a margin of {} m ({evasive} evasive plans, {unsafe_plans} unsafe)",
        s.min_clearance,
        sc.safety.margin
    );
}

/// A drone at the origin with an obstacle closing in from +x over the horizon.
fn closing_problem() -> PlanningProblem {
    closing_problem_at(0, &[0.0, 0.0])
}

/// The same world `steps` control periods later, the drone at `p0`.
fn closing_problem_at(steps: usize, p0: &[f64]) -> PlanningProblem {
    let mission = MissionSpec {
        dim: 2,
        dt: 0.1,
        u_max: 1.0,
        robot_radius: 0.2,
        safety_margin: 0.2,
        bounds_min: vec![-10.0, -10.0],
        bounds_max: vec![10.0, 10.0],
        goal_tolerance: 0.2,
        wind: 0.0,
        gust: 0.0,
        tau: 0.0,
    };
    let h = 16;
    // From 1.6 m away at 0.6 m/s toward the drone: the hover breaks at knot ~10.
    let centers: Vec<f64> = (0..=h).flat_map(|k| [1.6 - 0.06 * (k + steps) as f64, 0.0]).collect();
    let forecast = petrel_core::prediction::ObstacleForecast {
        dim: 2,
        horizon: h,
        dt: 0.1,
        obstacles: vec![petrel_core::prediction::PredictedObstacle {
            id: 0,
            radius: 0.4,
            centers,
            sigma: vec![0.0; h + 1],
        }],
    };
    PlanningProblem::new(&mission, p0, &[0.0, 0.0], &forecast, &MarginSettings::default())
}

#[test]
fn the_evasive_target_backs_away_along_the_barrier_within_the_bound() {
    let p = closing_problem();
    let hover = Trajectory::from_controls(&p.p0, vec![0.0; p.horizon * 2], p.dt);
    let k = first_violated_knot(&p, &hover, 1e-6);
    assert!(k <= p.horizon, "the hover must break a constraint, first at knot {k}");
    let t = evasive_target(&p, 0.3);
    assert!(t.max_control() <= p.u_max + 1e-12);
    // Away from the obstacle (-x), and safe all along.
    assert!(t.control(0)[0] < -0.5, "{:?}", t.control(0));
    assert_eq!(first_violated_knot(&p, &t, 1e-6), p.horizon + 1);
    let mut projector = StructuredProjector::new();
    let f = evade(
        &p,
        &ProjectionSettings::default(),
        0.3,
        &mut projector,
        std::slice::from_ref(&hover),
        None,
    );
    assert!(f.safe && !f.backup, "the projected evasion is feasible");
    let plan = f.trajectory;
    assert_eq!(first_violated_knot(&p, &plan, 1e-6), p.horizon + 1);
    // Least violating: the plan that breaks later wins.
    assert_eq!(least_violating(&p, &[hover, plan], 1e-6), 1);
}

#[test]
fn the_evasive_fallback_has_a_later_deadline_of_its_own() {
    use petrel_core::anytime::AnytimeSettings;
    use std::time::{Duration, Instant};
    let s = AnytimeSettings::default();
    let t0 = Instant::now();
    let (d, e) = (s.deadline(t0, 0.1).unwrap(), s.evasion_deadline(t0, 0.1).unwrap());
    assert_eq!(d - t0, Duration::from_millis(60));
    assert_eq!(e - t0, Duration::from_millis(85));
    // Never before the candidates' deadline, and none when they have none.
    let early = AnytimeSettings {
        evasion_deadline_fraction: 0.3,
        ..s.clone()
    };
    assert_eq!(early.evasion_deadline(t0, 0.1), early.deadline(t0, 0.1));
    let none = AnytimeSettings {
        deadline_fraction: f64::INFINITY,
        ..s.clone()
    };
    assert_eq!(none.evasion_deadline(t0, 0.1), None);
    let bad = AnytimeSettings {
        evasion_deadline_fraction: 0.0,
        ..s
    };
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("evasion_deadline_fraction"), "{err}");
}

/// The backup: one period after a feasible plan, with the world as
/// forecast and the drone where the plan said, the plan shifted to a hold is
/// feasible as it is and flown without a QP; when the obstacle comes on
/// faster than forecast it is not, and what the fallback then calls safe is
/// feasible in the new world (checked by the true constraints).
#[test]
fn the_fallback_flies_the_previous_plan_shifted_to_a_hold_while_it_keeps_the_margins() {
    let settings = ProjectionSettings::default();
    let p = closing_problem();
    let mut projector = StructuredProjector::new();
    let first = evade(&p, &settings, 0.3, &mut projector, &[], None);
    assert!(first.safe && !first.backup);
    let plan = first.trajectory;

    // One period on, as forecast: the backup as it is.
    let next = closing_problem_at(1, plan.position(1));
    let hover = Trajectory::from_controls(&next.p0, vec![0.0; next.horizon * 2], next.dt);
    let f = evade(
        &next,
        &settings,
        0.3,
        &mut projector,
        std::slice::from_ref(&hover),
        Some(&plan),
    );
    assert!(f.safe && f.backup, "{f:?}");
    assert_eq!(f.trajectory, plan.shifted_to_hold(&next.p0));
    assert!(true_violation(&next, &f.trajectory, true) <= settings.feasibility_tolerance);
    // It holds at the last knot: the last control is zero.
    assert!(f.trajectory.control(next.horizon - 1).iter().all(|u| *u == 0.0));

    // Twenty periods on with the drone where the plan had it after one (it
    // lagged): the obstacle is 1.14 m nearer than the plan allowed for.
    let late = closing_problem_at(20, plan.position(1));
    let backup = plan.shifted_to_hold(&late.p0);
    let broken = true_violation(&late, &backup, true);
    assert!(
        broken > settings.feasibility_tolerance,
        "the stale backup must break: {broken}"
    );
    let f = evade(&late, &settings, 0.3, &mut projector, &[], Some(&plan));
    if f.safe {
        assert!(true_violation(&late, &f.trajectory, true) <= settings.feasibility_tolerance);
    }
    assert_ne!(f.trajectory, backup, "the broken backup is never flown as it is");

    // A previous plan of another horizon is no backup.
    let short = Trajectory::from_controls(&next.p0, vec![0.0; 8 * 2], next.dt);
    let f = evade(&next, &settings, 0.3, &mut projector, &[], Some(&short));
    assert!(!f.backup);
}
