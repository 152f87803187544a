//! One MPC projection (paper eq. 2) with Clarabel: 2D, H = 32, 5 obstacles,
//! 3D, H = 32, 20 obstacles, and the same with 80 static ones out of reach,
//! or with a deck of 80 overhead (within the horizon's reach from `p_0`, out
//! of the neighbourhood of the line), from seeded warm starts that cut through obstacles
//! and break the control bound, cold, warm (a perturbed projection as the
//! target) and as the denoising loop calls it (linearised at the previous
//! projection).

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use petrel_core::geometry::dist;
use petrel_core::problem::{Keepout, PlanningProblem};
use petrel_core::projection::{ClarabelProjector, LeastViolation, ProjectionSettings, Projector, StructuredProjector};
use petrel_core::trajectory::Trajectory;
use rand::{Rng, SeedableRng};

/// `n_obs` obstacles near the line, `n_far` static spheres beyond
/// x = 7.5 m, out of the horizon's reach from `p_0` (as most of a large
/// structure is), and a deck of `n_deck` static spheres 3 m above the line
/// (3D; an 8-wide grid 0.9 m apart from x = 1 m): within the reach, outside
/// the neighbourhood.
fn instance(dim: usize, n_obs: usize, n_far: usize, n_deck: usize, seed: u64) -> (PlanningProblem, Trajectory) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let h = 32;
    let dt = 0.1;
    let p0: Vec<f64> = (0..dim).map(|a| if a == 0 { 1.0 } else { 5.0 }).collect();
    let goal: Vec<f64> = (0..dim).map(|a| if a == 0 { 9.0 } else { 5.0 }).collect();
    let mut keepouts = Vec::new();
    while keepouts.len() < n_obs {
        // Obstacles near the straight line, so that the warm start cuts through them.
        let c: Vec<f64> = (0..dim)
            .map(|a| {
                if a == 0 {
                    rng.random_range(2.0..5.0)
                } else {
                    5.0 + rng.random_range(-1.5..1.5)
                }
            })
            .collect();
        let req = rng.random_range(0.5..0.9);
        if dist(&c, &p0) > req + 0.3 {
            let v: Vec<f64> = (0..dim).map(|_| rng.random_range(-0.3..0.3)).collect();
            keepouts.push(Keepout {
                centers: (0..=h)
                    .flat_map(|k| c.iter().zip(&v).map(move |(ci, vi)| ci + vi * dt * k as f64))
                    .collect(),
                required: vec![req; h + 1],
            });
        }
    }
    for _ in 0..n_far {
        let c: Vec<f64> = (0..dim)
            .map(|a| {
                if a == 0 {
                    rng.random_range(7.5..10.0)
                } else {
                    rng.random_range(0.0..10.0)
                }
            })
            .collect();
        keepouts.push(Keepout {
            centers: (0..=h).flat_map(|_| c.clone()).collect(),
            required: vec![rng.random_range(0.5..0.9); h + 1],
        });
    }
    for j in 0..n_deck {
        let c = vec![1.0 + 0.9 * (j / 8) as f64, 1.85 + 0.9 * (j % 8) as f64, 8.0];
        keepouts.push(Keepout {
            centers: (0..=h).flat_map(|_| c.clone()).collect(),
            required: vec![0.6; h + 1],
        });
    }
    let mut t = Trajectory::straight_line(&p0, &goal, h, dt, 1.0);
    for u in t.controls.iter_mut() {
        *u *= 1.4; // beyond the bound
    }
    for x in t.positions.iter_mut().skip(dim) {
        *x += rng.random_range(-0.1..0.1);
    }
    let problem = PlanningProblem {
        dim,
        horizon: h,
        dt,
        u_max: 1.0,
        p0,
        goal,
        bounds_min: vec![0.0; dim],
        bounds_max: vec![10.0; dim],
        keepouts,
        cost_to_go: None,
        start: Default::default(),
    }
    .with_start_bounds();
    (problem, t)
}

fn bench(c: &mut Criterion) {
    let settings = ProjectionSettings::default();
    for (name, dim, n, far, deck) in [
        ("2d_h32_5obs", 2, 5, 0, 0),
        ("3d_h32_20obs", 3, 20, 0, 0),
        ("3d_h32_20obs_80far", 3, 20, 80, 0),
        ("3d_h32_20obs_80deck", 3, 20, 0, 80),
    ] {
        let instances: Vec<_> = (0..50).map(|s| instance(dim, n, far, deck, s)).collect();
        // `structured-clarabel-lv`: the structured projector with
        // Clarabel's least-violation QP (`least_violation = "clarabel"`, the
        // default before the structured solver's L1 one).
        let lv = ProjectionSettings {
            least_violation: LeastViolation::Clarabel,
            ..settings.clone()
        };
        let mut projectors: Vec<(&str, Box<dyn Projector>, &ProjectionSettings)> = vec![
            ("structured", Box::new(StructuredProjector::new()), &settings),
            ("structured-clarabel-lv", Box::new(StructuredProjector::new()), &lv),
        ];
        if deck == 0 {
            projectors.insert(0, ("clarabel", Box::new(ClarabelProjector::new()), &settings));
        }
        for (solver, mut proj, settings) in projectors {
            let safe = instances
                .iter()
                .filter(|(p, t)| proj.project(p, settings, t, None).safe)
                .count();
            eprintln!("{name}/{solver}: {safe}/50 instances projected safe");
            let mut i = 0;
            c.bench_function(&format!("projection/{name}/{solver}"), |b| {
                b.iter_batched(
                    || {
                        i = (i + 1) % instances.len();
                        &instances[i]
                    },
                    |(p, t)| proj.project(p, settings, t, None),
                    BatchSize::SmallInput,
                )
            });
            // The warm case of the denoising loop: the target is already a
            // projected trajectory plus a small perturbation.
            let warm: Vec<_> = instances
                .iter()
                .map(|(p, t)| {
                    let mut r = proj.project(p, settings, t, None).trajectory;
                    for (j, u) in r.controls.iter_mut().enumerate() {
                        *u += 0.05 * ((j * 7919 % 13) as f64 / 13.0 - 0.5);
                    }
                    (p.clone(), r)
                })
                .collect();
            let mut i = 0;
            c.bench_function(&format!("projection/{name}/{solver}/warm"), |b| {
                b.iter_batched(
                    || {
                        i = (i + 1) % warm.len();
                        &warm[i]
                    },
                    |(p, t)| proj.project(p, settings, t, None),
                    BatchSize::SmallInput,
                )
            });
            // As the denoising loop calls it: the perturbed target linearised
            // at the previous projection (the candidate's last step).
            let lin: Vec<_> = instances
                .iter()
                .zip(&warm)
                .map(|((p, t), (_, target))| (p.clone(), target.clone(), proj.project(p, settings, t, None).trajectory))
                .collect();
            let mut i = 0;
            c.bench_function(&format!("projection/{name}/{solver}/warm-lin"), |b| {
                b.iter_batched(
                    || {
                        i = (i + 1) % lin.len();
                        &lin[i]
                    },
                    |(p, t, w)| proj.project(p, settings, t, Some(w)),
                    BatchSize::SmallInput,
                )
            });
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
