//! The vehicle stand-in's binary.
use anyhow::Context;
use clap::Parser;
use petrel_vehicle::{run, status_channel, VehicleConfig};

/// A MAVLink autopilot stand-in that flies as PX4 does where Petrel's edge
/// depends on it: heartbeat at 1 Hz, LOCAL_POSITION_NED at 50 Hz, offboard
/// only after 1 s of velocity setpoints, arming on command, a first-order
/// velocity response, hold when setpoints stop for COM_OF_LOSS_T. It sends to
/// the companion at --connect (as PX4 SITL sends to 14540) and answers
/// whoever writes to it; point the edge at it with
/// `petrel-edge --vehicle mavlink:udpin:0.0.0.0:14540`.
#[derive(Parser)]
#[command(version)]
struct Args {
    /// The companion's (the edge's) UDP address.
    #[arg(long, default_value = "127.0.0.1:14540")]
    connect: String,
    /// This vehicle's own UDP address.
    #[arg(long, default_value = "0.0.0.0:0")]
    bind: String,
    /// Where the vehicle starts, north,east,down (m) in its local frame.
    #[arg(long, default_value = "0,0,0", value_parser = petrel_service::parse_triple, conflicts_with = "scenario")]
    start_ned: [f64; 3],
    /// Start at trial (--seed, --trial) of this scenario's start instead,
    /// placed in NED by the edge's frame flags (--heading, --origin-ned,
    /// --altitude, which must match the edge's).
    #[arg(long)]
    scenario: Option<std::path::PathBuf>,
    #[arg(long, default_value_t = 0, requires = "scenario")]
    seed: u64,
    #[arg(long, default_value_t = 0, requires = "scenario")]
    trial: u64,
    /// With --scenario: the compass heading of the world's +x axis (degrees).
    #[arg(long, default_value_t = 90.0)]
    heading: f64,
    /// With --scenario: the world origin in NED, north,east,down (m).
    #[arg(long, default_value = "0,0,0", value_parser = petrel_service::parse_triple)]
    origin_ned: [f64; 3],
    /// With --scenario, a 2D one: the flight altitude above the origin (m).
    #[arg(long, default_value_t = 2.0)]
    altitude: f64,
    /// Velocity response time constant (s).
    #[arg(long, default_value_t = 0.15)]
    tau: f64,
    /// COM_OF_LOSS_T: setpoints missing this long (s) in offboard -> hold.
    #[arg(long, default_value_t = 1.0)]
    offboard_loss: f64,
    /// Refuse every offboard request (to test the edge's error).
    #[arg(long)]
    refuse_offboard: bool,
    /// This vehicle's MAVLink system id.
    #[arg(long, default_value_t = 1)]
    sysid: u8,
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    petrel_service::init_tracing();
    if !(a.tau > 0.0 && a.offboard_loss > 0.0) {
        anyhow::bail!("--tau and --offboard-loss must be positive");
    }
    let resolve = |s: &str, what: &str| {
        std::net::ToSocketAddrs::to_socket_addrs(s)
            .with_context(|| format!("--{what} `{s}`"))?
            .next()
            .with_context(|| format!("--{what} `{s}` resolves to no address"))
    };
    let start_ned = match &a.scenario {
        None => a.start_ned,
        Some(path) => {
            let sc = petrel_core::scenario::Scenario::load(path)?;
            let (world, _) = sc.draw_trial(a.seed, a.trial);
            let frame = petrel_core::vehicle_frame::VehicleFrame {
                origin_ned: a.origin_ned,
                heading: a.heading.to_radians(),
                altitude: a.altitude,
            };
            let n = frame.point_to_ned(&world.start);
            tracing::info!(
                "starting at {} seed {} trial {}'s start {:?}: NED {n:?}",
                sc.name,
                a.seed,
                a.trial,
                world.start
            );
            n
        }
    };
    let config = VehicleConfig {
        connect: resolve(&a.connect, "connect")?,
        bind: resolve(&a.bind, "bind")?,
        start_ned,
        tau: a.tau,
        offboard_loss: a.offboard_loss,
        refuse_offboard: a.refuse_offboard,
        sysid: a.sysid,
        ..VehicleConfig::default()
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("while starting the async runtime")?;
    rt.block_on(async {
        let shutdown = petrel_service::Shutdown::on_signals();
        let (tx, _rx) = status_channel(config.start_ned);
        run(config, shutdown, tx).await
    })
}
