//! One MPC projection (paper eq. 2) with Clarabel: 2D, H = 32, 5 obstacles and
//! 3D, H = 32, 20 obstacles, from seeded warm starts that cut through obstacles
//! and break the control bound.

use petrel_core::geometry::dist;
use petrel_core::problem::{Keepout, PlanningProblem};
use petrel_core::projection::{ClarabelProjector, ProjectionSettings, Projector};
use petrel_core::trajectory::Trajectory;
use rand::{Rng, SeedableRng};

fn instance(dim: usize, n_obs: usize, seed: u64) -> (PlanningProblem, Trajectory) {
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
    };
    (problem, t)
}
fn main() {
    for (dim, n) in [(2, 5), (3, 20)] {
        for iters in [4, 8, 16] {
            for pen in [1e2, 1e3] {
                let settings = ProjectionSettings {
                    scp_iterations: iters,
                    slack_penalty: pen,
                    ..Default::default()
                };
                let mut proj = ClarabelProjector::new();
                let mut safe = 0;
                let t0 = std::time::Instant::now();
                let mut st = std::collections::BTreeMap::new();
                for s in 0..50 {
                    let (p, t) = instance(dim, n, s);
                    let r = proj.project(&p, &settings, &t, None);
                    safe += r.safe as usize;
                    *st.entry(format!("{:?}", r.status)).or_insert(0) += 1;
                }
                println!(
                    "dim {dim} iters {iters} pen {pen}: safe {safe}/50 {:?} {:.2} ms/proj, {} qps",
                    st,
                    t0.elapsed().as_secs_f64() * 1e3 / 50.0,
                    proj.qp_solves
                );
            }
        }
    }
}
