//! `petrel-tracker`: obstacle tracking. Noisy detections in
//! (`petrel/<d>/obstacles/detections`), a forecast over the planning horizon
//! out (`petrel/<d>/obstacles`), made by one of the core's predictors behind
//! [`ObstaclePredictor`]: the associating tracker (gated nearest-neighbour
//! association, births and deaths of tracks, a Kalman filter per track and a
//! circular-motion fit where it fits), or the per-id Kalman tracker of
//! `petrel eval` when the detections' ids can be trusted (the simulator's).
//!
//! In a fleet ([`TrackerConfig::peers`]) it also hears every other drone's
//! state estimate (`petrel/*/state`) and forecasts those drones as
//! obstacles (the core's [`PeerTracks`]), merged into the same forecast.

use anyhow::Result;
use petrel_core::peers::{PeerSettings, PeerTracks};
use petrel_core::prediction::{KalmanTracker, ObstaclePredictor, TrackerSettings};
use petrel_core::tracker::{AssociatingTracker, AssociationSettings};
use petrel_msgs::{keys, pb};
use petrel_service::{accept_bytes, announce, lock, put_now, Shutdown, Stats, ZContext};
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
    /// Other drones of the fleet as obstacles, from their state estimates.
    pub peers: Option<PeerSettings>,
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
            peers: None,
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
    peers: Option<PeerTracks>,
    last_time: f64,
    stats: Stats,
}

impl Tracker {
    pub fn new(config: TrackerConfig, stats: Stats) -> Self {
        let predictor = config.predictor();
        let peers = config.peers.clone().map(|p| PeerTracks::new(p, config.dim));
        Tracker {
            config,
            predictor,
            peers,
            last_time: f64::NEG_INFINITY,
            stats,
        }
    }

    /// Another drone's state estimate on `key` (`petrel/<peer>/state`);
    /// this drone's own, and any when the fleet is off, are ignored.
    pub fn on_peer_state(&mut self, key: &str, payload: &[u8]) {
        let Some(peers) = self.peers.as_mut() else { return };
        let Some((petrel_msgs::keys::DroneKey::State, peer)) = keys::parse_drone_key(key) else {
            return;
        };
        if peer == self.config.drone {
            return;
        }
        let dim = self.config.dim;
        let Some(s) = accept_bytes(key, payload, &self.stats, "StateEstimate", |m: pb::StateEstimate| {
            petrel_msgs::state_estimate(&m, &peer, dim)
        }) else {
            return;
        };
        let velocity = if s.velocity.is_empty() {
            vec![0.0; dim]
        } else {
            s.velocity
        };
        if peers.observe(&peer, s.stamp.time_s, &s.position, &velocity) {
            self.stats.add("peer_states", 1.0);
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
        let mut f = self.predictor.forecast(stamp.time_s, c.horizon, c.dt);
        if let Some(peers) = &self.peers {
            f.obstacles.extend(peers.forecast(stamp.time_s, c.horizon, c.dt));
            stats.set("peers", peers.live(stamp.time_s) as f64);
        }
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
    let has_peers = config.peers.is_some();
    // The tracker runs on zenoh's thread, in its subscribers' callbacks:
    // a forecast leaves as soon as its detections are in, with no hop
    // through the async runtime (a wake-up on every plan's critical path).
    let tracker = std::sync::Arc::new(std::sync::Mutex::new(Tracker::new(config.clone(), stats.clone())));
    let (out, publisher, on_detections) = (keys::obstacles(&d), session.clone(), tracker.clone());
    let _sub = session
        .declare_subscriber(keys::detections(&d))
        .callback(move |sample| {
            let m = lock(&on_detections).on_detections(sample.key_expr().as_str(), &sample.payload().to_bytes());
            if let Some(m) = m {
                put_now(&publisher, &out, &m);
            }
        })
        .await
        .zctx(|| "subscribing to the detections".into())?;
    // The fleet's estimates, when it has peers.
    let _fleet = if has_peers {
        Some(
            session
                .declare_subscriber(keys::ALL_STATES)
                .callback(move |s| {
                    lock(&tracker).on_peer_state(s.key_expr().as_str(), &s.payload().to_bytes());
                })
                .await
                .zctx(|| "subscribing to the fleet's state estimates".into())?,
        )
    } else {
        None
    };
    let _presence = announce(
        &session,
        "tracker",
        &config.id,
        &d,
        keys::status(&d, "tracker"),
        stats.clone(),
    )
    .await?;
    shutdown.wait().await;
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

    fn estimate(d: &str, t: f64, p: [f64; 2], v: [f64; 2]) -> Vec<u8> {
        petrel_msgs::encode(&pb::StateEstimate {
            header: Some(petrel_msgs::header(d, 1, t)),
            position: p.to_vec(),
            velocity: v.to_vec(),
            age_s: 0.0,
        })
    }

    #[test]
    fn in_a_fleet_the_other_drones_are_forecast_as_obstacles_and_the_own_estimate_is_not() {
        let stats = Stats::default();
        let mut config = TrackerConfig::new("d1", 2, 0.1, 0.0);
        config.peers = Some(PeerSettings::default());
        let mut t = Tracker::new(config, stats.clone());
        t.on_peer_state(&keys::state("d1"), &estimate("d1", 0.9, [0.0, 0.0], [0.0, 0.0]));
        t.on_peer_state(&keys::state("d2"), &estimate("d2", 0.9, [4.0, 1.0], [-1.0, 0.0]));
        // Garbage from a peer is refused and counted; the drone's raw state is not an estimate.
        t.on_peer_state(&keys::state("d3"), &[0xff, 0x01]);
        t.on_peer_state(&keys::state_raw("d3"), &estimate("d3", 0.9, [1.0, 1.0], [0.0, 0.0]));
        assert_eq!(stats.get("malformed"), 1.0);
        let f = t
            .on_detections(&keys::detections("d1"), &detections(1, 1.0, &[[8.0, 8.0]]))
            .expect("a forecast");
        assert_eq!(f.obstacles.len(), 2, "the detection and d2: {f:?}");
        let peer = f
            .obstacles
            .iter()
            .find(|o| petrel_core::peers::is_peer(o.id as usize))
            .expect("d2 as a peer track");
        // 0.1 s after its estimate, at -1 m/s.
        assert!((peer.centers[0] - 3.9).abs() < 1e-9, "{:?}", peer.centers);
        assert_eq!(stats.get("peers"), 1.0);
        // A tracker out of a fleet hears nobody.
        let mut alone = Tracker::new(TrackerConfig::new("d1", 2, 0.1, 0.0), Stats::default());
        alone.on_peer_state(&keys::state("d2"), &estimate("d2", 0.9, [4.0, 1.0], [-1.0, 0.0]));
        let f = alone
            .on_detections(&keys::detections("d1"), &detections(1, 1.0, &[[8.0, 8.0]]))
            .unwrap();
        assert_eq!(f.obstacles.len(), 1);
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
