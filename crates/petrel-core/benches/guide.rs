//! The global guide's cost-to-go: the build of a 10 m x 10 m 2D grid at
//! 0.05 m with 10 discs (target <= 20 ms) and of a 10 m cube at 0.1 m with 15
//! spheres (target <= 500 ms), each solver; and the queries (value with
//! gradient, the subgoal 3.2 m along the geodesic).

use criterion::{criterion_group, criterion_main, Criterion};
use petrel_core::geometry::dist;
use petrel_core::guide::{CostToGo, GuideSettings, GuideSolver};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::time::Duration;

const INFLATION: f64 = 0.4;

/// `n` seeded obstacles in the 10 m box, clear of the goal.
fn world(dim: usize, n: usize, seed: u64) -> (Vec<(Vec<f64>, f64)>, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut goal = vec![5.0; dim];
    goal[0] = 9.0;
    let mut obstacles = Vec::new();
    while obstacles.len() < n {
        let c: Vec<f64> = (0..dim).map(|_| rng.random_range(1.0..9.0)).collect();
        let r = rng.random_range(0.3..1.0);
        if dist(&c, &goal) > r + INFLATION + 0.2 {
            obstacles.push((c, r));
        }
    }
    (obstacles, goal)
}

fn build(dim: usize, obstacles: &[(Vec<f64>, f64)], goal: &[f64], solver: GuideSolver) -> CostToGo {
    let settings = GuideSettings {
        solver,
        ..GuideSettings::default()
    };
    CostToGo::build(&vec![0.0; dim], &vec![10.0; dim], obstacles, INFLATION, goal, &settings).expect("a valid world")
}

fn bench(c: &mut Criterion) {
    let solvers = [
        ("fmm", GuideSolver::FastMarching),
        ("fmm2", GuideSolver::FastMarching2),
        ("dijkstra", GuideSolver::Dijkstra),
    ];
    let (obs2, goal2) = world(2, 10, 1);
    for (name, solver) in solvers {
        c.bench_function(&format!("guide_build/2d_10m_0.05_10obs/{name}"), |b| {
            b.iter(|| build(2, black_box(&obs2), &goal2, solver))
        });
    }
    let (obs3, goal3) = world(3, 15, 2);
    {
        let mut g = c.benchmark_group("guide_build_3d");
        g.sample_size(10).measurement_time(Duration::from_secs(6));
        for (name, solver) in solvers {
            g.bench_function(format!("3d_10m_0.1_15obs/{name}"), |b| {
                b.iter(|| build(3, black_box(&obs3), &goal3, solver))
            });
        }
    }
    for (dim, obs, goal) in [(2, &obs2, &goal2), (3, &obs3, &goal3)] {
        let guide = build(dim, obs, goal, GuideSolver::FastMarching);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let points: Vec<Vec<f64>> = (0..1000)
            .map(|_| (0..dim).map(|_| rng.random_range(0.0..10.0)).collect())
            .collect();
        let mut grad = vec![0.0; dim];
        c.bench_function(&format!("guide_query/{dim}d_value_and_gradient_x1000"), |b| {
            b.iter(|| {
                let mut s = 0.0;
                for p in &points {
                    s += guide.value_and_gradient(black_box(p), &mut grad);
                }
                s
            })
        });
        let starts: Vec<&Vec<f64>> = points
            .iter()
            .filter(|p| guide.distance_from(p).is_ok())
            .take(100)
            .collect();
        c.bench_function(&format!("guide_query/{dim}d_point_along_3.2m_x100"), |b| {
            b.iter(|| {
                let mut s = 0.0;
                for p in &starts {
                    s += guide.point_along(black_box(p), 3.2)[0];
                }
                s
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
