//! The nalgebra versions of the Kalman filter (prediction, and through it the
//! relay and the tracker), the circle fit and the vector helpers against the
//! hand-written code they replaced (kept verbatim in `reference/`), on random
//! sequences: the estimates and forecasts agree to 1e-12 relative, the vector
//! helpers bit for bit.

#[path = "reference/mod.rs"]
mod reference;

use petrel_core::geometry::{dist, dot, norm, perpendicular};
use petrel_core::prediction::{KalmanTracker, ObstacleForecast, ObstaclePredictor, TrackerSettings};
use petrel_core::relay::RelaySettings;
use petrel_core::sim::Measurement;
use petrel_core::tracker::{fit_circle, AssociatingTracker, AssociationSettings};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reference::{
    old_dist, old_dot, old_fit_circle, old_norm, old_perpendicular, OldAssociatingTracker, OldKalmanTracker,
};

const REL: f64 = 1e-12;

/// `|a - b| / max(|a|, |b|)` (0 when both are 0).
fn rel(a: f64, b: f64) -> f64 {
    let s = a.abs().max(b.abs());
    if s == 0.0 {
        0.0
    } else {
        (a - b).abs() / s
    }
}

/// `|a - b| / max(|a|, |b|)` of two vectors.
fn vec_rel(a: &[f64], b: &[f64]) -> f64 {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let s = old_norm(a).max(old_norm(b));
    if s == 0.0 {
        0.0
    } else {
        old_norm(&d) / s
    }
}

fn max_rel(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| rel(*x, *y)).fold(0.0, f64::max)
}

/// The worst relative differences seen, per quantity.
#[derive(Default, Debug)]
struct Worst {
    /// Position estimates and forecast centres (|dp| / |p| per step).
    positions: f64,
    /// Velocity estimates (|dv| / |v|).
    velocities: f64,
    /// Forecast standard deviations (per entry).
    sigma: f64,
}

impl std::fmt::Display for Worst {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(
            f,
            "positions {:.2e}, velocities {:.2e}, sigma {:.2e}",
            self.positions, self.velocities, self.sigma
        )
    }
}

impl Worst {
    fn merge(&mut self, o: &Worst) {
        self.positions = self.positions.max(o.positions);
        self.velocities = self.velocities.max(o.velocities);
        self.sigma = self.sigma.max(o.sigma);
    }

    fn forecast(&mut self, new: &ObstacleForecast, old: &ObstacleForecast) {
        assert_eq!(
            (new.dim, new.horizon, new.obstacles.len()),
            (old.dim, old.horizon, old.obstacles.len())
        );
        for (n, o) in new.obstacles.iter().zip(&old.obstacles) {
            assert_eq!((n.id, n.radius), (o.id, o.radius));
            for (a, b) in n.centers.chunks(new.dim).zip(o.centers.chunks(old.dim)) {
                self.positions = self.positions.max(vec_rel(a, b));
            }
            self.sigma = self.sigma.max(max_rel(&n.sigma, &o.sigma));
        }
    }
}

/// Obstacles on random straight or turning paths, measured with noise at
/// random intervals (some repeated stamps, some obstacles skipped, new ones
/// appearing); every few steps both trackers forecast.
fn kalman_sequence(seed: u64, dim: usize, mut settings: TrackerSettings, noise: f64, steps: usize) -> Worst {
    // The reference predates the evidence of stillness (issue 12): the
    // filter and its forecast are compared without it.
    settings.evidence = false;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut new = KalmanTracker::new(settings.clone(), noise);
    let mut old = OldKalmanTracker::new(settings, noise);
    let n_obs = rng.random_range(1..6);
    let mut pos: Vec<Vec<f64>> = (0..n_obs)
        .map(|_| (0..dim).map(|_| rng.random_range(-10.0..10.0)).collect())
        .collect();
    let mut vel: Vec<Vec<f64>> = (0..n_obs)
        .map(|_| (0..dim).map(|_| rng.random_range(-1.5..1.5)).collect())
        .collect();
    let mut time = rng.random_range(0.0..100.0);
    let mut worst = Worst::default();
    for step in 0..steps {
        let dt = match rng.random_range(0..10) {
            0 => 0.0,
            1 => rng.random_range(0.2..1.0),
            _ => rng.random_range(0.005..0.15),
        };
        time += dt;
        let mut ms = Vec::new();
        for o in 0..n_obs {
            for a in 0..dim {
                vel[o][a] += rng.random_range(-0.3..0.3) * dt;
                pos[o][a] += vel[o][a] * dt;
            }
            // Obstacle o is seen from step 5 o on, and missed now and then.
            if step >= 5 * o && rng.random_range(0..8) != 0 {
                ms.push(Measurement {
                    id: 10 + o,
                    position: pos[o]
                        .iter()
                        .map(|x| x + rng.random_range(-1.0..1.0) * noise.max(0.01))
                        .collect(),
                    radius: 0.3 + 0.1 * o as f64,
                });
            }
        }
        new.observe(time, &ms);
        old.observe(time, &ms);
        for o in 0..n_obs {
            match (new.estimate(10 + o), old.estimate(10 + o)) {
                (Some((pn, vn)), Some((po, vo))) => {
                    worst.positions = worst.positions.max(vec_rel(&pn, &po));
                    worst.velocities = worst.velocities.max(vec_rel(&vn, &vo));
                }
                (None, None) => {}
                (a, b) => panic!("track {o}: {a:?} vs {b:?}"),
            }
        }
        if step % 7 == 0 {
            let (h, fdt, ahead) = (
                rng.random_range(0..40),
                rng.random_range(0.05..0.2),
                rng.random_range(0.0..0.5),
            );
            worst.forecast(&new.forecast(time + ahead, h, fdt), &old.forecast(time + ahead, h, fdt));
        }
    }
    worst
}

#[test]
fn kalman_tracker_matches_the_hand_written_filter() {
    let relay = RelaySettings::default().filter;
    let slow = TrackerSettings {
        accel_noise: 0.002,
        ..TrackerSettings::default()
    };
    let mut worst = Worst::default();
    for seed in 0..40 {
        for dim in [2, 3] {
            for (settings, noise) in [
                (TrackerSettings::default(), 0.05),
                (TrackerSettings::default(), 0.0),
                (relay.clone(), 0.0),
                (slow.clone(), 0.1),
            ] {
                worst.merge(&kalman_sequence(seed, dim, settings, noise, 300));
            }
        }
    }
    eprintln!("kalman: worst relative differences: {worst}");
    // The estimates (state x of every axis filter) to 1e-12 relative.
    assert!(worst.positions < REL && worst.velocities < REL, "{worst}");
    // The forecast's sigma adds 0.5 |a| tau^2, where the acceleration a is
    // smoothed from velocity differences over dt (down to 5 ms here): that
    // amplifies the velocities' rounding-level differences by 1 / dt.
    assert!(worst.sigma < 10.0 * REL, "{worst}");
}

/// Noisy points on a circle in a random plane (2D or 3D), or on a line.
fn circle_points(rng: &mut ChaCha8Rng, dim: usize, n: usize) -> Vec<(f64, Vec<f64>)> {
    let c: Vec<f64> = (0..dim).map(|_| rng.random_range(-8.0..8.0)).collect();
    let (r, w, th0) = (
        rng.random_range(0.1..7.0),
        rng.random_range(-1.5..1.5),
        rng.random_range(-3.0..3.0),
    );
    let noise = [0.0, 0.001, 0.01, 0.05][rng.random_range(0..4)];
    let plane = if dim == 2 {
        [0, 1]
    } else {
        [[0, 1], [0, 2], [1, 2]][rng.random_range(0..3)]
    };
    let line = rng.random_range(0..6) == 0;
    (0..n)
        .map(|k| {
            let t = k as f64 * 0.1;
            let mut p = c.clone();
            if line {
                p[plane[0]] += w * t;
            } else {
                p[plane[0]] += r * (th0 + w * t).cos();
                p[plane[1]] += r * (th0 + w * t).sin();
            }
            for x in p.iter_mut() {
                *x += rng.random_range(-1.0..1.0) * noise;
            }
            (t, p)
        })
        .collect()
}

#[test]
fn circle_fit_is_bit_for_bit_the_hand_written_fit() {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let loose = AssociationSettings {
        max_fit_rms: 1.0,
        min_arc: 0.0,
        ..AssociationSettings::default()
    };
    let (mut fitted, mut refused) = (0, 0);
    for _ in 0..4000 {
        let dim = rng.random_range(2..4);
        let n = rng.random_range(8..40);
        let pts = circle_points(&mut rng, dim, n);
        let s = if rng.random_range(0..2) == 0 {
            &loose
        } else {
            &AssociationSettings::default()
        };
        let (a, b) = (fit_circle(&pts, s), old_fit_circle(&pts, s));
        // CircleFit's PartialEq compares every f64 exactly.
        assert_eq!(a, b, "{pts:?}");
        if a.is_some() {
            fitted += 1;
        } else {
            refused += 1;
        }
    }
    eprintln!("circle fit: {fitted} fitted, {refused} refused, all identical");
    assert!(fitted > 1000 && refused > 200);
}

#[test]
fn associating_tracker_matches_the_hand_written_tracker() {
    let mut worst = Worst::default();
    for seed in 0..20 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let dim = 2 + (seed as usize % 2);
        let mut s = AssociationSettings::default();
        s.filter.evidence = false;
        let mut new = AssociatingTracker::new(s.clone(), 0.01);
        let mut old = OldAssociatingTracker::new(s, 0.01);
        // Orbits and straight lines.
        let n_obs = rng.random_range(1..5);
        let orbits: Vec<(Vec<f64>, f64, f64, f64, bool)> = (0..n_obs)
            .map(|o| {
                let c = (0..dim)
                    .map(|a| 4.0 * o as f64 + if a == 0 { 0.0 } else { 2.0 })
                    .collect();
                (
                    c,
                    rng.random_range(0.5..1.5),
                    rng.random_range(0.3..1.0),
                    rng.random_range(-3.0..3.0),
                    o % 3 == 2,
                )
            })
            .collect();
        for k in 0..120 {
            let t = k as f64 * 0.1;
            let det: Vec<Measurement> = orbits
                .iter()
                .map(|(c, r, w, th, line)| {
                    let mut p = c.clone();
                    if *line {
                        p[0] += 0.3 * t;
                    } else {
                        p[0] += r * (th + w * t).cos();
                        p[1] += r * (th + w * t).sin();
                    }
                    p.iter_mut().for_each(|x| *x += rng.random_range(-0.01..0.01));
                    Measurement {
                        id: 0,
                        position: p,
                        radius: 0.4,
                    }
                })
                .collect();
            new.observe(t, &det);
            old.observe(t, &det);
            assert_eq!(new.track_count(), old.track_count());
            if k % 5 == 0 {
                worst.forecast(&new.forecast(t, 20, 0.1), &old.forecast(t, 20, 0.1));
            }
        }
    }
    eprintln!("associating tracker: worst relative differences: {worst}");
    // The circle fit is bit for bit the old one on the same points, but its
    // points are the filter's estimates (equal to ~1e-14), and the Kasa
    // normal equations of a short arc far from the origin amplify that by
    // their conditioning (by ~1e3 in this test).
    assert!(worst.positions < 1e-9 && worst.sigma < 1e-9, "{worst}");
}

#[test]
fn vector_helpers_are_bit_for_bit_the_old_ones() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    // The same bits, but for the sign of a zero: the old iterator sums start
    // from -0.0, so the old norm and dot of an empty slice are -0.0.
    let same = |a: f64, b: f64| a.to_bits() == b.to_bits() || (a == 0.0 && b == 0.0);
    for _ in 0..20000 {
        let (na, nb) = match rng.random_range(0..10) {
            0 => (rng.random_range(0..12), rng.random_range(0..12)),
            1..=4 => (2, 2),
            _ => (3, 3),
        };
        let scale = [1e-8, 1.0, 1e3][rng.random_range(0..3)];
        let a: Vec<f64> = (0..na).map(|_| rng.random_range(-1.0..1.0) * scale).collect();
        let b: Vec<f64> = (0..nb).map(|_| rng.random_range(-1.0..1.0) * scale).collect();
        if na < 8 {
            assert!(same(norm(&a), old_norm(&a)), "{a:?}");
        } else {
            assert!(rel(norm(&a), old_norm(&a)) < REL);
        }
        assert!(same(dist(&a, &b), old_dist(&a, &b)), "{a:?} {b:?}");
        // nalgebra's dynamic dot (and so norm) sums 8 lanes at a time from 8
        // entries on; every caller passes dim = 2 or 3 entries.
        if na.min(nb) < 8 {
            assert!(same(dot(&a, &b), old_dot(&a, &b)), "{a:?} {b:?}");
        } else {
            assert!(rel(dot(&a, &b), old_dot(&a, &b)) < REL);
        }
        let n = old_norm(&a);
        let t: Vec<f64> = if n > 0.0 {
            a.iter().map(|x| x / n).collect()
        } else {
            a.clone()
        };
        assert_eq!(bits(&perpendicular(&t)), bits(&old_perpendicular(&t)), "{t:?}");
    }
    // Ties in |t| pick the first axis, as before.
    for t in [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [0.0, 0.0, 0.0]] {
        assert_eq!(bits(&perpendicular(&t)), bits(&old_perpendicular(&t)), "{t:?}");
    }
}
