//! Scenario files: the public ones load; every rule of "What a valid file is"
//! refuses a bad file with an error naming the file, the obstacle and the field.

use petrel_core::scenario::{ObstacleKind, Scenario, ScenarioError};

fn dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios")
}

fn text(name: &str) -> String {
    std::fs::read_to_string(dir().join(name)).unwrap()
}

#[test]
fn public_scenarios_load() {
    for (f, dim, n) in [
        ("static.toml", 2, 6),
        ("dynamic-1.toml", 2, 3),
        ("dynamic-2.toml", 2, 5),
        ("dynamic-3.toml", 2, 6),
        ("turbine-3d.toml", 3, 17),
    ] {
        let s = Scenario::load(dir().join(f)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((s.dim, s.obstacles.len()), (dim, n), "{f}");
    }
}

#[test]
fn groups_share_one_draw_with_their_offsets() {
    let s = Scenario::load(dir().join("turbine-3d.toml")).unwrap();
    for trial in 0..5 {
        let (w, _) = s.draw_trial(1, trial);
        let orbits: Vec<(f64, f64)> = w
            .obstacles
            .iter()
            .filter_map(|o| match o.motion {
                petrel_core::scenario::Motion::Orbit { omega, phase, .. } => Some((omega, phase)),
                _ => None,
            })
            .collect();
        assert_eq!(orbits.len(), 9);
        let offsets = [0.0, 0.0, 0.0, 2.0944, 2.0944, 2.0944, 4.1888, 4.1888, 4.1888];
        for (i, (omega, phase)) in orbits.iter().enumerate() {
            assert_eq!(*omega, orbits[0].0, "blade {i} turns at its own speed");
            assert!((phase - offsets[i] - orbits[0].1).abs() < 1e-12);
        }
        assert!(orbits[0].0.abs() >= 0.2 && orbits[0].0.abs() <= 0.35);
    }
}

#[test]
fn ranges_are_drawn_per_trial_and_reproducibly() {
    let s = Scenario::load(dir().join("dynamic-2.toml")).unwrap();
    assert_eq!(s.draw_trial(4, 2).0, s.draw_trial(4, 2).0);
    assert_ne!(s.draw_trial(4, 2).0, s.draw_trial(4, 3).0);
    assert_ne!(s.draw_trial(4, 2).0, s.draw_trial(5, 2).0);
    let (w, _) = s.draw_trial(0, 0);
    for a in 0..2 {
        assert!((w.start[a] - s.task.start[a]).abs() <= s.task.start_jitter);
        assert!((w.goal[a] - s.task.goal[a]).abs() <= s.task.goal_jitter);
    }
    assert!(s.obstacles.iter().any(|o| matches!(o.kind, ObstacleKind::Orbit(_))));
}

/// Applies `edit` to a public file and expects a refusal naming `obstacle`
/// and `field` (and the file).
fn refused(base: &str, edit: impl Fn(String) -> String, obstacle: Option<usize>, field: &str) {
    let t = edit(text(base));
    let err = Scenario::parse(&t, "bad.toml").expect_err("a bad file was accepted");
    let msg = err.to_string();
    assert!(msg.starts_with("bad.toml"), "{msg}");
    assert!(msg.contains(field), "the error does not name `{field}`: {msg}");
    if let ScenarioError::Invalid { obstacle: o, .. } = &err {
        assert_eq!(*o, obstacle, "{msg}");
    } else if obstacle.is_some() {
        panic!("expected an obstacle error, got {msg}");
    }
    if let Some(i) = obstacle {
        assert!(msg.contains(&format!("obstacle {i}")), "{msg}");
    }
}

#[test]
fn wrong_vector_length_for_dim() {
    refused(
        "static.toml",
        |t| t.replace("center = [5.2, 3.9]", "center = [5.2, 3.9, 1.0]"),
        Some(1),
        "center",
    );
    refused(
        "static.toml",
        |t| t.replace("goal = [9.5, 5.0]", "goal = [9.5]"),
        None,
        "task.goal",
    );
    refused(
        "turbine-3d.toml",
        |t| t.replacen("center = [5.0, 5.0, 0.5]", "center = [5.0, 5.0]", 1),
        Some(0),
        "center",
    );
}

#[test]
fn non_positive_numbers() {
    refused(
        "static.toml",
        |t| t.replacen("radius = 0.7", "radius = -0.7", 1),
        Some(1),
        "radius",
    );
    refused(
        "static.toml",
        |t| t.replace("u_max = 1.0", "u_max = 0.0"),
        None,
        "robot.u_max",
    );
    refused("static.toml", |t| t.replace("dt = 0.1", "dt = -0.1"), None, "dt");
    refused(
        "static.toml",
        |t| t.replace("radius = 0.2\nu_max", "radius = 0.0\nu_max"),
        None,
        "robot.radius",
    );
    refused(
        "static.toml",
        |t| t.replace("max_steps = 250", "max_steps = 0"),
        None,
        "max_steps",
    );
    refused(
        "static.toml",
        |t| t.replace("goal_tolerance = 0.3", "goal_tolerance = 0"),
        None,
        "task.goal_tolerance",
    );
}

#[test]
fn ranges_with_lo_above_hi() {
    refused(
        "dynamic-3.toml",
        |t| t.replacen("orbit_radius = [0.8, 1.1]", "orbit_radius = [1.1, 0.8]", 1),
        Some(2),
        "orbit_radius",
    );
    refused(
        "dynamic-3.toml",
        |t| t.replacen("angular_speed = [0.45, 0.7]", "angular_speed = [0.7, 0.45]", 1),
        Some(2),
        "angular_speed",
    );
}

#[test]
fn unknown_kind_or_field() {
    refused(
        "static.toml",
        |t| t.replacen("kind = \"static\"", "kind = \"cube\"", 1),
        Some(0),
        "kind",
    );
    refused(
        "static.toml",
        |t| t.replacen("radius = 0.8", "radius = 0.8\nspin = 2.0", 1),
        Some(0),
        "spin",
    );
    refused(
        "dynamic-1.toml",
        |t| t.replace("[robot]", "[robot]\nmass = 1.5"),
        None,
        "mass",
    );
    refused(
        "static.toml",
        |t| t.replace("name = \"static\"", "name = \"static\"\ncolour = \"red\""),
        None,
        "colour",
    );
    // An orbit field on a static obstacle.
    refused(
        "static.toml",
        |t| t.replacen("radius = 0.8", "radius = 0.8\nkp = 2.0", 1),
        Some(0),
        "kp",
    );
}

#[test]
fn plane_must_name_two_axes_below_dim() {
    refused(
        "turbine-3d.toml",
        |t| t.replacen("plane = [0, 2]", "plane = [2, 2]", 1),
        Some(8),
        "plane",
    );
    refused(
        "turbine-3d.toml",
        |t| t.replacen("plane = [0, 2]", "plane = [0, 3]", 1),
        Some(8),
        "plane",
    );
}

#[test]
fn start_or_goal_inside_an_obstacle() {
    // A static leg on the start box.
    refused(
        "static.toml",
        |t| t.replacen("center = [3.0, 5.0]", "center = [1.2, 5.0]", 1),
        Some(0),
        "task.start",
    );
    // On the goal box.
    refused(
        "static.toml",
        |t| t.replacen("center = [7.4, 5.1]", "center = [9.0, 5.5]", 1),
        Some(3),
        "task.goal",
    );
    // An orbit whose annulus can reach the start box for some draw.
    refused(
        "dynamic-3.toml",
        |t| t.replacen("center = [3.0, 5.4]", "center = [2.0, 5.4]", 1),
        Some(2),
        "task.start",
    );
}

#[test]
fn start_or_goal_outside_the_bounds() {
    refused(
        "static.toml",
        |t| t.replace("start = [0.5, 5.0]", "start = [-1.0, 5.0]"),
        None,
        "task.start",
    );
    // Inside the box but not by the robot radius once jittered.
    refused(
        "static.toml",
        |t| t.replace("goal = [9.5, 5.0]", "goal = [9.6, 5.0]"),
        None,
        "task.goal",
    );
}

#[test]
fn io_and_syntax_errors_name_the_file() {
    let e = Scenario::load("/nonexistent/x.toml").unwrap_err();
    assert!(e.to_string().contains("/nonexistent/x.toml"));
    let e = Scenario::parse("dim = \n", "broken.toml").unwrap_err();
    assert!(e.to_string().starts_with("broken.toml"));
}

#[test]
fn realistic_flight_options_are_validated() {
    // Defaults: no lag, no wind.
    let s = Scenario::load(dir().join("static.toml")).unwrap();
    assert_eq!(s.robot.tau, 0.0);
    assert!(s.disturbance.is_calm());
    let windy = |t: String| t + "\n[disturbance]\nwind_mean = [0.2, -0.1]\ngust = 0.2\n";
    let s = Scenario::parse(&windy(text("static.toml")), "windy.toml").unwrap();
    assert_eq!(s.disturbance.wind_mean, vec![0.2, -0.1]);
    assert_eq!((s.disturbance.gust, s.disturbance.gust_time), (0.2, 2.0));
    refused(
        "static.toml",
        |t| t.replace("u_max = 1.0", "u_max = 1.0\ntau = -0.1"),
        None,
        "robot.tau",
    );
    refused(
        "static.toml",
        |t| t + "\n[disturbance]\nwind_mean = [0.2, 0.1, 0.0]\n",
        None,
        "disturbance.wind_mean",
    );
    refused(
        "static.toml",
        |t| t + "\n[disturbance]\ngust = -0.2\n",
        None,
        "disturbance.gust",
    );
    refused(
        "static.toml",
        |t| t + "\n[disturbance]\ngust = 0.2\ngust_time = 0\n",
        None,
        "disturbance.gust_time",
    );
    refused(
        "static.toml",
        |t| t + "\n[disturbance]\nwind_mean = [nan, 0.0]\n",
        None,
        "disturbance.wind_mean",
    );
}

#[test]
fn realistic_variants_are_the_public_worlds_in_wind_with_lag_and_noise() {
    for f in ["static", "dynamic-1", "dynamic-2", "dynamic-3", "turbine-3d"] {
        let base = Scenario::load(dir().join(format!("{f}.toml"))).unwrap();
        let s = Scenario::load(dir().join(format!("realistic/{f}.toml"))).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.name, format!("realistic-{f}"));
        assert_eq!(
            (&s.obstacles, &s.task, &s.safety),
            (&base.obstacles, &base.task, &base.safety),
            "{f}"
        );
        assert_eq!((s.robot.tau, s.sensing.position_noise), (0.15, 0.03), "{f}");
        assert_eq!((s.disturbance.gust, s.disturbance.wind_mean[1]), (0.2, 0.2), "{f}");
    }
}

#[test]
fn noisy_variants_are_the_public_worlds_with_5_cm_detection_noise() {
    for f in ["static", "dynamic-1", "dynamic-2", "dynamic-3", "turbine-3d"] {
        let base = Scenario::load(dir().join(format!("{f}.toml"))).unwrap();
        let s = Scenario::load(dir().join(format!("noisy/{f}.toml"))).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.name, format!("noisy-{f}"));
        assert_eq!(
            (&s.obstacles, &s.task, &s.safety, &s.robot, &s.disturbance),
            (
                &base.obstacles,
                &base.task,
                &base.safety,
                &base.robot,
                &base.disturbance
            ),
            "{f}"
        );
        assert_eq!(s.sensing.position_noise, 0.05, "{f}");
    }
}

#[test]
fn the_margins_take_the_declared_wind_and_lag_and_nothing_when_calm() {
    use petrel_core::prediction::{ObstacleForecast, PredictedObstacle};
    use petrel_core::problem::{MarginSettings, MissionSpec, PlanningProblem};
    let m = MarginSettings::default();
    let calm = MissionSpec::from(&Scenario::load(dir().join("static.toml")).unwrap());
    assert_eq!(m.drift(&calm), 0.0);
    let windy = MissionSpec::from(&Scenario::load(dir().join("realistic/static.toml")).unwrap());
    assert_eq!((windy.wind, windy.gust, windy.tau), (0.2, 0.2, 0.15));
    // 0.6 of 0.1 s of 0.2 m/s wind and a 2-sigma gust of 0.2 m/s, and
    // 0.15 s of lag at 0.5 m/s of velocity error: 0.036 + 0.15 (1 - e^(-2/3)) 0.5.
    let want = 0.036 + 0.15 * (1.0 - (-0.1f64 / 0.15).exp()) * 0.5;
    assert!((m.drift(&windy) - want).abs() < 1e-12, "{}", m.drift(&windy));
    let forecast = ObstacleForecast {
        dim: 2,
        horizon: 2,
        dt: 0.1,
        obstacles: vec![PredictedObstacle {
            id: 0,
            radius: 0.5,
            centers: vec![5.0, 5.0, 5.0, 5.0, 5.0, 5.0],
            sigma: vec![0.0; 3],
        }],
    };
    let a = PlanningProblem::new(&calm, &[1.0, 1.0], &[9.0, 9.0], &forecast, &m);
    let b = PlanningProblem::new(&windy, &[1.0, 1.0], &[9.0, 9.0], &forecast, &m);
    for (ra, rb) in a.keepouts[0].required.iter().zip(&b.keepouts[0].required) {
        assert!((rb - ra - want).abs() < 1e-12, "{ra} {rb}");
    }
    assert!((b.bounds_min[0] - a.bounds_min[0] - want).abs() < 1e-12);
    assert!((a.bounds_max[1] - b.bounds_max[1] - want).abs() < 1e-12);
}
