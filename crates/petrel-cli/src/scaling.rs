//! `petrel scaling`: time per control action against the number of
//! candidates B, the horizon H and the number of static obstacles, for
//! diffusion planners side by side (issue 15 item 6). Every point is one
//! `petrel bench` of its own process (so that each point's peak memory is
//! its own), the planners alternated point by point; `scaling.json` holds
//! every bench's output and `scaling.png` draws the medians.

use crate::plot;
use anyhow::{bail, Context, Result};
use clap::Args;
use petrel_core::registry::planner_names;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct ScalingArgs {
    /// Planners, comma-separated (diffusion planners: they take
    /// `candidates`, `horizon` and `model_dir`).
    #[arg(long, default_value = "dsafempc,dpcc-r", value_delimiter = ',')]
    planners: Vec<String>,
    /// Control actions timed per point.
    #[arg(long, default_value_t = 100)]
    actions: usize,
    /// The 2D scenario of the B and H sweeps.
    #[arg(long, default_value = "scenarios/static.toml")]
    scenario: PathBuf,
    /// Candidates B swept (H = 32).
    #[arg(long, default_value = "1,4,8,16,32", value_delimiter = ',')]
    candidates: Vec<usize>,
    /// Models for other horizons than the shipped H = 32, as `H=DIR`
    /// (comma-separated; DIR holds a `petrel-2d.json` trained with
    /// `horizon = H`): the H sweep is 32 and these.
    #[arg(long, value_delimiter = ',')]
    horizon_models: Vec<String>,
    /// The structure whose obstacles the obstacle sweep takes, nearest to
    /// the straight line from start to goal first.
    #[arg(long, default_value = "scenarios/own/deck-3d.toml")]
    structure: PathBuf,
    /// Obstacle counts swept (each at most the structure's).
    #[arg(long, default_value = "5,20,50,100", value_delimiter = ',')]
    obstacles: Vec<usize>,
    /// Planner settings every point starts from (TOML, a table per planner).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output directory: scaling.json, scaling.png, and the generated
    /// scenarios and settings of every point.
    #[arg(long, short, default_value = "out/scaling")]
    out: PathBuf,
    /// Only redraw scaling.png from the output directory's scaling.json.
    #[arg(long)]
    replot: bool,
}

/// One measured point.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Point {
    pub sweep: String,
    pub value: usize,
    pub planner: String,
    pub median_ms: f64,
    pub p95_ms: f64,
    pub peak_rss_mib: Option<f64>,
    /// The bench's whole output.
    pub bench: serde_json::Value,
}

pub fn run(a: ScalingArgs) -> Result<()> {
    if a.replot {
        let path = a.out.join("scaling.json");
        let text = std::fs::read_to_string(&path).with_context(|| format!("while reading {}", path.display()))?;
        let points: Vec<Point> =
            serde_json::from_str(&text).with_context(|| format!("while parsing {}", path.display()))?;
        let mut planners: Vec<String> = Vec::new();
        for p in &points {
            if !planners.contains(&p.planner) {
                planners.push(p.planner.clone());
            }
        }
        let actions = points.first().and_then(|p| p.bench["actions"].as_u64()).unwrap_or(0) as usize;
        plot_scaling(&points, &planners, actions, &a.out.join("scaling.png"))?;
        println!("redrawn: {}", a.out.join("scaling.png").display());
        return Ok(());
    }
    for p in &a.planners {
        if !planner_names().contains(&p.as_str()) {
            return Err(crate::InputError(format!("unknown planner {p:?}")).into());
        }
    }
    let base: toml::Table = match &a.config {
        Some(p) => {
            toml::from_str(&std::fs::read_to_string(p).with_context(|| format!("while reading {}", p.display()))?)
                .with_context(|| format!("while parsing {}", p.display()))?
        }
        None => toml::Table::new(),
    };
    let mut horizons: Vec<(usize, Option<PathBuf>)> = vec![(32, None)];
    for hm in &a.horizon_models {
        let (h, dir) = hm
            .split_once('=')
            .ok_or_else(|| crate::InputError(format!("--horizon-models wants H=DIR, got {hm:?}")))?;
        let h: usize = h
            .parse()
            .map_err(|_| crate::InputError(format!("--horizon-models: {h:?} is not a horizon")))?;
        let dir = PathBuf::from(dir);
        if !dir.join("petrel-2d.json").is_file() {
            return Err(crate::InputError(format!("--horizon-models: no petrel-2d.json in {}", dir.display())).into());
        }
        horizons.push((h, Some(std::fs::canonicalize(&dir)?)));
    }
    horizons.sort_by_key(|h| h.0);
    std::fs::create_dir_all(a.out.join("points"))?;
    let structures = structure_scenarios(&a.structure, &a.obstacles, &a.out.join("points"))?;

    // Every point: (sweep, value, scenario, settings for the planner).
    let mut plan: Vec<(String, usize, PathBuf, toml::Table)> = Vec::new();
    for &b in &a.candidates {
        let mut t = toml::Table::new();
        t.insert("candidates".into(), toml::Value::Integer(b as i64));
        plan.push(("candidates B".into(), b, a.scenario.clone(), t));
    }
    for (h, dir) in &horizons {
        let mut t = toml::Table::new();
        t.insert("horizon".into(), toml::Value::Integer(*h as i64));
        if let Some(d) = dir {
            t.insert("model_dir".into(), toml::Value::String(d.display().to_string()));
        }
        plan.push(("horizon H".into(), *h, a.scenario.clone(), t));
    }
    for (n, path) in &structures {
        plan.push(("static obstacles (3D)".into(), *n, path.clone(), toml::Table::new()));
    }

    let exe = std::env::current_exe().context("while finding the petrel binary")?;
    let bar = indicatif::ProgressBar::new((plan.len() * a.planners.len()) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("scaling [{elapsed_precise}] {wide_bar} {pos}/{len} {msg}")
            .expect("static"),
    );
    let mut points = Vec::new();
    for (i, (sweep, value, scenario, overrides)) in plan.iter().enumerate() {
        for planner in &a.planners {
            bar.set_message(format!("{planner} {sweep} = {value}"));
            let mut config = base.clone();
            let table = config
                .entry(planner.clone())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            let toml::Value::Table(table) = table else {
                bail!("the settings' [{planner}] is not a table");
            };
            for (k, v) in overrides {
                table.insert(k.clone(), v.clone());
            }
            let cfg_path = a.out.join("points").join(format!("{i:02}-{planner}.toml"));
            std::fs::write(&cfg_path, toml::to_string(&config)?)?;
            let out = std::process::Command::new(&exe)
                .args(["bench", "--planner", planner, "--actions", &a.actions.to_string()])
                .arg("--scenario")
                .arg(scenario)
                .arg("--config")
                .arg(&cfg_path)
                .stderr(std::process::Stdio::inherit())
                .output()
                .with_context(|| format!("while running petrel bench for {planner} {sweep} = {value}"))?;
            if !out.status.success() {
                bail!("petrel bench for {planner} {sweep} = {value} failed ({})", out.status);
            }
            let bench: serde_json::Value = serde_json::from_slice(&out.stdout)?;
            let t = &bench["time_per_action_ms"];
            points.push(Point {
                sweep: sweep.clone(),
                value: *value,
                planner: planner.clone(),
                median_ms: t["median"].as_f64().unwrap_or(f64::NAN),
                p95_ms: t["p95"].as_f64().unwrap_or(f64::NAN),
                peak_rss_mib: bench["peak_rss_mib"].as_f64(),
                bench,
            });
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    println!(
        "{:<24} {:>6} {:<10} {:>10} {:>10} {:>10}",
        "sweep", "value", "planner", "median ms", "p95 ms", "peak MiB"
    );
    for p in &points {
        println!(
            "{:<24} {:>6} {:<10} {:>10.2} {:>10.2} {:>10}",
            p.sweep,
            p.value,
            p.planner,
            p.median_ms,
            p.p95_ms,
            p.peak_rss_mib.map_or("—".into(), |m| format!("{m:.0}"))
        );
    }
    std::fs::write(a.out.join("scaling.json"), serde_json::to_string_pretty(&points)?)?;
    plot_scaling(&points, &a.planners, a.actions, &a.out.join("scaling.png"))?;
    println!("report: {}", a.out.display());
    Ok(())
}

/// The structure's scenario with only its `n` obstacles nearest to the
/// straight line from start to goal, for each `n`, written into `dir`.
fn structure_scenarios(structure: &Path, counts: &[usize], dir: &Path) -> Result<Vec<(usize, PathBuf)>> {
    // Validated as any scenario first: a clear error for a bad file.
    petrel_core::scenario::Scenario::load(structure)?;
    let text = std::fs::read_to_string(structure)?;
    let doc: toml::Table = toml::from_str(&text)?;
    let vec_of = |v: Option<&toml::Value>| -> Vec<f64> {
        v.and_then(|v| v.as_array())
            .map(|a| {
                a.iter()
                    .filter_map(|x| x.as_float().or(x.as_integer().map(|i| i as f64)))
                    .collect()
            })
            .unwrap_or_default()
    };
    let task = doc
        .get("task")
        .and_then(|t| t.as_table())
        .context("the structure has no [task]")?;
    let (start, goal) = (vec_of(task.get("start")), vec_of(task.get("goal")));
    let obstacles = doc
        .get("obstacle")
        .and_then(|o| o.as_array())
        .context("the structure has no [[obstacle]]")?;
    let mut ranked: Vec<(f64, toml::Value)> = obstacles
        .iter()
        .map(|o| {
            let c = vec_of(o.get("center"));
            (distance_to_segment(&c, &start, &goal), o.clone())
        })
        .collect();
    ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
    let name = doc
        .get("name")
        .and_then(|n| n.as_str())
        .unwrap_or("structure")
        .to_string();
    let mut out = Vec::new();
    for &n in counts {
        if n == 0 || n > ranked.len() {
            return Err(crate::InputError(format!(
                "--obstacles {n}: the structure {} has {} obstacles",
                structure.display(),
                ranked.len()
            ))
            .into());
        }
        let mut d = doc.clone();
        d.insert(
            "obstacle".into(),
            toml::Value::Array(ranked[..n].iter().map(|(_, o)| o.clone()).collect()),
        );
        d.insert("name".into(), toml::Value::String(format!("{name}-{n}")));
        d.insert(
            "description".into(),
            toml::Value::String(format!(
                "{}'s {n} obstacles nearest to the straight line from start to goal (petrel scaling)",
                structure.display()
            )),
        );
        let path = dir.join(format!("{name}-{n}.toml"));
        std::fs::write(&path, toml::to_string(&d)?)?;
        petrel_core::scenario::Scenario::load(&path)
            .with_context(|| format!("the scenario of {n} obstacles, {}", path.display()))?;
        out.push((n, path));
    }
    Ok(out)
}

fn distance_to_segment(p: &[f64], a: &[f64], b: &[f64]) -> f64 {
    let ab: Vec<f64> = a.iter().zip(b).map(|(x, y)| y - x).collect();
    let ap: Vec<f64> = a.iter().zip(p).map(|(x, y)| y - x).collect();
    let len2: f64 = ab.iter().map(|x| x * x).sum();
    let t = if len2 > 0.0 {
        (ap.iter().zip(&ab).map(|(x, y)| x * y).sum::<f64>() / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ap.iter().zip(&ab).map(|(x, y)| (x - t * y).powi(2)).sum::<f64>().sqrt()
}

/// One panel per sweep: median time per action (p95 dashed) against the
/// swept value, one colour per planner, the control period for scale.
fn plot_scaling(points: &[Point], planners: &[String], actions: usize, out: &Path) -> Result<()> {
    plot::register_font();
    let mut sweeps: Vec<String> = Vec::new();
    for p in points {
        if !sweeps.contains(&p.sweep) {
            sweeps.push(p.sweep.clone());
        }
    }
    let root = BitMapBackend::new(out, (520 * sweeps.len().max(1) as u32, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let (header, body) = root.split_vertically(50);
    header.draw(&Text::new(
        format!(
            "time per control action, median (solid) and p95 (dashed) of {actions} actions · petrel bench, one process per point · control period 100 ms"
        ),
        (20, 14),
        ("sans-serif", 20).into_font(),
    ))?;
    let areas = body.split_evenly((1, sweeps.len().max(1)));
    for (area, sweep) in areas.iter().zip(&sweeps) {
        let these: Vec<&Point> = points.iter().filter(|p| &p.sweep == sweep).collect();
        let xmax = these.iter().map(|p| p.value).max().unwrap_or(1) as f64;
        let top = these
            .iter()
            .map(|p| p.p95_ms)
            .filter(|x| x.is_finite())
            .fold(0.0f64, f64::max)
            .max(10.0)
            * 1.1;
        let mut chart = ChartBuilder::on(area)
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .caption(sweep, ("sans-serif", 18))
            .build_cartesian_2d(0.0..xmax * 1.05, 0.0..top)?;
        chart
            .configure_mesh()
            .x_desc(sweep.as_str())
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_desc("ms per action")
            .y_label_formatter(&|y| format!("{y:.0}"))
            .light_line_style(RGBColor(240, 240, 240))
            .label_style(("sans-serif", 14))
            .draw()?;
        for (i, planner) in planners.iter().enumerate() {
            let c = plot::series_colour(i, planners.len());
            let mut pts: Vec<&&Point> = these.iter().filter(|p| &p.planner == planner).collect();
            pts.sort_by_key(|p| p.value);
            let median: Vec<(f64, f64)> = pts.iter().map(|p| (p.value as f64, p.median_ms)).collect();
            let p95: Vec<(f64, f64)> = pts.iter().map(|p| (p.value as f64, p.p95_ms)).collect();
            chart
                .draw_series(LineSeries::new(median.clone(), c.stroke_width(3)))?
                .label(planner.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(3)));
            chart.draw_series(median.iter().map(|p| Circle::new(*p, 4, c.filled())))?;
            chart.draw_series(DashedLineSeries::new(p95, 6, 4, c.stroke_width(1)))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
    }
    root.present()?;
    Ok(())
}
