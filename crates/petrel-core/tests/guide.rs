//! The cost-to-go of the global guide against analytic geodesics (free space:
//! the Euclidean distance; one disc or sphere in the way: tangent segment,
//! arc, tangent segment), its gradient against finite differences, its path,
//! and the refusals (goal outside, goal in an obstacle, start enclosed).

use petrel_core::geometry::dist;
use petrel_core::guide::{CostToGo, GuideError, GuideSettings, GuideSolver, Unreachable};
use petrel_core::scenario::{ObstacleKind, Scenario};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const INFLATION: f64 = 0.4; // robot radius 0.2 + margin 0.2

fn settings(solver: GuideSolver) -> GuideSettings {
    GuideSettings {
        solver,
        ..GuideSettings::default()
    }
}

/// The fixture: a 10 m box (square or cube), one obstacle of radius 1.0 at the
/// centre (1.4 m once inflated), the goal 3.5 m to its +x side.
fn one_ball(dim: usize, solver: GuideSolver) -> (CostToGo, Vec<f64>, f64) {
    let c = vec![5.0; dim];
    let mut goal = vec![5.0; dim];
    goal[0] = 8.5;
    let g = CostToGo::build(
        &vec![0.0; dim],
        &vec![10.0; dim],
        &[(c.clone(), 1.0)],
        INFLATION,
        &goal,
        &settings(solver),
    )
    .unwrap();
    (g, c, 1.0 + INFLATION)
}

/// The shortest path from `a` to `b` (both outside the ball `|x - c| < R`):
/// the segment if it misses the ball, else, in the plane of `a`, `b`, `c`,
/// `sqrt(|a-c|^2 - R^2) + sqrt(|b-c|^2 - R^2) + R * (phi - acos(R/|a-c|) - acos(R/|b-c|))`
/// with `phi` the angle between `a - c` and `b - c` (two tangent segments
/// and the arc between the tangent points).
fn geodesic_around_ball(a: &[f64], b: &[f64], c: &[f64], r: f64) -> f64 {
    let ab: Vec<f64> = a.iter().zip(b).map(|(x, y)| y - x).collect();
    let ac: Vec<f64> = a.iter().zip(c).map(|(x, y)| y - x).collect();
    let ab2: f64 = ab.iter().map(|x| x * x).sum();
    let t = (ab.iter().zip(&ac).map(|(x, y)| x * y).sum::<f64>() / ab2).clamp(0.0, 1.0);
    let closest: Vec<f64> = a.iter().zip(&ab).map(|(x, d)| x + t * d).collect();
    if dist(&closest, c) >= r - 1e-9 {
        return ab2.sqrt();
    }
    let (da, db) = (dist(a, c), dist(b, c));
    let cos_phi = a.iter().zip(b).zip(c).map(|((x, y), z)| (x - z) * (y - z)).sum::<f64>() / (da * db);
    let phi = cos_phi.clamp(-1.0, 1.0).acos();
    // Clamped for points on the sphere up to rounding.
    let theta = phi - (r / da).min(1.0).acos() - (r / db).min(1.0).acos();
    if theta <= 0.0 {
        return ab2.sqrt(); // the segment only grazes the sphere
    }
    (da * da - r * r).max(0.0).sqrt() + (db * db - r * r).max(0.0).sqrt() + r * theta
}

fn random_point(rng: &mut ChaCha8Rng, dim: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..dim).map(|_| rng.random_range(lo..hi)).collect()
}

/// Largest and mean error of `T` against the analytic geodesic at `count`
/// random free points at least 0.3 m from the goal.
fn errors(g: &CostToGo, truth: impl Fn(&[f64]) -> Option<f64>, count: usize, seed: u64) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut worst, mut sum, mut n) = (0.0f64, 0.0, 0);
    while n < count {
        let p = random_point(&mut rng, g.dim(), 0.0, 10.0);
        if dist(&p, g.goal()) < 0.3 {
            continue;
        }
        let Some(t) = truth(&p) else { continue };
        let e = (g.value(&p) - t).abs();
        worst = worst.max(e);
        sum += e;
        n += 1;
    }
    (worst, sum / count as f64)
}

fn free_space(dim: usize, solver: GuideSolver) -> CostToGo {
    let mut goal = vec![5.0; dim];
    goal[0] = 7.3;
    goal[1] = 3.1;
    CostToGo::build(&vec![0.0; dim], &vec![10.0; dim], &[], 0.0, &goal, &settings(solver)).unwrap()
}

// ---- value against the analytic cases -----------------------------------

#[test]
fn free_space_value_is_the_euclidean_distance() {
    // 2D, h = 0.05, distances up to 9 m: second-order fast marching within
    // 0.02 m (0.4 h), first order within 0.08 m (1.6 h: its error grows like
    // h log(r/h) from the point source); 8-connected Dijkstra's metrication
    // error (up to 8 % of the distance at 22.5 deg off an axis) is several
    // times larger and both must beat it.
    let fmm = free_space(2, GuideSolver::FastMarching);
    let dij = free_space(2, GuideSolver::Dijkstra);
    let euclid = |g: &CostToGo| {
        let goal = g.goal().to_vec();
        move |p: &[f64]| Some(dist(p, &goal))
    };
    let (w_f, m_f) = errors(&fmm, euclid(&fmm), 2000, 1);
    let (w_d, m_d) = errors(&dij, euclid(&dij), 2000, 1);
    let fmm2 = free_space(2, GuideSolver::FastMarching2);
    let (w_2, m_2) = errors(&fmm2, euclid(&fmm2), 2000, 1);
    eprintln!(
        "2D free: fmm max {w_f:.4} mean {m_f:.4}; fmm2 max {w_2:.4} mean {m_2:.4}; dijkstra max {w_d:.4} mean {m_d:.4}"
    );
    assert!(w_f < 0.08 && m_f < 0.04, "fmm: max {w_f}, mean {m_f}");
    assert!(w_2 < 0.02 && m_2 < 0.01, "fmm2: max {w_2}, mean {m_2}");
    assert!(
        w_d > 2.0 * w_f && m_d > 2.0 * m_f,
        "dijkstra max {w_d} mean {m_d} vs fmm {w_f} {m_f}"
    );
}

#[test]
fn one_disc_value_is_tangent_arc_tangent() {
    // 2D, h = 0.05. Besides the solver's own error, the blocked set is the
    // disc sampled at the nodes (resolved to ~h), and the largest errors sit
    // just behind the disc, where the geodesic hugs a quarter of it: there
    // second-order marching converges like h (0.13, 0.077, 0.040 m at h =
    // 0.05, 0.025, 0.0125), first order more slowly (0.26, 0.17 m).
    let mut measured = Vec::new();
    for (solver, max_tol, mean_tol) in [
        (GuideSolver::FastMarching2, 0.15, 0.02),
        (GuideSolver::FastMarching, 0.30, 0.07),
        (GuideSolver::Dijkstra, 0.80, 0.35),
    ] {
        let (g, c, r) = one_ball(2, solver);
        let goal = g.goal().to_vec();
        let truth = |p: &[f64]| (dist(p, &c) >= r).then(|| geodesic_around_ball(p, &goal, &c, r));
        let (worst, mean) = errors(&g, truth, 2000, 2);
        eprintln!("2D disc {solver:?}: max {worst:.4} mean {mean:.4}");
        measured.push((solver, worst, mean, max_tol, mean_tol));
    }
    for (solver, worst, mean, max_tol, mean_tol) in &measured {
        assert!(
            worst < max_tol && mean < mean_tol,
            "{solver:?}: max {worst}, mean {mean}"
        );
    }
    // The default is the most accurate.
    assert!(measured[0].1 < measured[1].1 && measured[0].2 < measured[1].2 && measured[1].2 < measured[2].2);
    // Directly behind the disc the detour is long: a point with 7 m of
    // straight line has 7.77 m of geodesic.
    let (g, c, r) = one_ball(2, GuideSolver::FastMarching2);
    let p = [1.5, 5.0];
    let exact = geodesic_around_ball(&p, g.goal(), &c, r);
    assert!((exact - 7.0).abs() > 0.5, "the fixture must make a detour: {exact}");
    assert!((g.value(&p) - exact).abs() < 0.15, "{} vs {exact}", g.value(&p));
}

#[test]
fn one_sphere_value_in_3d() {
    // 3D, h = 0.1: the 2D case's tolerances in grid spacings (the largest
    // error, 0.25 m, again just behind the sphere).
    let (g, c, r) = one_ball(3, GuideSolver::FastMarching2);
    let goal = g.goal().to_vec();
    let truth = |p: &[f64]| (dist(p, &c) >= r).then(|| geodesic_around_ball(p, &goal, &c, r));
    let (worst, mean) = errors(&g, truth, 2000, 3);
    eprintln!("3D sphere fmm: max {worst:.4} mean {mean:.4}");
    assert!(worst < 0.3 && mean < 0.03, "max {worst}, mean {mean}");
    let p = [1.5, 5.0, 5.0];
    let exact = geodesic_around_ball(&p, &goal, &c, r);
    assert!((g.value(&p) - exact).abs() < 0.3, "{} vs {exact}", g.value(&p));
}

// ---- gradient -------------------------------------------------------------

/// Central differences of `T` against `gradient` at `count` random points of
/// `[lo, hi]^dim` (free, in obstacles or outside the box by the choice of
/// the range), skipping points within `2 eps` of a cell face, where the
/// interpolant's gradient jumps.
fn check_gradient(g: &CostToGo, lo: f64, hi: f64, count: usize, seed: u64, want_free: bool) -> usize {
    let eps = 1e-6;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut checked, mut tries) = (0, 0);
    while checked < count {
        tries += 1;
        assert!(tries < 100 * count, "could not draw the points");
        let p = random_point(&mut rng, g.dim(), lo, hi);
        let free = g.distance_from(&p).is_ok();
        if free != want_free {
            continue;
        }
        let near_face = (0..g.dim()).any(|a| {
            let s = p[a] / g.spacing()[a]; // the boxes start at 0
            let f = s - s.floor();
            f.min(1.0 - f) * g.spacing()[a] < 2.0 * eps
        }) || p.iter().any(|x| x.abs() < 2.0 * eps || (x - 10.0).abs() < 2.0 * eps);
        if near_face {
            continue;
        }
        let grad = g.gradient(&p);
        for a in 0..g.dim() {
            let mut q = p.clone();
            q[a] += eps;
            let up = g.value(&q);
            q[a] -= 2.0 * eps;
            let down = g.value(&q);
            let fd = (up - down) / (2.0 * eps);
            assert!(
                (fd - grad[a]).abs() < 1e-6,
                "at {p:?} axis {a}: analytic {} vs fd {fd}",
                grad[a]
            );
        }
        checked += 1;
    }
    checked
}

fn cluttered(dim: usize) -> CostToGo {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut obstacles = Vec::new();
    let mut goal = vec![5.0; dim];
    goal[0] = 9.0;
    while obstacles.len() < 12 {
        let c = random_point(&mut rng, dim, 1.0, 9.0);
        let r = rng.random_range(0.3..0.9);
        if dist(&c, &goal) > r + INFLATION + 0.2 {
            obstacles.push((c, r));
        }
    }
    CostToGo::build(
        &vec![0.0; dim],
        &vec![10.0; dim],
        &obstacles,
        INFLATION,
        &goal,
        &GuideSettings::default(),
    )
    .unwrap()
}

#[test]
fn gradient_matches_finite_differences_2d() {
    let g = cluttered(2);
    assert_eq!(check_gradient(&g, 0.0, 10.0, 1000, 11, true), 1000);
    // Inside the inflated obstacles (the extended field) and outside the box.
    assert_eq!(check_gradient(&g, 0.0, 10.0, 200, 12, false), 200);
    assert_eq!(check_gradient(&g, -3.0, 13.0, 500, 13, false), 500);
}

#[test]
fn gradient_matches_finite_differences_3d() {
    let g = cluttered(3);
    assert_eq!(check_gradient(&g, 0.0, 10.0, 500, 21, true), 500);
    assert_eq!(check_gradient(&g, -3.0, 13.0, 300, 22, false), 300);
}

#[test]
fn gradient_is_the_unit_direction_away_from_the_goal_in_free_space() {
    // |grad T| = 1 along the straight line from the goal. The multilinear
    // interpolant of a cone has an O(h/d) gradient error at distance d, on
    // top of the solver's: within 0.03 + h/d in norm and in angle (rad),
    // from 0.5 m on.
    for dim in [2, 3] {
        let g = free_space(dim, GuideSolver::FastMarching2);
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let mut n = 0;
        while n < 500 {
            let p = random_point(&mut rng, dim, 0.0, 10.0);
            let d = dist(&p, g.goal());
            if d < 0.5 {
                continue;
            }
            let grad = g.gradient(&p);
            let norm = grad.iter().map(|x| x * x).sum::<f64>().sqrt();
            let cos = grad
                .iter()
                .zip(&p)
                .zip(g.goal())
                .map(|((gr, x), y)| gr * (x - y))
                .sum::<f64>()
                / (norm * d);
            let tol = 0.03 + g.spacing()[0] / d;
            assert!((norm - 1.0).abs() < tol, "{dim}D at {p:?}: |grad| = {norm}");
            assert!(
                cos.min(1.0).acos() < tol,
                "{dim}D at {p:?}: angle = {}",
                cos.min(1.0).acos()
            );
            n += 1;
        }
    }
}

#[test]
fn free_points_on_the_inflated_boundary_are_finite() {
    // The drone may sit exactly at the inflated boundary: its cell has
    // blocked corners, whose values come from the extension.
    let (g, c, r) = one_ball(2, GuideSolver::FastMarching2);
    for k in 0..720 {
        let th = k as f64 * std::f64::consts::PI / 360.0;
        let p = [c[0] + r * th.cos(), c[1] + r * th.sin()]; // clearance 0 up to rounding
        let v = g.value(&p);
        let grad = g.gradient(&p);
        assert!(v.is_finite() && grad.iter().all(|x| x.is_finite()), "{p:?}");
        assert!(g.distance_from(&p).is_ok(), "{p:?}");
        // The solver's 0.14 m behind the disc, plus the blocked corners of
        // the point's cell, which carry their nearest free node's value plus
        // up to a cell diagonal (0.07 m).
        let exact = geodesic_around_ball(&p, g.goal(), &c, r);
        assert!((v - exact).abs() < 0.22, "{p:?}: {v} vs {exact}");
    }
}

// ---- the path and its subgoal ---------------------------------------------

#[test]
fn path_follows_the_geodesic_and_stays_free() {
    for dim in [2, 3] {
        let (g, c, r) = one_ball(dim, GuideSolver::FastMarching2);
        let mut start = vec![5.0; dim];
        start[0] = 1.5;
        start[1] = 5.3;
        let exact = geodesic_around_ball(&start, g.goal(), &c, r);
        let path = g.path(&start, 100.0);
        assert_eq!(path.first().unwrap(), &start);
        assert_eq!(path.last().unwrap(), g.goal(), "{dim}D: the path must reach the goal");
        let len: f64 = path.windows(2).map(|w| dist(&w[0], &w[1])).sum();
        let step = 0.5 * g.spacing()[0];
        assert!(path.windows(2).all(|w| dist(&w[0], &w[1]) <= step + 1e-9));
        // The descent follows the geodesic to about one grid spacing per
        // few metres.
        let tol = 2.0 * g.spacing()[0] + 0.01 * exact;
        assert!((len - exact).abs() < tol, "{dim}D: path {len} vs geodesic {exact}");
        for p in &path {
            assert!(dist(p, &c) >= r - 1e-9, "{dim}D: {p:?} inside");
        }
        // T decreases along the path (by ~1 per metre).
        for w in path.windows(2) {
            assert!(g.value(&w[1]) < g.value(&w[0]) + 1e-9);
        }
        // The subgoal 3.2 m along it is on it, 3.2 m of arc away.
        let sub = g.point_along(&start, 3.2);
        let arc: f64 = g.path(&start, 3.2).windows(2).map(|w| dist(&w[0], &w[1])).sum();
        assert!((arc - 3.2).abs() < 1e-9, "{arc}");
        assert!(dist(&sub, &start) <= 3.2 + 1e-9 && dist(&sub, &start) > 3.0);
        // Past the goal: the goal.
        assert_eq!(g.point_along(&start, exact + 1.0), g.goal());
    }
}

#[test]
fn subgoal_moves_smoothly_with_the_drone() {
    // The drone flies the first 2 m of its own geodesic in steps of 0.1 m
    // (one control period at 1 m/s): the subgoal 3.2 m ahead moves by about
    // as much, never jumps.
    let g = cluttered(2);
    let start = [0.8, 4.0];
    assert!(g.distance_from(&start).is_ok());
    let flight = g.path(&start, 2.0);
    let mut prev: Option<Vec<f64>> = None;
    let mut checked = 0;
    for p in flight.iter().step_by(4) {
        let sub = g.point_along(p, 3.2);
        if let Some(q) = &prev {
            let moved = dist(q, &sub);
            assert!(moved < 0.2, "the subgoal jumped by {moved} from {p:?}");
            checked += 1;
        }
        prev = Some(sub);
    }
    assert!(checked >= 15, "{checked}");
}

// ---- refusals -----------------------------------------------------------

/// Twelve overlapping discs on a ring of radius 1.5 around (3, 3): the inside
/// is enclosed; `gap` leaves one out.
fn ring(gap: bool) -> Vec<(Vec<f64>, f64)> {
    (0..12)
        .filter(|&k| !(gap && k == 0))
        .map(|k| {
            let th = k as f64 * std::f64::consts::TAU / 12.0;
            (vec![3.0 + 1.5 * th.cos(), 3.0 + 1.5 * th.sin()], 0.3)
        })
        .collect()
}

#[test]
fn enclosed_start_is_refused_and_its_open_twin_is_not() {
    let s = GuideSettings::default();
    let g = CostToGo::build(&[0.0, 0.0], &[10.0, 10.0], &ring(false), INFLATION, &[8.0, 8.0], &s).unwrap();
    let e = g.distance_from(&[3.0, 3.0]).unwrap_err();
    match &e {
        GuideError::StartUnreachable {
            reason: Unreachable::Enclosed { goal_region, free },
            ..
        } => assert!(goal_region < free),
        other => panic!("{other:?}"),
    }
    assert!(e.to_string().contains("enclosed by the inflated obstacles"), "{e}");
    // The descent from there ends (it cannot reach the goal).
    assert_ne!(g.path(&[3.0, 3.0], f64::MAX).last().unwrap(), &vec![8.0, 8.0]);
    // The values there are still finite (the extension), for a guidance
    // that samples there.
    assert!(g.value(&[3.0, 3.0]).is_finite());
    // The twin with a gap in the ring (at +x: 0.1 m, two grid cells, between
    // the inflated discs either side).
    let g = CostToGo::build(&[0.0, 0.0], &[10.0, 10.0], &ring(true), INFLATION, &[8.0, 8.0], &s).unwrap();
    let d = g.distance_from(&[3.0, 3.0]).unwrap();
    assert!(d > dist(&[3.0, 3.0], &[8.0, 8.0]) + 0.3, "{d}");
    assert_eq!(g.path(&[3.0, 3.0], 100.0).last().unwrap(), &vec![8.0, 8.0]);
}

#[test]
fn enclosed_goal_is_unreachable_from_outside() {
    let s = GuideSettings::default();
    let g = CostToGo::build(&[0.0, 0.0], &[10.0, 10.0], &ring(false), INFLATION, &[3.0, 3.0], &s).unwrap();
    let e = g.distance_from(&[8.0, 8.0]).unwrap_err();
    assert!(
        matches!(
            e,
            GuideError::StartUnreachable {
                reason: Unreachable::Enclosed { .. },
                ..
            }
        ),
        "{e}"
    );
    assert!(g.distance_from(&[3.2, 2.9]).is_ok());
}

#[test]
fn gap_narrower_than_the_grid_is_named() {
    // Two inflated discs 0.02 m apart at x = 5.025, between two node columns:
    // the start there is free but every node of its cell is blocked.
    let r = 1.0;
    let big = r + INFLATION;
    let obstacles = vec![(vec![5.025 - big - 0.01, 5.0], r), (vec![5.025 + big + 0.01, 5.0], r)];
    let g = CostToGo::build(
        &[0.0, 0.0],
        &[10.0, 10.0],
        &obstacles,
        INFLATION,
        &[9.0, 9.0],
        &GuideSettings::default(),
    )
    .unwrap();
    let e = g.distance_from(&[5.025, 5.0]).unwrap_err();
    assert!(
        matches!(
            e,
            GuideError::StartUnreachable {
                reason: Unreachable::NarrowerThanGrid { .. },
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("narrower than the grid spacing 0.05"), "{e}");
}

#[test]
fn goal_in_an_obstacle_is_refused_with_index_and_clearance() {
    let obstacles = vec![(vec![2.0, 2.0], 0.5), (vec![6.0, 6.0], 1.0)];
    let e = CostToGo::build(
        &[0.0, 0.0],
        &[10.0, 10.0],
        &obstacles,
        INFLATION,
        &[7.0, 6.0],
        &GuideSettings::default(),
    )
    .unwrap_err();
    match &e {
        GuideError::GoalInObstacle { index, clearance, .. } => {
            assert_eq!(*index, 1);
            assert!((clearance + 0.4).abs() < 1e-12, "{clearance}");
        }
        other => panic!("{other:?}"),
    }
    assert!(
        e.to_string().contains("inside obstacle 1") && e.to_string().contains("-0.400"),
        "{e}"
    );
    // Its twin on the inflated boundary is accepted.
    CostToGo::build(
        &[0.0, 0.0],
        &[10.0, 10.0],
        &obstacles,
        INFLATION,
        &[7.4, 6.0],
        &GuideSettings::default(),
    )
    .unwrap();
}

#[test]
fn goal_outside_the_workspace_and_bad_inputs_are_refused() {
    let s = GuideSettings::default();
    let e = CostToGo::build(
        &[0.0, 0.0, 0.0],
        &[10.0, 10.0, 5.0],
        &[],
        INFLATION,
        &[1.0, 1.0, 5.5],
        &s,
    )
    .unwrap_err();
    assert!(matches!(e, GuideError::GoalOutsideWorkspace { axis: 2, .. }), "{e}");
    let e = CostToGo::build(
        &[0.0, 0.0],
        &[10.0, 10.0],
        &[(vec![1.0], 0.3)],
        INFLATION,
        &[5.0, 5.0],
        &s,
    )
    .unwrap_err();
    assert!(e.to_string().contains("obstacles[0].center"), "{e}");
    let e = CostToGo::build(&[0.0], &[10.0], &[], INFLATION, &[5.0], &s).unwrap_err();
    assert!(matches!(e, GuideError::Input { .. }), "{e}");
    let bad = GuideSettings {
        resolution: Some(0.0),
        ..GuideSettings::default()
    };
    let e = CostToGo::build(&[0.0, 0.0], &[10.0, 10.0], &[], INFLATION, &[5.0, 5.0], &bad).unwrap_err();
    assert!(
        matches!(
            e,
            GuideError::Settings {
                field: "resolution",
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn start_outside_or_in_an_obstacle_is_refused() {
    let (g, _, _) = one_ball(2, GuideSolver::FastMarching2);
    let e = g.distance_from(&[5.0, 6.0]).unwrap_err();
    match e {
        GuideError::StartInObstacle { index, clearance, .. } => {
            assert_eq!(index, 0);
            assert!((clearance + 0.4).abs() < 1e-12);
        }
        other => panic!("{other:?}"),
    }
    let e = g.distance_from(&[-0.1, 6.0]).unwrap_err();
    assert!(matches!(e, GuideError::StartOutsideWorkspace { axis: 0, .. }), "{e}");
}

// ---- a scenario ---------------------------------------------------------

#[test]
fn public_scenarios_have_a_guide_from_start_to_goal() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios");
    for file in ["static.toml", "turbine-3d.toml"] {
        let s = Scenario::load(dir.join(file)).unwrap();
        let g = CostToGo::from_scenario(&s, &s.task.goal, &GuideSettings::default()).unwrap();
        let d = g.distance_from(&s.task.start).unwrap_or_else(|e| panic!("{file}: {e}"));
        let straight = dist(&s.task.start, &s.task.goal);
        assert!(d >= straight - 2.0 * g.spacing()[0], "{file}: {d} < {straight}");
        let path = g.path(&s.task.start, 4.0 * straight);
        assert_eq!(path.last().unwrap(), &s.task.goal, "{file}");
        let inflation = s.robot.radius + s.safety.margin;
        for p in &path {
            for o in &s.obstacles {
                if let ObstacleKind::Static { center } = &o.kind {
                    assert!(dist(p, center) >= o.radius + inflation - 1e-9, "{file}: {p:?}");
                }
            }
        }
        assert!(g.is_built_for(g.obstacles(), inflation, &s.task.goal, 0.0));
        assert!(!g.is_built_for(g.obstacles(), inflation, &s.task.start, 0.1));
    }
}
