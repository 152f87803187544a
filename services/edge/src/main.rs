//! The drone's controller: tracks the latest plan, brakes when it is stale or
//! unsafe, filters every command through a last-resort CBF.
use anyhow::Context;
use clap::Parser;
use petrel_core::edge::EdgeSettings;
use petrel_edge::{run, EdgeConfig};
use petrel_service::{load_settings, serve, MissionArgs, ZenohArgs};

/// Petrel edge controller (runs on the drone; links neither the model nor
/// candle): subscribes petrel/<d>/plan, petrel/<d>/state and
/// petrel/<d>/obstacles, publishes petrel/<d>/cmd at the control rate. Brakes
/// to a hover when the plan is older than --stale-after, marked unsafe, or
/// none comes.
#[derive(Parser)]
#[command(version)]
struct Args {
    #[command(flatten)]
    mission: MissionArgs,
    #[arg(long, default_value = "0")]
    id: String,
    /// Commands per second between plans.
    #[arg(long, default_value_t = 20.0)]
    rate: f64,
    /// A plan older than this (s) is stale [default: 0.3, or --settings'].
    #[arg(long)]
    stale_after: Option<f64>,
    /// Edge settings (TOML: stale_after, dt, u_max, robot_radius, filter_margin, gamma, brake).
    #[arg(long)]
    settings: Option<std::path::PathBuf>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    a.mission.check_drone()?;
    let mut settings: EdgeSettings = load_settings(a.settings.as_deref())?;
    if let Some(s) = a.mission.scenario()? {
        settings.dt = s.dt;
        settings.u_max = s.robot.u_max;
        settings.robot_radius = s.robot.radius;
    }
    if let Some(t) = a.stale_after {
        settings.stale_after = t;
    }
    if !(settings.stale_after > 0.0 && a.rate > 0.0) {
        anyhow::bail!("--stale-after and --rate must be positive");
    }
    settings.validate().context("the edge's settings")?;
    let config = EdgeConfig {
        drone: a.mission.drone.clone(),
        dim: a.mission.dim()?,
        id: a.id,
        rate_hz: a.rate,
        settings,
    };
    serve(&a.zenoh, |s, stop| run(s, config, stop))
}
