//! `petrel run`: a whole mission through the services, in one process.

use crate::plot;
use anyhow::{Context, Result};
use clap::Args;
use petrel_core::registry::planner_names;
use petrel_core::scenario::Scenario;
use petrel_mission::faults::FaultSpec;
use petrel_mission::{fly_recorded, MissionConfig};
use petrel_sim::{write_report, Pace};
use petrel_tracker::TrackerKind;
use std::path::PathBuf;

#[derive(Args)]
pub struct RunArgs {
    /// Scenario file (TOML).
    #[arg(long, short)]
    scenario: PathBuf,
    /// Planner name.
    #[arg(long, short, default_value = "petrel", value_parser = clap::builder::PossibleValuesParser::new(planner_names()))]
    planner: String,
    /// Planner settings (TOML, one table per planner).
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 0)]
    trial: u64,
    /// Projection replicas (0: the sampler projects locally).
    #[arg(long, default_value_t = 1)]
    projectors: usize,
    /// associate: association by position, births, deaths, circle fits (the
    /// deployed tracker, `petrel eval`'s default); ids: one Kalman filter per
    /// detection id (the simulator's ids are true; `petrel eval --tracker ids`).
    #[arg(long, value_enum, default_value_t = TrackerKind::Associate)]
    tracker: TrackerKind,
    /// lockstep: the simulator waits for each command (reproducible);
    /// realtime: it steps every dt of wall time.
    #[arg(long, value_enum, default_value_t = Pace::Lockstep)]
    pace: Pace,
    /// The edge's stale-plan limit (s).
    #[arg(long, default_value_t = 0.3)]
    stale_after: f64,
    /// Lockstep: seconds the simulator waits for the command answering a
    /// state before it steps with the latest command. A planner call slower
    /// than this (the deadline off) makes the mission differ from `petrel
    /// eval`, which always waits.
    #[arg(long, default_value_t = petrel_sim::DEFAULT_STEP_TIMEOUT.as_secs_f64())]
    step_timeout: f64,
    /// Connect to this zenoh router (e.g. tcp/127.0.0.1:7447) instead of starting one.
    #[arg(long)]
    router: Option<String>,
    /// Who flies the drone. sim: the simulator integrates the edge's
    /// commands; mavlink: the edge speaks MAVLink over UDP on loopback to
    /// the vehicle stand-in (`petrel-vehicle-sim`: PX4's offboard entry,
    /// arming, a first-order velocity response, the setpoint-loss
    /// failsafe), which flies it; the simulator plays the obstacles to its
    /// measured position and judges. Real time, as a vehicle flies.
    #[arg(long, value_enum, default_value_t = VehicleArg::Sim)]
    vehicle: VehicleArg,
    /// With --vehicle mavlink: the stand-in's velocity time constant (s).
    #[arg(long, default_value_t = 0.15)]
    vehicle_tau: f64,
    /// Inject a fault (repeatable): kill-projector@T, kill-sampler@T,
    /// restart-sampler@T, restart-router@T+D, freeze-state@T+D (the relay
    /// gets no raw state), drop-detections@T+D (the tracker gets none), with
    /// T and D seconds from the first step; loss=P drops each message a
    /// service takes in with probability P (seeded by the trial; not the
    /// edge's commands to the vehicle, a link on the drone when deployed). Faults fly
    /// in real time (--pace realtime is implied); the report lists each one
    /// and what the system did (faults.json beside result.json).
    #[arg(long = "fault", value_name = "SPEC")]
    faults: Vec<String>,
    /// Record the mission's bus (every key of the drone) into this MCAP
    /// file, with the scene Foxglove draws; see `petrel record`.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Write result.json, log.json and trajectory.png here
    /// [default: out/run/<scenario>-<planner>-s<seed>t<trial>].
    #[arg(long)]
    report: Option<PathBuf>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum VehicleArg {
    Sim,
    Mavlink,
}

pub fn run(a: RunArgs) -> Result<()> {
    let scenario = Scenario::load(&a.scenario)?;
    let planner_config = crate::load_config(a.config.as_deref())?;
    petrel_core::registry::build(&a.planner, &planner_config)?;
    if a.stale_after.is_nan() || a.stale_after <= 0.0 {
        return Err(crate::InputError(format!("--stale-after must be positive, got {}", a.stale_after)).into());
    }
    petrel_service::init_tracing();
    let mut m = MissionConfig::new(scenario.clone(), &a.planner, a.seed, a.trial);
    m.planner_config = planner_config;
    m.projectors = a.projectors;
    m.tracker = a.tracker;
    m.pace = a.pace;
    m.edge.stale_after = a.stale_after;
    m.step_timeout = std::time::Duration::try_from_secs_f64(a.step_timeout)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| {
            crate::InputError(format!(
                "--step-timeout must be positive seconds, got {}",
                a.step_timeout
            ))
        })?;
    m.router = a.router.clone();
    m.record = a.record.clone();
    for spec in &a.faults {
        match spec.parse::<FaultSpec>() {
            Ok(FaultSpec::Timed(f)) => m.faults.push(f),
            Ok(FaultSpec::Loss(p)) => m.loss = Some(p),
            Err(e) => return Err(crate::InputError(e.to_string()).into()),
        }
    }
    if !a.faults.is_empty() && m.pace != Pace::Realtime {
        println!("faults are timed in wall time: flying in real time (--pace realtime)");
        m.pace = Pace::Realtime;
    }
    if a.vehicle == VehicleArg::Mavlink {
        if !(a.vehicle_tau > 0.0 && a.vehicle_tau.is_finite()) {
            return Err(crate::InputError(format!("--vehicle-tau must be positive, got {}", a.vehicle_tau)).into());
        }
        m.vehicle = Some(petrel_mission::VehicleMission {
            tau: a.vehicle_tau,
            ..Default::default()
        });
        m.pace = Pace::Realtime;
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("while starting the async runtime")?;
    let flight = rt.block_on(fly_recorded(&m))?;
    let (r, recording) = (flight.result, flight.recording);
    let s = &r.summary;
    let t = petrel_core::eval::TimeStats::of(&s.time_per_action_ms);
    let how = match a.vehicle {
        VehicleArg::Sim => "via services",
        VehicleArg::Mavlink => "via services, MAVLink vehicle",
    };
    let title = plot::trial_title(&scenario.name, &format!("{} {how}", a.planner), s);
    println!("{title}");
    println!(
        "time per control action through the services: median {:.1} ms, mean {:.1} ms, p95 {:.1} ms, p99 {:.1} ms, max {:.1} ms ({} projection replicas)",
        t.median, t.mean, t.p95, t.p99, t.max, a.projectors
    );
    let dir = a.report.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "out/run/{}-{}-s{}t{}",
            scenario.name, a.planner, a.seed, a.trial
        ))
    });
    write_report(&dir, &scenario.name, &a.planner, &r)?;
    plot::plot_trial(
        &scenario,
        &r.log,
        &title,
        &plot::Extras::default(),
        &dir.join("trajectory.png"),
    )?;
    if !a.faults.is_empty() {
        println!("faults and what the system did (s from the first step):");
        for e in &flight.fault_events {
            println!("  {:>6.2}  {}", e.t, e.what);
        }
        let path = dir.join("faults.json");
        let json = serde_json::json!({"faults": m.faults, "loss": m.loss, "events": flight.fault_events});
        std::fs::write(&path, serde_json::to_string_pretty(&json)?)
            .with_context(|| format!("while writing {}", path.display()))?;
    }
    println!("report: {}", dir.display());
    if let Some(s) = &recording {
        crate::recording::print_summary(s);
    }
    Ok(())
}
