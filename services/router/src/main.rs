//! The router binary: parses the flags and calls `petrel_router::run`.
use clap::Parser;
use petrel_router::{run, RouterConfig};
use petrel_service::{serve, Mode, ZenohArgs};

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
    let config = RouterConfig {
        listen: a.zenoh.listen.clone(),
    };
    serve(&a.zenoh, |session, stop| run(session, config, stop))
}
