//! The diffusion model and planners: training is reproducible from its seed,
//! the weights round-trip, the loader refuses a mismatched file, and the
//! D-SafeMPC plan is feasible.

use petrel_core::collect::{collect, CollectSettings, Dataset};
use petrel_core::diffusion::planner::{load_model, run_job, DiffusionPlanner};
use petrel_core::diffusion::presets::{preset, DIFFUSION_PLANNERS};
use petrel_core::diffusion::settings::DiffusionSettings;
use petrel_core::diffusion::shard::{GuideCache, ReverseExecutor, ReverseJob, ShardOutcome};
use petrel_core::diffusion::train::{train, TrainSettings};
use petrel_core::diffusion::{DiffusionModel, ModelError};
use petrel_core::planner::{Observation, Planner, PlannerError};
use petrel_core::prediction::{ObstacleForecast, PredictedObstacle};
use petrel_core::problem::{MarginSettings, MissionSpec, PlanningProblem};
use petrel_core::projection::{true_violation, ProjectionSettings};
use petrel_core::registry::{self, PlannerConfig};
use std::path::PathBuf;
use std::sync::Arc;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("petrel-diffusion-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn tiny() -> TrainSettings {
    TrainSettings {
        steps: 30,
        batch: 32,
        width: 32,
        blocks: 1,
        embed: 8,
        horizon: 8,
        diffusion_steps: 5,
        ..TrainSettings::default()
    }
}

#[test]
fn training_is_reproducible_and_weights_round_trip() {
    let ds = collect(
        &CollectSettings {
            episodes: 30,
            ..CollectSettings::default()
        },
        3,
        |_| {},
    )
    .unwrap();
    let dir = tmp("train");
    let a = train(&ds, "hash", &tiny(), &dir.join("a"), |_| {}).unwrap();
    let b = train(&ds, "hash", &tiny(), &dir.join("b"), |_| {}).unwrap();
    assert_eq!(a.weights_sha256, b.weights_sha256, "same seed, different weights");
    assert_eq!(a.final_train_loss, b.final_train_loss);
    let c = train(
        &ds,
        "hash",
        &TrainSettings { seed: 9, ..tiny() },
        &dir.join("c"),
        |_| {},
    )
    .unwrap();
    assert_ne!(a.weights_sha256, c.weights_sha256);
    assert!(a.final_validation_loss.is_finite() && a.parameters > 1000);
    // The loaded model predicts the same as itself and as its twin.
    let ma = DiffusionModel::load(&dir.join("a.json")).unwrap();
    let mb = DiffusionModel::load(&dir.join("b.json")).unwrap();
    let d = ma.layout().len();
    let x: Vec<f32> = (0..2 * d).map(|i| (i as f32 * 0.37).sin()).collect();
    let cond = [0.5f32, 0.0, 0.3, 0.0];
    assert_eq!(
        ma.predict_eps(&x, 3, &cond, 2).unwrap(),
        mb.predict_eps(&x, 3, &cond, 2).unwrap()
    );
}

#[test]
fn the_inference_pass_agrees_with_candle_on_the_shipped_models() {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/models");
    for name in ["petrel-2d", "petrel-3d"] {
        let m = DiffusionModel::load(&root.join(format!("{name}.json"))).unwrap();
        let (d, c) = (m.layout().len(), m.layout().cond_len());
        // Batches of every tiling remainder (8, 4 and single rows).
        for b in [1, 5, 8, 13] {
            let x: Vec<f32> = (0..b * d).map(|i| 1.5 * (i as f32 * 0.37).sin()).collect();
            // Two goals in one batch: the first half of the rows and the rest.
            let cond: Vec<f32> = (0..b * c)
                .map(|i| if i < b / 2 * c { 0.4 } else { -0.2 } + 0.01 * (i % c) as f32)
                .collect();
            for step in [0, 7, 19] {
                let fast = m.predict_eps(&x, step, &cond, b).unwrap();
                let portable = m.predict_eps_portable(&x, step, &cond, b).unwrap();
                let slow = m.predict_eps_candle(&x, step, &cond, b).unwrap();
                for (which, got) in [("fast", &fast), ("portable", &portable)] {
                    let worst = got.iter().zip(&slow).map(|(a, s)| (a - s).abs()).fold(0.0f32, f32::max);
                    assert!(
                        worst < 1e-4,
                        "{name} batch {b} step {step}: the {which} pass differs by {worst}"
                    );
                }
            }
        }
        let (b, x) = (8, vec![0.0f32; 8 * d]);
        let cond = vec![0.0f32; 8 * c];
        assert!(
            m.predict_eps(&x, 0, &cond[..c], b).is_err(),
            "a short condition was accepted"
        );
    }
}

#[test]
fn the_loader_refuses_mismatched_files() {
    let ds = collect(
        &CollectSettings {
            episodes: 20,
            ..CollectSettings::default()
        },
        4,
        |_| {},
    )
    .unwrap();
    let dir = tmp("refuse");
    train(&ds, "hash", &tiny(), &dir.join("m"), |_| {}).unwrap();
    let manifest = dir.join("m.json");
    // Weights changed behind the manifest's back.
    let weights = dir.join("m.safetensors");
    let mut bytes = std::fs::read(&weights).unwrap();
    let n = bytes.len();
    bytes[n - 1] ^= 0xff;
    std::fs::write(&weights, &bytes).unwrap();
    let e = DiffusionModel::load(&manifest).err().expect("a tampered file loaded");
    assert!(matches!(e, ModelError::Mismatch { .. }), "{e}");
    assert!(e.to_string().contains("sha256"), "{e}");
    // Another format.
    let text = std::fs::read_to_string(&manifest)
        .unwrap()
        .replace("petrel-denoiser-v1", "petrel-denoiser-v9");
    std::fs::write(dir.join("other.json"), text).unwrap();
    assert!(matches!(
        DiffusionModel::load(&dir.join("other.json")),
        Err(ModelError::Format { .. })
    ));
    // Not JSON at all.
    std::fs::write(dir.join("junk.json"), "weights?").unwrap();
    assert!(matches!(
        DiffusionModel::load(&dir.join("junk.json")),
        Err(ModelError::Manifest { .. })
    ));
    // A dataset file is not a model and a model is not a dataset.
    assert!(Dataset::load(&manifest).is_err());
}

#[test]
fn every_table_i_preset_builds() {
    for name in DIFFUSION_PLANNERS {
        let s = preset(name).unwrap_or_else(|| panic!("no preset {name}"));
        assert!(DiffusionPlanner::new(name, s.clone()).is_ok(), "{name}");
        assert_eq!(name.ends_with("-tight"), s.margins.tightening > 0.0, "{name}");
    }
    assert!(preset("dsafempc-tight").is_none() && preset("cobl-tight").is_none());
}

fn mission(dim: usize) -> MissionSpec {
    MissionSpec {
        dim,
        dt: 0.1,
        u_max: 1.0,
        robot_radius: 0.2,
        safety_margin: 0.2,
        bounds_min: vec![0.0; dim],
        bounds_max: vec![10.0; dim],
        goal_tolerance: 0.3,
        wind: 0.0,
        gust: 0.0,
        tau: 0.0,
    }
}

fn forecast(dim: usize, center: Vec<f64>, horizon: usize) -> ObstacleForecast {
    ObstacleForecast {
        dim,
        horizon,
        dt: 0.1,
        obstacles: vec![PredictedObstacle {
            id: 0,
            radius: 0.6,
            centers: (0..=horizon).flat_map(|_| center.clone()).collect(),
            sigma: vec![0.0; horizon + 1],
        }],
    }
}

#[test]
fn dsafempc_plans_are_feasible_in_2d_and_3d() {
    for dim in [2, 3] {
        let model = Arc::new(load_model(dim, None).expect("the shipped model"));
        let settings = preset("dsafempc").unwrap();
        let mut planner = DiffusionPlanner::new("dsafempc", settings.clone()).unwrap();
        planner.set_model(model);
        planner.reset(1);
        let p: Vec<f64> = (0..dim).map(|a| if a == 0 { 1.0 } else { 5.0 }).collect();
        let g: Vec<f64> = (0..dim).map(|a| if a == 0 { 9.0 } else { 5.0 }).collect();
        let c: Vec<f64> = (0..dim).map(|a| if a == 0 { 2.6 } else { 5.05 }).collect();
        let f = forecast(dim, c, 32);
        let m = mission(dim);
        let plan = planner
            .plan(
                &m,
                &Observation {
                    time: 0.0,
                    position: &p,
                    goal: &g,
                    forecast: &f,
                },
            )
            .unwrap();
        assert!(plan.safe, "{dim}D plan not safe");
        assert_eq!(plan.candidates.len(), settings.candidates);
        let problem = PlanningProblem::new(&m, &p, &g, &f, &MarginSettings::default());
        assert!(true_violation(&problem, &plan.trajectory, true) <= 1e-6);
        assert!(plan.command.iter().all(|u| u.abs() <= 1.0), "{:?}", plan.command);
        // The plan makes progress toward the goal.
        let end = plan.trajectory.position(32);
        assert!(end[0] > p[0] + 1.0, "{dim}D plan ends at {end:?}");
    }
}

#[test]
fn without_feedback_the_projections_still_run_and_the_last_is_flown() {
    // The ablation `feed_back_projection = false`: the same seed and the
    // same number of projections, each step continuing from the unprojected
    // sample. The plan flown is still the last projection (safe), and the
    // chain differs from the fed-back one: the feedback does something.
    let model = Arc::new(load_model(2, None).expect("the shipped model"));
    let (p, g) = (vec![1.0, 5.0], vec![9.0, 5.0]);
    let f = forecast(2, vec![2.6, 5.05], 32);
    let m = mission(2);
    let plans: Vec<_> = [true, false]
        .into_iter()
        .map(|feed_back| {
            let mut settings = preset("dsafempc").unwrap();
            settings.feed_back_projection = feed_back;
            settings.anytime.deadline_fraction = f64::INFINITY;
            let mut planner = DiffusionPlanner::new("dsafempc", settings).unwrap();
            planner.set_model(model.clone());
            planner.reset(5);
            let obs = Observation {
                time: 0.0,
                position: &p,
                goal: &g,
                forecast: &f,
            };
            planner.plan(&m, &obs).unwrap()
        })
        .collect();
    let problem = PlanningProblem::new(&m, &p, &g, &f, &MarginSettings::default());
    for plan in &plans {
        assert!(plan.safe);
        assert!(true_violation(&problem, &plan.trajectory, true) <= 1e-6);
    }
    assert_ne!(plans[0].candidates, plans[1].candidates);
}

#[test]
fn bad_observations_are_refused_with_a_typed_error() {
    let mut planner = DiffusionPlanner::new("dsafempc", preset("dsafempc").unwrap()).unwrap();
    let m = mission(2);
    let f = forecast(2, vec![5.0, 5.0], 32);
    let nan = [f64::NAN, 1.0];
    let e = planner.plan(
        &m,
        &Observation {
            time: 0.0,
            position: &nan,
            goal: &[9.0, 5.0],
            forecast: &f,
        },
    );
    assert!(e.is_err() && e.err().unwrap().to_string().contains("not finite"));
    let e = planner.plan(
        &m,
        &Observation {
            time: 0.0,
            position: &[1.0, 1.0],
            goal: &[12.0, 5.0],
            forecast: &f,
        },
    );
    assert!(e.err().unwrap().to_string().contains("outside the workspace"));
}

#[test]
fn plans_do_not_depend_on_the_thread_count() {
    // One thread, or the denoiser's rows, the guidance and the projections
    // spread over two: the same candidates and plan, bit for bit, over a few
    // replanning steps.
    for (dim, name) in [(2, "dsafempc"), (3, "dsafempc"), (2, "cobl"), (2, "dpcc-r")] {
        let model = Arc::new(load_model(dim, None).expect("the shipped model"));
        let mut planners: Vec<DiffusionPlanner> = [1, 2]
            .into_iter()
            .map(|threads| {
                let mut settings = preset(name).unwrap();
                settings.projection_threads = threads;
                // The wall-clock deadline off: bit-identical plans need it.
                settings.anytime.deadline_fraction = f64::INFINITY;
                let mut p = DiffusionPlanner::new(name, settings).unwrap();
                p.set_model(model.clone());
                p.reset(3);
                p
            })
            .collect();
        let a = three_replans(&mut planners[0], dim);
        let b = three_replans(&mut planners[1], dim);
        for (step, (a, b)) in a.iter().zip(&b).enumerate() {
            assert_eq!(
                a.candidates, b.candidates,
                "{name} {dim}D step {step}: candidates differ"
            );
            assert_eq!(a.trajectory, b.trajectory, "{name} {dim}D step {step}: plans differ");
            assert_eq!(a.command, b.command);
        }
    }
}

/// Three plans of `planner` from (1, 5, 5) to (9, 5, 5) past a disc (a
/// sphere) forecast at (2.6, 5.05, 5.05), 0.1 m further at each.
fn three_replans(planner: &mut DiffusionPlanner, dim: usize) -> Vec<petrel_core::planner::Plan> {
    let g: Vec<f64> = (0..dim).map(|a| if a == 0 { 9.0 } else { 5.0 }).collect();
    let c: Vec<f64> = (0..dim).map(|a| if a == 0 { 2.6 } else { 5.05 }).collect();
    let f = forecast(dim, c, 32);
    let m = mission(dim);
    (0..3)
        .map(|step| {
            let p: Vec<f64> = (0..dim)
                .map(|a| if a == 0 { 1.0 + 0.1 * step as f64 } else { 5.0 })
                .collect();
            let obs = Observation {
                time: 0.1 * step as f64,
                position: &p,
                goal: &g,
                forecast: &f,
            };
            planner.plan(&m, &obs).unwrap()
        })
        .collect()
}

#[test]
fn diffusion_settings_are_validated_with_the_field_named() {
    for name in DIFFUSION_PLANNERS {
        preset(name)
            .unwrap()
            .validate()
            .unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    let d = preset("dsafempc").unwrap();
    let e = DiffusionSettings {
        gamma: 0.0,
        ..d.clone()
    }
    .validate()
    .unwrap_err();
    assert_eq!((e.field.as_str(), e.value.as_str()), ("gamma", "0"));
    let e = DiffusionSettings {
        intermediate_convergence_tolerance: Some(f64::NAN),
        ..d.clone()
    }
    .validate()
    .unwrap_err();
    assert_eq!(e.field, "intermediate_convergence_tolerance");
    let e = DiffusionSettings {
        projection: ProjectionSettings {
            control_weight: 0.0,
            ..ProjectionSettings::default()
        },
        ..d.clone()
    }
    .validate()
    .unwrap_err();
    assert_eq!(e.field, "projection.control_weight");
    assert!(matches!(
        DiffusionPlanner::new("dsafempc", DiffusionSettings { candidates: 0, ..d }),
        Err(PlannerError::Settings(_))
    ));
    // Through the registry, from a TOML table over the preset.
    let config: PlannerConfig = toml::from_str("[dpcc-r]\nthreshold = 1.5").unwrap();
    let e = registry::build("dpcc-r", &config)
        .err()
        .expect("theta = 1.5 was accepted");
    assert!(e.to_string().contains("`threshold` = 1.5"), "{e}");
}

/// One `dsafempc` plan through `projector`, seeded by `seed`, from (1, 5)
/// to (9, 5) past a disc forecast at (2.6, 5.05).
fn plan_beside_a_disc(
    settings: DiffusionSettings,
    projector: Box<dyn petrel_core::projection::Projector>,
    model: &Arc<DiffusionModel>,
    seed: u64,
) -> petrel_core::planner::Plan {
    let mut planner = DiffusionPlanner::with_projector("dsafempc", settings, projector).unwrap();
    planner.set_model(model.clone());
    planner.reset(seed);
    let f = forecast(2, vec![2.6, 5.05], 32);
    let obs = Observation {
        time: 0.0,
        position: &[1.0, 5.0],
        goal: &[9.0, 5.0],
        forecast: &f,
    };
    planner.plan(&mission(2), &obs).unwrap()
}

/// A projector that projects with the structured projector and notes
/// something of each projection (`note` runs on the thread that projects).
struct Noting<T> {
    inner: petrel_core::projection::StructuredProjector,
    seen: std::sync::Arc<std::sync::Mutex<Vec<T>>>,
    note: fn(&ProjectionSettings, &petrel_core::projection::ProjectionReport) -> T,
}

impl<T> Noting<T> {
    fn new(
        note: fn(&ProjectionSettings, &petrel_core::projection::ProjectionReport) -> T,
    ) -> (Box<Self>, std::sync::Arc<std::sync::Mutex<Vec<T>>>) {
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let inner = petrel_core::projection::StructuredProjector::new();
        (
            Box::new(Noting {
                inner,
                seen: seen.clone(),
                note,
            }),
            seen,
        )
    }
}

impl<T: Send> petrel_core::projection::Projector for Noting<T> {
    fn project(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &petrel_core::trajectory::Trajectory,
        warm: Option<&petrel_core::trajectory::Trajectory>,
    ) -> petrel_core::projection::ProjectionReport {
        let r = self.inner.project(problem, settings, target, warm);
        let entry = (self.note)(settings, &r);
        self.seen.lock().unwrap().push(entry);
        r
    }
}

#[test]
fn a_planning_call_runs_on_the_planners_pool() {
    // With two threads the call runs inside the planner's pool, so each
    // phase of a denoising step (here: each projection batch) starts on a
    // pool thread, not on the caller's (which would hand every phase over
    // and sleep until it is done); with one thread and another projector
    // there is no pool and the caller's thread plans.
    let model = Arc::new(load_model(2, None).expect("the shipped model"));
    for threads in [2, 1] {
        let mut settings = preset("dsafempc").unwrap();
        settings.projection_threads = threads;
        // Which pool thread (if any) each batch is asked from.
        let (projector, asked_from) = Noting::new(|_, _| rayon::current_thread_index());
        assert!(plan_beside_a_disc(settings, projector, &model, 2).safe);
        let seen = asked_from.lock().unwrap().clone();
        assert!(!seen.is_empty());
        assert_eq!(rayon::current_thread_index(), None, "the test itself is not on a pool");
        if threads == 2 {
            assert!(
                seen.iter().all(|t| t.is_some()),
                "asked from outside the pool: {seen:?}"
            );
        } else {
            assert!(seen.iter().all(|t| t.is_none()), "{seen:?}");
        }
    }
}

#[test]
fn the_intermediate_convergence_tolerance_stops_early_steps_and_not_the_flown_one() {
    // With a tolerance larger than the workspace, every projection before
    // the last denoising step stops at its first feasible iterate; the last
    // step's (flown) projection keeps the default tolerance. Fewer SCP
    // iterations in all, and the plan is feasible.
    let model = Arc::new(load_model(2, None).expect("the shipped model"));
    let mut iterations = Vec::new();
    use petrel_core::diffusion::settings::STOP_WHEN_FEASIBLE;
    assert_eq!(
        preset("dsafempc").unwrap().intermediate_convergence_tolerance,
        Some(STOP_WHEN_FEASIBLE)
    );
    assert_eq!(preset("dpcc-r").unwrap().intermediate_convergence_tolerance, None);
    for tolerance in [None, Some(STOP_WHEN_FEASIBLE)] {
        let mut settings = preset("dsafempc").unwrap();
        settings.projection_threads = 1;
        settings.anytime.deadline_fraction = f64::INFINITY;
        settings.intermediate_convergence_tolerance = tolerance;
        // The tolerance each projection is asked with, its SCP iterations.
        let (projector, seen) = Noting::new(|s, r| (s.convergence_tolerance, r.scp_iterations));
        assert!(plan_beside_a_disc(settings.clone(), projector, &model, 3).safe);
        let seen = seen.lock().unwrap().clone();
        let b = settings.candidates;
        assert_eq!(seen.len(), b * settings.steps);
        let (early, last) = seen.split_at(seen.len() - b);
        let default = ProjectionSettings::default().convergence_tolerance;
        assert!(early.iter().all(|e| e.0 == tolerance.unwrap_or(default)), "{early:?}");
        assert!(last.iter().all(|e| e.0 == default), "{last:?}");
        iterations.push(early.iter().map(|e| e.1).sum::<u32>());
    }
    assert!(
        iterations[1] < iterations[0],
        "SCP iterations before the last step: {iterations:?}"
    );
}

/// A projector that sends each batch off like a remote one: `submit_batch`
/// only notes it, `wait_batch` projects it (the structured projector) and
/// notes that; `log` is the order of the events, `+n` a batch of n sent,
/// `-n` one of n collected.
struct Deferring {
    inner: petrel_core::projection::StructuredProjector,
    log: std::sync::Arc<std::sync::Mutex<Vec<i64>>>,
}

impl petrel_core::projection::Projector for Deferring {
    fn project(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &petrel_core::trajectory::Trajectory,
        warm: Option<&petrel_core::trajectory::Trajectory>,
    ) -> petrel_core::projection::ProjectionReport {
        self.inner.project(problem, settings, target, warm)
    }

    fn submit_batch(
        &mut self,
        _problem: &PlanningProblem,
        _settings: &ProjectionSettings,
        targets: &[petrel_core::trajectory::Trajectory],
        _warms: &[Option<petrel_core::trajectory::Trajectory>],
    ) -> Result<petrel_core::projection::Submitted, petrel_core::projection::ProjectionError> {
        self.log.lock().unwrap().push(targets.len() as i64);
        Ok(petrel_core::projection::Submitted::Pending(Box::new(targets.len())))
    }

    fn wait_batch(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        targets: &[petrel_core::trajectory::Trajectory],
        warms: &[Option<petrel_core::trajectory::Trajectory>],
        pending: Box<dyn std::any::Any + Send>,
    ) -> Result<Vec<petrel_core::projection::ProjectionReport>, petrel_core::projection::ProjectionError> {
        let n = *pending.downcast::<usize>().expect("a batch of this projector");
        assert_eq!(n, targets.len(), "collected with the targets it was sent with");
        self.log.lock().unwrap().push(-(n as i64));
        self.project_batch(problem, settings, targets, warms)
    }
}

#[test]
fn lanes_keep_a_batch_in_flight_and_change_no_number() {
    // D-SafeMPC's candidates in 1, 2 or 3 lanes, through a projector that
    // collects each batch only when asked: the same candidates and plan to
    // the bit over a few replanning steps, in 2D and 3D; with several lanes
    // each lane's batch is sent before the previous lane's is collected (as
    // many batches in flight as lanes), with one there is never more than
    // one. The local projector (which projects at once) gives the same.
    for dim in [2, 3] {
        let model = Arc::new(load_model(dim, None).expect("the shipped model"));
        let mut plans = Vec::new();
        for (lanes, deferring) in [(1, true), (2, true), (3, true), (2, false)] {
            let mut settings = preset("dsafempc").unwrap();
            settings.lanes = lanes;
            settings.projection_threads = 2;
            settings.anytime.deadline_fraction = f64::INFINITY;
            let log = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
            let mut planner = if deferring {
                let projector = Box::new(Deferring {
                    inner: petrel_core::projection::StructuredProjector::new(),
                    log: log.clone(),
                });
                DiffusionPlanner::with_projector("dsafempc", settings.clone(), projector).unwrap()
            } else {
                DiffusionPlanner::new("dsafempc", settings.clone()).unwrap()
            };
            planner.set_model(model.clone());
            planner.reset(5);
            let these: Vec<_> = three_replans(&mut planner, dim)
                .into_iter()
                .map(|p| (p.candidates, p.trajectory, p.safe))
                .collect();
            if deferring {
                let log = log.lock().unwrap().clone();
                let (mut in_flight, mut most) = (0i64, 0i64);
                for e in &log {
                    in_flight += e.signum();
                    most = most.max(in_flight);
                }
                assert_eq!(in_flight, 0, "{dim}D, {lanes} lanes: every batch collected");
                assert_eq!(most, lanes as i64, "{dim}D, {lanes} lanes: batches in flight at once");
                let sent: i64 = log.iter().filter(|e| **e > 0).sum();
                assert_eq!(
                    sent as usize,
                    3 * settings.steps * settings.candidates,
                    "{dim}D, {lanes} lanes"
                );
            }
            plans.push((lanes, deferring, these));
        }
        let (_, _, first) = &plans[0];
        for (lanes, deferring, these) in &plans[1..] {
            assert!(
                these == first,
                "{dim}D: {lanes} lanes (deferring {deferring}) plan otherwise than 1"
            );
        }
    }
}

#[test]
fn lanes_outside_one_to_the_candidates_are_refused_by_name() {
    for lanes in [0, 9] {
        let mut settings = preset("dsafempc").unwrap();
        settings.lanes = lanes;
        let e = DiffusionPlanner::new("dsafempc", settings).err().expect("refused");
        let e = e.to_string();
        assert!(e.contains("lanes") && e.contains(&lanes.to_string()), "{e}");
    }
}

/// A projector that loses the last report of every batch.
struct Short(petrel_core::projection::StructuredProjector);

impl petrel_core::projection::Projector for Short {
    fn project(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &petrel_core::trajectory::Trajectory,
        warm: Option<&petrel_core::trajectory::Trajectory>,
    ) -> petrel_core::projection::ProjectionReport {
        self.0.project(problem, settings, target, warm)
    }

    fn project_batch(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        targets: &[petrel_core::trajectory::Trajectory],
        warms: &[Option<petrel_core::trajectory::Trajectory>],
    ) -> Result<Vec<petrel_core::projection::ProjectionReport>, petrel_core::projection::ProjectionError> {
        let mut reports: Vec<_> = targets
            .iter()
            .zip(warms)
            .map(|(t, w)| self.0.project(problem, settings, t, w.as_ref()))
            .collect();
        reports.pop();
        Ok(reports)
    }
}

#[test]
fn a_projector_that_loses_a_report_fails_the_call_instead_of_flying_it() {
    // A candidate without its report would keep an earlier step's verdict:
    // the call is refused, naming the counts.
    let model = Arc::new(load_model(2, None).expect("the shipped model"));
    for name in ["dsafempc", "dpcc-r"] {
        let mut settings = preset(name).unwrap();
        settings.anytime.deadline_fraction = f64::INFINITY;
        let projector = Box::new(Short(petrel_core::projection::StructuredProjector::new()));
        let mut planner = DiffusionPlanner::with_projector(name, settings, projector).unwrap();
        planner.set_model(model.clone());
        planner.reset(1);
        let f = forecast(2, vec![2.6, 5.05], 32);
        let obs = Observation {
            time: 0.0,
            position: &[1.0, 5.0],
            goal: &[9.0, 5.0],
            forecast: &f,
        };
        let e = planner.plan(&mission(2), &obs).expect_err("refused").to_string();
        assert!(e.contains("7 projections for 8 candidates"), "{name}: {e}");
    }
}

/// An executor that runs each planning call in shares of `size`
/// candidates, each share on a projector of its own and one thread (as a
/// replica would); it keeps the jobs it was given.
struct Shares {
    size: usize,
    model: Arc<DiffusionModel>,
    jobs: Arc<std::sync::Mutex<Vec<ReverseJob>>>,
    /// The global guide's cost-to-go, built again from each job's inputs.
    guides: GuideCache,
    /// Whether each share draws its noise again from the job's draw, as a
    /// replica does, the planner's noise never drawn.
    redraw: bool,
}

impl ReverseExecutor for Shares {
    fn run(
        &mut self,
        job: &ReverseJob,
        _local: &mut dyn FnMut(&ReverseJob) -> Result<ShardOutcome, PlannerError>,
    ) -> Result<ShardOutcome, PlannerError> {
        self.jobs.lock().unwrap().push(job.clone());
        let mut parts = Vec::new();
        for start in (0..job.rows).step_by(self.size) {
            let rows = start..(start + self.size).min(job.rows);
            let mut share = job.share(rows.clone());
            if self.redraw {
                let draw = job.noise_draw.as_ref().expect("the planner says how it draws");
                share.noise = draw.rows(&job.settings, job.len(), rows);
            }
            // The grid does not travel: a worker builds it from the inputs.
            share.problem.cost_to_go = None;
            self.guides.attach(&mut share)?;
            let mut projector = petrel_core::projection::StructuredProjector::new();
            parts.push(run_job(&share, &self.model, &mut projector, None)?);
        }
        Ok(ShardOutcome::concat(parts))
    }

    fn run_drawing(
        &mut self,
        job: &mut ReverseJob,
        draw: &mut dyn FnMut() -> Vec<f32>,
        local: &mut dyn FnMut(&ReverseJob) -> Result<ShardOutcome, PlannerError>,
    ) -> Result<ShardOutcome, PlannerError> {
        if !self.redraw {
            job.noise = draw();
        }
        self.run(job, local)
    }
}

#[test]
fn shares_of_the_reverse_process_plan_as_the_whole_batch() {
    // The candidates run in shares of 3 (3 + 3 + 2), each on its own
    // projector, give the plans the planner's own run of the batch gives,
    // to the bit, over three replanning steps: D-SafeMPC in 2D and 3D, and
    // DPCC-R (the other order of the steps); `petrel` (the global guide's
    // cost-to-go built again by the executor from the inputs each job
    // carries, once for the three calls: the disc does not move). The
    // planner's own run both ways: the whole batch on one thread, and split
    // into one share a thread of its pool of 2 (`run_job`'s split).
    for (dim, name) in [
        (2, "dsafempc"),
        (3, "dsafempc"),
        (2, "dpcc-r"),
        (2, "petrel"),
        (3, "petrel"),
    ] {
        let model = Arc::new(load_model(dim, None).expect("the shipped model"));
        let jobs = Arc::new(std::sync::Mutex::new(Vec::new()));
        let plans: Vec<Vec<_>> = [(1, None), (2, None), (2, Some(false)), (2, Some(true))]
            .into_iter()
            .map(|(threads, shared)| {
                let mut settings = preset(name).unwrap();
                settings.projection_threads = threads;
                settings.anytime.deadline_fraction = f64::INFINITY;
                let mut p = DiffusionPlanner::new(name, settings).unwrap();
                p.set_model(model.clone());
                if let Some(redraw) = shared {
                    p.set_executor(Box::new(Shares {
                        size: 3,
                        model: model.clone(),
                        jobs: jobs.clone(),
                        guides: GuideCache::default(),
                        redraw,
                    }));
                }
                p.reset(7);
                three_replans(&mut p, dim)
                    .into_iter()
                    .map(|p| (p.candidates, p.trajectory, p.safe))
                    .collect()
            })
            .collect();
        assert_eq!(
            jobs.lock().unwrap().len(),
            6,
            "{name} {dim}D: every call went to the executor"
        );
        assert!(
            plans[0] == plans[1],
            "{name} {dim}D: split over the pool's threads, the call plans otherwise"
        );
        assert!(plans[0] == plans[2], "{name} {dim}D: the shares plan otherwise");
        assert!(
            plans[0] == plans[3],
            "{name} {dim}D: the shares drawing their noise again (the planner's drawn only between calls) plan otherwise"
        );
    }
}

#[test]
fn a_reverse_job_that_does_not_fit_is_refused_by_name() {
    let model = Arc::new(load_model(2, None).expect("the shipped model"));
    let jobs = Arc::new(std::sync::Mutex::new(Vec::new()));
    let mut settings = preset("dsafempc").unwrap();
    settings.anytime.deadline_fraction = f64::INFINITY;
    let mut p = DiffusionPlanner::new("dsafempc", settings).unwrap();
    p.set_model(model.clone());
    p.set_executor(Box::new(Shares {
        size: 8,
        model: model.clone(),
        jobs: jobs.clone(),
        guides: GuideCache::default(),
        redraw: false,
    }));
    p.reset(1);
    three_replans(&mut p, 2);
    let job = jobs.lock().unwrap()[0].clone();
    let run = |j: &ReverseJob| {
        let mut projector = petrel_core::projection::StructuredProjector::new();
        run_job(j, &model, &mut projector, None)
            .expect_err("refused")
            .to_string()
    };
    let mut other = job.clone();
    other.model_sha256 = "0123456789abcdef".into();
    let e = run(&other);
    assert!(e.contains("0123456789ab") && e.contains("weights"), "{e}");
    let mut short = job.share(0..2);
    short.noise.pop();
    let e = run(&short);
    assert!(e.contains("noise"), "{e}");
    let mut nan = job.share(0..2);
    nan.x[3] = f32::NAN;
    let e = run(&nan);
    assert!(e.contains("not finite"), "{e}");
    let mut wrong = job.share(0..1);
    wrong.settings.horizon = 16;
    let e = run(&wrong);
    assert!(e.contains("H = 16"), "{e}");
    // The job that fits runs.
    let mut projector = petrel_core::projection::StructuredProjector::new();
    let outcome = run_job(&job.share(2..5), &model, &mut projector, None).unwrap();
    assert_eq!(outcome.rows(), 3);
}

#[test]
fn a_geodesic_guided_job_carries_what_its_cost_to_go_was_built_from() {
    // The executor is asked (the grid does not travel, its inputs do), and
    // a worker's cache builds once while they stay, again when they change.
    let model = Arc::new(load_model(2, None).expect("the shipped model"));
    let jobs = Arc::new(std::sync::Mutex::new(Vec::new()));
    let mut settings = preset("dsafempc").unwrap();
    settings.guide.kind = petrel_core::global_guide::GuideKind::Geodesic;
    settings.anytime.deadline_fraction = f64::INFINITY;
    let mut p = DiffusionPlanner::new("dsafempc", settings).unwrap();
    p.set_model(model.clone());
    p.set_executor(Box::new(Shares {
        size: 8,
        model,
        jobs: jobs.clone(),
        guides: GuideCache::default(),
        redraw: false,
    }));
    p.reset(1);
    assert_eq!(three_replans(&mut p, 2).len(), 3);
    let jobs = jobs.lock().unwrap();
    assert_eq!(jobs.len(), 3);
    let build = jobs[0].guide.clone().expect("the guide's inputs");
    assert_eq!(build.obstacles.len(), 1, "{build:?}");
    let mut cache = GuideCache::default();
    for j in jobs.iter() {
        let mut j = j.clone();
        j.problem.cost_to_go = None;
        cache.attach(&mut j).unwrap();
        assert!(j.problem.cost_to_go.is_some());
    }
    assert_eq!(cache.builds, 1);
    let mut moved = jobs[0].clone();
    moved.guide.as_mut().unwrap().obstacles[0].1 += 0.1;
    cache.attach(&mut moved).unwrap();
    assert_eq!(cache.builds, 2);
    // The first field is still kept (several drones can share a worker).
    let mut again = jobs[1].clone();
    again.problem.cost_to_go = None;
    cache.attach(&mut again).unwrap();
    assert_eq!(cache.builds, 2);
}
