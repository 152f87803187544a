//! Obstacle tracking: noisy detections in, a forecast over the horizon out.
use clap::Parser;
use petrel_service::{serve, MissionArgs, ZenohArgs};
use petrel_tracker::{run, TrackerConfig, TrackerKind};

/// Petrel obstacle tracker: subscribes petrel/<d>/obstacles/detections,
/// publishes petrel/<d>/obstacles (a forecast of every track over the planning
/// horizon, with its uncertainty); with --fleet it also hears petrel/*/state
/// and forecasts the other drones.
#[derive(Parser)]
#[command(version)]
struct Args {
    #[command(flatten)]
    mission: MissionArgs,
    #[arg(long, default_value = "0")]
    id: String,
    /// associate: by position, with births, deaths and circle fits; ids: trust the detections' ids.
    #[arg(long, value_enum, default_value_t = TrackerKind::Associate)]
    kind: TrackerKind,
    /// Forecast steps.
    #[arg(long, default_value_t = 32)]
    horizon: usize,
    /// Step length (s) [default: the scenario's dt, or 0.1].
    #[arg(long)]
    dt: Option<f64>,
    /// Detection noise (m) [default: the scenario's, or 0.02].
    #[arg(long)]
    noise: Option<f64>,
    /// In a fleet: also forecast every other drone as an obstacle, from its
    /// state estimate (petrel/*/state), constant velocity with a growing
    /// uncertainty. The drones share one mission clock.
    #[arg(long)]
    fleet: bool,
    /// With --fleet: the other drones' body radius (m) [default: the
    /// scenario's robot radius, or 0.2].
    #[arg(long)]
    peer_radius: Option<f64>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    a.mission.check_drone()?;
    let scenario = a.mission.scenario()?;
    let dt = a.dt.or(scenario.as_ref().map(|s| s.dt)).unwrap_or(0.1);
    let noise = a
        .noise
        .or(scenario.as_ref().map(|s| s.sensing.position_noise))
        .unwrap_or(0.02);
    if !(dt > 0.0 && noise >= 0.0 && a.horizon > 0) {
        anyhow::bail!("--dt and --horizon must be positive and --noise not negative");
    }
    let mut config = TrackerConfig::new(&a.mission.drone, a.mission.dim()?, dt, noise);
    config.id = a.id;
    config.kind = a.kind;
    config.horizon = a.horizon;
    if a.fleet {
        let peers = petrel_core::peers::PeerSettings {
            radius: a
                .peer_radius
                .or(scenario.as_ref().map(|s| s.robot.radius))
                .unwrap_or(0.2),
            ..Default::default()
        };
        peers.validate().map_err(|e| anyhow::anyhow!("--peer-radius: {e}"))?;
        config.peers = Some(peers);
    } else if a.peer_radius.is_some() {
        anyhow::bail!("--peer-radius needs --fleet");
    }
    serve(&a.zenoh, |s, stop| run(s, config, stop))
}
