//! The Kalman filter, the tracker's forecast and the vector helpers: the
//! nalgebra code of the library against the hand-written code it replaced
//! (`tests/reference/`, verbatim), in one run. Also the joint-state form
//! (`SMatrix<6, 6>` state covariance, `3 x 3` innovation) against the
//! per-axis `Matrix2` form the library uses.
//!
//! `cargo bench -p petrel-core --bench kalman`

#[path = "../tests/reference/mod.rs"]
mod reference;

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
use petrel_core::geometry::{dist, dot, norm, perpendicular};
use petrel_core::prediction::{KalmanTracker, ObstaclePredictor, TrackerSettings};
use petrel_core::sim::Measurement;
use petrel_core::tracker::{AssociatingTracker, AssociationSettings};
use rand::{Rng, SeedableRng};
use reference::{old_dist, old_dot, old_norm, old_perpendicular, OldAssociatingTracker, OldKalmanTracker};

/// `frames` measurement frames of `n` obstacles in `dim` axes at 10 Hz.
fn frames(dim: usize, n: usize, count: usize, noise: f64) -> Vec<Vec<Measurement>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let orbits: Vec<(Vec<f64>, f64, f64)> = (0..n)
        .map(|o| {
            let c = (0..dim).map(|a| 3.0 * o as f64 + a as f64).collect();
            (c, rng.random_range(0.5..1.5), rng.random_range(0.3..1.0))
        })
        .collect();
    (0..count)
        .map(|k| {
            let t = k as f64 * 0.1;
            orbits
                .iter()
                .enumerate()
                .map(|(o, (c, r, w))| {
                    let mut p = c.clone();
                    p[0] += r * (w * t).cos();
                    p[1] += r * (w * t).sin();
                    p.iter_mut().for_each(|x| *x += rng.random_range(-1.0..1.0) * noise);
                    Measurement {
                        id: o,
                        position: p,
                        radius: 0.4,
                    }
                })
                .collect()
        })
        .collect()
}

fn bench_kalman(c: &mut Criterion) {
    for dim in [2, 3] {
        let fr = frames(dim, 5, 200, 0.02);
        let mut new = KalmanTracker::new(TrackerSettings::default(), 0.02);
        let mut old = OldKalmanTracker::new(TrackerSettings::default(), 0.02);
        // observe: one predict + update of 5 obstacles (dim axes each).
        let mut ko = 0usize;
        c.bench_function(&format!("kalman/observe_5obs_{dim}d/old"), |b| {
            b.iter(|| {
                ko += 1;
                old.observe(ko as f64 * 0.1, black_box(&fr[ko % fr.len()]));
            })
        });
        let mut kn = 0usize;
        c.bench_function(&format!("kalman/observe_5obs_{dim}d/nalgebra"), |b| {
            b.iter(|| {
                kn += 1;
                new.observe(kn as f64 * 0.1, black_box(&fr[kn % fr.len()]));
            })
        });
        // forecast: 5 obstacles over H = 32, from the last measurement.
        let (to, tn) = (ko as f64 * 0.1, kn as f64 * 0.1);
        c.bench_function(&format!("kalman/forecast_5obs_{dim}d_h32/old"), |b| {
            b.iter(|| old.forecast(black_box(to), 32, 0.1))
        });
        c.bench_function(&format!("kalman/forecast_5obs_{dim}d_h32/nalgebra"), |b| {
            b.iter(|| new.forecast(black_box(tn), 32, 0.1))
        });
    }
}

fn bench_tracker(c: &mut Criterion) {
    for dim in [2, 3] {
        let fr = frames(dim, 5, 60, 0.005);
        let s = AssociationSettings::default();
        let mut new = AssociatingTracker::new(s.clone(), 0.005);
        let mut old = OldAssociatingTracker::new(s, 0.005);
        for (k, f) in fr.iter().enumerate() {
            new.observe(k as f64 * 0.1, f);
            old.observe(k as f64 * 0.1, f);
        }
        let t = (fr.len() - 1) as f64 * 0.1;
        // The forecast fits a circle to each track's 30 positions.
        c.bench_function(&format!("tracker/forecast_5obs_{dim}d_h32/old"), |b| {
            b.iter(|| old.forecast(black_box(t), 32, 0.1))
        });
        c.bench_function(&format!("tracker/forecast_5obs_{dim}d_h32/nalgebra"), |b| {
            b.iter(|| new.forecast(black_box(t), 32, 0.1))
        });
    }
}

/// The library's per-axis filter (a copy of `prediction.rs`'s private
/// `AxisFilter`), for the comparison with the joint-state form.
#[derive(Clone)]
struct AxisFilter {
    x: Vector2<f64>,
    p: Matrix2<f64>,
}

impl AxisFilter {
    fn predict(&mut self, dt: f64, q: f64) {
        let f = Matrix2::new(1.0, dt, 0.0, 1.0);
        let noise = Matrix2::new(q * dt.powi(3) / 3.0, q * dt * dt / 2.0, q * dt * dt / 2.0, q * dt);
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + noise;
    }

    fn update(&mut self, z: f64, r: f64) {
        let hp = self.p.row(0).into_owned();
        let s = hp[0] + r;
        let gain = self.p.column(0) / s;
        self.x += gain * (z - self.x[0]);
        self.p -= gain * hp;
    }
}

/// The joint constant-velocity filter: state `[positions; velocities]` of
/// size `N = 2 M`, `M` positions measured.
#[derive(Clone)]
struct JointFilter<const N: usize, const M: usize> {
    x: SVector<f64, N>,
    p: SMatrix<f64, N, N>,
}

impl<const N: usize, const M: usize> JointFilter<N, M> {
    fn new(z: &[f64], r: f64, v0: f64) -> Self {
        let mut x = SVector::<f64, N>::zeros();
        let mut p = SMatrix::<f64, N, N>::zeros();
        for a in 0..M {
            x[a] = z[a];
            p[(a, a)] = r;
            p[(M + a, M + a)] = v0;
        }
        JointFilter { x, p }
    }

    fn predict(&mut self, dt: f64, q: f64) {
        let mut f = SMatrix::<f64, N, N>::identity();
        let mut noise = SMatrix::<f64, N, N>::zeros();
        for a in 0..M {
            f[(a, M + a)] = dt;
            noise[(a, a)] = q * dt.powi(3) / 3.0;
            noise[(a, M + a)] = q * dt * dt / 2.0;
            noise[(M + a, a)] = q * dt * dt / 2.0;
            noise[(M + a, M + a)] = q * dt;
        }
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + noise;
    }

    fn update(&mut self, z: &SVector<f64, M>, r: f64) {
        let mut h = SMatrix::<f64, M, N>::zeros();
        for a in 0..M {
            h[(a, a)] = 1.0;
        }
        let hp = h * self.p;
        let s = hp * h.transpose() + SMatrix::<f64, M, M>::identity() * r;
        let chol = s.cholesky().expect("S is positive definite");
        // K = P H' S^-1 = (S^-1 H P)'.
        let gain = chol.solve(&hp).transpose();
        self.x += gain * (z - h * self.x);
        self.p -= gain * hp;
    }
}

fn bench_joint(c: &mut Criterion) {
    let (q, r, dt) = (0.5, 1e-4, 0.1);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
    let zs: Vec<[f64; 3]> = (0..256)
        .map(|k| {
            let t = k as f64 * dt;
            [t.cos() + rng.random_range(-0.01..0.01), t.sin(), 0.3 * t]
        })
        .collect();
    for dim in [2usize, 3] {
        let mut axes: Vec<AxisFilter> = (0..dim)
            .map(|a| AxisFilter {
                x: Vector2::new(zs[0][a], 0.0),
                p: Matrix2::new(r, 0.0, 0.0, 1.0),
            })
            .collect();
        let mut k = 0usize;
        c.bench_function(&format!("kalman/predict_update_{dim}d/per_axis_matrix2"), |b| {
            b.iter(|| {
                k += 1;
                let z = &zs[k % zs.len()];
                for (a, f) in axes.iter_mut().enumerate() {
                    f.predict(black_box(dt), q);
                    f.update(z[a], r);
                }
            })
        });
        black_box(&axes);
    }
    let mut j2 = JointFilter::<4, 2>::new(&zs[0], r, 1.0);
    let mut k = 0usize;
    c.bench_function("kalman/predict_update_2d/joint_smatrix4", |b| {
        b.iter(|| {
            k += 1;
            let z = &zs[k % zs.len()];
            j2.predict(black_box(dt), q);
            j2.update(&SVector::<f64, 2>::new(z[0], z[1]), r);
        })
    });
    let mut j3 = JointFilter::<6, 3>::new(&zs[0], r, 1.0);
    let mut k = 0usize;
    c.bench_function("kalman/predict_update_3d/joint_smatrix6", |b| {
        b.iter(|| {
            k += 1;
            let z = &zs[k % zs.len()];
            j3.predict(black_box(dt), q);
            j3.update(&SVector::<f64, 3>::new(z[0], z[1], z[2]), r);
        })
    });
    black_box((&j2.x, &j3.x));
}

fn bench_geometry(c: &mut Criterion) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    for dim in [2, 3] {
        let pts: Vec<f64> = (0..1024 * dim).map(|_| rng.random_range(-5.0..5.0)).collect();
        let units: Vec<f64> = pts
            .chunks(dim)
            .flat_map(|p| {
                let n = old_norm(p);
                p.iter().map(move |x| x / n)
            })
            .collect();
        type Pair = (
            fn(&[f64]) -> f64,
            fn(&[f64], &[f64]) -> f64,
            fn(&[f64], &[f64]) -> f64,
            fn(&[f64]) -> Vec<f64>,
        );
        let impls: [(&str, Pair); 2] = [
            ("old", (old_norm, old_dist, old_dot, old_perpendicular)),
            ("nalgebra", (norm, dist, dot, perpendicular)),
        ];
        for (name, (n, d, o, p)) in impls {
            c.bench_function(&format!("geometry/norm_dist_dot_{dim}d_x1024/{name}"), |b| {
                b.iter(|| {
                    let mut s = 0.0;
                    for (a, bb) in pts.chunks(dim).zip(pts.chunks(dim).skip(1)) {
                        s += n(black_box(a)) + d(a, bb) + o(a, bb);
                    }
                    s
                })
            });
            c.bench_function(&format!("geometry/perpendicular_{dim}d_x1024/{name}"), |b| {
                b.iter(|| units.chunks(dim).map(|t| p(black_box(t))[0]).sum::<f64>())
            });
        }
    }
}

/// Old and new alternating in rounds of 20k calls, min and median per call
/// (`KALMAN_INTERLEAVED=1`): on a loaded machine the criterion rows, run one
/// after the other, drift more than the difference.
fn interleaved(_c: &mut Criterion) {
    if std::env::var("KALMAN_INTERLEAVED").is_err() {
        return;
    }
    let stats = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (v[0], v[v.len() / 2])
    };
    for dim in [2, 3] {
        let fr = frames(dim, 5, 200, 0.02);
        let mut new = KalmanTracker::new(TrackerSettings::default(), 0.02);
        let mut old = OldKalmanTracker::new(TrackerSettings::default(), 0.02);
        let (mut k, n) = (0usize, 20_000);
        let (mut to, mut tn, mut fo, mut fn_) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for _ in 0..41 {
            let k0 = k;
            let t = std::time::Instant::now();
            for i in 0..n {
                old.observe((k0 + i) as f64 * 0.1, black_box(&fr[(k0 + i) % fr.len()]));
            }
            to.push(t.elapsed().as_nanos() as f64 / n as f64);
            let t = std::time::Instant::now();
            for i in 0..n {
                new.observe((k0 + i) as f64 * 0.1, black_box(&fr[(k0 + i) % fr.len()]));
            }
            tn.push(t.elapsed().as_nanos() as f64 / n as f64);
            k += n;
            let now = k as f64 * 0.1;
            let t = std::time::Instant::now();
            for _ in 0..n / 10 {
                black_box(old.forecast(black_box(now), 32, 0.1));
            }
            fo.push(t.elapsed().as_nanos() as f64 / (n / 10) as f64);
            let t = std::time::Instant::now();
            for _ in 0..n / 10 {
                black_box(new.forecast(black_box(now), 32, 0.1));
            }
            fn_.push(t.elapsed().as_nanos() as f64 / (n / 10) as f64);
        }
        for (name, o, nw) in [("observe_5obs", to, tn), ("forecast_5obs_h32", fo, fn_)] {
            let ((omin, omed), (nmin, nmed)) = (stats(o), stats(nw));
            println!(
                "interleaved kalman/{name}_{dim}d: old min {omin:.1} ns median {omed:.1} ns, nalgebra min {nmin:.1} ns median {nmed:.1} ns"
            );
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(std::time::Duration::from_secs(1))
        .measurement_time(std::time::Duration::from_secs(3));
    targets = interleaved, bench_kalman, bench_tracker, bench_joint, bench_geometry
}
criterion_main!(benches);
