//! Plays a scenario's drone and obstacles over the bus.
use anyhow::Context;
use clap::Parser;
use petrel_service::{serve, ZenohArgs};
use petrel_sim::{run, run_vehicle, write_report, Pace, SimConfig};
use std::time::Duration;

/// Petrel simulator: plays trial (--seed, --trial) of --scenario over the bus
/// (publishes petrel/<d>/obstacles/detections and petrel/<d>/state/raw, takes
/// petrel/<d>/cmd), waits for the services first, flies the mission to its
/// end, prints the outcome and writes --report. Exit code 0 when the goal was
/// reached safely, 1 otherwise. With --vehicle the drone is a MAVLink vehicle
/// flown by the edge: the simulator takes petrel/<d>/state/raw instead of
/// publishing it.
#[derive(Parser)]
#[command(version)]
struct Args {
    #[arg(long)]
    scenario: std::path::PathBuf,
    #[arg(long, default_value = "d1")]
    drone: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 0)]
    trial: u64,
    /// lockstep: step when the command answering the state arrives; realtime: every dt.
    #[arg(long, value_enum, default_value_t = Pace::Lockstep)]
    pace: Pace,
    /// The drone is a vehicle flown through the edge (`petrel-edge
    /// --vehicle mavlink:…`): take its raw state, play the obstacles in step
    /// with it and judge its measured path (--pace is then moot).
    #[arg(long)]
    vehicle: bool,
    /// Lockstep: seconds to wait for the answering command.
    #[arg(long, default_value_t = 5.0)]
    step_timeout: f64,
    /// Services to wait for before the first step (comma separated).
    #[arg(long, value_delimiter = ',', default_value = "relay,tracker,sampler,edge")]
    wait_for: Vec<String>,
    /// Seconds to wait for them.
    #[arg(long, default_value_t = 60.0)]
    wait_timeout: f64,
    /// The planner's name, for the report.
    #[arg(long, default_value = "petrel")]
    planner: String,
    /// Write result.json and log.json here.
    #[arg(long)]
    report: Option<std::path::PathBuf>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    let scenario = petrel_core::scenario::Scenario::load(&a.scenario)?;
    let mut config = SimConfig::new(&a.drone, scenario.clone(), a.seed, a.trial);
    config.pace = a.pace;
    config.step_timeout = Duration::from_secs_f64(a.step_timeout.max(0.001));
    config.wait_for = a.wait_for.into_iter().filter(|s| !s.is_empty()).collect();
    config.wait_timeout = Duration::from_secs_f64(a.wait_timeout.max(0.0));
    let mut ok = false;
    serve(&a.zenoh, |session, stop| async {
        let r = if a.vehicle {
            run_vehicle(session, config, stop).await?
        } else {
            run(session, config, stop).await?
        };
        let s = &r.summary;
        println!(
            "{} seed {} trial {}: goal reached {}, collision {}, safety violation {}, failure {}, {} steps, min clearance {:.3} m",
            scenario.name,
            s.seed,
            s.trial,
            s.goal_reached,
            s.collision,
            s.safety_violation,
            s.failure.map_or("n/a", |f| f.name()),
            s.steps,
            s.min_clearance
        );
        if let Some(dir) = &a.report {
            write_report(dir, &scenario.name, &a.planner, &r).context("while writing the report")?;
        }
        ok = s.goal_reached && !s.safety_violation;
        Ok(())
    })?;
    std::process::exit(if ok { 0 } else { 1 });
}
