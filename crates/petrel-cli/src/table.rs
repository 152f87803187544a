//! `petrel table`: the paper's Table I (SCGR and GR, mean ± std over seeds,
//! best and second best marked) as Markdown and CSV, Fig. 2 (median time per
//! control action per planner, p95 as the error bar) and a Fig. 1 trajectory
//! plot per scenario with one planning step's candidates drawn faintly.

use crate::{failures_text, load_config, plot, progress_bar, run_eval, write_json};
use anyhow::{Context, Result};
use clap::Args;
use petrel_core::eval::{run_trial, EvalResult, Failure, MeanStd, TimeStats, TrialOptions};
use petrel_core::registry::{self, planner_names};
use petrel_core::scenario::Scenario;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct TableArgs {
    /// Scenario files (default: every file in scenarios/).
    #[arg(long, num_args = 1..)]
    scenarios: Vec<PathBuf>,
    /// Planners, comma-separated, or "all" (the built-in ones: mpc-only,
    /// mppi, cem and the diffusion presets). Variants defined in --config
    /// (`[name] base = "dsafempc"` and the settings that differ) are
    /// planners too: an ablation table is a list of them.
    #[arg(long, default_value = "all")]
    planners: String,
    /// Seeds per scenario (0..N-1).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    seeds: u64,
    /// Trials per seed (0..M-1).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u64).range(1..))]
    trials: u64,
    /// Output directory: results/*.json, table1.md, table1.csv, fig2.png, fig1-*.png.
    #[arg(long, short, default_value = "out/table")]
    out: PathBuf,
    /// Planner settings (TOML, a table per planner).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Re-run evaluations even when a matching result JSON exists.
    #[arg(long)]
    rerun: bool,
    /// The planner whose trial is drawn in the Fig. 1 plots.
    #[arg(long, default_value = "dsafempc")]
    figure_planner: String,
    /// The planning step whose candidates the Fig. 1 plots draw.
    #[arg(long, default_value_t = 25)]
    figure_step: usize,
    #[command(flatten)]
    flight: crate::FlightArgs,
    /// Also draw `versus-<SETTING>.png`: SCGR per scenario and the time per
    /// action against this setting's value in each planner's settings
    /// (a dotted path, e.g. `candidates` for the B sweep of the ablation:
    /// planners without a number there are left out).
    #[arg(long, value_name = "SETTING")]
    versus: Option<String>,
    /// Also fly every cell with `--latency measured` (the command takes
    /// effect after the time the planner took) and add its SCGR, GR and
    /// failures as a second column set (twice the CPU time).
    #[arg(long)]
    measured_latency: bool,
}

/// The result of `planner` on `s` with `options`: the cached JSON when it
/// matches, else a new evaluation written to `file`.
#[allow(clippy::too_many_arguments)]
fn cell_result(
    a: &TableArgs,
    file: &Path,
    s: &Scenario,
    p: &str,
    config: &petrel_core::registry::PlannerConfig,
    options: &TrialOptions,
) -> Result<EvalResult> {
    let cached = (!a.rerun)
        .then(|| std::fs::read_to_string(file).ok())
        .flatten()
        .and_then(|t| serde_json::from_str::<EvalResult>(&t).ok())
        .filter(|r| r.seeds == a.seeds && r.trials_per_seed == a.trials)
        .filter(|r| r.tracker == Some(options.predictor) && r.latency == Some(options.latency));
    if let Some(r) = cached {
        return Ok(r);
    }
    let bar = progress_bar(a.seeds * a.trials, format!("{p} on {}", s.name), false);
    let r = run_eval(s, p, config, a.seeds, a.trials, options, &bar)?;
    bar.finish_and_clear();
    write_json(file, &r)?;
    Ok(r)
}

fn cell(m: f64, s: f64) -> String {
    format!("{m:.2} ± {s:.2}")
}

pub fn run(a: TableArgs) -> Result<()> {
    let scenario_files = if a.scenarios.is_empty() {
        let mut v: Vec<PathBuf> = std::fs::read_dir("scenarios")
            .context("while listing scenarios/ (or pass --scenarios)")?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        v.sort();
        v
    } else {
        a.scenarios.clone()
    };
    let scenarios: Vec<Scenario> = scenario_files.iter().map(Scenario::load).collect::<Result<_, _>>()?;
    let planners: Vec<String> = if a.planners == "all" {
        planner_names().iter().map(|s| s.to_string()).collect()
    } else {
        a.planners.split(',').map(|s| s.trim().to_string()).collect()
    };
    let config = load_config(a.config.as_deref())?;
    for p in &planners {
        registry::build(p, &config)?;
    }
    // The setting of --versus, checked before hours of flying.
    let versus: Vec<Option<f64>> = match &a.versus {
        Some(key) => planners
            .iter()
            .map(|p| registry::setting_value(p, &config, key))
            .collect::<Result<_, _>>()?,
        None => Vec::new(),
    };
    if let Some(key) = &a.versus {
        if versus.iter().flatten().count() < 2 {
            return Err(crate::InputError(format!(
                "--versus {key}: fewer than two of the planners have a number at `{key}` in their settings"
            ))
            .into());
        }
    }
    let results_dir = a.out.join("results");
    let options = a.flight.options();
    let measured = TrialOptions {
        latency: petrel_core::eval::Latency::Measured,
        ..options.clone()
    };
    let mut results: Vec<Vec<EvalResult>> = Vec::new();
    let mut with_latency: Vec<Vec<EvalResult>> = Vec::new();
    for p in &planners {
        let (mut row, mut row_latency) = (Vec::new(), Vec::new());
        for s in &scenarios {
            let file = results_dir.join(format!("{}--{}.json", s.name, p));
            let say = |r: &EvalResult, how: &str| {
                eprintln!(
                    "{p:>18} on {:<12}{how} SCGR {} GR {}, failures {}",
                    s.name,
                    cell(r.scgr.mean, r.scgr.std),
                    cell(r.gr.mean, r.gr.std),
                    failures_text(r)
                )
            };
            let r = cell_result(&a, &file, s, p, &config, &options)?;
            say(&r, "");
            row.push(r);
            if a.measured_latency {
                let file = results_dir.join(format!("{}--{}--latency-measured.json", s.name, p));
                let r = cell_result(&a, &file, s, p, &config, &measured)?;
                say(&r, " with measured latency:");
                row_latency.push(r);
            }
        }
        results.push(row);
        with_latency.push(row_latency);
    }
    let work: Vec<String> = planners
        .iter()
        .map(|p| registry::work_per_action(p, &config))
        .collect::<Result<_, _>>()?;
    write_tables(&a.out, &planners, &scenarios, &results, &work)?;
    if a.measured_latency {
        let md = latency_table(&planners, &scenarios, &with_latency);
        let path = a.out.join("table1.md");
        let mut text = std::fs::read_to_string(&path).context("while reading table1.md back")?;
        text.push_str(&md);
        std::fs::write(&path, text).context("while writing table1.md")?;
    }
    fig2(&a.out.join("fig2.png"), &planners, &results)?;
    if let Some(key) = &a.versus {
        let mut points: Vec<(f64, &String, &Vec<EvalResult>)> = Vec::new();
        for ((p, row), v) in planners.iter().zip(&results).zip(&versus) {
            if let Some(v) = v {
                points.push((*v, p, row));
            }
        }
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        let file = a.out.join(format!("versus-{key}.png"));
        versus_plot(&file, key, &scenarios, &points)?;
        eprintln!("wrote {}", file.display());
    }
    for s in &scenarios {
        if planners.contains(&a.figure_planner) {
            fig1(
                &a.out.join(format!("fig1-{}.png", s.name)),
                s,
                &a.figure_planner,
                &config,
                a.figure_step,
            )?;
        }
    }
    eprintln!(
        "wrote {}/table1.md, table1.csv, fig2.png and fig1-*.png",
        a.out.display()
    );
    Ok(())
}

/// Ranks of a column (higher is better): the best and second best values.
fn top_two(values: &[f64]) -> (f64, f64) {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(|a, b| b.total_cmp(a));
    v.dedup();
    (
        v.first().copied().unwrap_or(f64::NAN),
        v.get(1).copied().unwrap_or(f64::NAN),
    )
}

fn write_tables(
    out: &Path,
    planners: &[String],
    scenarios: &[Scenario],
    results: &[Vec<EvalResult>],
    work: &[String],
) -> Result<()> {
    let mut md = String::from("| planner |");
    let mut csv = String::from("planner");
    for s in scenarios {
        md.push_str(&format!(" {} SCGR | {} GR |", s.name, s.name));
        csv.push_str(&format!(
            ",{0}_scgr_mean,{0}_scgr_std,{0}_gr_mean,{0}_gr_std,{0}_collisions,{0}_time_median_ms",
            s.name
        ));
    }
    // The failure causes and the flight quality, after all of Table I's columns.
    for s in scenarios {
        for f in Failure::ALL {
            csv.push_str(&format!(",{}_failure_{}", s.name, f.name()));
        }
        csv.push_str(&format!(
            ",{0}_path_length_mean,{0}_time_to_goal_mean,{0}_smoothness_mean",
            s.name
        ));
    }
    md.push_str("\n|---|");
    md.push_str(&"---|---|".repeat(scenarios.len()));
    md.push('\n');
    csv.push('\n');
    let tops: Vec<((f64, f64), (f64, f64))> = (0..scenarios.len())
        .map(|j| {
            let scgr: Vec<f64> = results.iter().map(|r| r[j].scgr.mean).collect();
            let gr: Vec<f64> = results.iter().map(|r| r[j].gr.mean).collect();
            (top_two(&scgr), top_two(&gr))
        })
        .collect();
    let mark = |v: f64, (best, second): (f64, f64), text: String| {
        if v == best {
            format!("**{text}**")
        } else if v == second {
            format!("_{text}_")
        } else {
            text
        }
    };
    for (p, row) in planners.iter().zip(results) {
        md.push_str(&format!("| {p} |"));
        csv.push_str(p);
        for (j, r) in row.iter().enumerate() {
            md.push_str(&format!(
                " {} | {} |",
                mark(r.scgr.mean, tops[j].0, cell(r.scgr.mean, r.scgr.std)),
                mark(r.gr.mean, tops[j].1, cell(r.gr.mean, r.gr.std))
            ));
            csv.push_str(&format!(
                ",{:.4},{:.4},{:.4},{:.4},{},{:.3}",
                r.scgr.mean, r.scgr.std, r.gr.mean, r.gr.std, r.collisions, r.time_per_action_ms.median
            ));
        }
        for r in row {
            for f in Failure::ALL {
                csv.push(',');
                if let Some(c) = r.failures {
                    csv.push_str(&c.get(f).to_string());
                }
            }
            let q = r.quality;
            for x in [
                q.and_then(|q| q.path_length),
                q.and_then(|q| q.time_to_goal),
                q.and_then(|q| q.smoothness),
            ] {
                csv.push(',');
                if let Some(x) = x {
                    csv.push_str(&format!("{:.4}", x.mean));
                }
            }
        }
        md.push('\n');
        csv.push('\n');
    }
    let n = results
        .first()
        .and_then(|r| r.first())
        .map(|r| (r.seeds, r.trials_per_seed))
        .unwrap_or((0, 0));
    md.push_str(&format!(
        "\nSCGR and GR: mean ± population std over {} seeds of the per-seed fraction of {} trials. **Best**, _second best_ per column.\n",
        n.0, n.1
    ));
    md.push_str(&failure_table(planners, scenarios, results));
    md.push_str(&quality_table(planners, scenarios, results));
    md.push_str(&time_table(planners, scenarios, results));
    md.push_str("\n### What a call computes\n\n| planner | per control action |\n|---|---|\n");
    for (p, w) in planners.iter().zip(work) {
        md.push_str(&format!("| {p} | {w} |\n"));
    }
    std::fs::create_dir_all(out).with_context(|| format!("while creating {}", out.display()))?;
    std::fs::write(out.join("table1.md"), md).context("while writing table1.md")?;
    std::fs::write(out.join("table1.csv"), csv).context("while writing table1.csv")?;
    Ok(())
}

/// A table of one row per planner and one column per scenario.
fn grid(
    planners: &[String],
    scenarios: &[Scenario],
    results: &[Vec<EvalResult>],
    f: impl Fn(&EvalResult) -> String,
) -> String {
    let mut md = String::from("| planner |");
    for s in scenarios {
        md.push_str(&format!(" {} |", s.name));
    }
    md.push_str("\n|---|");
    md.push_str(&"---|".repeat(scenarios.len()));
    md.push('\n');
    for (p, row) in planners.iter().zip(results) {
        md.push_str(&format!("| {p} |"));
        for r in row {
            md.push_str(&format!(" {} |", f(r)));
        }
        md.push('\n');
    }
    md
}

/// Failed trials by their one cause (`scenarios/FORMAT.md`, "Outcomes").
fn failure_table(planners: &[String], scenarios: &[Scenario], results: &[Vec<EvalResult>]) -> String {
    let mut md = String::from("\n### Failures by cause\n\n");
    md.push_str(&grid(planners, scenarios, results, |r| {
        let total = r.trials.len();
        match r.failures {
            Some(f) if f.none == total => format!("0 of {total}"),
            Some(f) => format!("{} of {total}: {}", total - f.none, failures_text(r)),
            None => "n/a".into(),
        }
    }));
    md.push_str(
        "\nTrials that did not reach the goal safely, of all trials, by their one cause (collision > margin > control_bound > workspace > timeout), clearance judged between knot points too. n/a: a result written before the causes were judged.\n",
    );
    md
}

/// Time per control action: median, p99 and maximum.
fn time_table(planners: &[String], scenarios: &[Scenario], results: &[Vec<EvalResult>]) -> String {
    let mut md = String::from("\n### Time per control action\n\n");
    let ms = |x: f64| if x.is_finite() { format!("{x:.1}") } else { "–".into() };
    md.push_str(&grid(planners, scenarios, results, |r| {
        let t = &r.time_per_action_ms;
        format!("{} · {} · {}", ms(t.median), ms(t.p99), ms(t.max))
    }));
    md.push_str("\nMedian · p99 · max wall time of a planner call, ms, over every action of every trial (control period 100 ms).\n");
    md
}

/// The second column set: the same cells flown with the measured latency.
fn latency_table(planners: &[String], scenarios: &[Scenario], results: &[Vec<EvalResult>]) -> String {
    let mut md = String::from("\n### With measured latency\n\n");
    md.push_str(&grid(planners, scenarios, results, |r| {
        format!(
            "SCGR {} · GR {} · {}",
            cell(r.scgr.mean, r.scgr.std),
            cell(r.gr.mean, r.gr.std),
            failures_text(r)
        )
    }));
    md.push_str("\nThe same trials flown with `--latency measured`: a plan's command takes effect after the wall time its planner call took, the edge tracking the previous plan meanwhile, so a slow planner is penalised as it would be in flight.\n");
    md
}

/// Path length, time to goal and smoothness over the trials that reached the goal.
fn quality_table(planners: &[String], scenarios: &[Scenario], results: &[Vec<EvalResult>]) -> String {
    let mut md = String::from("\n### Flight quality\n\n");
    let m = |x: Option<MeanStd>, digits: usize| x.map_or("–".to_string(), |x| format!("{:.*}", digits, x.mean));
    md.push_str(&grid(planners, scenarios, results, |r| match r.quality {
        Some(q) if q.trials > 0 => format!(
            "{} m · {} s · {} (n = {})",
            m(q.path_length, 2),
            m(q.time_to_goal, 1),
            m(q.smoothness, 3),
            q.trials
        ),
        Some(_) => "no trial reached".into(),
        None => "n/a".into(),
    }));
    md.push_str(
        "\nPath length · time to goal · smoothness (mean |Δu| between consecutive commands, m/s), each the mean over the n trials that reached the goal (with or without a safety violation). n/a: a result written before these were measured.\n",
    );
    md
}

/// Fig. 2: median time per control action per planner (all scenarios pooled), p95 as the error bar.
fn fig2(path: &Path, planners: &[String], results: &[Vec<EvalResult>]) -> Result<()> {
    plot::register_font();
    let stats: Vec<TimeStats> = results
        .iter()
        .map(|row| {
            let all: Vec<f64> = row
                .iter()
                .flat_map(|r| r.trials.iter().flat_map(|t| t.time_per_action_ms.iter().copied()))
                .collect();
            TimeStats::of(&all)
        })
        .collect();
    let ymax = stats.iter().map(|s| s.p95).fold(1.0, f64::max) * 1.15;
    let root = BitMapBackend::new(path, (1200, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .margin(20)
        .caption(
            "Time per control action (bar and number: median, error bar: p95), all scenarios",
            ("sans-serif", 24),
        )
        .x_label_area_size(110)
        .y_label_area_size(70)
        .build_cartesian_2d(0f64..planners.len() as f64, 0f64..ymax)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(0)
        .y_desc("ms per action")
        .label_style(("sans-serif", 16))
        .draw()?;
    for (i, (p, s)) in planners.iter().zip(&stats).enumerate() {
        let x = i as f64;
        let colour = if p == "dsafempc" {
            RGBColor(220, 90, 40)
        } else {
            RGBColor(70, 120, 190)
        };
        chart.draw_series(std::iter::once(Rectangle::new(
            [(x + 0.15, 0.0), (x + 0.85, s.median)],
            colour.filled(),
        )))?;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(x + 0.5, s.median), (x + 0.5, s.p95)],
            BLACK.stroke_width(2),
        )))?;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(x + 0.4, s.p95), (x + 0.6, s.p95)],
            BLACK.stroke_width(2),
        )))?;
        // The median's value above the error bar, where no line crosses it.
        chart.draw_series(std::iter::once(Text::new(
            format!("{:.1}", s.median),
            (x + 0.3, s.p95 + ymax * 0.035),
            ("sans-serif", 14),
        )))?;
        // Planner names below the axis, in two staggered rows.
        let (px, py) = chart.backend_coord(&(x + 0.5, 0.0));
        let w = 7 * p.len() as i32 / 2;
        root.draw(&Text::new(
            p.clone(),
            (px - w, py + 10 + 22 * (i as i32 % 2)),
            ("sans-serif", 13),
        ))?;
    }
    root.present()
        .with_context(|| format!("while writing {}", path.display()))?;
    Ok(())
}

/// SCGR per scenario (left) and the time per action pooled over the
/// scenarios (right, median solid, p95 dashed) against one setting.
fn versus_plot(
    path: &Path,
    key: &str,
    scenarios: &[Scenario],
    points: &[(f64, &String, &Vec<EvalResult>)],
) -> Result<()> {
    plot::register_font();
    let root = BitMapBackend::new(path, (1200, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let (header, body) = root.split_vertically(50);
    let names: Vec<&str> = points.iter().map(|p| p.1.as_str()).collect();
    header.draw(&Text::new(
        format!("against `{key}`: {}", names.join(", ")),
        (20, 14),
        ("sans-serif", 18).into_font(),
    ))?;
    let (left, right) = body.split_horizontally(600);
    let (x0, x1) = (points[0].0, points[points.len() - 1].0);
    let pad = (x1 - x0).max(1e-9) * 0.05;
    let xr = (x0 - pad)..(x1 + pad);
    let mut chart = ChartBuilder::on(&left)
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .caption("SCGR (mean over seeds)", ("sans-serif", 18))
        .build_cartesian_2d(xr.clone(), 0.0..1.05)?;
    chart
        .configure_mesh()
        .x_desc(key)
        .x_label_formatter(&|x| format!("{}", (x * 1000.0).round() / 1000.0))
        .y_desc("SCGR")
        .light_line_style(RGBColor(240, 240, 240))
        .label_style(("sans-serif", 14))
        .draw()?;
    for (j, s) in scenarios.iter().enumerate() {
        let c = plot::series_colour(j, scenarios.len());
        let line: Vec<(f64, f64)> = points.iter().map(|(v, _, row)| (*v, row[j].scgr.mean)).collect();
        chart
            .draw_series(LineSeries::new(line.clone(), c.stroke_width(3)))?
            .label(s.name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(3)));
        chart.draw_series(line.iter().map(|p| Circle::new(*p, 4, c.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()?;
    let stats: Vec<(f64, TimeStats)> = points
        .iter()
        .map(|(v, _, row)| {
            let all: Vec<f64> = row
                .iter()
                .flat_map(|r| r.trials.iter().flat_map(|t| t.time_per_action_ms.iter().copied()))
                .collect();
            (*v, TimeStats::of(&all))
        })
        .collect();
    let top = stats
        .iter()
        .map(|s| s.1.p95)
        .filter(|x| x.is_finite())
        .fold(10.0, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(&right)
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .caption("time per control action, all scenarios", ("sans-serif", 18))
        .build_cartesian_2d(xr, 0.0..top)?;
    chart
        .configure_mesh()
        .x_desc(key)
        .x_label_formatter(&|x| format!("{}", (x * 1000.0).round() / 1000.0))
        .y_desc("ms per action")
        .light_line_style(RGBColor(240, 240, 240))
        .label_style(("sans-serif", 14))
        .draw()?;
    let c = RGBColor(220, 90, 40);
    let median: Vec<(f64, f64)> = stats.iter().map(|(v, t)| (*v, t.median)).collect();
    chart
        .draw_series(LineSeries::new(median.clone(), c.stroke_width(3)))?
        .label("median")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(3)));
    chart.draw_series(median.iter().map(|p| Circle::new(*p, 4, c.filled())))?;
    chart
        .draw_series(DashedLineSeries::new(
            stats.iter().map(|(v, t)| (*v, t.p95)),
            6,
            4,
            c.stroke_width(1),
        ))?
        .label("p95")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(1)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()?;
    root.present()
        .with_context(|| format!("while writing {}", path.display()))?;
    Ok(())
}

/// Fig. 1: one trial of `planner` with the candidates of one step.
fn fig1(path: &Path, s: &Scenario, planner_name: &str, config: &registry::PlannerConfig, step: usize) -> Result<()> {
    let mut planner = registry::build(planner_name, config)?;
    let options = TrialOptions {
        record_plans: true,
        ..TrialOptions::default()
    };
    let r = run_trial(s, planner.as_mut(), 0, 0, &options)?;
    let idx = step.min(r.log.plans.len().saturating_sub(1));
    let title = format!(
        "{} · {} · seed 0 trial 0 — {} — candidates of step {idx} in orange",
        s.name,
        planner_name,
        if r.summary.goal_reached {
            "goal reached"
        } else {
            "goal not reached"
        }
    );
    let extras = match r.log.plans.get(idx) {
        Some((c, sel)) => plot::Extras {
            candidates: Some((idx, c.as_slice(), sel)),
        },
        None => plot::Extras::default(),
    };
    plot::plot_trial(s, &r.log, &title, &extras, path)
}
