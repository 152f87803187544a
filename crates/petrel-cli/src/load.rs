//! `petrel load`: fleets of growing size through the services, on one bus
//! sharing the projection replicas — plans per second, the time from a
//! state to the command answering it (p99) and the missed control periods
//! against the number of drones, one line per replica count (load.json,
//! load.png, and each fleet's fleet.json and fleet.png).

use crate::plot;
use crate::run::{check_fleet, fly_fleet_measured, FleetReport};
use anyhow::{Context, Result};
use clap::Args;
use petrel_core::registry::planner_names;
use petrel_core::scenario::Scenario;
use petrel_mission::{FleetMission, MissionConfig};
use petrel_sim::Pace;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct LoadArgs {
    /// Scenario file (TOML).
    #[arg(long, short)]
    scenario: PathBuf,
    /// Planner name.
    #[arg(long, short, default_value = "petrel", value_parser = clap::builder::PossibleValuesParser::new(planner_names()))]
    planner: String,
    /// Planner settings (TOML, one table per planner).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Fleet sizes, comma-separated.
    #[arg(long, default_value = "1,2,4,8", value_delimiter = ',')]
    drones: Vec<usize>,
    /// Projection replica counts, comma-separated (0: each sampler projects locally).
    #[arg(long, default_value = "1,2,3", value_delimiter = ',')]
    projectors: Vec<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 0)]
    trial: u64,
    /// Between neighbouring lanes (m), as `petrel run --drone-spacing`.
    #[arg(long, default_value_t = 1.0)]
    drone_spacing: f64,
    /// realtime (the default here): the fleet steps every dt of wall time,
    /// so a plan that comes late is a missed control period, as on a
    /// vehicle; lockstep waits for every drone's command.
    #[arg(long, value_enum, default_value_t = Pace::Realtime)]
    pace: Pace,
    /// Write load.json, load.png and one folder per fleet here.
    #[arg(long, default_value = "out/load")]
    out: PathBuf,
}

pub fn load(a: LoadArgs) -> Result<()> {
    let scenario = Scenario::load(&a.scenario)?;
    let planner_config = crate::load_config(a.config.as_deref())?;
    petrel_core::registry::build(&a.planner, &planner_config)?;
    if a.drones.is_empty() || a.projectors.is_empty() {
        return Err(crate::InputError("--drones and --projectors need at least one value each".into()).into());
    }
    for &n in &a.drones {
        check_fleet(&scenario, a.seed, a.trial, n, a.drone_spacing)?;
    }
    petrel_service::init_tracing();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("while starting the async runtime")?;
    let total = (a.drones.len() * a.projectors.len()) as u64;
    let bar = crate::progress_bar(total, "fleets".into(), false);
    let mut reports: Vec<FleetReport> = Vec::new();
    for &r in &a.projectors {
        for &n in &a.drones {
            bar.set_message(format!("{n} drones, {}", crate::run::replicas(r)));
            let mut m = MissionConfig::new(scenario.clone(), &a.planner, a.seed, a.trial);
            m.planner_config = planner_config.clone();
            m.projectors = r;
            m.pace = a.pace;
            let f = FleetMission {
                mission: m,
                drones: n,
                spacing: a.drone_spacing,
            };
            let run = bar.suspend(|| fly_fleet_measured(&f, &rt))?;
            bar.suspend(|| {
                println!("{n} drones, {}:", crate::run::replicas(r));
                run.print();
            });
            run.write(&scenario, &a.out.join(format!("x{n}-r{r}")))?;
            reports.push(run.report);
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    std::fs::create_dir_all(&a.out).with_context(|| format!("while creating {}", a.out.display()))?;
    let path = a.out.join("load.json");
    std::fs::write(&path, serde_json::to_string_pretty(&reports)?)
        .with_context(|| format!("while writing {}", path.display()))?;
    println!(
        "| drones | replicas | plans/s | median ms | p99 ms | missed periods | goals | collisions | min separation m |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for r in &reports {
        println!(
            "| {} | {} | {:.1} | {:.1} | {:.1} | {} of {} ({:.1} %) | {}/{} | {} | {} |",
            r.drones,
            r.projectors,
            r.plans_per_s,
            r.time_per_action_ms.median,
            r.time_per_action_ms.p99,
            r.missed_periods,
            r.periods,
            100.0 * r.missed_periods as f64 / r.periods.max(1) as f64,
            r.goals_reached,
            r.drones,
            r.collisions,
            r.min_separation_m.map_or("—".into(), |m| format!("{m:.3}"))
        );
    }
    plot_load(&reports, &scenario, &a.out.join("load.png"))?;
    println!("report: {}", a.out.display());
    Ok(())
}

/// Three panels against the number of drones, one line per replica count.
fn plot_load(reports: &[FleetReport], scenario: &Scenario, out: &Path) -> Result<()> {
    plot::register_font();
    let root = BitMapBackend::new(out, (1500, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let first = &reports[0];
    let (header, body) = root.split_vertically(50);
    header.draw(&Text::new(
        format!(
            "{} · {} · seed {} trial {} · {} pace, control period {:.0} ms · a fleet on one bus sharing the projection replicas",
            first.scenario,
            first.planner,
            first.seed,
            first.trial,
            first.pace,
            scenario.dt * 1e3
        ),
        (20, 14),
        ("sans-serif", 20).into_font(),
    ))?;
    let mut replicas: Vec<usize> = reports.iter().map(|r| r.projectors).collect();
    replicas.sort_unstable();
    replicas.dedup();
    let max_n = reports.iter().map(|r| r.drones).max().unwrap_or(1) as f64;
    type Metric = fn(&FleetReport) -> f64;
    let panels: [(&str, Metric); 3] = [
        ("plans per second (all samplers)", |r| r.plans_per_s),
        ("state → command p99 (ms)", |r| r.time_per_action_ms.p99),
        ("missed control periods (%)", |r| {
            100.0 * r.missed_periods as f64 / r.periods.max(1) as f64
        }),
    ];
    let areas = body.split_evenly((1, 3));
    for (k, (area, (name, metric))) in areas.iter().zip(panels).enumerate() {
        let top = reports.iter().map(metric).fold(0.0f64, f64::max).max(1.0) * 1.15;
        let top = if k == 1 { top.max(scenario.dt * 1e3 * 1.2) } else { top };
        let mut chart = ChartBuilder::on(area)
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .caption(name, ("sans-serif", 18))
            .build_cartesian_2d(0.5..max_n + 0.5, 0.0..top)?;
        chart
            .configure_mesh()
            .x_desc("drones")
            .x_labels(max_n as usize + 1)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .light_line_style(RGBColor(240, 240, 240))
            .label_style(("sans-serif", 14))
            .draw()?;
        if k == 1 {
            let p = scenario.dt * 1e3;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(0.5, p), (max_n + 0.5, p)],
                    RGBColor(150, 150, 150).stroke_width(2),
                )))?
                .label("control period")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], RGBColor(150, 150, 150).stroke_width(2)));
        }
        for (i, &r) in replicas.iter().enumerate() {
            let c = plot::series_colour(i, replicas.len());
            let mut pts: Vec<(f64, f64)> = reports
                .iter()
                .filter(|x| x.projectors == r)
                .map(|x| (x.drones as f64, metric(x)))
                .collect();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            let label = crate::run::replicas(r);
            chart
                .draw_series(LineSeries::new(pts.clone(), c.stroke_width(3)))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(3)));
            chart.draw_series(pts.iter().map(|p| Circle::new(*p, 4, c.filled())))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(200, 200, 200))
            .label_font(("sans-serif", 14))
            .draw()?;
    }
    root.present()
        .with_context(|| format!("while writing {}", out.display()))?;
    Ok(())
}
