//! The drone's controller: tracks the latest plan, brakes when it is stale,
//! filters every command through a last-resort CBF with the safety margin.
use anyhow::Context;
use clap::Parser;
use petrel_core::edge::EdgeSettings;
use petrel_edge::{run, EdgeClock, EdgeConfig};
use petrel_service::{load_settings, serve, MissionArgs, ZenohArgs};

/// Petrel edge controller (runs on the drone; links neither the model nor
/// candle): subscribes petrel/<d>/plan, petrel/<d>/state and
/// petrel/<d>/obstacles, publishes petrel/<d>/cmd at the control rate. Brakes
/// to a hover when the plan is older than --stale-after or none comes; a plan
/// marked unsafe (the planner's least-violating one) is tracked through the
/// CBF safety filter, which keeps the scenario's margin to every forecast
/// obstacle.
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
    /// Edge settings (TOML: stale_after, dt, u_max, robot_radius, filter_margin, moving_extra, gamma, brake).
    #[arg(long)]
    settings: Option<std::path::PathBuf>,
    /// wall: a plan's age in wall time (a vehicle); mission: in the messages'
    /// time stamps (a lockstep simulation, whose time is not the wall's).
    #[arg(long, value_enum, default_value_t = EdgeClock::Wall)]
    clock: EdgeClock,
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
        settings.filter_margin = s.safety.margin;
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
        clock: a.clock,
    };
    serve(&a.zenoh, |s, stop| run(s, config, stop))
}
