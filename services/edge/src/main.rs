//! The drone's controller: tracks the latest plan, brakes when it is stale,
//! filters every command through a last-resort CBF with the safety margin.
use anyhow::Context;
use clap::Parser;
use petrel_core::edge::EdgeSettings;
use petrel_edge::frame::VehicleFrame;
use petrel_edge::vehicle::MavlinkConfig;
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
    /// Edge settings (TOML: stale_after, dt, u_max, robot_radius, filter_margin, moving_extra, uncertainty_sigmas, uncertainty_cap, gamma, brake).
    #[arg(long)]
    settings: Option<std::path::PathBuf>,
    /// wall: a plan's age in wall time (a vehicle); mission: in the messages'
    /// time stamps (a lockstep simulation, whose time is not the wall's).
    #[arg(long, value_enum, default_value_t = EdgeClock::Wall)]
    clock: EdgeClock,
    /// Fly an autopilot: `mavlink:<address>` with the address as the mavlink
    /// crate writes it (`udpin:0.0.0.0:14540` for PX4 SITL or a companion
    /// port, `udpout:<host>:<port>`, `tcpout:<host>:<port>`,
    /// `serial:/dev/ttyACM0:921600`). The autopilot's LOCAL_POSITION_NED is
    /// published as petrel/<d>/state/raw, the commands are streamed as
    /// velocity setpoints, offboard is asked for after 1 s of them.
    #[arg(long, value_parser = parse_vehicle)]
    vehicle: Option<String>,
    /// With --vehicle: arm once offboard is accepted.
    #[arg(long)]
    arm: bool,
    /// With --vehicle: where Petrel's world origin is in the autopilot's
    /// local NED frame, north,east,down (m).
    #[arg(long, default_value = "0,0,0", value_parser = petrel_service::parse_triple)]
    origin_ned: [f64; 3],
    /// With --vehicle: the compass heading of the world's +x axis (degrees;
    /// 90: x east, y north, z up).
    #[arg(long, default_value_t = 90.0)]
    heading: f64,
    /// With --vehicle, a 2D mission: the altitude it flies at (m above the origin).
    #[arg(long, default_value_t = 2.0)]
    altitude: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn parse_vehicle(s: &str) -> Result<String, String> {
    match s.strip_prefix("mavlink:") {
        Some(a) if !a.is_empty() => Ok(a.to_string()),
        _ => Err(format!(
            "`{s}`: expected mavlink:<address>, e.g. mavlink:udpin:0.0.0.0:14540"
        )),
    }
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
    if !(a.heading.is_finite() && a.altitude.is_finite()) {
        anyhow::bail!("--heading and --altitude must be finite numbers");
    }
    let vehicle = a.vehicle.as_deref().map(|address| {
        let mut v = MavlinkConfig::new(address);
        v.arm = a.arm;
        v.frame = VehicleFrame {
            origin_ned: a.origin_ned,
            heading: a.heading.to_radians(),
            altitude: a.altitude,
        };
        v.state_hz = 1.0 / settings.dt;
        v
    });
    if vehicle.is_some() && a.clock != EdgeClock::Wall {
        anyhow::bail!("--vehicle flies on the wall clock: drop --clock mission");
    }
    let config = EdgeConfig {
        drone: a.mission.drone.clone(),
        dim: a.mission.dim()?,
        id: a.id,
        rate_hz: a.rate,
        settings,
        clock: a.clock,
        vehicle,
    };
    serve(&a.zenoh, |s, stop| run(s, config, stop))
}
