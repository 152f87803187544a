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
    /// Send the sampler's projection requests through the router only. By
    /// default each replica listens on a loopback port of its own and the
    /// sampler connects to it: one query a denoising step, two hops instead
    /// of four.
    #[arg(long)]
    projection_via_router: bool,
    /// Send the replicas one projection batch a denoising step (20 round
    /// trips a control action) instead of each call's candidates whole,
    /// every denoising step run on the replica (one round trip).
    #[arg(long)]
    projection_per_step: bool,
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
    /// Fly a fleet of N simulated drones on one bus (a load test): each
    /// its own relay, tracker, sampler and edge, all sharing the projection
    /// replicas; each drone's estimate is an obstacle for the others'
    /// trackers. The drones fly lanes parallel to the trial's start→goal
    /// line, --drone-spacing apart, every second one the other way. The
    /// report has each drone's trial (judged with the other drones as
    /// obstacles), plans per second, the time per action (state to command)
    /// and the missed control periods: fleet.json and fleet.png.
    #[arg(long, default_value_t = 1, value_name = "N")]
    drones: usize,
    /// Between neighbouring lanes of a fleet (m).
    #[arg(long, default_value_t = 1.0)]
    drone_spacing: f64,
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
    m.direct_projection = !a.projection_via_router;
    m.remote_reverse = !a.projection_per_step;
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
    if a.drones != 1 {
        return run_fleet(&a, m, &scenario, &rt);
    }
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
    for line in [
        petrel_sampler::reverse_breakdown(&flight.sampler),
        petrel_sampler::remote_breakdown(&flight.sampler),
    ]
    .into_iter()
    .flatten()
    {
        println!("{line}");
    }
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

/// What `petrel run --drones N` measured, as fleet.json holds it.
#[derive(serde::Serialize, serde::Deserialize, Clone, Debug)]
pub struct FleetReport {
    pub scenario: String,
    pub planner: String,
    pub seed: u64,
    pub trial: u64,
    pub drones: usize,
    pub projectors: usize,
    pub pace: String,
    pub spacing_m: f64,
    pub wall_s: f64,
    pub steps: usize,
    pub goals_reached: usize,
    pub collisions: usize,
    pub margin_violations: usize,
    /// Smallest distance between two drones' bodies (m; null for one drone).
    pub min_separation_m: Option<f64>,
    /// Plans published by every sampler together, per second of wall time.
    pub plans_per_s: f64,
    /// State published to the command answering it (ms), every drone,
    /// over the states a command answered (late ones included); a state a
    /// busy sampler skipped (it plans on the newest) is never answered and
    /// counts only in `missed_periods`.
    pub time_per_action_ms: petrel_core::eval::TimeStats,
    /// Control periods flown without the command answering their state.
    pub missed_periods: usize,
    /// Of every drone's control periods.
    pub periods: usize,
    pub per_drone: Vec<serde_json::Value>,
}

/// A fleet of `a`'s settings flown: its report, and the logs for the plot.
pub struct FleetRun {
    pub report: FleetReport,
    pub flight: petrel_mission::FleetFlight,
}

/// Flies fleet `f` and measures it.
pub fn fly_fleet_measured(f: &petrel_mission::FleetMission, rt: &tokio::runtime::Runtime) -> Result<FleetRun> {
    let m = &f.mission;
    let flight = rt.block_on(petrel_mission::fly_fleet(f))?;
    let r = &flight.result;
    let all: Vec<f64> = r.latencies_ms.iter().flatten().copied().collect();
    let t = petrel_core::eval::TimeStats::of(&all);
    let plans: f64 = flight.plans.iter().sum();
    let per_drone: Vec<serde_json::Value> = r
        .drones
        .iter()
        .zip(&r.missed)
        .zip(&flight.plans)
        .map(|(((d, t), missed), plans)| {
            serde_json::json!({"drone": d, "summary": t.summary, "missed_periods": missed, "plans": plans})
        })
        .collect();
    let report = FleetReport {
        scenario: m.scenario.name.clone(),
        planner: m.planner.clone(),
        seed: m.seed,
        trial: m.trial,
        drones: f.drones,
        projectors: m.projectors,
        pace: format!("{:?}", m.pace).to_lowercase(),
        spacing_m: f.spacing,
        wall_s: r.wall_s,
        steps: r.steps,
        goals_reached: r.drones.iter().filter(|(_, d)| d.summary.goal_reached).count(),
        collisions: r.drones.iter().filter(|(_, d)| d.summary.collision).count(),
        margin_violations: r
            .drones
            .iter()
            .filter(|(_, d)| d.summary.safety_violation && !d.summary.collision)
            .count(),
        min_separation_m: r.min_separation.is_finite().then_some(r.min_separation),
        plans_per_s: plans / r.wall_s.max(1e-9),
        time_per_action_ms: t,
        missed_periods: r.missed.iter().sum(),
        periods: r.drones.iter().map(|(_, d)| d.summary.steps).sum(),
        per_drone,
    };
    Ok(FleetRun { report, flight })
}

impl FleetRun {
    /// Prints each drone's outcome and the fleet's load.
    pub fn print(&self) {
        let (r, rep) = (&self.flight.result, &self.report);
        for ((d, tr), missed) in r.drones.iter().zip(&r.missed) {
            let s = &tr.summary;
            println!(
                "  {d}: {}, {} steps, min clearance {:.3} m{}, {missed} missed periods",
                if s.goal_reached {
                    "goal reached"
                } else {
                    "goal NOT reached"
                },
                s.steps,
                s.min_clearance,
                match s.failure {
                    Some(petrel_core::eval::Failure::None) | None => String::new(),
                    Some(f) => format!(", {}", f.name()),
                }
            );
        }
        println!(
            "fleet: {} of {} goals, {} collisions, {} margin violations{}",
            rep.goals_reached,
            rep.drones,
            rep.collisions,
            rep.margin_violations,
            rep.min_separation_m
                .map_or(String::new(), |m| format!(", drones at least {m:.3} m apart"))
        );
        let t = &rep.time_per_action_ms;
        println!(
            "load: {:.1} plans/s; state to command (answered states) median {:.1} ms, p99 {:.1} ms, max {:.1} ms; {} of {} control periods missed",
            rep.plans_per_s, t.median, t.p99, t.max, rep.missed_periods, rep.periods
        );
    }

    /// Writes fleet.json and fleet.png into `dir`.
    pub fn write(&self, scenario: &Scenario, dir: &std::path::Path) -> Result<()> {
        let rep = &self.report;
        std::fs::create_dir_all(dir).with_context(|| format!("while creating {}", dir.display()))?;
        let path = dir.join("fleet.json");
        std::fs::write(&path, serde_json::to_string_pretty(rep)?)
            .with_context(|| format!("while writing {}", path.display()))?;
        let title = format!(
            "{} · {} · {} drones, {}, {} — {} of {} goals, {} collisions{}",
            rep.scenario,
            rep.planner,
            rep.drones,
            replicas(rep.projectors),
            rep.pace,
            rep.goals_reached,
            rep.drones,
            rep.collisions,
            rep.min_separation_m
                .map_or(String::new(), |m| format!(", min separation {m:.2} m"))
        );
        let logs: Vec<(String, &petrel_core::eval::TrialLog)> = self
            .flight
            .result
            .drones
            .iter()
            .map(|(d, t)| (d.clone(), &t.log))
            .collect();
        plot::plot_fleet(scenario, &logs, &title, &dir.join("fleet.png"))
    }
}

/// Checks a fleet's settings before anything starts.
pub fn check_fleet(scenario: &Scenario, seed: u64, trial: u64, drones: usize, spacing: f64) -> Result<()> {
    if drones == 0 {
        return Err(crate::InputError("--drones must be at least 1".into()).into());
    }
    if !(spacing > 0.0 && spacing.is_finite()) {
        return Err(crate::InputError(format!("--drone-spacing must be positive metres, got {spacing}")).into());
    }
    let (world, _) = scenario.draw_trial(seed, trial);
    petrel_core::peers::fleet_lanes(scenario, &world, drones, spacing).map_err(|e| crate::InputError(e.to_string()))?;
    Ok(())
}

fn run_fleet(a: &RunArgs, m: MissionConfig, scenario: &Scenario, rt: &tokio::runtime::Runtime) -> Result<()> {
    if a.vehicle != VehicleArg::Sim || !a.faults.is_empty() || a.record.is_some() {
        return Err(crate::InputError(
            "--drones flies the simulator's drones: fly one drone for --vehicle, --fault or --record".into(),
        )
        .into());
    }
    check_fleet(scenario, a.seed, a.trial, a.drones, a.drone_spacing)?;
    let f = petrel_mission::FleetMission {
        mission: m,
        drones: a.drones,
        spacing: a.drone_spacing,
    };
    println!(
        "flying {} drones on {} ({}, {}, {})",
        a.drones,
        scenario.name,
        a.planner,
        replicas(a.projectors),
        format!("{:?}", f.mission.pace).to_lowercase()
    );
    let run = fly_fleet_measured(&f, rt)?;
    run.print();
    let dir = a.report.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "out/run/{}-{}-s{}t{}-x{}",
            scenario.name, a.planner, a.seed, a.trial, a.drones
        ))
    });
    run.write(scenario, &dir)?;
    println!("report: {}", dir.display());
    Ok(())
}

/// "1 projection replica", "3 projection replicas", "projecting locally".
pub fn replicas(n: usize) -> String {
    match n {
        0 => "projecting locally".into(),
        1 => "1 projection replica".into(),
        n => format!("{n} projection replicas"),
    }
}
