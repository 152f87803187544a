//! The state-estimation relay's logic: filters the raw drone state (a
//! constant-velocity Kalman filter per axis, outliers beyond a gate refused),
//! rate-limits what it republishes, and stamps each estimate with the age of
//! the newest raw state behind it.

use crate::prediction::{KalmanTracker, ObstaclePredictor, TrackerSettings};
use crate::settings::{non_negative, positive, SettingsError};
use crate::sim::Measurement;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RelaySettings {
    /// At most one estimate per this many seconds.
    pub min_interval: f64,
    /// A raw position farther than this from the prediction is refused (m).
    pub gate: f64,
    pub filter: TrackerSettings,
}

impl RelaySettings {
    /// Every field in its range (a typed error naming the first that is not).
    pub fn validate(&self) -> Result<(), SettingsError> {
        non_negative("min_interval", self.min_interval)?;
        positive("gate", self.gate)?;
        self.filter.validate().map_err(|e| e.within("filter"))
    }
}

impl Default for RelaySettings {
    fn default() -> Self {
        RelaySettings {
            min_interval: 0.05,
            gate: 1.0,
            // The drone's own state: its filter's estimate, not an
            // obstacle's evidence of standing still.
            filter: TrackerSettings {
                accel_noise: 5.0,
                evidence: false,
                ..TrackerSettings::default()
            },
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Estimate {
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    /// Seconds between the raw state's stamp and `now`.
    pub age: f64,
}

/// What the relay did with a raw state.
#[derive(Clone, Debug, PartialEq)]
pub enum RelayOutcome {
    Publish(Estimate),
    /// Filtered in, but within the rate limit.
    Held,
    /// Refused: not finite, out of order, or beyond the gate.
    Refused(String),
}

pub struct RelayFilter {
    settings: RelaySettings,
    filter: KalmanTracker,
    last_stamp: Option<f64>,
    last_published: Option<f64>,
}

impl RelayFilter {
    pub fn new(settings: RelaySettings) -> Self {
        let filter = KalmanTracker::new(settings.filter.clone(), 0.0);
        RelayFilter {
            settings,
            filter,
            last_stamp: None,
            last_published: None,
        }
    }

    /// A raw state stamped `stamp`, received at `now`.
    pub fn push(&mut self, stamp: f64, now: f64, position: &[f64]) -> RelayOutcome {
        if !stamp.is_finite() || !position.iter().all(|x| x.is_finite()) {
            return RelayOutcome::Refused("non-finite state".into());
        }
        if self.last_stamp.is_some_and(|t| stamp <= t) {
            return RelayOutcome::Refused(format!("out of order (stamp {stamp})"));
        }
        if let Some(f) = self.filter.forecast(stamp, 0, 0.1).obstacles.first() {
            let d = crate::geometry::dist(&f.centers, position);
            if d > self.settings.gate {
                return RelayOutcome::Refused(format!("jump of {d:.2} m beyond the {} m gate", self.settings.gate));
            }
        }
        self.filter.observe(
            stamp,
            &[Measurement {
                id: 0,
                position: position.to_vec(),
                radius: 1.0,
            }],
        );
        self.last_stamp = Some(stamp);
        if self
            .last_published
            .is_some_and(|t| now - t < self.settings.min_interval - 1e-9)
        {
            return RelayOutcome::Held;
        }
        self.last_published = Some(now);
        let (p, v) = self.filter.estimate(0).expect("observed above");
        RelayOutcome::Publish(Estimate {
            position: p,
            velocity: v,
            age: (now - stamp).max(0.0),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filters_rate_limits_and_refuses_bad_states() {
        let mut r = RelayFilter::new(RelaySettings::default());
        let mut published = 0;
        for k in 0..100 {
            let t = k as f64 * 0.01; // 100 Hz raw
            match r.push(t, t + 0.002, &[0.5 * t, 1.0]) {
                RelayOutcome::Publish(e) => {
                    published += 1;
                    assert!((e.age - 0.002).abs() < 1e-12);
                }
                RelayOutcome::Held => {}
                RelayOutcome::Refused(m) => panic!("refused a good state: {m}"),
            }
        }
        assert!((19..=21).contains(&published), "{published} estimates at a 20 Hz limit");
        assert!(matches!(r.push(2.0, 2.0, &[f64::NAN, 1.0]), RelayOutcome::Refused(_)));
        assert!(matches!(r.push(0.5, 2.0, &[0.25, 1.0]), RelayOutcome::Refused(_)));
        assert!(matches!(r.push(1.1, 2.0, &[9.0, 1.0]), RelayOutcome::Refused(_)));
        // The filter still tracks afterwards.
        assert!(matches!(r.push(1.2, 2.0, &[0.6, 1.0]), RelayOutcome::Publish(_)));
    }
}
