//! `petrel-relay`: the state-estimation relay. Raw drone states in
//! (`petrel/<d>/state/raw`), filtered, rate-limited estimates with their age
//! out (`petrel/<d>/state`). The filter is the core's [`RelayFilter`].

use anyhow::Result;
use petrel_core::relay::{RelayFilter, RelayOutcome, RelaySettings};
use petrel_msgs::{keys, pb};
use petrel_service::{accept, announce, put, Shutdown, Stats, ZContext};
use zenoh::Session;

#[derive(Clone, Debug)]
pub struct RelayConfig {
    pub drone: String,
    pub dim: usize,
    pub id: String,
    pub settings: RelaySettings,
}

pub async fn run(session: Session, config: RelayConfig, shutdown: Shutdown) -> Result<()> {
    let stats = Stats::default();
    stats.set_state("waiting", "no raw state yet");
    let d = &config.drone;
    let sub = session
        .declare_subscriber(keys::state_raw(d))
        .await
        .zctx(|| "subscribing to the raw state".into())?;
    let _presence = announce(
        &session,
        "relay",
        &config.id,
        d,
        keys::status(d, "relay"),
        stats.clone(),
    )
    .await?;
    let mut filter = RelayFilter::new(config.settings.clone());
    let out = keys::state(d);
    loop {
        let sample = tokio::select! {
            _ = shutdown.wait() => break,
            s = sub.recv_async() => match s { Ok(s) => s, Err(_) => break },
        };
        stats.add("received", 1.0);
        let Some(raw) = accept(&sample, &stats, "DroneState", |m: pb::DroneState| {
            petrel_msgs::raw_state(&m, d, config.dim)
        }) else {
            continue;
        };
        // The filter runs on the source's clock; the age is the wall-clock
        // time since the raw state was stamped.
        let age = raw.stamp.age_s();
        match filter.push(raw.stamp.time_s, raw.stamp.time_s + age, &raw.position) {
            RelayOutcome::Publish(e) => {
                let m = pb::StateEstimate {
                    header: Some(petrel_msgs::header(d, raw.stamp.seq, raw.stamp.time_s)),
                    position: e.position,
                    velocity: e.velocity,
                    age_s: e.age,
                };
                put(&session, &out, &m).await;
                stats.add("published", 1.0);
                stats.set("age_s", e.age);
                stats.set_state("relaying", "");
            }
            RelayOutcome::Held => stats.add("held", 1.0),
            RelayOutcome::Refused(why) => {
                tracing::warn!("refused a raw state: {why}");
                stats.add("refused", 1.0);
            }
        }
    }
    drop(sub);
    Ok(())
}
