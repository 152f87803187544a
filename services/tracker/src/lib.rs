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
use petrel_service::{accept, announce, put, Shutdown, Stats, ZContext};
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

pub async fn run(session: Session, config: TrackerConfig, shutdown: Shutdown) -> Result<()> {
    let stats = Stats::default();
    stats.set_state("waiting", "no detections yet");
    let d = &config.drone;
    let sub = session
        .declare_subscriber(keys::detections(d))
        .await
        .zctx(|| "subscribing to the detections".into())?;
    let _presence = announce(
        &session,
        "tracker",
        &config.id,
        d,
        keys::status(d, "tracker"),
        stats.clone(),
    )
    .await?;
    let mut predictor = config.predictor();
    let out = keys::obstacles(d);
    let mut last_time = f64::NEG_INFINITY;
    loop {
        let sample = tokio::select! {
            _ = shutdown.wait() => break,
            s = sub.recv_async() => match s { Ok(s) => s, Err(_) => break },
        };
        stats.add("received", 1.0);
        let Some((stamp, measurements)) = accept(&sample, &stats, "Detections", |m: pb::Detections| {
            petrel_msgs::detections(&m, d, config.dim)
        }) else {
            continue;
        };
        if stamp.time_s < last_time {
            tracing::warn!("detections out of order (time {} after {last_time})", stamp.time_s);
            stats.add("out_of_order", 1.0);
            continue;
        }
        last_time = stamp.time_s;
        predictor.observe(stamp.time_s, &measurements);
        let f = predictor.forecast(stamp.time_s, config.horizon, config.dt);
        let mut m = pb::ObstacleForecast::from(&f);
        // An empty forecast still says the mission's dimension.
        m.dim = config.dim as u32;
        m.horizon = config.horizon as u32;
        m.dt = config.dt;
        m.header = Some(petrel_msgs::header(d, stamp.seq, stamp.time_s));
        put(&session, &out, &m).await;
        stats.add("published", 1.0);
        stats.set("tracks", f.obstacles.len() as f64);
        stats.set_state("tracking", format!("{} tracks", f.obstacles.len()));
    }
    Ok(())
}
