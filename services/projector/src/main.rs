//! A projection replica: stateless queryables projecting batches of candidates,
//! or running a share of a planning call's reverse process (denoise, guide,
//! project at every step).
use clap::Parser;
use petrel_projector::{run, ProjectorConfig};
use petrel_service::{serve, ZenohArgs};

/// Petrel MPC projection replica: answers petrel/svc/projector/<id> (a
/// ProjectRequest of candidates, a ProjectReply of projections) and
/// petrel/svc/projector/<id>/reverse (a ReverseRequest: a share of a planning
/// call's candidates denoised, guided and projected through every step with
/// the shipped model), and announces itself with the liveliness token
/// petrel/alive/projector/<id>. Run any number, each with its own --id.
#[derive(Parser)]
#[command(version)]
struct Args {
    /// This replica's id [default: $HOSTNAME (a container's), else p<process id>].
    #[arg(long)]
    id: Option<String>,
    /// Projection threads of this replica [default: the machine's cores].
    #[arg(long)]
    threads: Option<usize>,
    /// Directory of the models (petrel-2d.json, petrel-3d.json) for the
    /// reverse-process shares [default: $PETREL_MODEL_DIR, assets/models, models/ beside the binary].
    #[arg(long)]
    model_dir: Option<std::path::PathBuf>,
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
    let config = ProjectorConfig {
        id,
        threads,
        model_dir: a.model_dir,
    };
    serve(&a.zenoh, |s, stop| run(s, config, stop))
}
