//! Trajectory plots (the paper's Fig. 1 style): obstacles (moving ones with
//! their paths), the drone's path coloured by time, start, goal, collisions
//! and violations. In 3D, two projections side by side.

use anyhow::{Context, Result};
use petrel_core::eval::{Event, TrialLog};
use petrel_core::scenario::Scenario;
use petrel_core::trajectory::Trajectory;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: Once = Once::new();

/// Registers the bundled DejaVu Sans (plotters' ab_glyph backend has no system fonts).
pub fn register_font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../assets/DejaVuSans.ttf");
        // The font is bundled and known to parse.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, bytes);
    });
}

/// The colour of series `i` of `n` on a chart: spread over the dark
/// four fifths of the viridis ramp (its yellow end is hard to see on white).
pub fn series_colour(i: usize, n: usize) -> RGBColor {
    viridis(if n > 1 { i as f64 / (n - 1) as f64 * 0.8 } else { 0.0 })
}

/// A perceptually ordered colour ramp (viridis, 5 stops).
pub fn viridis(t: f64) -> RGBColor {
    const STOPS: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let t = t.clamp(0.0, 1.0) * 4.0;
    let i = (t.floor() as usize).min(3);
    let f = t - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let l = |x: f64, y: f64| (x + (y - x) * f).round() as u8;
    RGBColor(l(a.0, b.0), l(a.1, b.1), l(a.2, b.2))
}

fn circle_points(cx: f64, cy: f64, r: f64) -> Vec<(f64, f64)> {
    (0..=48)
        .map(|i| {
            let th = std::f64::consts::TAU * i as f64 / 48.0;
            (cx + r * th.cos(), cy + r * th.sin())
        })
        .collect()
}

/// What to draw besides the trial itself.
#[derive(Default)]
pub struct Extras<'a> {
    /// Candidates drawn faintly and the selected plan, at the step they were made.
    pub candidates: Option<(usize, &'a [Trajectory], &'a Trajectory)>,
}

/// Draws a trial to a PNG.
/// The title of a trial's plot: scenario, planner, seed and trial, outcome.
pub fn trial_title(scenario: &str, planner: &str, s: &petrel_core::eval::TrialSummary) -> String {
    format!(
        "{scenario} · {planner} · seed {} trial {} — {}{}, {} steps, min clearance {:.3} m",
        s.seed,
        s.trial,
        if s.goal_reached {
            "goal reached"
        } else {
            "goal NOT reached"
        },
        match s.failure {
            Some(petrel_core::eval::Failure::None) => String::new(),
            Some(f) if s.collision || s.safety_violation => format!(", {}", f.name().to_uppercase()),
            Some(f) => format!(", {}", f.name()),
            None if s.collision => ", COLLISION".into(),
            None if s.safety_violation => ", safety violation".into(),
            None => String::new(),
        },
        s.steps,
        s.min_clearance
    )
}

pub fn plot_trial(scenario: &Scenario, log: &TrialLog, title: &str, extras: &Extras, out: &Path) -> Result<()> {
    let (planes, size) = planes_of(scenario, (900, 960), (1600, 860));
    let (root, header, body) = figure(out, size, 78, title)?;
    let steps = log.positions.len().saturating_sub(1);
    let legend = [
        format!(
            "path colour: time 0 → {:.1} s   ●start  ✚goal (ring: tolerance)  ✖collision  •margin violation",
            steps as f64 * scenario.dt
        ),
        "obstacles grey; moving ones: dotted path, past positions tinted by time, last one blue; rings: contact + margin"
            .to_string(),
    ];
    for (i, line) in legend.into_iter().enumerate() {
        header.draw(&Text::new(
            line,
            (20, 38 + 18 * i as i32),
            ("sans-serif", 14).into_font().color(&RGBColor(80, 80, 80)),
        ))?;
    }
    let panels = body.split_evenly((1, planes.len()));
    for (panel, &(ax, ay)) in panels.iter().zip(&planes) {
        draw_panel(panel, scenario, log, extras, ax, ay)?;
    }
    root.present()
        .with_context(|| format!("while writing {}", out.display()))?;
    Ok(())
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend, Shift>,
    scenario: &Scenario,
    log: &TrialLog,
    extras: &Extras,
    ax: usize,
    ay: usize,
) -> Result<()> {
    let mut chart = plane_chart(area, scenario, ax, ay)?;

    let steps = log.positions.len().saturating_sub(1).max(1);
    let grey = RGBColor(120, 120, 120);
    let blue = RGBColor(40, 110, 200);
    for (j, &r) in log.radii.iter().enumerate() {
        let moving = log
            .obstacles
            .iter()
            .any(|o| (o[j][ax] - log.obstacles[0][j][ax]).abs() + (o[j][ay] - log.obstacles[0][j][ay]).abs() > 1e-6);
        let contact = r + scenario.robot.radius;
        if moving {
            let path: Vec<(f64, f64)> = log.obstacles.iter().map(|o| (o[j][ax], o[j][ay])).collect();
            chart.draw_series(
                path.iter()
                    .step_by(3)
                    .map(|p| Circle::new(*p, 1, blue.mix(0.5).filled())),
            )?;
            let every = (log.obstacles.len() / 6).max(1);
            for (i, o) in log.obstacles.iter().enumerate().step_by(every) {
                let t = i as f64 / steps as f64;
                chart.draw_series(std::iter::once(Polygon::new(
                    circle_points(o[j][ax], o[j][ay], r),
                    viridis(t).mix(0.18).filled(),
                )))?;
            }
            let last = log.obstacles.last().expect("at least the initial step");
            chart.draw_series(std::iter::once(Polygon::new(
                circle_points(last[j][ax], last[j][ay], r),
                blue.mix(0.55).filled(),
            )))?;
            chart.draw_series(std::iter::once(PathElement::new(
                circle_points(last[j][ax], last[j][ay], contact + scenario.safety.margin),
                blue.mix(0.5).stroke_width(1),
            )))?;
        } else {
            let c = &log.obstacles[0][j];
            chart.draw_series(std::iter::once(Polygon::new(
                circle_points(c[ax], c[ay], r),
                grey.mix(0.7).filled(),
            )))?;
            chart.draw_series(std::iter::once(PathElement::new(
                circle_points(c[ax], c[ay], contact + scenario.safety.margin),
                grey.mix(0.6).stroke_width(1),
            )))?;
        }
    }

    if let Some((step, candidates, selected)) = extras.candidates {
        for c in candidates {
            let pts: Vec<(f64, f64)> = (0..=c.horizon)
                .map(|k| (c.position(k)[ax], c.position(k)[ay]))
                .collect();
            chart.draw_series(std::iter::once(PathElement::new(
                pts,
                RGBColor(230, 80, 40).mix(0.25).stroke_width(1),
            )))?;
        }
        let pts: Vec<(f64, f64)> = (0..=selected.horizon)
            .map(|k| (selected.position(k)[ax], selected.position(k)[ay]))
            .collect();
        chart.draw_series(std::iter::once(PathElement::new(
            pts,
            RGBColor(230, 80, 40).stroke_width(3),
        )))?;
        let p = &log.positions[step.min(log.positions.len() - 1)];
        chart.draw_series(std::iter::once(Circle::new(
            (p[ax], p[ay]),
            5,
            RGBColor(230, 80, 40).filled(),
        )))?;
    }

    // The drone's path, coloured by time.
    for (i, pair) in log.positions.windows(2).enumerate() {
        let c = viridis(i as f64 / steps as f64);
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(pair[0][ax], pair[0][ay]), (pair[1][ax], pair[1][ay])],
            c.stroke_width(3),
        )))?;
    }
    let tol = scenario.task.goal_tolerance;
    chart.draw_series(std::iter::once(PathElement::new(
        circle_points(log.goal[ax], log.goal[ay], tol),
        RED.stroke_width(1),
    )))?;
    // The goal as a plus (a cross marks a collision).
    chart.draw_series(std::iter::once(
        EmptyElement::at((log.goal[ax], log.goal[ay]))
            + PathElement::new(vec![(-9, 0), (9, 0)], RED.stroke_width(3))
            + PathElement::new(vec![(0, -9), (0, 9)], RED.stroke_width(3)),
    ))?;
    chart.draw_series(std::iter::once(Circle::new(
        (log.start[ax], log.start[ay]),
        7,
        RGBColor(20, 160, 60).filled(),
    )))?;
    for e in &log.events {
        match e {
            Event::Collision { step, .. } => {
                let p = &log.positions[*step];
                chart.draw_series(std::iter::once(Cross::new((p[ax], p[ay]), 12, RED.stroke_width(4))))?;
            }
            Event::MarginViolation { step, .. }
            | Event::OutOfBounds { step, .. }
            | Event::ControlBound { step, .. } => {
                let p = &log.positions[(*step).min(log.positions.len() - 1)];
                chart.draw_series(std::iter::once(Circle::new(
                    (p[ax], p[ay]),
                    4,
                    RGBColor(255, 140, 0).filled(),
                )))?;
            }
            Event::UnsafePlan { .. } => {}
        }
    }
    Ok(())
}

/// Distinct colours for a fleet's drones.
fn fleet_colour(i: usize) -> RGBColor {
    const C: [(u8, u8, u8); 8] = [
        (31, 119, 180),
        (214, 39, 40),
        (44, 160, 44),
        (148, 103, 189),
        (255, 127, 14),
        (23, 190, 207),
        (140, 86, 75),
        (227, 119, 194),
    ];
    let (r, g, b) = C[i % C.len()];
    RGBColor(r, g, b)
}

/// Draws a fleet's flight to a PNG: the scenario's obstacles (their last
/// positions and, for moving ones, their paths), every drone's path in its
/// own colour from its start (dot) to its goal (plus), thin where it flew on
/// after its trial ended, and each collision or margin violation.
pub fn plot_fleet(scenario: &Scenario, logs: &[(String, &TrialLog)], title: &str, out: &Path) -> Result<()> {
    let (planes, size) = planes_of(scenario, (900, 980), (1600, 880));
    let (root, header, body) = figure(out, size, 96, title)?;
    let grey = RGBColor(80, 80, 80);
    header.draw(&Text::new(
        "each drone its colour: ●start ✚goal, path thick until its trial ended (goal or step limit), thin after (holding); ✖collision •margin violation",
        (20, 40),
        ("sans-serif", 13).into_font().color(&grey),
    ))?;
    header.draw(&Text::new(
        "obstacles grey (moving ones: dotted path, last position blue), rings: contact + margin",
        (20, 58),
        ("sans-serif", 13).into_font().color(&grey),
    ))?;
    let mut x = 20;
    for (i, (name, _)) in logs.iter().enumerate() {
        header.draw(&Text::new(
            name.clone(),
            (x, 76),
            ("sans-serif", 15).into_font().color(&fleet_colour(i)),
        ))?;
        x += 14 + 9 * name.len() as i32;
    }
    let n = logs.len();
    let world = logs[0].1.radii.len() - (n - 1);
    let panels = body.split_evenly((1, planes.len()));
    for (area, &(ax, ay)) in panels.iter().zip(&planes) {
        let mut chart = plane_chart(area, scenario, ax, ay)?;
        // The world's obstacles, from the longest log (it saw them longest).
        let log = logs
            .iter()
            .map(|(_, l)| *l)
            .max_by_key(|l| l.obstacles.len())
            .expect("a drone");
        let blue = RGBColor(40, 110, 200);
        for j in 0..world {
            let r = log.radii[j];
            let first = &log.obstacles[0][j];
            let last = &log.obstacles.last().expect("the initial step")[j];
            let moving = log
                .obstacles
                .iter()
                .any(|o| (o[j][ax] - first[ax]).abs() + (o[j][ay] - first[ay]).abs() > 1e-6);
            let colour = if moving { blue } else { RGBColor(120, 120, 120) };
            if moving {
                chart.draw_series(
                    log.obstacles
                        .iter()
                        .step_by(3)
                        .map(|o| Circle::new((o[j][ax], o[j][ay]), 1, blue.mix(0.5).filled())),
                )?;
            }
            chart.draw_series(std::iter::once(Polygon::new(
                circle_points(last[ax], last[ay], r),
                colour.mix(0.5).filled(),
            )))?;
            chart.draw_series(std::iter::once(PathElement::new(
                circle_points(last[ax], last[ay], r + scenario.robot.radius + scenario.safety.margin),
                colour.mix(0.5).stroke_width(1),
            )))?;
        }
        for (i, (_, l)) in logs.iter().enumerate() {
            let c = fleet_colour(i);
            let pts: Vec<(f64, f64)> = l.positions.iter().map(|p| (p[ax], p[ay])).collect();
            chart.draw_series(std::iter::once(PathElement::new(pts, c.stroke_width(3))))?;
            // After its trial ended the drone still flew (the others' obstacle):
            // those positions are the other logs' obstacle `world + k`.
            let after: Vec<(f64, f64)> = logs
                .iter()
                .enumerate()
                .filter(|(k, _)| *k != i)
                .map(|(k, (_, o))| (k, o))
                .max_by_key(|(_, o)| o.obstacles.len())
                .map(|(k, o)| {
                    let slot = world + if i < k { i } else { i - 1 };
                    o.obstacles[l.obstacles.len().min(o.obstacles.len()) - 1..]
                        .iter()
                        .map(|s| (s[slot][ax], s[slot][ay]))
                        .collect()
                })
                .unwrap_or_default();
            chart.draw_series(std::iter::once(PathElement::new(after, c.mix(0.6).stroke_width(1))))?;
            chart.draw_series(std::iter::once(Circle::new((l.start[ax], l.start[ay]), 6, c.filled())))?;
            chart.draw_series(std::iter::once(
                EmptyElement::at((l.goal[ax], l.goal[ay]))
                    + PathElement::new(vec![(-8, 0), (8, 0)], c.stroke_width(3))
                    + PathElement::new(vec![(0, -8), (0, 8)], c.stroke_width(3)),
            ))?;
            for e in &l.events {
                match e {
                    Event::Collision { step, .. } => {
                        let p = &l.positions[*step];
                        chart.draw_series(std::iter::once(Cross::new((p[ax], p[ay]), 12, RED.stroke_width(4))))?;
                    }
                    Event::MarginViolation { step, .. } => {
                        let p = &l.positions[(*step).min(l.positions.len() - 1)];
                        chart.draw_series(std::iter::once(Circle::new(
                            (p[ax], p[ay]),
                            4,
                            RGBColor(255, 140, 0).filled(),
                        )))?;
                    }
                    _ => {}
                }
            }
        }
    }
    root.present()
        .with_context(|| format!("while writing {}", out.display()))?;
    Ok(())
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// A white figure of `size` at `out` (its folder made) with the title on
/// top, shrunk to fit: the root (to present), the header (`header` pixels,
/// the title's line included) and the body.
fn figure<'a>(out: &'a Path, size: (u32, u32), header: u32, title: &str) -> Result<(Area<'a>, Area<'a>, Area<'a>)> {
    register_font();
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("while creating {}", dir.display()))?;
    }
    let root = BitMapBackend::new(out, size).into_drawing_area();
    root.fill(&WHITE)?;
    let (head, body) = root.split_vertically(header);
    // The title shrinks to fit the width (about 0.55 em per character).
    let font = (22.0f64).min((size.0 as f64 - 40.0) / (0.55 * title.chars().count().max(1) as f64));
    head.draw(&Text::new(
        title.to_string(),
        (20, 10),
        ("sans-serif", font).into_font(),
    ))?;
    Ok((root, head, body))
}

/// The planes a scenario is drawn in (x–y, and x–z in 3D) and the figure's size.
fn planes_of(scenario: &Scenario, size_2d: (u32, u32), size_3d: (u32, u32)) -> (Vec<(usize, usize)>, (u32, u32)) {
    if scenario.dim == 3 {
        (vec![(0, 1), (0, 2)], size_3d)
    } else {
        (vec![(0, 1)], size_2d)
    }
}

type PlaneChart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The workspace's `ax`–`ay` plane on `area`, with its grid and labels.
fn plane_chart<'a, 'b>(area: &'a Area<'b>, scenario: &Scenario, ax: usize, ay: usize) -> Result<PlaneChart<'a, 'b>> {
    let names = ["x", "y", "z"];
    let (x0, x1) = (scenario.safety.bounds_min[ax], scenario.safety.bounds_max[ax]);
    let (y0, y1) = (scenario.safety.bounds_min[ay], scenario.safety.bounds_max[ay]);
    let mut chart = ChartBuilder::on(area)
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(45)
        .caption(format!("{}–{} plane", names[ax], names[ay]), ("sans-serif", 18))
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(format!("{} (m)", names[ax]))
        .y_desc(format!("{} (m)", names[ay]))
        .light_line_style(RGBColor(240, 240, 240))
        .max_light_lines(2)
        .label_style(("sans-serif", 14))
        .draw()?;
    Ok(chart)
}
