//! The start bounds (`problem.rs`), and the boxes of a trajectory's knots and
//! of each keep-out's centres, only skip work: the projection's judge
//! and its solutions, and the CBF guidance, are bit for bit what they are
//! when every keep-out is tested, on structures of many primitives near and
//! far, static and moving, in 2D and 3D; and bounds computed for another
//! start are never used.

use petrel_core::problem::{Keepout, PlanningProblem, StartBounds};
use petrel_core::projection::{true_violation, ProjectionSettings, Projector, StructuredProjector};
use petrel_core::safety::{cbf_condition, guidance_terms};
use petrel_core::trajectory::Trajectory;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const H: usize = 32;
const DT: f64 = 0.1;

/// `n` keep-outs scattered over a 20 m box around the drone at the centre,
/// a quarter of them moving, each with its own growing margin.
fn structure(rng: &mut ChaCha8Rng, dim: usize, n: usize) -> PlanningProblem {
    let p0 = vec![10.0; dim];
    let keepouts = (0..n)
        .map(|j| {
            let c: Vec<f64> = (0..dim).map(|_| rng.random_range(0.0..20.0)).collect();
            let v: Vec<f64> = (0..dim)
                .map(|_| if j % 4 == 0 { rng.random_range(-0.8..0.8) } else { 0.0 })
                .collect();
            let r = rng.random_range(0.5..1.5);
            let grow = rng.random_range(0.0..0.01);
            Keepout {
                centers: (0..=H)
                    .flat_map(|k| c.iter().zip(&v).map(move |(c, v)| c + v * DT * k as f64))
                    .collect(),
                required: (0..=H).map(|k| r + grow * k as f64).collect(),
            }
        })
        .collect();
    PlanningProblem {
        dim,
        horizon: H,
        dt: DT,
        u_max: 1.0,
        p0,
        goal: vec![18.0; dim],
        bounds_min: vec![0.0; dim],
        bounds_max: vec![20.0; dim],
        keepouts,
        cost_to_go: None,
        start: StartBounds::default(),
    }
    .with_start_bounds()
}

/// The same problem testing every keep-out.
fn unbounded(p: &PlanningProblem) -> PlanningProblem {
    PlanningProblem {
        start: StartBounds::default(),
        ..p.clone()
    }
}

/// Controls of norm up to `speed` (beyond the bound, like raw samples),
/// rolled out from `p_0`, and the positions disturbed by `jitter` (a
/// sample's positions tie only loosely to its controls).
fn trajectory(rng: &mut ChaCha8Rng, p: &PlanningProblem, speed: f64, jitter: f64) -> Trajectory {
    let controls: Vec<f64> = (0..H * p.dim).map(|_| rng.random_range(-speed..speed)).collect();
    let mut t = Trajectory::from_controls(&p.p0, controls, DT);
    for x in t.positions.iter_mut().skip(p.dim) {
        *x += rng.random_range(-jitter..=jitter);
    }
    t
}

/// A straight line from `p_0` whose last knot (its farthest) ends `depth`
/// inside keep-out `j` at that knot: the keep-out whose bound is closest to
/// the line's reach, where a bound too loose would skip a violation.
fn into(p: &PlanningProblem, j: usize, depth: f64) -> Trajectory {
    let o = &p.keepouts[j];
    let c = o.center(H);
    let d = petrel_core::geometry::dist(&p.p0, c);
    let along = (d - o.required[H] + depth) / d;
    let step: Vec<f64> =
        p.p0.iter()
            .zip(c)
            .map(|(a, b)| (b - a) * along / (H as f64 * DT))
            .collect();
    Trajectory::from_controls(&p.p0, (0..H).flat_map(|_| step.clone()).collect(), DT)
}

#[test]
fn the_judge_and_the_guidance_are_unchanged_by_the_bounds() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut pruned_somewhere = false;
    for dim in [2, 3] {
        for n in [5, 40, 120] {
            let with = structure(&mut rng, dim, n);
            let without = unbounded(&with);
            assert!(with.start_bounds().is_some() && without.start_bounds().is_none());
            for i in 0..40 {
                let (speed, jitter) = [(0.5, 0.0), (1.0, 0.0), (3.0, 0.5), (12.0, 2.0)][i % 4];
                let t = if i % 2 == 0 {
                    trajectory(&mut rng, &with, speed, jitter)
                } else {
                    into(&with, rng.random_range(0..n), rng.random_range(-0.3..0.3))
                };
                for dynamics in [true, false] {
                    let (a, b) = (
                        true_violation(&with, &t, dynamics),
                        true_violation(&without, &t, dynamics),
                    );
                    assert_eq!(
                        a.to_bits(),
                        b.to_bits(),
                        "judge, dim {dim}, {n} keep-outs, trajectory {i}"
                    );
                }
                let (a, b) = (
                    guidance_terms(&with, &t.controls, 0.2, 0.05, 10.0),
                    guidance_terms(&without, &t.controls, 0.2, 0.05, 10.0),
                );
                assert_eq!(a.cbf_violation.to_bits(), b.cbf_violation.to_bits());
                assert_eq!(
                    a.cbf_grad, b.cbf_grad,
                    "guidance, dim {dim}, {n} keep-outs, trajectory {i}"
                );
                assert_eq!(
                    cbf_condition(&with, &t.controls, 0.2, 10.0),
                    cbf_condition(&without, &t.controls, 0.2, 10.0)
                );
                // Some keep-outs really are out of the knots' reach.
                let bounds = with.start_bounds().expect("computed");
                pruned_somewhere |= (0..n).any(|j| bounds.min(j) > 2.0 * speed * H as f64 * DT);
            }
        }
    }
    assert!(
        pruned_somewhere,
        "no keep-out was ever beyond reach: the test tests nothing"
    );
}

#[test]
fn projections_are_unchanged_by_the_bounds() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let settings = ProjectionSettings::default();
    for dim in [2, 3] {
        let with = structure(&mut rng, dim, 100);
        let without = unbounded(&with);
        let (mut a, mut b) = (StructuredProjector::new(), StructuredProjector::new());
        for i in 0..24 {
            let target = if i % 2 == 0 {
                trajectory(&mut rng, &with, [0.8, 2.0, 6.0][i % 3], 0.3)
            } else {
                into(&with, rng.random_range(0..100), rng.random_range(-1.6..0.3))
            };
            let (ra, rb) = (
                a.project(&with, &settings, &target, None),
                b.project(&without, &settings, &target, None),
            );
            assert_eq!(ra.trajectory, rb.trajectory, "dim {dim}, target {i}");
            assert_eq!((ra.safe, ra.scp_iterations), (rb.safe, rb.scp_iterations));
            assert_eq!(ra.max_violation.to_bits(), rb.max_violation.to_bits());
            // Warm, at the previous projection, as the denoising loop does.
            let (wa, wb) = (
                a.project(&with, &settings, &target, Some(&ra.trajectory)),
                b.project(&without, &settings, &target, Some(&rb.trajectory)),
            );
            assert_eq!(wa.trajectory, wb.trajectory, "warm, dim {dim}, target {i}");
        }
    }
}

#[test]
fn bounds_of_another_start_or_structure_are_not_used() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let p = structure(&mut rng, 2, 20);
    let mut moved = p.clone();
    moved.p0[0] += 0.5;
    assert!(moved.start_bounds().is_none(), "a new p0 with the old bounds");
    let mut fewer = p.clone();
    fewer.keepouts.pop();
    assert!(fewer.start_bounds().is_none(), "a keep-out gone with the old bounds");
    assert!(moved.with_start_bounds().start_bounds().is_some());
}
