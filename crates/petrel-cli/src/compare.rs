//! `petrel compare`: two or more planners flown on the same trials,
//! interleaved trial by trial in one process, so that their times per action
//! compare within one run whatever else the machine does (a slower minute
//! slows both). The first planner is the reference of every ratio.

use crate::{failures_text, load_config, plot, progress_bar, write_json, FlightArgs, TrialRange};
use anyhow::{bail, Context, Result};
use clap::Args;
use petrel_core::eval::{run_trial, EvalResult, TimeStats, TrialSummary};
use petrel_core::planner::StageTimes;
use petrel_core::registry::{self, planner_names};
use petrel_core::scenario::Scenario;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct CompareArgs {
    /// Scenario files (TOML); each is compared in turn.
    #[arg(long, short, required = true, num_args = 1..)]
    scenario: Vec<PathBuf>,
    /// Planners, comma-separated; the first is the reference of the ratios
    /// (e.g. dsafempc,petrel).
    #[arg(long, short, value_delimiter = ',', required = true,
          value_parser = clap::builder::PossibleValuesParser::new(planner_names()))]
    planners: Vec<String>,
    /// Planner settings (TOML, one table per planner).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    range: TrialRange,
    /// Output directory: <scenario>--<planner>.json for each pair (as
    /// `petrel eval` writes them), <scenario>--compare.json and
    /// <scenario>--compare.png (each trial's medians against the first
    /// planner's).
    #[arg(long, short)]
    out: PathBuf,
    #[command(flatten)]
    flight: FlightArgs,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
    /// Fly nothing: draw <scenario>--compare.png again from the
    /// <scenario>--compare.json already in the output directory.
    #[arg(long)]
    replot: bool,
}

/// What `--replot` reads back of a comparison.
#[derive(Deserialize)]
struct Written {
    reference: String,
    seeds: u64,
    trials_per_seed: u64,
    planners: Vec<NameOnly>,
    trials: Vec<PairedTrial>,
}

#[derive(Deserialize)]
struct NameOnly {
    planner: String,
}

fn replot(a: &CompareArgs, scenarios: &[Scenario]) -> Result<()> {
    for sc in scenarios {
        let path = a.out.join(format!("{}--compare.json", sc.name));
        let text = std::fs::read_to_string(&path).with_context(|| format!("while reading {}", path.display()))?;
        let w: Written = serde_json::from_str(&text).with_context(|| format!("while parsing {}", path.display()))?;
        let names: Vec<String> = w.planners.into_iter().map(|p| p.planner).collect();
        if names.first() != Some(&w.reference) {
            bail!(
                "{}: its first planner is not its reference {}",
                path.display(),
                w.reference
            );
        }
        let png = a.out.join(format!("{}--compare.png", sc.name));
        ratio_plot(&png, &sc.name, &names, &w.trials, w.seeds, w.trials_per_seed)?;
        eprintln!("wrote {}", png.display());
    }
    Ok(())
}

/// One trial flown by every planner: each one's median time per action and
/// its ratio to the reference's.
#[derive(Serialize, Deserialize)]
struct PairedTrial {
    seed: u64,
    trial: u64,
    /// The order the planners flew this trial in (alternated).
    order: Vec<String>,
    median_ms: Vec<f64>,
    ratio: Vec<f64>,
}

/// A planner against the reference over every trial.
#[derive(Serialize)]
struct Against {
    planner: String,
    scgr: f64,
    time_per_action_ms: TimeStats,
    /// The median of its calls' stage times, per stage (the median over the
    /// trials of each trial's median).
    stage_ms: StageTimes,
    guide_builds: usize,
    deadline_plans: usize,
    /// Its median time per action over the reference's (all calls pooled).
    ratio_of_medians: f64,
    /// The per-trial ratios: median, and the 10th and 90th percentiles.
    trial_ratio_median: f64,
    trial_ratio_p10: f64,
    trial_ratio_p90: f64,
}

#[derive(Serialize)]
struct Comparison {
    scenario: String,
    reference: String,
    seeds: u64,
    trials_per_seed: u64,
    planners: Vec<Against>,
    trials: Vec<PairedTrial>,
}

fn median(v: &[f64]) -> f64 {
    TimeStats::of(v).median
}

fn percentile(v: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let i = (q * (v.len() - 1) as f64).round() as usize;
    v[i]
}

pub fn run(a: CompareArgs) -> Result<()> {
    let TrialRange {
        seeds,
        trials: per_seed,
    } = a.range;
    let mut names: Vec<String> = Vec::new();
    for p in &a.planners {
        if names.contains(p) {
            bail!("planner {p} is named twice in --planners");
        }
        names.push(p.clone());
    }
    if names.len() < 2 {
        bail!("--planners needs at least two planners to compare (the first is the reference), got {names:?}");
    }
    let config = load_config(a.config.as_deref())?;
    let scenarios: Vec<Scenario> = a.scenario.iter().map(Scenario::load).collect::<Result<_, _>>()?;
    if a.replot {
        return replot(&a, &scenarios);
    }
    // Build every planner up front: a bad setting fails before any work.
    let mut planners = names
        .iter()
        .map(|n| registry::build(n, &config).with_context(|| format!("while building {n}")))
        .collect::<Result<Vec<_>>>()?;
    let options = a.flight.options();
    let per_scenario = seeds * per_seed * names.len() as u64;
    let bar = progress_bar(
        per_scenario * scenarios.len() as u64,
        format!("{} on {} scenario(s)", names.join(" vs "), scenarios.len()),
        a.quiet,
    );
    std::fs::create_dir_all(&a.out).with_context(|| format!("while creating {}", a.out.display()))?;
    for scenario in &scenarios {
        let mut results: Vec<Vec<TrialSummary>> = vec![Vec::new(); names.len()];
        let mut paired = Vec::new();
        let mut j = 0usize;
        for seed in 0..seeds {
            for trial in 0..per_seed {
                // Rotate who flies first, so neither always has the warmer
                // caches or the quieter second.
                let order: Vec<usize> = (0..names.len()).map(|i| (i + j) % names.len()).collect();
                j += 1;
                for &p in &order {
                    bar.set_message(format!("{} s{seed}t{trial} {}", scenario.name, names[p]));
                    let r = run_trial(scenario, planners[p].as_mut(), seed, trial, &options).with_context(|| {
                        format!(
                            "while running {} on {} seed {seed} trial {trial}",
                            names[p], scenario.name
                        )
                    })?;
                    results[p].push(r.summary);
                    bar.inc(1);
                }
                let medians: Vec<f64> = results
                    .iter()
                    .map(|r| median(&r.last().expect("just flown").time_per_action_ms))
                    .collect();
                paired.push(PairedTrial {
                    seed,
                    trial,
                    order: order.iter().map(|&p| names[p].clone()).collect(),
                    ratio: medians.iter().map(|m| m / medians[0]).collect(),
                    median_ms: medians,
                });
            }
        }
        let evals: Vec<EvalResult> = names
            .iter()
            .zip(results)
            .map(|(n, trials)| EvalResult::aggregate(&scenario.name, n, seeds, per_seed, trials).with_options(&options))
            .collect();
        for e in &evals {
            write_json(&a.out.join(format!("{}--{}.json", scenario.name, e.planner)), e)?;
        }
        let reference = evals[0].time_per_action_ms.median;
        let planners: Vec<Against> = evals
            .iter()
            .enumerate()
            .map(|(i, e)| {
                let ratios: Vec<f64> = paired.iter().map(|t| t.ratio[i]).collect();
                let stages: Vec<StageTimes> = e.trials.iter().filter_map(|t| t.stage_ms).collect();
                Against {
                    planner: e.planner.clone(),
                    scgr: e.scgr.mean,
                    time_per_action_ms: e.time_per_action_ms,
                    stage_ms: StageTimes::medians(&stages),
                    guide_builds: e.trials.iter().filter_map(|t| t.guide_builds).sum(),
                    deadline_plans: e.trials.iter().filter_map(|t| t.deadline_plans).sum(),
                    ratio_of_medians: e.time_per_action_ms.median / reference,
                    trial_ratio_median: median(&ratios),
                    trial_ratio_p10: percentile(&ratios, 0.1),
                    trial_ratio_p90: percentile(&ratios, 0.9),
                }
            })
            .collect();
        for (p, e) in planners.iter().zip(&evals) {
            let s = &p.stage_ms;
            let line = format!(
                "{:<16} {:<12} SCGR {:.2}, violations {}, collisions {}, failures {}; median {:.2} ms (p95 {:.2}) = {:.2}x {} (per trial {:.2}, p10-p90 {:.2}-{:.2}); stages: denoise {:.2}, guidance {:.2}, projection {:.2}, selection {:.2} ms; guide builds {}, deadline plans {}",
                scenario.name,
                p.planner,
                p.scgr,
                e.safety_violations,
                e.collisions,
                failures_text(e),
                p.time_per_action_ms.median,
                p.time_per_action_ms.p95,
                p.ratio_of_medians,
                names[0],
                p.trial_ratio_median,
                p.trial_ratio_p10,
                p.trial_ratio_p90,
                s.denoise,
                s.guidance,
                s.projection,
                s.selection,
                p.guide_builds,
                p.deadline_plans,
            );
            bar.suspend(|| eprintln!("{line}"));
        }
        let png = a.out.join(format!("{}--compare.png", scenario.name));
        ratio_plot(&png, &scenario.name, &names, &paired, seeds, per_seed)?;
        let path = a.out.join(format!("{}--compare.json", scenario.name));
        write_json(
            &path,
            &Comparison {
                scenario: scenario.name.clone(),
                reference: names[0].clone(),
                seeds,
                trials_per_seed: per_seed,
                planners,
                trials: paired,
            },
        )?;
    }
    bar.finish_and_clear();
    eprintln!("results in {}", a.out.display());
    Ok(())
}

/// Each trial's median time per action of every other planner (y) against
/// the first planner's (x), with the lines of equal time and of 1.2 times.
fn ratio_plot(
    path: &Path,
    scenario: &str,
    names: &[String],
    trials: &[PairedTrial],
    seeds: u64,
    per_seed: u64,
) -> Result<()> {
    plot::register_font();
    let top = trials
        .iter()
        .flat_map(|t| t.median_ms.iter().copied())
        .filter(|x| x.is_finite())
        .fold(1.0, f64::max)
        * 1.1;
    let root = BitMapBackend::new(path, (800, 760)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .margin(20)
        .caption(
            format!("{scenario}: median ms per action of each trial ({seeds} x {per_seed}, interleaved)"),
            ("sans-serif", 20),
        )
        .x_label_area_size(50)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..top, 0f64..top)?;
    chart
        .configure_mesh()
        .x_desc(format!("{} (ms)", names[0]))
        .y_desc("the other planner (ms)")
        .label_style(("sans-serif", 15))
        .draw()?;
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(0.0, 0.0), (top, top)],
            BLACK.stroke_width(1),
        )))?
        .label("equal time")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    let limit = RGBColor(200, 40, 40);
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(0.0, 0.0), (top / 1.2, top)],
            limit.stroke_width(1),
        )))?
        .label("1.2 times")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], limit));
    let colours = [RGBColor(70, 120, 190), RGBColor(60, 160, 90), RGBColor(150, 90, 180)];
    for (i, name) in names.iter().enumerate().skip(1) {
        let c = colours[(i - 1) % colours.len()];
        chart
            .draw_series(
                trials
                    .iter()
                    .map(|t| Circle::new((t.median_ms[0], t.median_ms[i]), 4, c.filled())),
            )?
            .label(name.as_str())
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()?;
    root.present()
        .with_context(|| format!("while writing {}", path.display()))?;
    Ok(())
}
