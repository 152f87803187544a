//! `petrel-tracker`: obstacle tracking. Noisy detections in
//! (`petrel/<d>/obstacles/detections`), a forecast over the planning horizon
//! out (`petrel/<d>/obstacles`), made by one of the core's predictors behind
//! [`ObstaclePredictor`]: the associating tracker (gated nearest-neighbour
//! association, births and deaths of tracks, a Kalman filter per track and a
//! circular-motion fit where it fits), or the per-id Kalman tracker of
//! `petrel eval` when the detections' ids can be trusted (the simulator's).

use anyhow::Result;
use petrel_core::prediction::{KalmanTracker, ObstaclePredictor, TrackerSettings};
use petrel_core::tracker::{AssociatingTracker, AssociationSettings};
use petrel_msgs::{keys, pb};
use petrel_service::{accept_bytes, announce, put, Shutdown, Stats, ZContext};
use zenoh::Session;

/// Which predictor the tracker runs.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum TrackerKind {
    /// Association by position (detection ids ignored), births, deaths, circle fits.
    #[default]
    Associate,
    /// One Kalman filter per detection id, as `petrel eval` does.
    Ids,
}

#[derive(Clone, Debug)]
pub struct TrackerConfig {
    pub drone: String,
    pub dim: usize,
    pub id: String,
    pub kind: TrackerKind,
    /// Steps of the forecast and their length (s).
    pub horizon: usize,
    pub dt: f64,
    /// The detections' position noise (m, standard deviation).
    pub sensor_noise: f64,
    pub association: AssociationSettings,
    pub kalman: TrackerSettings,
}

impl TrackerConfig {
    pub fn new(drone: &str, dim: usize, dt: f64, sensor_noise: f64) -> Self {
        TrackerConfig {
            drone: drone.into(),
            dim,
            id: "0".into(),
            kind: TrackerKind::default(),
            horizon: 32,
            dt,
            sensor_noise,
            association: AssociationSettings::default(),
            kalman: TrackerSettings::default(),
        }
    }

    fn predictor(&self) -> Box<dyn ObstaclePredictor> {
        match self.kind {
            TrackerKind::Associate => Box::new(AssociatingTracker::new(self.association.clone(), self.sensor_noise)),
            TrackerKind::Ids => Box::new(KalmanTracker::new(self.kalman.clone(), self.sensor_noise)),
        }
    }
}

/// The tracker's logic with no network: a detections payload in, the
/// forecast to publish (if any) out.
pub struct Tracker {
    config: TrackerConfig,
    predictor: Box<dyn ObstaclePredictor>,
    last_time: f64,
    stats: Stats,
}

impl Tracker {
    pub fn new(config: TrackerConfig, stats: Stats) -> Self {
        let predictor = config.predictor();
        Tracker {
            config,
            predictor,
            last_time: f64::NEG_INFINITY,
            stats,
        }
    }

    /// One message of detections on `key`.
    pub fn on_detections(&mut self, key: &str, payload: &[u8]) -> Option<pb::ObstacleForecast> {
        let (c, stats) = (&self.config, &self.stats);
        stats.add("received", 1.0);
        let (stamp, measurements) = accept_bytes(key, payload, stats, "Detections", |m: pb::Detections| {
            petrel_msgs::detections(&m, &c.drone, c.dim)
        })?;
        if stamp.time_s < self.last_time {
            tracing::warn!(
                "detections out of order (time {} after {})",
                stamp.time_s,
                self.last_time
            );
            stats.add("out_of_order", 1.0);
            return None;
        }
        self.last_time = stamp.time_s;
        self.predictor.observe(stamp.time_s, &measurements);
        let f = self.predictor.forecast(stamp.time_s, c.horizon, c.dt);
        let mut m = pb::ObstacleForecast::from(&f);
        // An empty forecast still says the mission's dimension.
        m.dim = c.dim as u32;
        m.horizon = c.horizon as u32;
        m.dt = c.dt;
        m.header = Some(petrel_msgs::header(&c.drone, stamp.seq, stamp.time_s));
        stats.add("published", 1.0);
        stats.set("tracks", f.obstacles.len() as f64);
        stats.set_state("tracking", format!("{} tracks", f.obstacles.len()));
        Some(m)
    }
}

pub async fn run(session: Session, config: TrackerConfig, shutdown: Shutdown) -> Result<()> {
    let stats = Stats::default();
    stats.set_state("waiting", "no detections yet");
    let d = config.drone.clone();
    let sub = session
        .declare_subscriber(keys::detections(&d))
        .await
        .zctx(|| "subscribing to the detections".into())?;
    let _presence = announce(
        &session,
        "tracker",
        &config.id,
        &d,
        keys::status(&d, "tracker"),
        stats.clone(),
    )
    .await?;
    let mut tracker = Tracker::new(config, stats);
    let out = keys::obstacles(&d);
    loop {
        let sample = tokio::select! {
            _ = shutdown.wait() => break,
            s = sub.recv_async() => match s { Ok(s) => s, Err(_) => break },
        };
        if let Some(m) = tracker.on_detections(sample.key_expr().as_str(), &sample.payload().to_bytes()) {
            put(&session, &out, &m).await;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    //! The tracker's logic, messages in and out, no network.
    use super::*;

    fn detections(seq: u64, t: f64, positions: &[[f64; 2]]) -> Vec<u8> {
        petrel_msgs::encode(&pb::Detections {
            header: Some(petrel_msgs::header("d1", seq, t)),
            detections: positions
                .iter()
                .enumerate()
                .map(|(i, p)| pb::Detection {
                    id: i as u32,
                    position: p.to_vec(),
                    radius: 0.3,
                })
                .collect(),
        })
    }

    #[test]
    fn a_moving_detection_becomes_a_track_forecast_along_its_motion() {
        for kind in [TrackerKind::Associate, TrackerKind::Ids] {
            let stats = Stats::default();
            let mut config = TrackerConfig::new("d1", 2, 0.1, 0.0);
            config.kind = kind;
            let mut t = Tracker::new(config, stats.clone());
            let key = keys::detections("d1");
            let mut last = None;
            for k in 0..20 {
                let x = 0.05 * k as f64; // 0.5 m/s along x
                last = t.on_detections(&key, &detections(k, 0.1 * k as f64, &[[x, 1.0]]));
            }
            let f = last.expect("a forecast per message");
            assert_eq!(f.obstacles.len(), 1, "{kind:?}: {f:?}");
            assert_eq!(f.horizon, 32);
            let o = &f.obstacles[0];
            // Centres per step, dim numbers each: the last step is 3.2 s ahead.
            let end = &o.centers[o.centers.len() - 2..];
            assert!((end[0] - (0.95 + 0.5 * 3.2)).abs() < 0.2, "{kind:?}: predicted {end:?}");
            assert!((end[1] - 1.0).abs() < 0.1, "{kind:?}: predicted {end:?}");
            assert_eq!(stats.get("published"), 20.0);
        }
    }

    #[test]
    fn garbage_and_out_of_order_detections_are_counted_and_publish_nothing() {
        let stats = Stats::default();
        let mut t = Tracker::new(TrackerConfig::new("d1", 2, 0.1, 0.0), stats.clone());
        let key = keys::detections("d1");
        assert!(t.on_detections(&key, &[0xff, 0x00, 0x13]).is_none());
        assert!(t.on_detections(&key, &detections(2, 1.0, &[[0.0, 0.0]])).is_some());
        assert!(t.on_detections(&key, &detections(1, 0.5, &[[0.0, 0.0]])).is_none());
        assert_eq!(stats.get("malformed"), 1.0);
        assert_eq!(stats.get("out_of_order"), 1.0);
        assert_eq!(stats.get("published"), 1.0);
    }
}
