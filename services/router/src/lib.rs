//! `petrel-router`: a zenoh router for Petrel's services (zenoh's own router
//! mode, no plugins), for when the upstream `zenohd` is not installed. The
//! session does the routing; `run` only reports and waits for the shutdown.

use petrel_service::Shutdown;
use zenoh::Session;

/// The router's settings: where it listens (for the log; the session's
/// configuration is what listens).
#[derive(Clone, Debug, Default)]
pub struct RouterConfig {
    pub listen: Vec<String>,
}

/// Routes between every session that connects until `shutdown`.
pub async fn run(session: Session, config: RouterConfig, shutdown: Shutdown) -> anyhow::Result<()> {
    tracing::info!("petrel-router {} listening on {:?}", session.zid(), config.listen);
    shutdown.wait().await;
    Ok(())
}
