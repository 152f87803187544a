//! The state-estimation relay: raw drone state in, filtered, rate-limited
//! estimates with their age out.
use anyhow::Context;
use clap::Parser;
use petrel_relay::{run, RelayConfig};
use petrel_service::{load_settings, serve, MissionArgs, ZenohArgs};

/// Petrel state-estimation relay: subscribes petrel/<d>/state/raw, publishes
/// petrel/<d>/state (a Kalman estimate, at most one per --settings'
/// min_interval, with the age of the raw state behind it).
#[derive(Parser)]
#[command(version)]
struct Args {
    #[command(flatten)]
    mission: MissionArgs,
    /// This replica's id (liveliness token petrel/alive/relay/<id>).
    #[arg(long, default_value = "0")]
    id: String,
    /// Relay settings (TOML: min_interval, gate, [filter]).
    #[arg(long)]
    settings: Option<std::path::PathBuf>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    a.mission.check_drone()?;
    let settings: petrel_core::relay::RelaySettings = load_settings(a.settings.as_deref())?;
    settings.validate().context("the relay's settings")?;
    let config = RelayConfig {
        drone: a.mission.drone.clone(),
        dim: a.mission.dim()?,
        id: a.id,
        settings,
    };
    serve(&a.zenoh, |s, stop| run(s, config, stop))
}
