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
    /// With `evidence` off: a track slower than this (m/s, and m/s^2 of
    /// acceleration) after `settle_updates` measurements is predicted as
    /// stationary.
    pub stationary_speed: f64,
    /// Detections before a track may be called stationary (with `evidence`,
    /// at least 3 since it last moved).
    pub settle_updates: usize,
    /// Judge stillness on the evidence (see [`KalmanTracker`]): a track
    /// whose detections since its last move show no significant drift is
    /// stationary, forecast on their line fit and as uncertain as the fit;
    /// off, a track is stationary when the
    /// constant-velocity filter's speed and acceleration are below
    /// `stationary_speed`, with the filter's position uncertainty (before
    /// issue 12).
    pub evidence: bool,
    /// The evidence's gate: a detection farther than this many standard
    /// deviations from the still mean, twice in a row, or a fitted drift
    /// this many standard deviations from zero, ends the stillness.
    pub evidence_gate: f64,
}

impl TrackerSettings {
    /// Every field in its range (a typed error naming the first that is not).
    pub fn validate(&self) -> Result<(), SettingsError> {
        non_negative("accel_noise", self.accel_noise)?;
        non_negative("measurement_noise", self.measurement_noise)?;
        non_negative("initial_velocity_std", self.initial_velocity_std)?;
        non_negative("stationary_speed", self.stationary_speed)?;
        check(self.settle_updates >= 1, "settle_updates", self.settle_updates, ">= 1")?;
        check(
            self.evidence_gate.is_finite() && self.evidence_gate > 0.0,
            "evidence_gate",
            self.evidence_gate,
            "a finite number > 0",
        )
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
            evidence: true,
            evidence_gate: 4.0,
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

/// The evidence that a track stands still: the detections since it last
/// moved, as running sums of a straight-line fit per axis, `z = m + s (t - t̄)`
/// (times from `t0`, for rounding).
#[derive(Clone, Debug)]
struct Stillness {
    t0: f64,
    n: f64,
    st: f64,
    stt: f64,
    sz: Vec<f64>,
    stz: Vec<f64>,
    /// Consecutive detections outside the gate.
    outside: usize,
}

impl Stillness {
    fn start(time: f64, z: &[f64]) -> Self {
        Stillness {
            t0: time,
            n: 1.0,
            st: 0.0,
            stt: 0.0,
            sz: z.to_vec(),
            stz: vec![0.0; z.len()],
            outside: 0,
        }
    }

    fn add(&mut self, time: f64, z: &[f64]) {
        let t = time - self.t0;
        self.n += 1.0;
        self.st += t;
        self.stt += t * t;
        for (a, z) in z.iter().enumerate() {
            self.sz[a] += z;
            self.stz[a] += t * z;
        }
    }

    fn mean(&self, a: usize) -> f64 {
        self.sz[a] / self.n
    }

    /// `n (var of t)`: the fit's `S_tt`.
    fn spread(&self) -> f64 {
        (self.stt - self.st * self.st / self.n).max(0.0)
    }

    /// The fitted drift of axis `a` (m/s).
    fn slope(&self, a: usize) -> f64 {
        let stt = self.spread();
        if stt <= 0.0 {
            return 0.0;
        }
        (self.stz[a] - self.st * self.sz[a] / self.n) / stt
    }

    /// The fit's position of axis `a` at `time`: the detections' mean moved
    /// by the fitted drift from their mean time.
    fn at(&self, a: usize, time: f64) -> f64 {
        self.mean(a) + self.slope(a) * (time - self.t0 - self.st / self.n)
    }

    /// Variance of the stationary forecast at `time` with measurement
    /// variance `r`: the mean's (`r / n`) and that of a drift the detections
    /// cannot tell from zero (`r / S_tt`) carried from the detections' mean
    /// time to `time`.
    fn variance(&self, r: f64, time: f64) -> f64 {
        let stt = self.spread();
        let lever = time - self.t0 - self.st / self.n;
        r / self.n + if stt > 0.0 { r / stt * lever * lever } else { 0.0 }
    }

    /// Whether the detections so far fit a fixed point: no axis's drift
    /// `gate` standard deviations (`sqrt(r / S_tt)`) from zero.
    fn still(&self, r: f64, gate: f64) -> bool {
        let stt = self.spread();
        stt > 0.0 && (0..self.sz.len()).all(|a| self.slope(a).abs() <= gate * (r / stt).sqrt())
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
    /// The evidence of standing still (`settings.evidence`).
    stillness: Stillness,
}

/// The constant-velocity Kalman tracker (one filter per obstacle id).
///
/// Beside each track's filter runs the evidence of standing still
/// (`settings.evidence`): a straight-line fit, per axis, of the detections
/// since the track last moved. While the fitted drift is within
/// `evidence_gate` standard deviations of zero, the track is forecast on
/// that fit, nearly in place, with its predictive variance `r / n + (r /
/// S_tt) (t - t̄)^2`: the mean's, shrinking as `1 / n`, and the drift's,
/// carried from the detections' mean time `t̄` to the forecast's (an
/// obstacle still for seconds of detections is known to millimetres, and a
/// gap between two such closes by that much only). A
/// detection outside the gate twice in a row, or a drift that becomes
/// significant, restarts the evidence: the track is then forecast by its
/// filter, uncertainty and velocity included, until it is still again.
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
                    if self.settings.evidence {
                        let st = &mut track.stillness;
                        let gate = self.settings.evidence_gate * (self.r * (1.0 + 1.0 / st.n)).sqrt();
                        let off = m
                            .position
                            .iter()
                            .enumerate()
                            .any(|(a, z)| (z - st.mean(a)).abs() > gate);
                        st.outside = if off { st.outside + 1 } else { 0 };
                        if st.outside >= 2 {
                            // Moved: the evidence starts again here.
                            *st = Stillness::start(time, &m.position);
                        } else {
                            st.add(time, &m.position);
                            if !st.still(self.r, self.settings.evidence_gate) && st.n >= 3.0 {
                                *st = Stillness::start(time, &m.position);
                            }
                        }
                    }
                }
                None => {
                    let v0 = self.settings.initial_velocity_std.powi(2);
                    self.tracks.push(Track {
                        id: m.id,
                        radius: m.radius,
                        time,
                        accel: vec![0.0; m.position.len()],
                        updates: 0,
                        stillness: Stillness::start(time, &m.position),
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
                let st = &t.stillness;
                if self.settings.evidence
                    && st.n >= self.settings.settle_updates.max(3) as f64
                    && st.still(self.r, self.settings.evidence_gate)
                {
                    // Still on the evidence: on the detections' line fit
                    // (its drift not significant), as uncertain as the
                    // fit's mean and drift.
                    for k in 0..=horizon {
                        let at = time + k as f64 * dt;
                        centers.extend((0..t.axes.len()).map(|a| st.at(a, at)));
                        sigma.push(st.variance(self.r, at).sqrt());
                    }
                    return PredictedObstacle {
                        id: t.id,
                        radius: t.radius,
                        centers,
                        sigma,
                    };
                }
                let stationary = !self.settings.evidence
                    && t.updates >= self.settings.settle_updates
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

    /// Feeds one obstacle's noisy detections at 10 Hz from `from` to `to`
    /// (s), its true centre `truth(t)`.
    fn feed(
        kf: &mut KalmanTracker,
        rng: &mut rand_chacha::ChaCha8Rng,
        from: usize,
        to: usize,
        truth: impl Fn(f64) -> [f64; 2],
    ) {
        let noise = Normal::new(0.0, 0.05).unwrap();
        for i in from..to {
            let t = i as f64 * 0.1;
            let p = truth(t);
            kf.observe(
                t,
                &[Measurement {
                    id: 0,
                    position: vec![p[0] + noise.sample(rng), p[1] + noise.sample(rng)],
                    radius: 0.5,
                }],
            );
        }
    }

    #[test]
    fn a_still_obstacle_is_known_better_with_every_detection() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut kf = KalmanTracker::new(TrackerSettings::default(), 0.05);
        let mut off = KalmanTracker::new(
            TrackerSettings {
                evidence: false,
                ..TrackerSettings::default()
            },
            0.05,
        );
        let still = |_t: f64| [4.0, 2.0];
        let mut rng2 = rng.clone();
        feed(&mut kf, &mut rng, 0, 20, still);
        feed(&mut off, &mut rng2, 0, 20, still);
        let early = kf.forecast(1.9, 10, 0.1);
        feed(&mut kf, &mut rng, 20, 200, still);
        feed(&mut off, &mut rng2, 20, 200, still);
        let late = kf.forecast(19.9, 10, 0.1);
        let (e, l) = (&early.obstacles[0], &late.obstacles[0]);
        // In place, and sigma shrinking with the evidence: at 200 detections
        // of 0.05 m noise, near 0.05 / sqrt(200) = 0.0035 m.
        assert!(
            l.centers
                .chunks(2)
                .all(|c| (c[0] - l.centers[0]).abs() < 0.005 && (c[1] - l.centers[1]).abs() < 0.005),
            "{:?}",
            l.centers
        );
        assert!((l.centers[0] - 4.0).abs() < 0.015 && (l.centers[1] - 2.0).abs() < 0.015);
        assert!(
            l.sigma[0] < 0.01 && l.sigma[0] < 0.5 * e.sigma[0],
            "{} then {}",
            e.sigma[0],
            l.sigma[0]
        );
        assert!(l.sigma[10] >= l.sigma[0] && l.sigma[10] < 0.015, "{:?}", l.sigma);
        // Without the evidence the filter's steady uncertainty stays (or the
        // noisy speed keeps it moving): several times larger.
        let o = &off.forecast(19.9, 10, 0.1).obstacles[0];
        assert!(
            o.sigma[0] > 3.0 * l.sigma[0],
            "without evidence {} with {}",
            o.sigma[0],
            l.sigma[0]
        );
    }

    #[test]
    fn an_obstacle_that_starts_moving_is_uncertain_again_within_a_second() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut kf = KalmanTracker::new(TrackerSettings::default(), 0.05);
        let truth = |t: f64| {
            if t < 10.0 {
                [4.0, 2.0]
            } else {
                [4.0 + 0.3 * (t - 10.0), 2.0]
            }
        };
        feed(&mut kf, &mut rng, 0, 100, truth);
        let still = kf.forecast(9.9, 30, 0.1).obstacles[0].clone();
        feed(&mut kf, &mut rng, 100, 110, truth);
        let f = kf.forecast(10.9, 30, 0.1);
        let o = &f.obstacles[0];
        // No longer in place: it moves on in the forecast, and its
        // uncertainty is the filter's again.
        assert!(o.centers[60] - o.centers[0] > 0.3, "{:?}", o.centers);
        assert!(
            o.sigma[0] > 2.0 * still.sigma[0],
            "{} then {}",
            still.sigma[0],
            o.sigma[0]
        );
    }

    #[test]
    fn a_slow_drift_stays_inside_its_forecast_uncertainty() {
        // 0.03 m/s under 0.05 m noise: too slow to see at first, seen later;
        // either way the truth along the horizon stays within 4 sigma (the
        // fit's predictive std; 4 so that 240 draws of it do not flake).
        for seed in 0..20 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut kf = KalmanTracker::new(TrackerSettings::default(), 0.05);
            let truth = |t: f64| [4.0 + 0.03 * t, 2.0];
            let mut from = 0;
            for end in [30, 60, 100, 200] {
                feed(&mut kf, &mut rng, from, end, truth);
                from = end;
                let now = (end - 1) as f64 * 0.1;
                let o = &kf.forecast(now, 30, 0.1).obstacles[0];
                for k in [0, 10, 30] {
                    let want = truth(now + k as f64 * 0.1);
                    let err = (o.centers[2 * k] - want[0]).hypot(o.centers[2 * k + 1] - want[1]);
                    assert!(
                        err <= 4.0 * o.sigma[k] + 0.005,
                        "seed {seed} at {now} s step {k}: error {err} sigma {}",
                        o.sigma[k]
                    );
                }
            }
        }
    }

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
