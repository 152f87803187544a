//! A small zenoh router (zenoh's own router mode, no plugins), for when the
//! upstream `zenohd` is not installed.
use clap::Parser;
use petrel_bus::common::{serve, Mode, ZenohArgs};

/// A zenoh router for Petrel's services: listens on --listen (default
/// tcp/0.0.0.0:7447) and routes between every session that connects. The
/// upstream `zenohd` 1.10.2 does the same (`cargo install zenohd@1.10.2 --locked`).
#[derive(Parser)]
#[command(version)]
struct Args {
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> anyhow::Result<()> {
    let mut a = Args::parse();
    a.zenoh.mode = Some(Mode::Router);
    if a.zenoh.listen.is_empty() && a.zenoh.config.is_none() {
        a.zenoh.listen.push("tcp/0.0.0.0:7447".into());
    }
    let listen = a.zenoh.listen.clone();
    serve(&a.zenoh, |session, stop| async move {
        tracing::info!("petrel-router {} listening on {listen:?}", session.zid());
        stop.wait().await;
        Ok(())
    })
}
