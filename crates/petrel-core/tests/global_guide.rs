//! The global guide in the planners (issue 11): static tracks, the cache,
//! the typed unreachable error, the subgoal and the geodesic reference.

use petrel_core::global_guide::{
    geodesic_reference, static_obstacles, subgoal, GeodesicGuide, GlobalGuideSettings, GuideKind,
};
use petrel_core::planner::{Observation, PlannerError};
use petrel_core::prediction::{ObstacleForecast, PredictedObstacle};
use petrel_core::problem::MissionSpec;

const H: usize = 32;

fn mission() -> MissionSpec {
    MissionSpec {
        dim: 2,
        dt: 0.1,
        u_max: 1.0,
        robot_radius: 0.2,
        safety_margin: 0.2,
        bounds_min: vec![0.0, 0.0],
        bounds_max: vec![10.0, 10.0],
        goal_tolerance: 0.3,
        wind: 0.0,
        gust: 0.0,
        tau: 0.0,
    }
}

fn track(id: usize, c: [f64; 2], v: [f64; 2], r: f64) -> PredictedObstacle {
    let mut centers = Vec::new();
    for k in 0..=H {
        centers.push(c[0] + v[0] * 0.1 * k as f64);
        centers.push(c[1] + v[1] * 0.1 * k as f64);
    }
    PredictedObstacle {
        id,
        radius: r,
        centers,
        sigma: vec![0.01; H + 1],
    }
}

/// A wall at x = 5 from y = 2 to the top, and one moving obstacle.
fn wall_forecast() -> ObstacleForecast {
    let mut obstacles: Vec<PredictedObstacle> = (0..20)
        .map(|i| track(i, [5.0, 2.0 + 0.4 * i as f64], [0.0, 0.0], 0.3))
        .collect();
    obstacles.push(track(99, [2.0, 2.0], [0.5, 0.0], 0.3));
    ObstacleForecast {
        dim: 2,
        horizon: H,
        dt: 0.1,
        obstacles,
    }
}

fn geodesic() -> GlobalGuideSettings {
    GlobalGuideSettings {
        kind: GuideKind::Geodesic,
        ..Default::default()
    }
}

#[test]
fn moving_tracks_do_not_build_the_guide() {
    let f = wall_forecast();
    let s = static_obstacles(&f, 0.05, 0.2);
    assert_eq!(s.len(), 20);
    assert!(s.iter().all(|(c, _)| (c[0] - 5.0).abs() < 1e-12));
}

#[test]
fn the_cost_to_go_is_cached_and_rebuilt_when_the_goal_moves() {
    let (m, f) = (mission(), wall_forecast());
    let mut g = GeodesicGuide::default();
    let goal = [9.0, 6.5];
    for p in [[1.0, 6.5], [1.1, 6.4], [1.2, 6.3]] {
        let obs = Observation {
            time: 0.0,
            position: &p,
            goal: &goal,
            forecast: &f,
        };
        g.update(&geodesic(), &m, &obs)
            .expect("reachable")
            .expect("a cost-to-go");
    }
    assert_eq!(g.builds, 1);
    let goal2 = [9.0, 5.0];
    let obs = Observation {
        time: 0.0,
        position: &[1.0, 6.5],
        goal: &goal2,
        forecast: &f,
    };
    g.update(&geodesic(), &m, &obs)
        .expect("reachable")
        .expect("a cost-to-go");
    assert_eq!(g.builds, 2);
    // How long a build takes is the guide bench's (`guide_build/`), not a
    // timed assertion here: it failed at 442 ms beside a release build.
    assert!(g.last_build_ms.is_finite() && g.last_build_ms > 0.0);
}

#[test]
fn an_enclosed_goal_is_the_straight_line_for_a_while_then_a_typed_planner_error() {
    let m = mission();
    // A ring of obstacles around the goal.
    let obstacles = (0..24)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 24.0;
            track(i, [7.0 + 1.5 * a.cos(), 5.0 + 1.5 * a.sin()], [0.0, 0.0], 0.3)
        })
        .collect();
    let f = ObstacleForecast {
        dim: 2,
        horizon: H,
        dt: 0.1,
        obstacles,
    };
    let at = |time: f64| Observation {
        time,
        position: &[1.0, 5.0],
        goal: &[7.0, 5.0],
        forecast: &f,
    };
    let settings = geodesic();
    assert_eq!(settings.enclosed_patience, 2.0);
    let mut g = GeodesicGuide::default();
    // A closure shorter than the patience (a new track that looks static, a
    // blade across the passage): no cost-to-go, the planner flies the line.
    for k in 0..20 {
        let c = g
            .update(&settings, &m, &at(0.1 * k as f64))
            .expect("within the patience");
        assert!(c.is_none(), "step {k}");
    }
    assert_eq!(g.fallbacks, 20);
    // Longer: the guide's error, naming why.
    let e = g.update(&settings, &m, &at(2.0)).expect_err("the goal is enclosed");
    assert!(matches!(e, PlannerError::Guide(_)), "{e}");
    assert!(e.to_string().contains("enclosed"), "{e}");
    // The ring opens: the cost-to-go is back, and the patience starts over.
    let open = ObstacleForecast {
        obstacles: f.obstacles[4..].to_vec(),
        ..f.clone()
    };
    let obs = Observation {
        forecast: &open,
        ..at(2.1)
    };
    assert!(g.update(&settings, &m, &obs).expect("reachable").is_some());
    assert!(g.update(&settings, &m, &at(2.2)).expect("patience again").is_none());
    // With no patience the first enclosed call is the error.
    let strict = GlobalGuideSettings {
        enclosed_patience: 0.0,
        ..geodesic()
    };
    assert!(GeodesicGuide::default().update(&strict, &m, &at(0.0)).is_err());
}

#[test]
fn the_subgoal_and_the_reference_go_around_the_wall() {
    let (m, f) = (mission(), wall_forecast());
    let p0 = [3.5, 6.5];
    let obs = Observation {
        time: 0.0,
        position: &p0,
        goal: &[9.0, 6.5],
        forecast: &f,
    };
    let c = GeodesicGuide::default()
        .update(&geodesic(), &m, &obs)
        .expect("reachable")
        .expect("a cost-to-go");
    let sub = subgoal(&c, &p0, 2.56);
    // The passage is at the bottom: the subgoal is below the start, not toward the goal.
    assert!(sub[1] < 5.0 && sub[0] < 5.0, "{sub:?}");
    assert!((petrel_core::geometry::dist(&sub, &p0) - 2.56).abs() < 0.1, "{sub:?}");
    // Within reach, the subgoal is the goal.
    assert_eq!(subgoal(&c, &[8.0, 6.5], 2.56), vec![9.0, 6.5]);
    let r = geodesic_reference(&c, &p0, H, 0.1, 1.0, 1.0);
    assert!(r.max_control() <= 1.0 + 1e-12);
    assert!(r.dynamics_residual() < 1e-9);
    assert_eq!(r.position(0), &p0);
    assert!(r.position(H)[1] < 4.0, "{:?}", r.position(H));
}

#[cfg(feature = "diffusion")]
#[test]
fn petrel_has_the_guide_and_the_paper_presets_do_not() {
    use petrel_core::diffusion::presets::{preset, DIFFUSION_PLANNERS};
    assert_eq!(preset("petrel").expect("petrel").guide.kind, GuideKind::Geodesic);
    for name in DIFFUSION_PLANNERS.iter().filter(|n| **n != "petrel") {
        assert_eq!(
            preset(name).expect("a preset").guide.kind,
            GuideKind::Euclidean,
            "{name}"
        );
    }
    assert!(petrel_core::registry::planner_names().contains(&"petrel"));
}

#[test]
fn the_guide_is_a_table_or_just_its_kind() {
    use petrel_core::mpc_only::MpcOnlySettings;
    let bare: MpcOnlySettings = toml::from_str(r#"guide = "geodesic""#).unwrap();
    assert_eq!(bare.guide.kind, GuideKind::Geodesic);
    assert_eq!(bare.guide.reach, MpcOnlySettings::default().guide.reach);
    let table: MpcOnlySettings = toml::from_str("[guide]\nkind = \"geodesic\"\nreach = 0.5").unwrap();
    assert_eq!((table.guide.kind, table.guide.reach), (GuideKind::Geodesic, 0.5));
    // A wrong kind or field is named.
    let e = toml::from_str::<MpcOnlySettings>(r#"guide = "straight""#).unwrap_err();
    assert!(e.to_string().contains("straight"), "{e}");
    let e = toml::from_str::<MpcOnlySettings>("[guide]\nreech = 0.5").unwrap_err();
    assert!(e.to_string().contains("reech"), "{e}");
    // Written back as a table, read back the same.
    let text = toml::to_string(&table).unwrap();
    assert_eq!(toml::from_str::<MpcOnlySettings>(&text).unwrap(), table);
}
