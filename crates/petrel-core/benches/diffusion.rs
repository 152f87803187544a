//! One denoiser call (batch 1 and B = 8; the inference pass and candle's) and one guided step (eq. 1 on the
//! eight candidates' clean estimates), on the shipped 2D model, and on the 100 spheres of a platform deck in 3D.

use criterion::{criterion_group, criterion_main, Criterion};
use petrel_core::diffusion::planner::load_model;
use petrel_core::problem::{Keepout, PlanningProblem};
use petrel_core::safety::{guidance_terms_into, GuidanceScratch};

fn bench(c: &mut Criterion) {
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let model = load_model(2, None).expect("the shipped 2D model");
    let d = model.layout().len();
    // Batch 4: one thread's share of B = 8 on the planner's two threads.
    for b in [1usize, 4, 8] {
        let x = vec![0.1f32; b * d];
        let cond = [0.8f32, 0.0].repeat(b);
        c.bench_function(&format!("denoiser/batch{b}"), |bn| {
            bn.iter(|| model.predict_eps(&x, 10, &cond, b).unwrap())
        });
        if b == 4 {
            continue;
        }
        c.bench_function(&format!("denoiser_candle/batch{b}"), |bn| {
            bn.iter(|| model.predict_eps_candle(&x, 10, &cond, b).unwrap())
        });
    }
    let h = 32;
    let controls: Vec<Vec<f64>> = (0..8)
        .map(|k| {
            (0..h * 2)
                .map(|i| if i % 2 == 0 { 0.9 } else { 0.05 * k as f64 })
                .collect()
        })
        .collect();
    // Six discs on the way, then the same with 94 more of a structure out
    // of the horizon's reach (a 20 m wide grid beyond x = 12 m).
    for (name, far) in [("", 0usize), ("_94far", 94)] {
        let mut keepouts: Vec<Keepout> = (0..6)
            .map(|j| Keepout {
                centers: (0..=h).flat_map(|_| [2.0 + j as f64, 5.0 + (j % 2) as f64]).collect(),
                required: vec![1.1; h + 1],
            })
            .collect();
        keepouts.extend((0..far).map(|j| {
            Keepout {
                centers: (0..=h)
                    .flat_map(|_| [12.0 + (j % 10) as f64, -5.0 + 2.0 * (j / 10) as f64])
                    .collect(),
                required: vec![1.1; h + 1],
            }
        }));
        let problem = PlanningProblem {
            dim: 2,
            horizon: h,
            dt: 0.1,
            u_max: 1.0,
            p0: vec![0.5, 5.0],
            goal: vec![9.5, 5.0],
            bounds_min: vec![-10.0; 2],
            bounds_max: vec![30.0; 2],
            keepouts,
            cost_to_go: None,
            start: Default::default(),
        }
        .with_start_bounds();
        c.bench_function(&format!("guided_step/cbf_clf_8_candidates{name}"), |bn| {
            // One scratch across the candidates and the iterations, as each
            // of the planner's threads keeps one.
            let mut scratch = GuidanceScratch::default();
            bn.iter(|| {
                controls
                    .iter()
                    .map(|u| guidance_terms_into(&problem, u, 0.2, 0.05, 10.0, &mut scratch).0)
                    .sum::<f64>()
            })
        });
    }
    // Under the platform deck of scenarios/own/deck-3d.toml (3D): 80 spheres
    // overhead in a 10 x 8 grid, four legs of five, the drone beside the
    // first leg on the line to the goal: most of the deck is within the
    // log-sum-exp's reach of every knot.
    let mut deck: Vec<[f64; 3]> = (0..80)
        .map(|j| [1.0 + 0.9 * (j / 8) as f64, 1.35 + 0.9 * (j % 8) as f64, 6.0])
        .collect();
    for (x, y) in [(3.5, 5.0), (6.5, 5.0), (2.0, 2.0), (8.0, 8.0)] {
        deck.extend((0..5).map(|i| [x, y, 0.5 + 1.1 * i as f64]));
    }
    let problem = PlanningProblem {
        dim: 3,
        horizon: h,
        dt: 0.1,
        u_max: 1.0,
        p0: vec![2.4, 5.0, 4.2],
        goal: vec![9.2, 5.0, 4.2],
        bounds_min: vec![0.0; 3],
        bounds_max: vec![10.0, 10.0, 7.0],
        keepouts: deck
            .iter()
            .map(|c| Keepout {
                centers: (0..=h).flat_map(|_| *c).collect(),
                required: vec![0.9; h + 1],
            })
            .collect(),
        cost_to_go: None,
        start: Default::default(),
    }
    .with_start_bounds();
    let controls: Vec<Vec<f64>> = (0..8)
        .map(|k| {
            (0..h * 3)
                .map(|i| match i % 3 {
                    0 => 0.9,
                    1 => 0.1 * (k as f64 - 3.5),
                    _ => 0.02 * k as f64,
                })
                .collect()
        })
        .collect();
    c.bench_function("guided_step/cbf_clf_8_candidates_deck100_3d", |bn| {
        let mut scratch = GuidanceScratch::default();
        bn.iter(|| {
            controls
                .iter()
                .map(|u| guidance_terms_into(&problem, u, 0.2, 0.05, 10.0, &mut scratch).0)
                .sum::<f64>()
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
