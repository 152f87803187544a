//! The diffusion sampler service.
use anyhow::Context;
use clap::Parser;
use mimalloc::MiMalloc;
use petrel_core::problem::MissionSpec;
use petrel_core::registry::PlannerConfig;
use petrel_sampler::{run, SamplerConfig};
use petrel_service::{serve, ZenohArgs};
use std::time::Duration;

#[global_allocator]
static GLOBAL: MiMalloc = MiMalloc;

/// Petrel diffusion sampler: holds the model, runs the planner (`petrel`, D-SafeMPC with the global guide, by
/// default) on petrel/<d>/state, petrel/<d>/obstacles and petrel/<d>/goal,
/// shards every projection over the live projector replicas (with a deadline
/// and a local fallback), publishes petrel/<d>/plan, answers
/// petrel/<d>/status/sampler.
#[derive(Parser)]
#[command(version)]
struct Args {
    /// The scenario whose vehicle, control period and workspace the mission has.
    #[arg(long)]
    scenario: std::path::PathBuf,
    #[arg(long, default_value = "d1")]
    drone: String,
    #[arg(long, default_value = "0")]
    id: String,
    /// The planner (see `petrel eval --help` for the names).
    #[arg(long, default_value = "petrel")]
    planner: String,
    /// Planner settings (TOML, a table per planner name).
    #[arg(long = "planner-config")]
    planner_config: Option<std::path::PathBuf>,
    /// Seed and trial: the planner's seed is the one `petrel eval` uses for them.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 0)]
    trial: u64,
    /// Project locally only (no replicas).
    #[arg(long)]
    local_projection: bool,
    /// Send the replicas one projection batch a denoising step instead of
    /// each planning call's candidates whole (every step run on the replica,
    /// one round trip a call).
    #[arg(long)]
    projection_per_step: bool,
    /// Milliseconds a replica may take for its shard.
    #[arg(long, default_value_t = 250)]
    deadline_ms: u64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> anyhow::Result<()> {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let a = Args::parse();
    if !petrel_msgs::keys::valid_drone_id(&a.drone) {
        anyhow::bail!("drone id `{}` is not one key chunk", a.drone);
    }
    let scenario = petrel_core::scenario::Scenario::load(&a.scenario)?;
    let planner_config: PlannerConfig = match &a.planner_config {
        Some(p) => {
            toml::from_str(&std::fs::read_to_string(p).with_context(|| format!("while reading {}", p.display()))?)
                .with_context(|| format!("while parsing {}", p.display()))?
        }
        None => PlannerConfig::default(),
    };
    let mut config = SamplerConfig::new(&a.drone, MissionSpec::from(&scenario), &a.planner);
    config.id = a.id;
    config.planner_config = planner_config;
    config.seed = a.seed;
    config.trial = a.trial;
    config.remote_projection = !a.local_projection;
    config.remote_reverse = !a.projection_per_step;
    config.projection_deadline = Duration::from_millis(a.deadline_ms.max(1));
    // Fail on a bad planner name or setting before touching the bus.
    petrel_core::registry::build(&config.planner, &config.planner_config)?;
    serve(&a.zenoh, |s, stop| run(s, config, stop))
}
