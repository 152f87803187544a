//! `petrel-relay`: the state-estimation relay. Raw drone states in
//! (`petrel/<d>/state/raw`), filtered, rate-limited estimates with their age
//! out (`petrel/<d>/state`). The filter is the core's [`RelayFilter`].

use anyhow::Result;
use petrel_core::relay::{RelayFilter, RelayOutcome, RelaySettings};
use petrel_msgs::{keys, pb};
use petrel_service::{accept_bytes, announce, lock, put_now, Shutdown, Stats, ZContext};
use zenoh::Session;

#[derive(Clone, Debug)]
pub struct RelayConfig {
    pub drone: String,
    pub dim: usize,
    pub id: String,
    pub settings: RelaySettings,
}

/// The relay's logic with no network: a raw state's payload in, the
/// estimate to publish (if any) out.
pub struct Relay {
    config: RelayConfig,
    filter: RelayFilter,
    stats: Stats,
}

impl Relay {
    pub fn new(config: RelayConfig, stats: Stats) -> Self {
        let filter = RelayFilter::new(config.settings.clone());
        Relay { config, filter, stats }
    }

    /// One raw state (`key`'s payload) at wall time `now_us` (µs since the
    /// epoch: the estimate's age is counted from the raw state's stamp).
    pub fn on_raw_state(&mut self, key: &str, payload: &[u8], now_us: i64) -> Option<pb::StateEstimate> {
        let (d, stats) = (&self.config.drone, &self.stats);
        stats.add("received", 1.0);
        let raw = accept_bytes(key, payload, stats, "DroneState", |m: pb::DroneState| {
            petrel_msgs::raw_state(&m, d, self.config.dim)
        })?;
        // The filter runs on the source's clock; the age is the wall-clock
        // time since the raw state was stamped.
        let age = ((now_us - raw.stamp.stamp_us) as f64 * 1e-6).max(0.0);
        match self
            .filter
            .push(raw.stamp.time_s, raw.stamp.time_s + age, &raw.position)
        {
            RelayOutcome::Publish(e) => {
                stats.add("published", 1.0);
                stats.set("age_s", e.age);
                stats.set_state("relaying", "");
                Some(pb::StateEstimate {
                    header: Some(petrel_msgs::header(d, raw.stamp.seq, raw.stamp.time_s)),
                    position: e.position,
                    velocity: e.velocity,
                    age_s: e.age,
                })
            }
            RelayOutcome::Held => {
                stats.add("held", 1.0);
                None
            }
            RelayOutcome::Refused(why) => {
                tracing::warn!("refused a raw state: {why}");
                stats.add("refused", 1.0);
                None
            }
        }
    }
}

pub async fn run(session: Session, config: RelayConfig, shutdown: Shutdown) -> Result<()> {
    let stats = Stats::default();
    stats.set_state("waiting", "no raw state yet");
    let d = config.drone.clone();
    let out = keys::state(&d);
    // Each raw state is filtered and its estimate published on zenoh's
    // thread, in the subscriber's callback: no hop through the async
    // runtime between the state's arrival and the estimate's departure
    // (each hop a wake-up on a plan's critical path).
    let relay = std::sync::Mutex::new(Relay::new(config.clone(), stats.clone()));
    let publisher = session.clone();
    let _sub = session
        .declare_subscriber(keys::state_raw(&d))
        .callback(move |sample| {
            let payload = sample.payload().to_bytes();
            let m = lock(&relay).on_raw_state(sample.key_expr().as_str(), &payload, petrel_msgs::now_us());
            if let Some(m) = m {
                put_now(&publisher, &out, &m);
            }
        })
        .await
        .zctx(|| "subscribing to the raw state".into())?;
    let _presence = announce(
        &session,
        "relay",
        &config.id,
        &d,
        keys::status(&d, "relay"),
        stats.clone(),
    )
    .await?;
    shutdown.wait().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    //! The relay's logic, messages in and out, no network.
    use super::*;
    use petrel_core::relay::RelaySettings;

    fn relay() -> (Relay, Stats) {
        let stats = Stats::default();
        let config = RelayConfig {
            drone: "d1".into(),
            dim: 2,
            id: "0".into(),
            settings: RelaySettings::default(),
        };
        (Relay::new(config, stats.clone()), stats)
    }

    fn raw(seq: u64, t: f64, position: Vec<f64>, drone: &str) -> Vec<u8> {
        let mut header = petrel_msgs::header(drone, seq, t);
        header.stamp_us = 1_000_000 + (t * 1e6) as i64;
        petrel_msgs::encode(&pb::DroneState {
            header: Some(header),
            position,
            velocity: vec![],
        })
    }

    #[test]
    fn a_raw_state_gives_an_estimate_with_its_age() {
        let (mut r, stats) = relay();
        let key = keys::state_raw("d1");
        let e = r
            .on_raw_state(&key, &raw(1, 0.0, vec![1.0, 2.0], "d1"), 1_000_000 + 30_000)
            .expect("the first state is published");
        assert_eq!(e.header.as_ref().unwrap().seq, 1);
        assert_eq!(e.position.len(), 2);
        assert!(
            (e.position[0] - 1.0).abs() < 0.2 && (e.position[1] - 2.0).abs() < 0.2,
            "{e:?}"
        );
        assert!((e.age_s - 0.03).abs() < 1e-9, "age {}", e.age_s);
        assert_eq!(stats.get("published"), 1.0);
    }

    #[test]
    fn garbage_nan_and_another_drone_are_counted_and_publish_nothing() {
        let (mut r, stats) = relay();
        let key = keys::state_raw("d1");
        assert!(r.on_raw_state(&key, &[0xff, 0x01, 0xfe], 0).is_none());
        assert!(r
            .on_raw_state(&key, &raw(1, 0.0, vec![f64::NAN, 1.0], "d1"), 0)
            .is_none());
        assert!(r
            .on_raw_state(&key, &raw(1, 0.0, vec![1.0, 1.0, 1.0], "d1"), 0)
            .is_none());
        assert!(r.on_raw_state(&key, &raw(1, 0.0, vec![1.0, 1.0], "d7"), 0).is_none());
        assert_eq!(stats.get("malformed"), 4.0);
        assert_eq!(stats.get("published"), 0.0);
        // ... and a good state after them still goes through.
        assert!(r
            .on_raw_state(&key, &raw(2, 0.1, vec![1.0, 1.0], "d1"), 1_100_000)
            .is_some());
    }
}
