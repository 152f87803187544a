//! `petrel-ctl`: operator tools over zenoh queries and puts. List the live
//! services, read a drone's state, plan, statistics and status, set a goal,
//! follow a key.

pub mod certs;

use anyhow::{bail, Context, Result};
use petrel_msgs::{keys, pb};
use petrel_service::{ask_once, Answer, ZContext};
use std::time::Duration;
use zenoh::Session;

/// Every service's status for `drone`, and the projectors' (drone `svc`).
pub async fn statuses(session: &Session, drone: &str, timeout: Duration) -> Result<Vec<pb::Status>> {
    let mut out = Vec::new();
    for key in [
        format!("petrel/{drone}/status/**"),
        "petrel/svc/projector/*/status".to_string(),
    ] {
        let replies = session
            .get(key.clone())
            .timeout(timeout)
            .await
            .zctx(|| format!("querying {key}"))?;
        while let Ok(r) = replies.recv_async().await {
            match r.result() {
                Ok(s) => match petrel_msgs::decode::<pb::Status>(&s.payload().to_bytes()) {
                    Ok(st) => out.push(st),
                    Err(e) => tracing::warn!("a malformed status from {}: {e}", s.key_expr()),
                },
                Err(e) => tracing::warn!("a status query failed: {:?}", e.payload().to_bytes()),
            }
        }
    }
    out.sort_by(|a, b| a.service.cmp(&b.service));
    Ok(out)
}

/// Sets drone `drone`'s goal by asking its sampler (the
/// `petrel/<d>/goal/set` query): the sampler's answer, or its refusal with
/// the reason as an error.
pub async fn set_goal(session: &Session, drone: &str, position: &[f64], timeout: Duration) -> Result<String> {
    if position.is_empty() || !position.iter().all(|x| x.is_finite()) {
        bail!("a goal needs finite coordinates, got {position:?}");
    }
    let m = pb::Goal {
        header: Some(petrel_msgs::header(drone, 0, 0.0)),
        position: position.to_vec(),
    };
    ask(
        session,
        &keys::goal_set(drone),
        Some(petrel_msgs::encode(&m)),
        timeout,
        "sampler",
    )
    .await
}

/// The first answer to a query on `key`, as text; a refusal (an error
/// reply) as an error with its reason; none within `timeout` as an error
/// naming `who` did not answer.
async fn ask(session: &Session, key: &str, payload: Option<Vec<u8>>, timeout: Duration, who: &str) -> Result<String> {
    match ask_once(session, key, payload, timeout).await? {
        Answer::Replied(bytes) => Ok(String::from_utf8_lossy(&bytes).to_string()),
        Answer::Refused(why) => bail!("the {who} refused: {why}"),
        Answer::Nothing => bail!("no {who} answered {key} within {:.1} s", timeout.as_secs_f64()),
    }
}

/// Asks drone `drone`'s edge to resume a vehicle link that lost its
/// autopilot (the `petrel/<d>/edge/resume` query): its answer, or the
/// edge's refusal with the reason as an error.
pub async fn resume(session: &Session, drone: &str, timeout: Duration) -> Result<String> {
    ask(session, &keys::edge_resume(drone), None, timeout, "edge").await
}

/// The next message on `key`, decoded by the key's message type and shown
/// as text; `None` after `timeout`.
pub async fn next_on(session: &Session, key: &str, timeout: Duration) -> Result<Option<String>> {
    let sub = session
        .declare_subscriber(key)
        .await
        .zctx(|| format!("subscribing to {key}"))?;
    match tokio::time::timeout(timeout, sub.recv_async()).await {
        Ok(Ok(s)) => Ok(Some(describe(s.key_expr().as_str(), &s.payload().to_bytes()))),
        Ok(Err(_)) | Err(_) => Ok(None),
    }
}

/// A message shown by the type its key carries (DESIGN §4's table).
pub fn describe(key: &str, bytes: &[u8]) -> String {
    fn show<M: prost::Message + Default + std::fmt::Debug>(bytes: &[u8]) -> String {
        match petrel_msgs::decode::<M>(bytes) {
            Ok(m) => format!("{m:?}"),
            Err(e) => format!("<{e}>"),
        }
    }
    use keys::DroneKey::*;
    match keys::parse_drone_key(key).map(|(kind, _)| kind) {
        Some(StateRaw) => show::<pb::DroneState>(bytes),
        Some(State) => show::<pb::StateEstimate>(bytes),
        Some(Detections) => show::<pb::Detections>(bytes),
        Some(Obstacles) => show::<pb::ObstacleForecast>(bytes),
        Some(Goal) => show::<pb::Goal>(bytes),
        Some(Plan) => show::<pb::Plan>(bytes),
        Some(Cmd) => show::<pb::VelocityCommand>(bytes),
        Some(EdgeResume) => String::from_utf8_lossy(bytes).to_string(),
        Some(GoalSet | GoalActive) => show::<pb::Goal>(bytes),
        Some(Status) => show::<pb::Status>(bytes),
        None => format!("{} bytes", bytes.len()),
    }
}

/// Prints every message on `key` until `count` were seen (0: forever) or shutdown.
pub async fn follow(session: &Session, key: &str, count: usize, shutdown: &petrel_service::Shutdown) -> Result<()> {
    let sub = session
        .declare_subscriber(key)
        .await
        .zctx(|| format!("subscribing to {key}"))?;
    let mut seen = 0;
    loop {
        tokio::select! {
            _ = shutdown.wait() => break,
            s = sub.recv_async() => {
                let s = s.ok().context("the subscriber closed")?;
                println!("{}: {}", s.key_expr(), describe(s.key_expr().as_str(), &s.payload().to_bytes()));
                seen += 1;
                if count > 0 && seen >= count { break; }
            }
        }
    }
    Ok(())
}
