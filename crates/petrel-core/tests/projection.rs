//! The MPC projection (paper eq. 2): fixture problems with tolerance checks,
//! the infeasible twin of each, and the invariants as property tests.

use petrel_core::geometry::dist;
use petrel_core::problem::{Keepout, PlanningProblem};
use petrel_core::projection::{
    ClarabelProjector, LeastViolation, ParallelProjector, ProjectionSettings, ProjectionStatus, Projector,
    StructuredProjector,
};
use petrel_core::trajectory::Trajectory;
use proptest::prelude::*;
use proptest::strategy::ValueTree;

const TOL: f64 = 1e-6;

fn static_keepout(center: &[f64], required: f64, horizon: usize) -> Keepout {
    Keepout {
        centers: (0..=horizon).flat_map(|_| center.to_vec()).collect(),
        required: vec![required; horizon + 1],
    }
}

fn moving_keepout(c0: &[f64], v: &[f64], required: f64, horizon: usize, dt: f64) -> Keepout {
    Keepout {
        centers: (0..=horizon)
            .flat_map(|k| c0.iter().zip(v).map(move |(c, vi)| c + vi * dt * k as f64))
            .collect(),
        required: vec![required; horizon + 1],
    }
}

fn problem(p0: Vec<f64>, goal: Vec<f64>, keepouts: Vec<Keepout>, horizon: usize, u_max: f64) -> PlanningProblem {
    let dim = p0.len();
    PlanningProblem {
        dim,
        horizon,
        dt: 0.1,
        u_max,
        p0,
        goal,
        bounds_min: vec![0.0; dim],
        bounds_max: vec![10.0; dim],
        keepouts,
        cost_to_go: None,
        start: Default::default(),
    }
    .with_start_bounds()
}

/// Every true constraint of a trajectory the projection called safe.
fn assert_feasible(p: &PlanningProblem, t: &Trajectory) {
    assert!(
        t.dynamics_residual() <= TOL,
        "dynamics residual {}",
        t.dynamics_residual()
    );
    assert!(dist(t.position(0), &p.p0) <= TOL, "p_0 moved");
    assert!(
        t.max_control() <= p.u_max + TOL,
        "control {} beyond {}",
        t.max_control(),
        p.u_max
    );
    for k in 1..=p.horizon {
        for (j, o) in p.keepouts.iter().enumerate() {
            let d = dist(t.position(k), o.center(k));
            assert!(
                d >= o.required[k] - TOL,
                "step {k} obstacle {j}: {d} < {}",
                o.required[k]
            );
        }
        for a in 0..p.dim {
            let x = t.position(k)[a];
            assert!(
                x >= p.bounds_min[a] - TOL && x <= p.bounds_max[a] + TOL,
                "step {k} out of bounds: {x}"
            );
        }
    }
}

fn arb_problem() -> impl Strategy<Value = (PlanningProblem, Trajectory)> {
    (2usize..=3, 1usize..=6, any::<u64>()).prop_map(|(dim, n_obs, seed)| {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let h = 24;
        let dt = 0.1;
        let p0: Vec<f64> = (0..dim).map(|_| rng.random_range(0.5..2.0)).collect();
        let goal: Vec<f64> = (0..dim).map(|_| rng.random_range(6.0..9.5)).collect();
        let mut keepouts = Vec::new();
        while keepouts.len() < n_obs {
            let c: Vec<f64> = (0..dim).map(|_| rng.random_range(1.0..9.0)).collect();
            let v: Vec<f64> = (0..dim).map(|_| rng.random_range(-0.5..0.5)).collect();
            let req = rng.random_range(0.4..1.2);
            // Keep the start itself clear (the QP cannot move p_0).
            if dist(&c, &p0) > req + 0.6 {
                keepouts.push(moving_keepout(&c, &v, req, h, dt));
            }
        }
        let u_max = 1.0;
        // Noisy targets, as a denoiser produces: positions and controls disagree.
        let mut t = Trajectory::straight_line(&p0, &goal, h, dt, u_max);
        for x in t.positions.iter_mut().skip(dim) {
            *x += rng.random_range(-0.3..0.3);
        }
        for u in t.controls.iter_mut() {
            *u += rng.random_range(-0.8..0.8);
        }
        (problem(p0, goal, keepouts, h, u_max), t)
    })
}

#[test]
fn the_sparsity_pattern_is_reused_between_solves() {
    let h = 32;
    let p = problem(
        vec![1.0, 5.0],
        vec![9.0, 5.0],
        vec![static_keepout(&[3.0, 5.0], 1.2, h)],
        h,
        1.0,
    );
    let target = Trajectory::straight_line(&p.p0, &p.goal, h, p.dt, p.u_max);
    let settings = ProjectionSettings::default();
    let mut proj = ClarabelProjector::new();
    let first = proj.project(&p, &settings, &target, None);
    let builds = proj.solver_builds;
    // The same problem warm-started at its solution: same active pairs, so
    // the solver is updated in place rather than rebuilt.
    let second = proj.project(&p, &settings, &target, Some(&first.trajectory));
    assert!(second.safe);
    assert_eq!(
        proj.solver_builds, builds,
        "a solver was rebuilt for an unchanged pattern"
    );
    assert!((second.distance - first.distance).abs() < 1e-3 * (1.0 + first.distance));
}

/// The same fixtures and invariants for every projector.
macro_rules! suite {
    ($m:ident, $new:expr) => {
        mod $m {
            use super::*;

            #[test]
            fn line_through_a_static_obstacle_goes_around_it() {
                let h = 32;
                let p = problem(
                    vec![1.0, 5.0],
                    vec![9.0, 5.0],
                    vec![static_keepout(&[3.0, 5.0], 1.2, h)],
                    h,
                    1.0,
                );
                let target = Trajectory::straight_line(&p.p0, &p.goal, h, p.dt, p.u_max);
                let r = $new.project(&p, &ProjectionSettings::default(), &target, None);
                assert_eq!(r.status, ProjectionStatus::Solved, "{r:?}");
                assert!(r.safe && !r.used_fallback && r.max_violation <= TOL);
                assert_feasible(&p, &r.trajectory);
                // It has to leave the line to get past: a positive distance, bounded by
                // going around at the obstacle's full width.
                assert!(r.distance > 1e-3 && r.distance < 40.0, "distance {}", r.distance);
            }

            #[test]
            fn a_non_finite_target_is_answered_unsafe_at_once() {
                // A NaN control makes every later knot of the cold start's
                // rollout NaN; it must neither hang nor pass as safe.
                let h = 16;
                let p = problem(
                    vec![1.0, 5.0],
                    vec![9.0, 5.0],
                    vec![static_keepout(&[3.0, 5.0], 1.2, h)],
                    h,
                    1.0,
                );
                for bad in [f64::NAN, f64::INFINITY] {
                    let mut target = Trajectory::straight_line(&p.p0, &p.goal, h, p.dt, p.u_max);
                    target.controls[6] = bad;
                    let r = $new.project(&p, &ProjectionSettings::default(), &target, None);
                    assert!(!r.safe && r.status == ProjectionStatus::NumericalError, "{r:?}");
                    assert!(r.trajectory.is_finite());
                }
            }

            #[test]
            fn infeasible_twin_is_flagged_and_never_safe() {
                // The drone starts inside the keep-out and the velocity bound is too small
                // to leave it in time: no trajectory satisfies the constraints.
                let h = 16;
                let p = problem(
                    vec![3.0, 5.6],
                    vec![9.0, 5.0],
                    vec![static_keepout(&[3.0, 5.0], 1.2, h)],
                    h,
                    0.2,
                );
                let target = Trajectory::straight_line(&p.p0, &p.goal, h, p.dt, p.u_max);
                let r = $new.project(&p, &ProjectionSettings::default(), &target, None);
                assert!(!r.safe);
                assert_eq!(r.status, ProjectionStatus::Infeasible);
                assert!(r.used_fallback && r.max_violation > 0.1, "{r:?}");
                // The least-violation fallback still respects dynamics and control bounds.
                assert!(r.trajectory.dynamics_residual() <= TOL);
                assert!(r.trajectory.max_control() <= p.u_max + TOL);
            }

            #[test]
            fn moving_obstacles_in_3d_use_the_predicted_centre_at_each_step() {
                let h = 32;
                let dt = 0.1;
                let keepouts = vec![
                    moving_keepout(&[4.0, 2.0, 5.0], &[0.0, 0.8, 0.0], 0.9, h, dt),
                    moving_keepout(&[2.5, 5.2, 5.3], &[0.2, -0.3, 0.0], 0.9, h, dt),
                    static_keepout(&[5.0, 5.0, 4.8], 1.0, h),
                ];
                let p = problem(vec![1.0, 4.0, 5.0], vec![9.0, 6.0, 5.0], keepouts, h, 1.0);
                let target = Trajectory::straight_line(&p.p0, &p.goal, h, dt, p.u_max);
                let r = $new.project(&p, &ProjectionSettings::default(), &target, None);
                assert!(r.safe, "{r:?}");
                assert_feasible(&p, &r.trajectory);
            }

            #[test]
            fn moving_obstacle_infeasible_twin() {
                // An obstacle that arrives on the drone faster than it can flee.
                let h = 20;
                let dt = 0.1;
                let keepouts = vec![moving_keepout(&[1.0, 1.5, 5.0], &[0.0, 2.0, 0.0], 0.8, h, dt)];
                let p = problem(vec![1.0, 3.0, 5.0], vec![1.0, 9.0, 5.0], keepouts, h, 0.3);
                let target = Trajectory::straight_line(&p.p0, &p.goal, h, dt, p.u_max);
                let r = $new.project(&p, &ProjectionSettings::default(), &target, None);
                assert!(!r.safe && r.status != ProjectionStatus::Solved);
                assert!(r.max_violation > 0.0);
            }

            #[test]
            fn a_feasible_target_is_returned_unchanged() {
                let h = 16;
                let p = problem(
                    vec![1.0, 1.0],
                    vec![3.0, 1.0],
                    vec![static_keepout(&[5.0, 5.0], 1.0, h)],
                    h,
                    1.0,
                );
                let target = Trajectory::straight_line(&p.p0, &p.goal, h, p.dt, p.u_max);
                let r = $new.project(&p, &ProjectionSettings::default(), &target, None);
                assert!(r.safe);
                assert!(r.distance < 1e-6, "distance {}", r.distance);
            }

            #[test]
            fn workspace_bounds_hold_and_their_twin_fails() {
                let h = 16;
                // A target that leaves the box is pulled back inside.
                let p = problem(vec![9.8, 5.0], vec![12.0, 5.0], vec![], h, 1.0);
                let target = Trajectory::straight_line(&p.p0, &p.goal, h, p.dt, p.u_max);
                let r = $new.project(&p, &ProjectionSettings::default(), &target, None);
                assert!(r.safe);
                assert_feasible(&p, &r.trajectory);
                // Twin: starting far outside the box, it cannot get back in one step.
                let p = problem(vec![12.0, 5.0], vec![9.0, 5.0], vec![], h, 1.0);
                let target = Trajectory::straight_line(&p.p0, &p.goal, h, p.dt, p.u_max);
                let r = $new.project(&p, &ProjectionSettings::default(), &target, None);
                assert!(!r.safe);
            }

            #[test]
            fn model_free_projection_ignores_dynamics_but_not_obstacles() {
                let h = 16;
                let p = problem(
                    vec![1.0, 5.0],
                    vec![6.0, 5.0],
                    vec![static_keepout(&[3.0, 5.0], 1.0, h)],
                    h,
                    1.0,
                );
                // A target whose controls do not match its positions.
                let mut target = Trajectory::straight_line(&p.p0, &p.goal, h, p.dt, p.u_max);
                target.controls.iter_mut().for_each(|u| *u = 0.0);
                let settings = ProjectionSettings {
                    with_dynamics: false,
                    ..ProjectionSettings::default()
                };
                let r = $new.project(&p, &settings, &target, None);
                assert!(r.safe);
                for k in 1..=h {
                    assert!(dist(r.trajectory.position(k), &[3.0, 5.0]) >= 1.0 - TOL);
                }
                // Without dynamics rows the positions move while the controls stay zero.
                assert!(r.trajectory.dynamics_residual() > 0.01);
            }

            proptest! {
                #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

                /// Every projection called safe satisfies the dynamics to 1e-6 and keeps
                /// every knot point outside every keep-out; every other one says so.
                #[test]
                fn safe_projections_satisfy_every_constraint((p, target) in arb_problem()) {
                    let r = $new.project(&p, &ProjectionSettings::default(), &target, None);
                    if r.safe {
                        prop_assert_eq!(r.status, ProjectionStatus::Solved);
                        assert_feasible(&p, &r.trajectory);
                    } else {
                        prop_assert!(r.status != ProjectionStatus::Solved);
                        prop_assert!(r.max_violation > ProjectionSettings::default().feasibility_tolerance);
                    }
                }
            }
        }
    };
}

suite!(clarabel, ClarabelProjector::new());
suite!(structured, StructuredProjector::new());

#[test]
fn structured_and_clarabel_projections_agree() {
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let (mut compared, mut fast) = (0, StructuredProjector::new());
    for _ in 0..100 {
        let (p, target) = arb_problem().new_tree(&mut runner).unwrap().current();
        let s = ProjectionSettings::default();
        let a = ClarabelProjector::new().project(&p, &s, &target, None);
        let b = fast.project(&p, &s, &target, None);
        assert_eq!(
            a.safe, b.safe,
            "one projector found a feasible trajectory, the other not"
        );
        if a.safe && a.scp_iterations == b.scp_iterations {
            compared += 1;
            assert!(
                (a.distance - b.distance).abs() <= 1e-4 * (1.0 + a.distance),
                "{} vs {}",
                a.distance,
                b.distance
            );
        }
    }
    assert!(compared > 50, "only {compared} comparable projections");
    assert!(
        fast.fast_solves > 3 * fast.handed_over,
        "fast {} handed over {}",
        fast.fast_solves,
        fast.handed_over
    );
}

/// Eight targets from `t0`, their positions moved by up to 0.8 m each way
/// (loosely tied to their controls, as a denoiser's samples are).
fn perturbed_targets(p: &PlanningProblem, t0: &Trajectory) -> Vec<Trajectory> {
    (0..8)
        .map(|i| {
            let mut t = t0.clone();
            for (k, x) in t.positions.iter_mut().enumerate().skip(p.dim) {
                *x += 0.4 * ((i * 7 + k) % 5) as f64 - 0.8;
            }
            t
        })
        .collect()
}

#[test]
fn the_structured_least_violation_qp_finds_what_clarabels_does() {
    // Targets pushed across the obstacles of random problems, cold and
    // warm at another target (as in the batch test below), projected by the
    // structured projector twice: with its own least-violation QP (the
    // obstacle rows' slacks penalised in L1, solved by the dual active-set
    // method with the multipliers capped) and with Clarabel's, the same QP.
    // Where the first needed it, Clarabel is not called, the two end equally
    // safe, and their trajectories agree to Clarabel's tolerance (this fails
    // when the capped multipliers are stepped over or a capped row is not
    // taken back: the minimum then differs by centimetres).
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let s = ProjectionSettings::default();
    assert_eq!(s.least_violation, LeastViolation::Structured);
    let reference = ProjectionSettings {
        least_violation: LeastViolation::Clarabel,
        ..ProjectionSettings::default()
    };
    let (mut cases, mut safe, mut worst) = (0, 0, 0.0f64);
    for _ in 0..24 {
        let (p, t0) = arb_problem().new_tree(&mut runner).unwrap().current();
        let targets = perturbed_targets(&p, &t0);
        for (i, target) in targets.iter().enumerate() {
            let warm = (i % 3 != 0).then(|| &targets[(i + 1) % 8]);
            let mut fast = StructuredProjector::new();
            let a = fast.project(&p, &s, target, warm);
            if fast.slack_solves == 0 {
                continue;
            }
            assert_eq!(fast.clarabel.qp_solves, 0, "Clarabel called");
            let mut slow = StructuredProjector::new();
            let b = slow.project(&p, &reference, target, warm);
            assert!(slow.clarabel.qp_solves > 0, "the reference did not use Clarabel");
            cases += 1;
            safe += a.safe as usize;
            assert_eq!(a.safe, b.safe, "safe {} against Clarabel's {}", a.safe, b.safe);
            if a.safe {
                assert_feasible(&p, &a.trajectory);
            }
            let d = a
                .trajectory
                .positions
                .iter()
                .zip(&b.trajectory.positions)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
            worst = worst.max(d);
        }
    }
    eprintln!(
        "{cases} projections through the least-violation QP, {safe} safe; positions within {worst:.2e} m of Clarabel's"
    );
    assert!(cases >= 5, "only {cases} projections needed the least-violation QP");
    assert!(worst < 1e-4, "positions {worst} m from Clarabel's");
}

#[test]
fn a_batch_projects_the_same_whichever_thread_takes_a_candidate() {
    // Batches of 8 problems' targets on one problem each, with warm starts
    // that differ: one worker projecting all of them in order, two workers
    // taking them as they come, and a fresh projector per candidate must give
    // exactly the same reports (the solver caches carry no state into a
    // projection). Some of these go through the least-violation QP.
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let s = ProjectionSettings::default();
    let (mut one, mut two) = (ParallelProjector::new(1), ParallelProjector::new(2));
    let mut fallbacks = 0;
    for _ in 0..24 {
        let (p, t0) = arb_problem().new_tree(&mut runner).unwrap().current();
        let targets = perturbed_targets(&p, &t0);
        let warms: Vec<Option<Trajectory>> = (0..8)
            .map(|i| (i % 3 != 0).then(|| targets[(i + 1) % 8].clone()))
            .collect();
        let a = one.project_batch(&p, &s, &targets, &warms).unwrap();
        let b = two.project_batch(&p, &s, &targets, &warms).unwrap();
        assert_eq!(a, b, "one worker and two workers differ");
        for (i, r) in a.iter().enumerate() {
            let mut alone = StructuredProjector::new();
            let fresh = alone.project(&p, &s, &targets[i], warms[i].as_ref());
            assert_eq!(r, &fresh, "candidate {i} depends on the worker's history");
            fallbacks += (alone.slack_solves + alone.clarabel.qp_solves > 0) as usize;
        }
    }
    assert!(fallbacks > 0, "no candidate went through the least-violation QP");
}

#[test]
fn an_idle_share_helps_with_the_other_shares_batch_and_changes_no_number() {
    // Two shares on a pool of two threads: share 0 projects a batch of 8,
    // share 1 has nothing to do, so its thread takes candidates of share 0's
    // batch with its helper (HelpedWorker). The reports must be those of one
    // worker projecting the batch in order, each in its own slot.
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let s = ProjectionSettings::default();
    let (mut one, two) = (ParallelProjector::new(1), ParallelProjector::new(2));
    for _ in 0..12 {
        let (p, t0) = arb_problem().new_tree(&mut runner).unwrap().current();
        let targets = perturbed_targets(&p, &t0);
        let warms: Vec<Option<Trajectory>> = (0..8)
            .map(|i| (i % 2 == 0).then(|| targets[(i + 3) % 8].clone()))
            .collect();
        let a = one.project_batch(&p, &s, &targets, &warms).unwrap();
        let mut shares = two.on_workers(2, |i, w| match i {
            0 => w.project_batch(&p, &s, &targets, &warms).unwrap(),
            _ => Vec::new(),
        });
        assert!(shares[1].is_empty());
        assert_eq!(a, shares.swap_remove(0), "the helped batch differs from one worker's");
    }
}

#[test]
fn the_separable_projection_without_dynamics_agrees_with_clarabel() {
    // The model-free baseline's QP, knot by knot, against Clarabel's solve of
    // the whole QP: the same verdict, nearly the same trajectory.
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let s = ProjectionSettings {
        with_dynamics: false,
        ..ProjectionSettings::default()
    };
    let (mut compared, mut fast) = (0, StructuredProjector::new());
    for _ in 0..100 {
        let (p, target) = arb_problem().new_tree(&mut runner).unwrap().current();
        let a = ClarabelProjector::new().project(&p, &s, &target, None);
        let b = fast.project(&p, &s, &target, None);
        assert_eq!(
            a.safe, b.safe,
            "one projector found a feasible trajectory, the other not"
        );
        if a.safe {
            for k in 1..=p.horizon {
                for o in &p.keepouts {
                    assert!(dist(b.trajectory.position(k), o.center(k)) >= o.required[k] - TOL);
                }
            }
            assert!(b.trajectory.max_control() <= p.u_max + 1e-12);
        }
        if a.safe && a.scp_iterations == b.scp_iterations {
            compared += 1;
            // Clarabel's interior point stops a little inside active control
            // bounds (seen: 0.99966 for a bound of 1); the knot-wise solution
            // sits on them, so it is never farther from the target.
            assert!(
                b.distance <= a.distance * (1.0 + 1e-6) + 1e-9 && a.distance - b.distance <= 1e-2 * (1.0 + a.distance),
                "{} vs {}",
                a.distance,
                b.distance
            );
            let gap = (0..=p.horizon)
                .map(|k| dist(a.trajectory.position(k), b.trajectory.position(k)))
                .fold(0.0, f64::max);
            assert!(gap < 1e-4, "trajectories differ by {gap} m");
        }
    }
    assert!(compared > 50, "only {compared} comparable projections");
    assert!(
        fast.fast_solves > 10 * fast.handed_over,
        "fast {} handed over {}",
        fast.fast_solves,
        fast.handed_over
    );
}
