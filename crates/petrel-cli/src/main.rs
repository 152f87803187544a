//! `petrel`: evaluate planners on scenarios, plot trials, check scenario files.

mod compare;
mod load;
mod plot;
mod recording;
mod run;
mod scaling;
mod table;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use petrel_core::eval::{self, run_trial, EvalResult, TrialOptions};
use petrel_core::planner;
use petrel_core::registry::{self, PlannerConfig};
use petrel_core::scenario::{Scenario, ScenarioError};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "petrel",
    version,
    about = "Petrel: safe trajectory planning for inspection drones (D-SafeMPC)",
    long_about = "Petrel plans strictly collision-free trajectories for inspection drones.\n\n\
        Scenario files are TOML (see scenarios/FORMAT.md); the public ones are in scenarios/.\n\
        Exit codes: 0 success, 1 runtime failure, 2 invalid input (scenario, settings, arguments)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a planner on seeds 0..N-1 x trials 0..M-1 of a scenario and write the result JSON.
    Eval(EvalArgs),
    /// Fly two or more planners on the same trials, interleaved trial by
    /// trial in one process, and compare their outcomes and times per action
    /// (ratios to the first planner, per trial and pooled; stage times).
    Compare(compare::CompareArgs),
    /// Draw one trial of a planner on a scenario as a PNG.
    Plot(PlotArgs),
    /// Validate scenario files and print what they contain.
    Check(CheckArgs),
    /// Generate expert demonstrations (scripted pilot) for training.
    Collect(CollectArgs),
    /// Train the diffusion model on a dataset; writes <out>.safetensors and <out>.json.
    Train(TrainArgs),
    /// Time per control action of a planner over a closed-loop run (JSON on stdout).
    Bench(BenchArgs),
    /// Time per action against the candidates B, the horizon H and the
    /// number of static obstacles, planners side by side (one `petrel
    /// bench` process per point; scaling.json with peak memory, scaling.png).
    Scaling(scaling::ScalingArgs),
    /// Fly a mission through the services (relay, tracker, projectors, sampler, edge, simulator) in one process.
    ///
    /// zenoh's own runtimes run on one thread in this process unless
    /// ZENOH_RUNTIME is set (zenoh's RON syntax, e.g. '(rx: (worker_threads:
    /// 2))' for its default): the services' sessions share them, and fewer
    /// threads mean fewer hand-overs a query.
    Run(run::RunArgs),
    /// Fleets of growing size on one bus (`petrel run --drones N` for each
    /// N and replica count): plans per second, p99 time per action and
    /// missed control periods, with a plot.
    Load(load::LoadArgs),
    /// Run (or reuse) every planner on every scenario; write Table I (md, csv), Fig. 2 and Fig. 1 plots.
    Table(table::TableArgs),
    /// Record the bus into an MCAP file that Foxglove opens (protobuf
    /// schemas on every channel, the mission drawn in 3D), until Ctrl-C.
    Record(recording::RecordArgs),
    /// Play an MCAP recording back onto the bus at its recorded pace.
    Replay(recording::ReplayArgs),
}

#[derive(Args)]
struct BenchArgs {
    #[command(flatten)]
    planner: PlannerArgs,
    /// Control actions to time (trials T, T+1, ... of seed S until reached).
    #[arg(long, default_value_t = 200)]
    actions: usize,
    /// The seed S of the trials timed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The first trial T timed.
    #[arg(long, default_value_t = 0)]
    trial: u64,
}

#[derive(Args)]
struct CollectArgs {
    /// 2 or 3.
    #[arg(long, default_value_t = 2)]
    dim: usize,
    #[arg(long, default_value_t = 3000)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Collect settings (TOML, the fields of CollectSettings).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Scenario files whose tasks the training distribution must avoid.
    #[arg(long, default_value = "scenarios")]
    exclude: PathBuf,
    #[arg(long, short)]
    out: PathBuf,
}

#[derive(Args)]
struct TrainArgs {
    /// Dataset written by `petrel collect`.
    #[arg(long)]
    data: PathBuf,
    /// Output stem: <out>.safetensors and <out>.json.
    #[arg(long, short)]
    out: PathBuf,
    /// Training settings (TOML, the fields of TrainSettings).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Overrides the number of optimiser steps.
    #[arg(long)]
    steps: Option<usize>,
    #[arg(long)]
    seed: Option<u64>,
}

#[derive(Args)]
struct PlannerArgs {
    /// Scenario file (TOML).
    #[arg(long, short)]
    scenario: PathBuf,
    /// Planner name: a built-in planner (mpc-only, mppi, cem, petrel,
    /// dsafempc, the baselines of Table I: see `petrel table --help`) or a
    /// variant the --config file defines, e.g. `[no-guidance] base =
    /// "dsafempc"` then `guidance = "none"` (its results carry its name).
    #[arg(long, short, default_value = "mpc-only")]
    planner: String,
    /// Planner settings (TOML, one table per planner, e.g. [mpc-only] horizon = 24;
    /// a table with `base = "<planner>"` defines a variant).
    #[arg(long)]
    config: Option<PathBuf>,
}

/// Which trials are flown: seeds 0..N-1, trials 0..M-1 of each.
#[derive(Args, Clone, Copy)]
pub(crate) struct TrialRange {
    /// Number of seeds (0..N-1).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub seeds: u64,
    /// Trials per seed (0..M-1).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u64).range(1..))]
    pub trials: u64,
}

#[derive(Args)]
struct EvalArgs {
    #[command(flatten)]
    planner: PlannerArgs,
    #[command(flatten)]
    range: TrialRange,
    /// Where to write the result JSON.
    #[arg(long, short)]
    out: PathBuf,
    #[command(flatten)]
    flight: FlightArgs,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

/// How the trials are flown (the same in every command that flies them).
#[derive(Args, Clone)]
pub(crate) struct FlightArgs {
    /// The obstacle predictor the planner sees. associate: the deployed
    /// tracker service's (anonymous detections, association, births and
    /// deaths, circle fits); ids: one Kalman filter per true obstacle id
    /// (the paper's setting).
    #[arg(long, value_enum, default_value_t = TrackerArg::Associate)]
    tracker: TrackerArg,
    /// When a plan's command takes effect. none: at once (Table I);
    /// measured: after the wall time the planner took (the edge tracks the
    /// previous plan meanwhile, as in flight); <ms>: after that many
    /// milliseconds.
    #[arg(long, default_value = "none", value_parser = parse_latency)]
    latency: eval::Latency,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub(crate) enum TrackerArg {
    Associate,
    Ids,
}

fn parse_latency(s: &str) -> Result<eval::Latency, String> {
    s.parse()
}

impl FlightArgs {
    pub(crate) fn options(&self) -> TrialOptions {
        TrialOptions {
            predictor: match self.tracker {
                TrackerArg::Associate => eval::TrackerChoice::Associate,
                TrackerArg::Ids => eval::TrackerChoice::Ids,
            },
            latency: self.latency,
            ..TrialOptions::default()
        }
    }
}

#[derive(Args)]
struct PlotArgs {
    #[command(flatten)]
    planner: PlannerArgs,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 0)]
    trial: u64,
    /// Where to write the PNG.
    #[arg(long, short)]
    out: PathBuf,
    /// Also draw the candidates of this planning step faintly.
    #[arg(long)]
    candidates_at: Option<usize>,
    #[command(flatten)]
    flight: FlightArgs,
}

#[derive(Args)]
struct CheckArgs {
    /// Scenario files.
    #[arg(required = true)]
    files: Vec<PathBuf>,
}

/// Bad input found and already reported: exit code 2.
#[derive(Debug)]
pub(crate) struct InputError(pub(crate) String);

impl std::fmt::Display for InputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for InputError {}

/// An error that is the user's input: exit code 2.
fn is_input_error(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<ScenarioError>().is_some()
            || matches!(
                c.downcast_ref::<planner::PlannerError>(),
                Some(
                    planner::PlannerError::Unknown { .. }
                        | planner::PlannerError::InvalidSettings(_)
                        | planner::PlannerError::Settings(_)
                )
            )
            || c.downcast_ref::<toml::de::Error>().is_some()
            || c.downcast_ref::<InputError>().is_some()
    })
}

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// zenoh's runtimes (its own thread pools: rx 2 threads, tx, app, acc and
/// net 1 each, shared by every session of the process) all handed over to
/// its application runtime, one thread: set for this process when
/// `ZENOH_RUNTIME` is not set. In-process missions (`petrel run`) hold a
/// replica's session and the sampler's in one process, so every query and
/// reply crossed several of those threads, each hand-over a wake-up on the
/// same two cores: `petrel run -s scenarios/static.toml -p dsafempc` with
/// 1 replica took 0.72-0.92x the time per action of zenoh's default
/// layout (median 0.81x), alternated over ten rounds
/// (`docs/results/perf-15/zenoh-threads/`).
const ZENOH_RUNTIME_ONE_THREAD: &str =
    "(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app))";

fn main() -> ExitCode {
    // Unset, candle re-reads /proc/cpuinfo on every matmul (DESIGN §5).
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    // Before any thread starts, as the one above (zenoh reads it once).
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        std::env::set_var("ZENOH_RUNTIME", ZENOH_RUNTIME_ONE_THREAD);
    }
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Eval(a) => eval(a),
        Command::Compare(a) => compare::run(a),
        Command::Plot(a) => plot_cmd(a),
        Command::Check(a) => check(a),
        Command::Collect(a) => collect_cmd(a),
        Command::Train(a) => train_cmd(a),
        Command::Bench(a) => bench_cmd(a),
        Command::Record(a) => recording::record(a),
        Command::Replay(a) => recording::replay_cmd(a),
        Command::Table(a) => table::run(a),
        Command::Run(a) => run::run(a),
        Command::Load(a) => load::load(a),
        Command::Scaling(a) => scaling::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if is_input_error(&e) {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

pub(crate) fn load_config(path: Option<&Path>) -> Result<PlannerConfig> {
    let Some(path) = path else {
        return Ok(PlannerConfig::default());
    };
    let text = std::fs::read_to_string(path).with_context(|| format!("while reading {}", path.display()))?;
    let config: PlannerConfig = toml::from_str(&text).with_context(|| format!("while parsing {}", path.display()))?;
    Ok(config)
}

/// Runs one (scenario, planner) evaluation with a progress bar.
pub(crate) fn run_eval(
    scenario: &Scenario,
    planner_name: &str,
    config: &PlannerConfig,
    seeds: u64,
    trials_per_seed: u64,
    options: &TrialOptions,
    bar: &ProgressBar,
) -> Result<EvalResult> {
    let mut planner = registry::build(planner_name, config)?;
    let mut trials = Vec::with_capacity((seeds * trials_per_seed) as usize);
    let (mut gr, mut done) = (0, 0);
    for seed in 0..seeds {
        for trial in 0..trials_per_seed {
            let r = run_trial(scenario, planner.as_mut(), seed, trial, options).with_context(|| {
                format!(
                    "while running {planner_name} on {} seed {seed} trial {trial}",
                    scenario.name
                )
            })?;
            done += 1;
            gr += r.summary.goal_reached as usize;
            bar.set_message(format!("GR so far {gr}/{done}"));
            bar.inc(1);
            trials.push(r.summary);
        }
    }
    Ok(EvalResult::aggregate(&scenario.name, planner_name, seeds, trials_per_seed, trials).with_options(options))
}

pub(crate) fn progress_bar(total: u64, prefix: String, quiet: bool) -> ProgressBar {
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total)
    };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} trials, eta {eta} {msg}")
            .expect("static template"),
    );
    bar.set_prefix(prefix);
    bar
}

pub(crate) fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("while creating {}", dir.display()))?;
    }
    std::fs::write(path, serde_json::to_string_pretty(value)?)
        .with_context(|| format!("while writing {}", path.display()))
}

fn eval(a: EvalArgs) -> Result<()> {
    let scenario = Scenario::load(&a.planner.scenario)?;
    let config = load_config(a.planner.config.as_deref())?;
    // Build once up front so that a bad name or setting fails before any work.
    registry::build(&a.planner.planner, &config)?;
    let bar = progress_bar(
        a.range.seeds * a.range.trials,
        format!("{} on {}", a.planner.planner, scenario.name),
        a.quiet,
    );
    let options = a.flight.options();
    let result = run_eval(
        &scenario,
        &a.planner.planner,
        &config,
        a.range.seeds,
        a.range.trials,
        &options,
        &bar,
    )?;
    bar.finish_and_clear();
    write_json(&a.out, &result)?;
    eprintln!(
        "{} on {}: GR {:.2} ± {:.2}, SCGR {:.2} ± {:.2}, collisions {}, safety violations {}, failures {}, {}, min clearance {:.3} m (at knots {:.3} m), time per action median {:.2} ms (p95 {:.2}, p99 {:.2}, max {:.2}) -> {}",
        result.planner,
        result.scenario,
        result.gr.mean,
        result.gr.std,
        result.scgr.mean,
        result.scgr.std,
        result.collisions,
        result.safety_violations,
        failures_text(&result),
        quality_text(&result),
        result.trials.iter().map(|t| t.min_clearance).fold(f64::INFINITY, f64::min),
        result
            .trials
            .iter()
            .filter_map(|t| t.min_clearance_at_knots)
            .fold(f64::INFINITY, f64::min),
        result.time_per_action_ms.median,
        result.time_per_action_ms.p95,
        result.time_per_action_ms.p99,
        result.time_per_action_ms.max,
        a.out.display()
    );
    Ok(())
}

/// The failed trials by cause, e.g. "margin 2, timeout 1" ("none" when every
/// trial succeeded, "n/a" for results from before the causes were judged).
pub(crate) fn failures_text(r: &EvalResult) -> String {
    let Some(f) = r.failures else {
        return "n/a".into();
    };
    let parts: Vec<String> = petrel_core::eval::Failure::ALL[1..]
        .iter()
        .filter(|&&c| f.get(c) > 0)
        .map(|&c| format!("{} {}", c.name(), f.get(c)))
        .collect();
    if parts.is_empty() {
        "none".into()
    } else {
        parts.join(", ")
    }
}

/// Path length, time to goal and smoothness, means over the trials that reached the goal.
pub(crate) fn quality_text(r: &EvalResult) -> String {
    let Some(q) = r.quality else {
        return "flight quality n/a".into();
    };
    let m = |x: Option<petrel_core::eval::MeanStd>, unit: &str| {
        x.map_or("n/a".to_string(), |x| format!("{:.2}{unit}", x.mean))
    };
    format!(
        "over the {} trials at the goal: path {}, time to goal {}, mean |du| {}",
        q.trials,
        m(q.path_length, " m"),
        m(q.time_to_goal, " s"),
        m(q.smoothness, " m/s")
    )
}

fn plot_cmd(a: PlotArgs) -> Result<()> {
    let scenario = Scenario::load(&a.planner.scenario)?;
    let config = load_config(a.planner.config.as_deref())?;
    let mut planner = registry::build(&a.planner.planner, &config)?;
    let options = TrialOptions {
        record_plans: a.candidates_at.is_some(),
        ..a.flight.options()
    };
    let r = run_trial(&scenario, planner.as_mut(), a.seed, a.trial, &options)?;
    let s = &r.summary;
    let title = plot::trial_title(&scenario.name, &a.planner.planner, s);
    let mut extras = plot::Extras::default();
    if let Some(step) = a.candidates_at {
        let idx = step.min(r.log.plans.len().saturating_sub(1));
        if let Some((cands, sel)) = r.log.plans.get(idx) {
            extras.candidates = Some((idx, cands.as_slice(), sel));
        }
    }
    plot::plot_trial(&scenario, &r.log, &title, &extras, &a.out)?;
    eprintln!("{title}\nwrote {}", a.out.display());
    Ok(())
}

fn check(a: CheckArgs) -> Result<()> {
    let mut refused = 0;
    for f in &a.files {
        match Scenario::load(f) {
            Ok(s) => {
                let moving = s
                    .obstacles
                    .iter()
                    .filter(|o| matches!(o.kind, petrel_core::scenario::ObstacleKind::Orbit(_)))
                    .count();
                println!(
                    "{}: ok — \"{}\", {}D, {} obstacles ({} moving), dt {} s, max {} steps",
                    f.display(),
                    s.name,
                    s.dim,
                    s.obstacles.len(),
                    moving,
                    s.dt,
                    s.max_steps
                );
            }
            Err(e) => {
                eprintln!("error: {:#}", anyhow::Error::from(e));
                refused += 1;
            }
        }
    }
    if refused > 0 {
        return Err(InputError(format!("{} of {} scenario files refused", refused, a.files.len())).into());
    }
    Ok(())
}

fn read_toml<T: serde::de::DeserializeOwned + Default>(path: Option<&Path>) -> Result<T> {
    let Some(path) = path else {
        return Ok(T::default());
    };
    let text = std::fs::read_to_string(path).with_context(|| format!("while reading {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("while parsing {}", path.display()))
}

fn collect_cmd(a: CollectArgs) -> Result<()> {
    use petrel_core::collect::{collect, CollectSettings, ExcludedTask};
    let mut settings: CollectSettings = read_toml(a.config.as_deref())?;
    settings.dim = a.dim;
    settings.episodes = a.episodes;
    if a.exclude.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(&a.exclude)
            .with_context(|| format!("while listing {}", a.exclude.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        files.sort();
        for f in files {
            let s = Scenario::load(&f)?;
            settings.excluded.push(ExcludedTask {
                start: s.task.start.clone(),
                goal: s.task.goal.clone(),
                radius: s.task.start_jitter.max(s.task.goal_jitter) * 2f64.sqrt() + 0.5,
            });
        }
    }
    let bar = ProgressBar::new(settings.episodes as u64);
    bar.set_style(
        ProgressStyle::with_template("collect [{elapsed_precise}] {wide_bar} {pos}/{len} episodes").expect("static"),
    );
    let ds = collect(&settings, a.seed, |n| bar.set_position(n as u64))?;
    bar.finish_and_clear();
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("while creating {}", dir.display()))?;
    }
    ds.save(&a.out)?;
    let steps: usize = ds.episodes.iter().map(|e| e.steps()).sum();
    eprintln!(
        "{} episodes ({} steps, {} excluded tasks) -> {}",
        ds.episodes.len(),
        steps,
        settings.excluded.len(),
        a.out.display()
    );
    Ok(())
}

fn train_cmd(a: TrainArgs) -> Result<()> {
    use petrel_core::collect::Dataset;
    use petrel_core::diffusion::train::{train, TrainSettings};
    let mut settings: TrainSettings = read_toml(a.config.as_deref())?;
    if let Some(s) = a.steps {
        settings.steps = s;
    }
    if let Some(s) = a.seed {
        settings.seed = s;
    }
    let ds = Dataset::load(&a.data)?;
    let hash = Dataset::file_hash(&a.data)?;
    let bar = ProgressBar::new(settings.steps as u64);
    bar.set_style(
        ProgressStyle::with_template("train [{elapsed_precise}] {wide_bar} {pos}/{len} steps, eta {eta} {msg}")
            .expect("static"),
    );
    let started = std::time::Instant::now();
    let mut val = f64::NAN;
    let manifest = train(&ds, &hash, &settings, &a.out, |p| {
        if let Some(v) = p.validation {
            val = v;
        }
        if p.step % 20 == 0 {
            bar.set_position(p.step as u64);
            bar.set_message(format!("loss {:.4} val {:.4}", p.loss, val));
        }
    })
    .context("while training")?;
    bar.finish_and_clear();
    eprintln!(
        "trained {} parameters for {} steps in {:.0} s: train loss {:.4}, validation loss {:.4} -> {}.json",
        manifest.parameters,
        settings.steps,
        started.elapsed().as_secs_f64(),
        manifest.final_train_loss,
        manifest.final_validation_loss,
        a.out.display()
    );
    Ok(())
}

/// The process's peak resident set (`VmHWM`), MiB, where /proc has it.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn bench_cmd(a: BenchArgs) -> Result<()> {
    use petrel_core::eval::TimeStats;
    let scenario = Scenario::load(&a.planner.scenario)?;
    let config = load_config(a.planner.config.as_deref())?;
    let mut planner = registry::build(&a.planner.planner, &config)?;
    let bar = ProgressBar::new(a.actions as u64);
    bar.set_style(
        ProgressStyle::with_template("bench [{elapsed_precise}] {wide_bar} {pos}/{len} actions").expect("static"),
    );
    let (mut total, mut stages) = (Vec::new(), Vec::new());
    let mut trial = a.trial;
    while total.len() < a.actions {
        let r = run_trial(&scenario, planner.as_mut(), a.seed, trial, &TrialOptions::default())?;
        total.extend(r.summary.time_per_action_ms.iter().copied());
        stages.extend(r.log.stage_times.iter().copied());
        bar.set_position(total.len().min(a.actions) as u64);
        trial += 1;
    }
    bar.finish_and_clear();
    total.truncate(a.actions);
    stages.truncate(a.actions);
    let median = |f: &dyn Fn(&petrel_core::planner::StageTimes) -> f64| {
        TimeStats::of(&stages.iter().map(f).collect::<Vec<_>>()).median
    };
    let out = serde_json::json!({
        "planner": a.planner.planner,
        "scenario": scenario.name,
        "actions": total.len(),
        "seed": a.seed,
        "trials": trial - a.trial,
        "time_per_action_ms": TimeStats::of(&total),
        "breakdown_ms": {
            "denoise": median(&|s| s.denoise),
            "guidance": median(&|s| s.guidance),
            "projection": median(&|s| s.projection),
            "selection": median(&|s| s.selection),
        },
        // The global rayon pool's size (candle's matmuls; `petrel` sets 1
        // when it is unset), not the projection's own pool, which is the
        // planner's setting.
        "rayon_num_threads": std::env::var("RAYON_NUM_THREADS").unwrap_or_default(),
        // The process's peak resident memory (Linux; null elsewhere).
        "peak_rss_mib": peak_rss_mib(),
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
