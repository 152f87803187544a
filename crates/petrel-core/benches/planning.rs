//! One whole planning call of the diffusion planners on two threads (the
//! defaults: B = 8, H = 32, K = 20), from the start of `scenarios/static.toml`
//! (its six jacket legs) toward its goal: the denoiser, the guidance and the
//! projections together, with the fork-joins between them. The anytime
//! deadline is off so that every call does the whole reverse process, and
//! the planner is reset before each call (the same noise, the same work):
//! a flight's first action, with no previous plan to start from, not an
//! average one (`petrel bench` times those).

use criterion::{criterion_group, criterion_main, Criterion};
use petrel_core::diffusion::planner::{load_model, DiffusionPlanner};
use petrel_core::diffusion::presets::preset;
use petrel_core::planner::{Observation, Planner};
use petrel_core::problem::MissionSpec;
use std::sync::Arc;

#[path = "support/static_scenario.rs"]
mod support;

fn bench(c: &mut Criterion) {
    let model = Arc::new(load_model(2, None).expect("the shipped 2D model"));
    let s = support::scenario();
    let forecast = support::forecast(&s, 32);
    let mission = MissionSpec::from(&s);
    let (position, goal) = (s.task.start.clone(), s.task.goal.clone());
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
