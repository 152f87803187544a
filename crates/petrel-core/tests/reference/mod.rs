//! The hand-written linear algebra that nalgebra replaced (issue 9 item 5),
//! copied verbatim from `prediction.rs`, `tracker.rs` and `geometry.rs` at
//! 2e98f61 (only renamed: `Old...`, `old_...`). The equivalence test checks the
//! new code against it and the `kalman` bench uses it as the baseline; it is
//! not used by the library.
#![allow(dead_code)]

use petrel_core::prediction::{ObstacleForecast, ObstaclePredictor, PredictedObstacle, TrackerSettings};
use petrel_core::sim::Measurement;
use petrel_core::tracker::{AssociationSettings, CircleFit};
use std::collections::VecDeque;

// ---- prediction.rs ----

/// A per-axis `[position, velocity]` Kalman filter.
#[derive(Clone, Debug)]
struct AxisFilter {
    x: [f64; 2],
    /// Covariance `[[pp, pv], [pv, vv]]`.
    p: [f64; 3],
}

impl AxisFilter {
    fn predict(&mut self, dt: f64, q: f64) {
        let [pp, pv, vv] = self.p;
        self.x[0] += dt * self.x[1];
        self.p = [
            pp + 2.0 * dt * pv + dt * dt * vv + q * dt.powi(3) / 3.0,
            pv + dt * vv + q * dt * dt / 2.0,
            vv + q * dt,
        ];
    }

    fn update(&mut self, z: f64, r: f64) {
        let [pp, pv, vv] = self.p;
        let s = pp + r;
        let (k0, k1) = (pp / s, pv / s);
        let innovation = z - self.x[0];
        self.x[0] += k0 * innovation;
        self.x[1] += k1 * innovation;
        self.p = [(1.0 - k0) * pp, (1.0 - k0) * pv, vv - k1 * pv];
    }

    /// Variance of the predicted position `tau` seconds ahead due to the
    /// estimate alone (position and velocity errors; model error is separate).
    fn estimate_variance(&self, tau: f64) -> f64 {
        let [pp, pv, vv] = self.p;
        (pp + 2.0 * tau * pv + tau * tau * vv).max(0.0)
    }
}

#[derive(Clone, Debug)]
struct Track {
    id: usize,
    radius: f64,
    time: f64,
    axes: Vec<AxisFilter>,
    /// Smoothed acceleration estimate (from the filtered velocity), the
    /// error source of a constant-velocity prediction of a turning obstacle.
    accel: Vec<f64>,
    /// Updates so far.
    updates: usize,
}

/// The constant-velocity Kalman tracker (one filter per obstacle id).
#[derive(Clone, Debug)]
pub struct OldKalmanTracker {
    settings: TrackerSettings,
    /// Measurement variance used by the filter.
    r: f64,
    tracks: Vec<Track>,
}

impl OldKalmanTracker {
    /// A tracker for a sensor of the given noise standard deviation.
    pub fn new(settings: TrackerSettings, sensor_noise: f64) -> Self {
        let std = settings.measurement_noise.max(sensor_noise);
        OldKalmanTracker {
            settings,
            r: std * std,
            tracks: Vec::new(),
        }
    }

    /// The current estimate `(position, velocity)` of obstacle `id`.
    pub fn estimate(&self, id: usize) -> Option<(Vec<f64>, Vec<f64>)> {
        self.tracks.iter().find(|t| t.id == id).map(|t| {
            (
                t.axes.iter().map(|a| a.x[0]).collect(),
                t.axes.iter().map(|a| a.x[1]).collect(),
            )
        })
    }
}

impl ObstaclePredictor for OldKalmanTracker {
    fn observe(&mut self, time: f64, measurements: &[Measurement]) {
        let q = self.settings.accel_noise;
        for m in measurements {
            match self.tracks.iter_mut().find(|t| t.id == m.id) {
                Some(track) => {
                    let dt = (time - track.time).max(0.0);
                    for ((axis, z), acc) in track.axes.iter_mut().zip(&m.position).zip(track.accel.iter_mut()) {
                        let v_before = axis.x[1];
                        axis.predict(dt, q);
                        axis.update(*z, self.r);
                        if dt > 0.0 {
                            let raw = (axis.x[1] - v_before) / dt;
                            *acc = 0.9 * *acc + 0.1 * raw;
                        }
                    }
                    track.time = time;
                    track.radius = m.radius;
                    track.updates += 1;
                }
                None => {
                    let v0 = self.settings.initial_velocity_std.powi(2);
                    self.tracks.push(Track {
                        id: m.id,
                        radius: m.radius,
                        time,
                        accel: vec![0.0; m.position.len()],
                        updates: 0,
                        axes: m
                            .position
                            .iter()
                            .map(|z| AxisFilter {
                                x: [*z, 0.0],
                                p: [self.r, 0.0, v0],
                            })
                            .collect(),
                    });
                }
            }
        }
    }

    fn forecast(&self, time: f64, horizon: usize, dt: f64) -> ObstacleForecast {
        let dim = self.tracks.first().map(|t| t.axes.len()).unwrap_or(0);
        let obstacles = self
            .tracks
            .iter()
            .map(|t| {
                let mut centers = Vec::with_capacity((horizon + 1) * t.axes.len());
                let mut sigma = Vec::with_capacity(horizon + 1);
                let accel = t.accel.iter().map(|a| a * a).sum::<f64>().sqrt();
                let speed = t.axes.iter().map(|a| a.x[1] * a.x[1]).sum::<f64>().sqrt();
                // A track that has settled without speed or acceleration is
                // stationary: predicted in place, with only its position
                // uncertainty (the velocity term would close every narrow gap).
                let stationary = t.updates >= self.settings.settle_updates
                    && speed < self.settings.stationary_speed
                    && accel < self.settings.stationary_speed;
                for k in 0..=horizon {
                    let tau = (time - t.time) + k as f64 * dt;
                    let mut var = 0.0f64;
                    for a in &t.axes {
                        if stationary {
                            centers.push(a.x[0]);
                            var = var.max(a.p[0]);
                        } else {
                            centers.push(a.x[0] + tau * a.x[1]);
                            var = var.max(a.estimate_variance(tau));
                        }
                    }
                    // The filter's own uncertainty, plus the error of flying
                    // straight what is turning at the estimated acceleration.
                    sigma.push(var.sqrt() + if stationary { 0.0 } else { 0.5 * accel * tau * tau });
                }
                PredictedObstacle {
                    id: t.id,
                    radius: t.radius,
                    centers,
                    sigma,
                }
            })
            .collect();
        ObstacleForecast {
            dim,
            horizon,
            dt,
            obstacles,
        }
    }

    fn reset(&mut self) {
        self.tracks.clear();
    }
}

// ---- tracker.rs ----

/// Fits a circle to timed points (Kasa's algebraic fit in the axis plane
/// where the points vary most), or None when it does not fit.
pub fn old_fit_circle(points: &[(f64, Vec<f64>)], s: &AssociationSettings) -> Option<CircleFit> {
    if points.len() < 8 {
        return None;
    }
    let dim = points[0].1.len();
    // The out-of-plane axis is the one that varies least.
    let var = |a: usize| {
        let m = points.iter().map(|(_, p)| p[a]).sum::<f64>() / points.len() as f64;
        points.iter().map(|(_, p)| (p[a] - m).powi(2)).sum::<f64>() / points.len() as f64
    };
    let plane = if dim == 2 {
        [0, 1]
    } else {
        let skip = (0..3).min_by(|&a, &b| var(a).total_cmp(&var(b))).unwrap_or(2);
        let axes: Vec<usize> = (0..3).filter(|&a| a != skip).collect();
        [axes[0], axes[1]]
    };
    let (i, j) = (plane[0], plane[1]);
    // Solve [x y 1] [D E F]' = -(x^2 + y^2) in least squares.
    let mut ata = [[0.0f64; 3]; 3];
    let mut atb = [0.0f64; 3];
    for (_, p) in points {
        let row = [p[i], p[j], 1.0];
        let rhs = -(p[i] * p[i] + p[j] * p[j]);
        for r in 0..3 {
            for c in 0..3 {
                ata[r][c] += row[r] * row[c];
            }
            atb[r] += row[r] * rhs;
        }
    }
    let sol = solve3(ata, atb)?;
    let (cx, cy) = (-sol[0] / 2.0, -sol[1] / 2.0);
    let r2 = cx * cx + cy * cy - sol[2];
    if r2.is_nan() || r2 <= 0.0 {
        return None;
    }
    let radius = r2.sqrt();
    if radius > s.max_orbit_radius || radius < 0.05 {
        return None;
    }
    let rms = (points
        .iter()
        .map(|(_, p)| (((p[i] - cx).powi(2) + (p[j] - cy).powi(2)).sqrt() - radius).powi(2))
        .sum::<f64>()
        / points.len() as f64)
        .sqrt();
    if rms > s.max_fit_rms {
        return None;
    }
    // Unwrapped angles against time: a steady rate.
    let mut angles = Vec::with_capacity(points.len());
    let mut last = f64::NAN;
    let mut offset = 0.0;
    for (_, p) in points {
        let a = (p[j] - cy).atan2(p[i] - cx);
        if last.is_finite() {
            let d = a - last;
            if d > std::f64::consts::PI {
                offset -= std::f64::consts::TAU;
            } else if d < -std::f64::consts::PI {
                offset += std::f64::consts::TAU;
            }
        }
        last = a;
        angles.push(a + offset);
    }
    let arc = (angles[angles.len() - 1] - angles[0]).abs();
    if arc < s.min_arc {
        return None;
    }
    let n = points.len() as f64;
    let tm = points.iter().map(|(t, _)| t).sum::<f64>() / n;
    let am = angles.iter().sum::<f64>() / n;
    let (mut num, mut den) = (0.0, 0.0);
    for ((t, _), a) in points.iter().zip(&angles) {
        num += (t - tm) * (a - am);
        den += (t - tm) * (t - tm);
    }
    let omega = num / den.max(1e-12);
    let (t_last, p_last) = &points[points.len() - 1];
    let mut center = p_last.clone();
    center[i] = cx;
    center[j] = cy;
    if dim == 3 {
        let other = (0..3).find(|a| !plane.contains(a)).unwrap_or(2);
        center[other] = points.iter().map(|(_, p)| p[other]).sum::<f64>() / n;
    }
    Some(CircleFit {
        center,
        radius,
        theta0: am + omega * (t_last - tm),
        omega,
        t0: *t_last,
        plane,
        rms,
    })
}

fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&a);
    if d.abs() < 1e-12 {
        return None;
    }
    let mut out = [0.0; 3];
    for k in 0..3 {
        let mut m = a;
        for r in 0..3 {
            m[r][k] = b[r];
        }
        out[k] = det(&m) / d;
    }
    Some(out)
}

struct AssocTrack {
    id: usize,
    filter: OldKalmanTracker,
    history: VecDeque<(f64, Vec<f64>)>,
    misses: usize,
    radius: f64,
}

/// The tracker: association, births and deaths, and the forecast.
pub struct OldAssociatingTracker {
    settings: AssociationSettings,
    sensor_noise: f64,
    tracks: Vec<AssocTrack>,
    next_id: usize,
}

impl OldAssociatingTracker {
    pub fn new(settings: AssociationSettings, sensor_noise: f64) -> Self {
        OldAssociatingTracker {
            settings,
            sensor_noise,
            tracks: Vec::new(),
            next_id: 0,
        }
    }

    pub fn track_count(&self) -> usize {
        self.tracks.len()
    }

    /// The circle fitted to track `id`, if one fits.
    pub fn circle(&self, id: usize) -> Option<CircleFit> {
        let t = self.tracks.iter().find(|t| t.id == id)?;
        old_fit_circle(&t.history.iter().cloned().collect::<Vec<_>>(), &self.settings)
    }

    fn predicted(&self, t: &AssocTrack, time: f64) -> Option<Vec<f64>> {
        let f = t.filter.forecast(time, 0, 0.1);
        f.obstacles.first().map(|o| o.centers.clone())
    }
}

impl ObstaclePredictor for OldAssociatingTracker {
    /// Detections' ids are ignored: association is by position.
    fn observe(&mut self, time: f64, detections: &[Measurement]) {
        // Gated nearest-neighbour assignment, closest pairs first.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            if let Some(p) = self.predicted(t, time) {
                for (di, d) in detections.iter().enumerate() {
                    let c = old_dist(&p, &d.position);
                    if c <= self.settings.gate && d.position.iter().all(|x| x.is_finite()) {
                        pairs.push((c, ti, di));
                    }
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut track_used = vec![false; self.tracks.len()];
        let mut det_used = vec![false; detections.len()];
        for (_, ti, di) in pairs {
            if track_used[ti] || det_used[di] {
                continue;
            }
            track_used[ti] = true;
            det_used[di] = true;
            let t = &mut self.tracks[ti];
            let d = &detections[di];
            t.filter.observe(
                time,
                &[Measurement {
                    id: 0,
                    position: d.position.clone(),
                    radius: d.radius,
                }],
            );
            if let Some((p, _)) = t.filter.estimate(0) {
                t.history.push_back((time, p));
                while t.history.len() > self.settings.history {
                    t.history.pop_front();
                }
            }
            t.misses = 0;
            t.radius = d.radius;
        }
        for (ti, used) in track_used.iter().enumerate() {
            if !used {
                self.tracks[ti].misses += 1;
            }
        }
        let max_misses = self.settings.max_misses;
        self.tracks.retain(|t| t.misses <= max_misses);
        for (di, d) in detections.iter().enumerate() {
            if det_used[di] || !d.position.iter().all(|x| x.is_finite()) || d.radius.is_nan() || d.radius <= 0.0 {
                continue;
            }
            let mut filter = OldKalmanTracker::new(self.settings.filter.clone(), self.sensor_noise);
            filter.observe(
                time,
                &[Measurement {
                    id: 0,
                    position: d.position.clone(),
                    radius: d.radius,
                }],
            );
            self.tracks.push(AssocTrack {
                id: self.next_id,
                filter,
                history: VecDeque::from([(time, d.position.clone())]),
                misses: 0,
                radius: d.radius,
            });
            self.next_id += 1;
        }
    }

    fn forecast(&self, time: f64, horizon: usize, dt: f64) -> ObstacleForecast {
        let mut out = ObstacleForecast {
            dim: 0,
            horizon,
            dt,
            obstacles: Vec::new(),
        };
        for t in &self.tracks {
            let mut f = t.filter.forecast(time, horizon, dt);
            out.dim = f.dim;
            let Some(mut o) = f.obstacles.pop() else { continue };
            o.id = t.id;
            o.radius = t.radius;
            if let Some(c) = old_fit_circle(&t.history.iter().cloned().collect::<Vec<_>>(), &self.settings) {
                // The circle replaces the straight line; its uncertainty is
                // the fit's residual on top of the filter's position error.
                let dim = f.dim;
                for k in 0..=horizon {
                    let p = c.position(time + k as f64 * dt);
                    o.centers[k * dim..(k + 1) * dim].copy_from_slice(&p);
                    o.sigma[k] = o.sigma[0] + 2.0 * c.rms;
                }
            }
            out.obstacles.push(PredictedObstacle { ..o });
        }
        out
    }

    fn reset(&mut self) {
        self.tracks.clear();
    }
}

// ---- geometry.rs ----

/// Euclidean norm.
pub fn old_norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// `|a - b|`.
pub fn old_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

/// Dot product.
pub fn old_dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// A unit vector perpendicular to the unit vector `t` (2D: rotated by +90°;
/// 3D: the cross product with the world axis least aligned with `t`).
pub fn old_perpendicular(t: &[f64]) -> Vec<f64> {
    match t.len() {
        2 => vec![-t[1], t[0]],
        3 => {
            let mut axis = [0.0; 3];
            let k = (0..3).min_by(|&a, &b| t[a].abs().total_cmp(&t[b].abs())).unwrap_or(2);
            axis[k] = 1.0;
            let c = [
                t[1] * axis[2] - t[2] * axis[1],
                t[2] * axis[0] - t[0] * axis[2],
                t[0] * axis[1] - t[1] * axis[0],
            ];
            let n = old_norm(&c).max(1e-12);
            c.iter().map(|x| x / n).collect()
        }
        d => {
            let mut v = vec![0.0; d];
            if d > 0 {
                v[0] = 1.0;
            }
            v
        }
    }
}
