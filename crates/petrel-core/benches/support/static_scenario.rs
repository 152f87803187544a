//! `scenarios/static.toml` for the benches: the scenario, and its static
//! obstacles as a forecast known exactly.

use petrel_core::prediction::{ObstacleForecast, PredictedObstacle};
use petrel_core::scenario::{ObstacleKind, Scenario};

pub fn scenario() -> Scenario {
    Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenarios/static.toml")).expect("scenarios/static.toml")
}

/// The scenario's static obstacles as a forecast over `h` steps, known exactly.
pub fn forecast(s: &Scenario, h: usize) -> ObstacleForecast {
    let obstacles = s
        .obstacles
        .iter()
        .enumerate()
        .filter_map(|(id, o)| match &o.kind {
            ObstacleKind::Static { center } => Some(PredictedObstacle {
                id,
                radius: o.radius,
                centers: (0..=h).flat_map(|_| center.clone()).collect(),
                sigma: vec![0.0; h + 1],
            }),
            _ => None,
        })
        .collect();
    ObstacleForecast {
        dim: s.dim,
        horizon: h,
        dt: s.dt,
        obstacles,
    }
}
