//! The obstacle tracker of the tracker service: detections without
//! identities are associated to tracks (gated nearest neighbour), tracks are
//! born from unmatched detections and die after missed updates, each track
//! runs the constant-velocity Kalman filter of [`crate::prediction`], and a
//! circle is fitted to a track's recent positions: where it fits (small
//! residual, enough arc, a steady angular rate) the forecast follows the
//! circle, else the constant-velocity (or stationary) forecast.

use crate::geometry::dist;
use crate::prediction::{KalmanTracker, ObstacleForecast, ObstaclePredictor, PredictedObstacle, TrackerSettings};
use crate::settings::{check, non_negative, positive, SettingsError};
use crate::sim::Measurement;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AssociationSettings {
    pub filter: TrackerSettings,
    /// A detection farther than this from a track's prediction starts a new track (m).
    pub gate: f64,
    /// Updates without a detection before a track dies.
    pub max_misses: usize,
    /// Positions kept for the circle fit, and the fit's acceptance.
    pub history: usize,
    pub max_fit_rms: f64,
    pub min_arc: f64,
    pub max_orbit_radius: f64,
}

impl AssociationSettings {
    /// Every field in its range (a typed error naming the first that is not).
    pub fn validate(&self) -> Result<(), SettingsError> {
        self.filter.validate().map_err(|e| e.within("filter"))?;
        positive("gate", self.gate)?;
        check(
            self.history >= 3,
            "history",
            self.history,
            ">= 3 (a circle needs three points)",
        )?;
        positive("max_fit_rms", self.max_fit_rms)?;
        non_negative("min_arc", self.min_arc)?;
        positive("max_orbit_radius", self.max_orbit_radius)
    }
}

impl Default for AssociationSettings {
    fn default() -> Self {
        AssociationSettings {
            filter: TrackerSettings::default(),
            gate: 0.8,
            max_misses: 5,
            history: 30,
            max_fit_rms: 0.03,
            min_arc: 0.4,
            max_orbit_radius: 8.0,
        }
    }
}

/// A fitted circular motion: centre, radius, angle at `t0` and rate, in the
/// plane of axes `plane`, the other coordinate held.
#[derive(Clone, Debug, PartialEq)]
pub struct CircleFit {
    pub center: Vec<f64>,
    pub radius: f64,
    pub theta0: f64,
    pub omega: f64,
    pub t0: f64,
    pub plane: [usize; 2],
    pub rms: f64,
}

impl CircleFit {
    pub fn position(&self, t: f64) -> Vec<f64> {
        let th = self.theta0 + self.omega * (t - self.t0);
        let mut p = self.center.clone();
        p[self.plane[0]] += self.radius * th.cos();
        p[self.plane[1]] += self.radius * th.sin();
        p
    }
}

/// Fits a circle to timed points (Kasa's algebraic fit in the axis plane
/// where the points vary most), or None when it does not fit.
pub fn fit_circle(points: &[(f64, Vec<f64>)], s: &AssociationSettings) -> Option<CircleFit> {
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
    // Solve [x y 1] [D E F]' = -(x^2 + y^2) in least squares, by the normal
    // equations A'A s = A'b (3 x 3).
    let mut ata = Matrix3::<f64>::zeros();
    let mut atb = Vector3::<f64>::zeros();
    for (_, p) in points {
        let row = Vector3::new(p[i], p[j], 1.0);
        let rhs = -(p[i] * p[i] + p[j] * p[j]);
        ata.ger(1.0, &row, &row, 1.0);
        atb.axpy(rhs, &row, 1.0);
    }
    // Cramer's rule, as before nalgebra: the Kasa normal equations of a
    // small arc far from the origin are ill-conditioned (F ~ |c|^2 against
    // r^2), and an LU solve, rounding differently, accepted and refused
    // other fits near the thresholds (the equivalence test caught it).
    let det = ata.determinant();
    if det.abs() < 1e-12 {
        // A degenerate point set (collinear, or all points equal).
        return None;
    }
    let sol = Vector3::from_fn(|k, _| {
        let mut m = ata;
        m.set_column(k, &atb);
        m.determinant() / det
    });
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

struct Track {
    id: usize,
    filter: KalmanTracker,
    history: VecDeque<(f64, Vec<f64>)>,
    misses: usize,
    radius: f64,
}

/// The tracker: association, births and deaths, and the forecast.
pub struct AssociatingTracker {
    settings: AssociationSettings,
    sensor_noise: f64,
    tracks: Vec<Track>,
    next_id: usize,
}

impl AssociatingTracker {
    pub fn new(settings: AssociationSettings, sensor_noise: f64) -> Self {
        AssociatingTracker {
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
        fit_circle(&t.history.iter().cloned().collect::<Vec<_>>(), &self.settings)
    }

    fn predicted(&self, t: &Track, time: f64) -> Option<Vec<f64>> {
        let f = t.filter.forecast(time, 0, 0.1);
        f.obstacles.first().map(|o| o.centers.clone())
    }
}

impl ObstaclePredictor for AssociatingTracker {
    /// Detections' ids are ignored: association is by position.
    fn observe(&mut self, time: f64, detections: &[Measurement]) {
        // Gated nearest-neighbour assignment, closest pairs first.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            if let Some(p) = self.predicted(t, time) {
                for (di, d) in detections.iter().enumerate() {
                    let c = dist(&p, &d.position);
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
            let mut filter = KalmanTracker::new(self.settings.filter.clone(), self.sensor_noise);
            filter.observe(
                time,
                &[Measurement {
                    id: 0,
                    position: d.position.clone(),
                    radius: d.radius,
                }],
            );
            self.tracks.push(Track {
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
            if let Some(c) = fit_circle(&t.history.iter().cloned().collect::<Vec<_>>(), &self.settings) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;
    use crate::sim::Simulator;

    #[test]
    fn circles_are_fitted_in_2d_and_in_the_rotor_plane_in_3d() {
        let s = AssociationSettings::default();
        let pts: Vec<(f64, Vec<f64>)> = (0..30)
            .map(|k| {
                let t = k as f64 * 0.1;
                (
                    t,
                    vec![
                        5.0 + 1.5 * (0.3 + 0.5 * t).cos(),
                        1.0,
                        7.0 + 1.5 * (0.3 + 0.5 * t).sin(),
                    ],
                )
            })
            .collect();
        let c = fit_circle(&pts, &s).expect("a circle");
        assert_eq!(c.plane, [0, 2]);
        assert!((c.radius - 1.5).abs() < 1e-9 && (c.omega - 0.5).abs() < 1e-9);
        let p = c.position(4.0);
        assert!((p[0] - (5.0 + 1.5 * 2.3f64.cos())).abs() < 1e-9 && (p[1] - 1.0).abs() < 1e-9);
        // A straight line does not fit.
        let line: Vec<(f64, Vec<f64>)> = (0..30).map(|k| (k as f64 * 0.1, vec![k as f64 * 0.05, 1.0])).collect();
        assert!(fit_circle(&line, &s).is_none());
    }

    #[test]
    fn tracks_persist_through_association_and_beat_constant_velocity_on_orbits() {
        let sc = Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenarios/dynamic-3.toml")).unwrap();
        let mut sim = Simulator::new(&sc, 2, 0);
        let mut assoc = AssociatingTracker::new(AssociationSettings::default(), 0.0);
        let mut cv = KalmanTracker::new(TrackerSettings::default(), 0.0);
        for _ in 0..40 {
            let mut m = sim.measure();
            m.reverse(); // order and ids carry no information
            for x in m.iter_mut() {
                x.id = 99;
            }
            assoc.observe(sim.time(), &m);
            cv.observe(sim.time(), &sim.measure());
            sim.step(&[0.0, 0.0]);
        }
        assert_eq!(
            assoc.track_count(),
            sc.obstacles.len(),
            "tracks were lost or duplicated"
        );
        // Forecast 1.5 s ahead against the truth.
        let (fa, fc) = (
            assoc.forecast(sim.time() - 0.1, 15, 0.1),
            cv.forecast(sim.time() - 0.1, 15, 0.1),
        );
        let mut future = Simulator::new(&sc, 2, 0);
        for _ in 0..(39 + 15) {
            future.step(&[0.0, 0.0]);
        }
        let truth = future.obstacle_positions();
        let err = |f: &ObstacleForecast| -> f64 {
            truth
                .iter()
                .map(|p| {
                    f.obstacles
                        .iter()
                        .map(|o| dist(&o.centers[15 * 2..16 * 2], p))
                        .fold(f64::INFINITY, f64::min)
                })
                .fold(0.0, f64::max)
        };
        let (ea, ec) = (err(&fa), err(&fc));
        assert!(ea < 0.5 * ec, "circle forecast error {ea} vs constant velocity {ec}");
    }
}
