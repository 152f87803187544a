//! Obstacle prediction for planning: each obstacle's predicted centre over the
//! horizon, from noisy measurements only. A Kalman filter per obstacle
//! (constant-velocity model, per axis) estimates position and velocity; the
//! forecast carries the position uncertainty, which the planner adds to its
//! margin. The tracker service runs this same code.

use crate::settings::{check, non_negative, SettingsError};
use crate::sim::Measurement;
use nalgebra::{Matrix2, RowVector2, Vector2};
use serde::{Deserialize, Serialize};

/// One obstacle's forecast: centres `(H+1) x dim` (step 0 is now) and the
/// position standard deviation at each step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PredictedObstacle {
    pub id: usize,
    pub radius: f64,
    pub centers: Vec<f64>,
    pub sigma: Vec<f64>,
}

/// The forecast of every tracked obstacle over the planning horizon.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObstacleForecast {
    pub dim: usize,
    pub horizon: usize,
    pub dt: f64,
    pub obstacles: Vec<PredictedObstacle>,
}

impl ObstacleForecast {
    /// The same forecast made `by` seconds later: each obstacle's centres
    /// and stds at `t + by + k dt`, interpolated between the forecast's
    /// steps and extrapolated past its end along its last step (a forecast
    /// of an older step, when the newer one was lost, still says where the
    /// obstacles are *now*). `by <= 0` gives it unchanged.
    pub fn advanced(&self, by: f64) -> ObstacleForecast {
        if by.is_nan() || by <= 0.0 || self.dt <= 0.0 || self.horizon == 0 {
            return self.clone();
        }
        let (d, h) = (self.dim, self.horizon);
        let obstacles = self
            .obstacles
            .iter()
            .map(|o| {
                let at = |k: usize| &o.centers[k * d..(k + 1) * d];
                let mut centers = Vec::with_capacity(o.centers.len());
                let mut sigma = Vec::with_capacity(o.sigma.len());
                for k in 0..=h {
                    let x = by / self.dt + k as f64;
                    // Between steps i and i + 1 (the last pair past the end).
                    let i = (x.floor() as usize).min(h - 1);
                    let f = x - i as f64;
                    centers.extend(at(i).iter().zip(at(i + 1)).map(|(a, b)| a + f * (b - a)));
                    sigma.push(o.sigma[i] + f * (o.sigma[i + 1] - o.sigma[i]));
                }
                PredictedObstacle {
                    id: o.id,
                    radius: o.radius,
                    centers,
                    sigma,
                }
            })
            .collect();
        ObstacleForecast {
            dim: d,
            horizon: h,
            dt: self.dt,
            obstacles,
        }
    }
}

/// The interface every predictor implements (the constant-velocity Kalman
/// tracker here; better motion models plug in behind it).
pub trait ObstaclePredictor: Send {
    /// Takes the measurements made at `time`.
    fn observe(&mut self, time: f64, measurements: &[Measurement]);
    /// Predicts every tracked obstacle over `horizon` steps of `dt` from `time`.
    fn forecast(&self, time: f64, horizon: usize, dt: f64) -> ObstacleForecast;
    /// Forgets every track.
    fn reset(&mut self);
}

/// Settings of the Kalman tracker.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerSettings {
    /// White-acceleration spectral density q, (m/s^2)^2 s.
    pub accel_noise: f64,
    /// Measurement standard deviation assumed by the filter (m); at least
    /// the sensor's noise. A small floor keeps the filter well conditioned.
    pub measurement_noise: f64,
    /// Initial velocity standard deviation of a new track (m/s).
    pub initial_velocity_std: f64,
    /// A track slower than this (m/s, and m/s^2 of acceleration) after
    /// `settle_updates` measurements is predicted as stationary.
    pub stationary_speed: f64,
    pub settle_updates: usize,
}

impl TrackerSettings {
    /// Every field in its range (a typed error naming the first that is not).
    pub fn validate(&self) -> Result<(), SettingsError> {
        non_negative("accel_noise", self.accel_noise)?;
        non_negative("measurement_noise", self.measurement_noise)?;
        non_negative("initial_velocity_std", self.initial_velocity_std)?;
        non_negative("stationary_speed", self.stationary_speed)?;
        check(self.settle_updates >= 1, "settle_updates", self.settle_updates, ">= 1")
    }
}

impl Default for TrackerSettings {
    fn default() -> Self {
        TrackerSettings {
            accel_noise: 0.5,
            measurement_noise: 0.01,
            initial_velocity_std: 1.0,
            stationary_speed: 0.05,
            settle_updates: 10,
        }
    }
}

/// A per-axis `[position, velocity]` Kalman filter: `x_{k+1} = F x_k` with
/// `F = [[1, dt], [0, 1]]`, white-acceleration process noise
/// `Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`, and the position measured,
/// `H = [1, 0]`. The axes are independent (F, Q, H and R are block diagonal
/// and so the covariance stays block diagonal), so one 2-state filter per axis
/// is the joint 4- or 6-state filter without its zero blocks: the `kalman`
/// bench measured one predict + update of the joint `SMatrix<4, 4>` /
/// `SMatrix<6, 6>` form at 141 / 584 ns against 25 / 31 ns for 2 / 3 of
/// these. Against the closed-form scalar code this replaced, an update of 5
/// obstacles costs 95 vs 91 ns (2D) and 126 vs 115 ns (3D), interleaved
/// minimum: F P F' multiplies F's 0 and 1 entries, which the scalar
/// formulas skipped.
#[derive(Clone, Debug)]
struct AxisFilter {
    x: Vector2<f64>,
    p: Matrix2<f64>,
}

impl AxisFilter {
    fn new(z: f64, r: f64, v0: f64) -> Self {
        AxisFilter {
            x: Vector2::new(z, 0.0),
            p: Matrix2::new(r, 0.0, 0.0, v0),
        }
    }

    fn predict(&mut self, dt: f64, q: f64) {
        let f = Matrix2::new(1.0, dt, 0.0, 1.0);
        let noise = Matrix2::new(q * dt.powi(3) / 3.0, q * dt * dt / 2.0, q * dt * dt / 2.0, q * dt);
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + noise;
    }

    fn update(&mut self, z: f64, r: f64) {
        // With H = [1, 0]: H P = the first row of P, P H' its first column.
        let hp = self.p.row(0).into_owned();
        let s = hp[0] + r;
        let gain = self.p.column(0) / s;
        self.x += gain * (z - self.x[0]);
        self.p -= gain * hp;
    }

    /// Variance of the predicted position `tau` seconds ahead due to the
    /// estimate alone (position and velocity errors; model error is
    /// separate): `g P g'` with `g = H F(tau) = [1, tau]`.
    fn estimate_variance(&self, tau: f64) -> f64 {
        let g = RowVector2::new(1.0, tau);
        (g * self.p).dot(&g).max(0.0)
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
pub struct KalmanTracker {
    settings: TrackerSettings,
    /// Measurement variance used by the filter.
    r: f64,
    tracks: Vec<Track>,
}

impl KalmanTracker {
    /// A tracker for a sensor of the given noise standard deviation.
    pub fn new(settings: TrackerSettings, sensor_noise: f64) -> Self {
        let std = settings.measurement_noise.max(sensor_noise);
        KalmanTracker {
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

impl ObstaclePredictor for KalmanTracker {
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
                        axes: m.position.iter().map(|z| AxisFilter::new(*z, self.r, v0)).collect(),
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
                            var = var.max(a.p[(0, 0)]);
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

#[cfg(test)]
mod tests {

    #[test]
    fn an_advanced_forecast_starts_where_the_obstacle_is_later_and_runs_on_past_its_end() {
        let f = ObstacleForecast {
            dim: 2,
            horizon: 3,
            dt: 0.1,
            obstacles: vec![PredictedObstacle {
                id: 4,
                radius: 0.5,
                // 1 m/s along x.
                centers: vec![0.0, 1.0, 0.1, 1.0, 0.2, 1.0, 0.3, 1.0],
                sigma: vec![0.1, 0.2, 0.3, 0.4],
            }],
        };
        assert_eq!(f.advanced(0.0), f);
        assert_eq!(f.advanced(-1.0), f);
        let a = f.advanced(0.15);
        let o = &a.obstacles[0];
        assert_eq!((o.id, o.radius, o.centers.len(), o.sigma.len()), (4, 0.5, 8, 4));
        let xs: Vec<f64> = o.centers.iter().step_by(2).copied().collect();
        for (x, want) in xs.iter().zip([0.15, 0.25, 0.35, 0.45]) {
            assert!((x - want).abs() < 1e-12, "{xs:?}");
        }
        assert!(o.centers.iter().skip(1).step_by(2).all(|y| (y - 1.0).abs() < 1e-12));
        assert!(
            (o.sigma[0] - 0.25).abs() < 1e-12 && (o.sigma[3] - 0.55).abs() < 1e-12,
            "{:?}",
            o.sigma
        );
    }

    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn filter_recovers_constant_velocity_from_noise() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let noise = Normal::new(0.0, 0.05).unwrap();
        // A truly constant velocity: a filter with little process noise.
        let settings = TrackerSettings {
            accel_noise: 0.002,
            ..TrackerSettings::default()
        };
        let mut kf = KalmanTracker::new(settings, 0.05);
        let v = [0.4, -0.3];
        for i in 0..100 {
            let t = i as f64 * 0.1;
            let z = vec![
                1.0 + v[0] * t + noise.sample(&mut rng),
                2.0 + v[1] * t + noise.sample(&mut rng),
            ];
            kf.observe(
                t,
                &[Measurement {
                    id: 3,
                    position: z,
                    radius: 0.5,
                }],
            );
        }
        let (p, vel) = kf.estimate(3).unwrap();
        assert!((vel[0] - v[0]).abs() < 0.08 && (vel[1] - v[1]).abs() < 0.08, "{vel:?}");
        assert!((p[0] - (1.0 + v[0] * 9.9)).abs() < 0.05, "{p:?}");
        let f = kf.forecast(9.9, 10, 0.1);
        assert_eq!(f.obstacles[0].centers.len(), 22);
        // Uncertainty grows along the horizon.
        assert!(f.obstacles[0].sigma[10] > f.obstacles[0].sigma[0]);
    }

    #[test]
    fn differentiating_noise_is_worse_than_filtering() {
        // The finite-difference velocity of 0.05 m noise at 10 Hz has a std of ~0.7 m/s.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let noise = Normal::new(0.0, 0.05).unwrap();
        let mut kf = KalmanTracker::new(TrackerSettings::default(), 0.05);
        let (mut err_fd, mut err_kf, mut last) = (0.0, 0.0, None::<f64>);
        for i in 0..200 {
            let z = 3.0 + noise.sample(&mut rng);
            kf.observe(
                i as f64 * 0.1,
                &[Measurement {
                    id: 0,
                    position: vec![z, 0.0],
                    radius: 0.5,
                }],
            );
            if let Some(l) = last {
                if i > 20 {
                    err_fd += ((z - l) / 0.1f64).powi(2);
                    err_kf += kf.estimate(0).unwrap().1[0].powi(2);
                }
            }
            last = Some(z);
        }
        assert!(err_kf * 10.0 < err_fd, "kf {err_kf} fd {err_fd}");
    }
}
