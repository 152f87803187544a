//! A projection replica: a stateless queryable projecting batches of candidates.
use clap::Parser;
use petrel_projector::{run, ProjectorConfig};
use petrel_service::{serve, ZenohArgs};

/// Petrel MPC projection replica: answers petrel/svc/projector/<id> (a
/// ProjectRequest of candidates, a ProjectReply of projections) and announces
/// itself with the liveliness token petrel/alive/projector/<id>. Run any
/// number, each with its own --id.
#[derive(Parser)]
#[command(version)]
struct Args {
    /// This replica's id [default: $HOSTNAME (a container's), else p<process id>].
    #[arg(long)]
    id: Option<String>,
    /// Projection threads of this replica [default: the machine's cores].
    #[arg(long)]
    threads: Option<usize>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    let id = a.id.unwrap_or_else(|| {
        std::env::var("HOSTNAME")
            .ok()
            .filter(|h| petrel_msgs::keys::valid_drone_id(h))
            .unwrap_or_else(|| format!("p{}", std::process::id()))
    });
    if !petrel_msgs::keys::valid_drone_id(&id) {
        anyhow::bail!("--id `{id}` is not one key chunk");
    }
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let config = ProjectorConfig { id, threads };
    serve(&a.zenoh, |s, stop| run(s, config, stop))
}
