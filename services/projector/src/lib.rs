//! `petrel-projector`: a stateless projection queryable
//! (`petrel/svc/projector/<id>`, ProjectRequest -> ProjectReply), announced by
//! the liveliness token `petrel/alive/projector/<id>`. Any number of replicas;
//! the sampler shards each batch over the ones alive. The projection is the
//! core's structured projector, the one the sampler runs locally.

use anyhow::Result;
use petrel_core::projection::{ParallelProjector, Projector};
use petrel_msgs::{keys, pb, ProjectJob};
use petrel_service::{announce, Shutdown, Stats, ZContext};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use zenoh::Session;

#[derive(Clone, Debug)]
pub struct ProjectorConfig {
    pub id: String,
    /// Threads of this replica's projection pool.
    pub threads: usize,
}

/// Answers one request (the pure part, tested without the network).
pub fn answer(projector: &mut ParallelProjector, request: &[u8], stats: &Stats) -> pb::ProjectReply {
    let refuse = |why: String| {
        tracing::warn!("refused a projection request: {why}");
        stats.add("malformed", 1.0);
        pb::ProjectReply {
            header: None,
            reports: Vec::new(),
            error: why,
        }
    };
    let req: pb::ProjectRequest = match petrel_msgs::decode(request) {
        Ok(r) => r,
        Err(e) => return refuse(e.to_string()),
    };
    let job = match ProjectJob::try_from(&req) {
        Ok(j) => j,
        Err(e) => return refuse(e.to_string()),
    };
    let started = Instant::now();
    match projector.project_batch(&job.problem, &job.settings, &job.targets, &job.warms) {
        Ok(reports) => {
            stats.add("requests", 1.0);
            stats.add("projected", reports.len() as f64);
            stats.set("last_ms", started.elapsed().as_secs_f64() * 1e3);
            pb::ProjectReply {
                header: req.header,
                reports: reports.iter().map(Into::into).collect(),
                error: String::new(),
            }
        }
        Err(e) => refuse(e.to_string()),
    }
}

pub async fn run(session: Session, config: ProjectorConfig, shutdown: Shutdown) -> Result<()> {
    let stats = Stats::default();
    stats.set_state("ready", "");
    let key = keys::projector(&config.id);
    let queryable = session
        .declare_queryable(key.clone())
        .await
        .zctx(|| format!("declaring the projection queryable {key}"))?;
    let _presence = announce(
        &session,
        "projector",
        &config.id,
        "svc",
        format!("{key}/status"),
        stats.clone(),
    )
    .await?;
    let projector = Arc::new(Mutex::new(ParallelProjector::new(config.threads)));
    tracing::info!("projector {} ready on {key}", config.id);
    loop {
        let query = tokio::select! {
            _ = shutdown.wait() => break,
            q = queryable.recv_async() => match q { Ok(q) => q, Err(_) => break },
        };
        let bytes = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
        let (projector, stats2) = (projector.clone(), stats.clone());
        // The projection is CPU work: off the async threads.
        let reply = tokio::task::spawn_blocking(move || {
            let mut p = projector.lock().unwrap_or_else(|e| e.into_inner());
            answer(&mut p, &bytes, &stats2)
        })
        .await?;
        if let Err(e) = query.reply(key.clone(), petrel_msgs::encode(&reply)).await {
            tracing::warn!("could not send a projection reply: {e}");
        }
    }
    Ok(())
}
