//! One whole planning call of the diffusion planners on two threads (the
//! defaults: B = 8, H = 32, K = 20), from the start of `scenarios/static.toml`
//! (its six jacket legs) toward its goal: the denoiser, the guidance and the
//! projections together, with the fork-joins between them. The anytime
//! deadline is off so that every call does the whole reverse process, and
//! the planner is reset before each call (the same noise, the same work).

use criterion::{criterion_group, criterion_main, Criterion};
use petrel_core::diffusion::planner::{load_model, DiffusionPlanner};
use petrel_core::diffusion::presets::preset;
use petrel_core::planner::{Observation, Planner};
use petrel_core::prediction::{ObstacleForecast, PredictedObstacle};
use petrel_core::problem::MissionSpec;
use std::sync::Arc;

/// The legs of `scenarios/static.toml`: centre and radius.
const LEGS: [([f64; 2], f64); 6] = [
    ([3.0, 5.0], 0.8),
    ([5.2, 3.9], 0.7),
    ([5.2, 6.2], 0.7),
    ([7.4, 5.1], 0.8),
    ([6.3, 1.9], 0.6),
    ([6.3, 8.1], 0.6),
];

fn bench(c: &mut Criterion) {
    let model = Arc::new(load_model(2, None).expect("the shipped 2D model"));
    let horizon = 32;
    let forecast = ObstacleForecast {
        dim: 2,
        horizon,
        dt: 0.1,
        obstacles: LEGS
            .iter()
            .enumerate()
            .map(|(id, (centre, radius))| PredictedObstacle {
                id,
                radius: *radius,
                centers: (0..=horizon).flat_map(|_| *centre).collect(),
                sigma: vec![0.0; horizon + 1],
            })
            .collect(),
    };
    let mission = MissionSpec {
        dim: 2,
        dt: 0.1,
        u_max: 1.0,
        robot_radius: 0.2,
        safety_margin: 0.2,
        bounds_min: vec![0.0; 2],
        bounds_max: vec![10.0; 2],
        goal_tolerance: 0.3,
        wind: 0.0,
        gust: 0.0,
        tau: 0.0,
    };
    let (position, goal) = ([0.5, 5.0], [9.5, 5.0]);
    let obs = Observation {
        time: 0.0,
        position: &position,
        goal: &goal,
        forecast: &forecast,
    };
    for name in ["dsafempc", "dpcc-r"] {
        let mut settings = preset(name).unwrap();
        settings.projection_threads = 2;
        settings.anytime.deadline_fraction = f64::INFINITY;
        settings.anytime.evasion_deadline_fraction = f64::INFINITY;
        let mut planner = DiffusionPlanner::new(name, settings).unwrap();
        planner.set_model(model.clone());
        c.bench_function(&format!("plan/{name}_static_2_threads"), |b| {
            b.iter(|| {
                planner.reset(0);
                planner.plan(&mission, &obs).unwrap().safe
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
