//! Other drones as obstacles: every drone of a fleet publishes its state
//! estimate, and each drone's tracker forecasts the others from theirs —
//! constant velocity from the estimate, with an uncertainty that grows with
//! the estimate's age and along the horizon (a peer replans every period, so
//! its velocity is known now and guessed later). Their tracks get ids from
//! [`PEER_ID_BASE`] on, so nothing mistakes a hovering drone for part of the
//! static structure (the global guide's cost-to-go leaves them out).

use crate::geometry::dist;
use crate::prediction::PredictedObstacle;
use crate::scenario::{Scenario, TrialWorld};
use crate::settings::{non_negative, positive, SettingsError};
use serde::{Deserialize, Serialize};

/// Track ids of other drones start here (the scenario's obstacles and the
/// associating tracker's tracks stay far below).
pub const PEER_ID_BASE: usize = 1_000_000;

/// Whether a track is another drone of the fleet.
pub fn is_peer(id: usize) -> bool {
    id >= PEER_ID_BASE
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PeerSettings {
    /// The peers' body radius (m): the fleet's drones are alike.
    pub radius: f64,
    /// Position std at the estimate's time (m).
    pub sigma0: f64,
    /// How fast the std grows, per second of the estimate's age and of the
    /// horizon (m/s): about how far a peer strays from its current velocity.
    pub sigma_rate: f64,
    /// An estimate older than this (s) is dropped: the peer is gone.
    pub max_age: f64,
}

impl Default for PeerSettings {
    fn default() -> Self {
        PeerSettings {
            radius: 0.2,
            sigma0: 0.02,
            sigma_rate: 0.1,
            max_age: 1.0,
        }
    }
}

impl PeerSettings {
    pub fn validate(&self) -> Result<(), SettingsError> {
        positive("radius", self.radius)?;
        non_negative("sigma0", self.sigma0)?;
        non_negative("sigma_rate", self.sigma_rate)?;
        positive("max_age", self.max_age)
    }
}

#[derive(Clone, Debug)]
struct Peer {
    name: String,
    time: f64,
    position: Vec<f64>,
    velocity: Vec<f64>,
}

/// The latest estimate of every other drone.
#[derive(Clone, Debug)]
pub struct PeerTracks {
    settings: PeerSettings,
    dim: usize,
    /// In the order first heard of: a peer keeps its id.
    peers: Vec<Peer>,
}

impl PeerTracks {
    pub fn new(settings: PeerSettings, dim: usize) -> Self {
        PeerTracks {
            settings,
            dim,
            peers: Vec::new(),
        }
    }

    /// Peer `name`'s estimate at `time`. Returns false (and keeps nothing)
    /// when it is not of this dimension, not finite, or older than the last.
    pub fn observe(&mut self, name: &str, time: f64, position: &[f64], velocity: &[f64]) -> bool {
        let ok = position.len() == self.dim
            && velocity.len() == self.dim
            && time.is_finite()
            && position.iter().chain(velocity).all(|x| x.is_finite());
        if !ok {
            return false;
        }
        match self.peers.iter_mut().find(|p| p.name == name) {
            Some(p) if time < p.time => false,
            Some(p) => {
                p.time = time;
                p.position = position.to_vec();
                p.velocity = velocity.to_vec();
                true
            }
            None => {
                self.peers.push(Peer {
                    name: name.to_string(),
                    time,
                    position: position.to_vec(),
                    velocity: velocity.to_vec(),
                });
                true
            }
        }
    }

    /// How many peers have an estimate no older than the limit at `time`.
    pub fn live(&self, time: f64) -> usize {
        self.peers.iter().filter(|p| self.fresh(p, time)).count()
    }

    fn fresh(&self, p: &Peer, time: f64) -> bool {
        (time - p.time).abs() <= self.settings.max_age
    }

    /// Every live peer over `horizon` steps of `dt` from `time`.
    pub fn forecast(&self, time: f64, horizon: usize, dt: f64) -> Vec<PredictedObstacle> {
        let s = &self.settings;
        self.peers
            .iter()
            .enumerate()
            .filter(|(_, p)| self.fresh(p, time))
            .map(|(i, p)| {
                let mut centers = Vec::with_capacity((horizon + 1) * self.dim);
                let mut sigma = Vec::with_capacity(horizon + 1);
                for k in 0..=horizon {
                    // Ahead of the estimate by its age and k steps (an
                    // estimate newer than the forecast's time goes back).
                    let age = time - p.time;
                    let ahead = age + k as f64 * dt;
                    centers.extend(p.position.iter().zip(&p.velocity).map(|(x, v)| x + v * ahead));
                    sigma.push(s.sigma0 + s.sigma_rate * (age.abs() + k as f64 * dt));
                }
                PredictedObstacle {
                    id: PEER_ID_BASE + i,
                    radius: s.radius,
                    centers,
                    sigma,
                }
            })
            .collect()
    }
}

/// Why a fleet cannot be laid out on a scenario.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FleetError {
    #[error("a fleet needs at least one drone")]
    NoDrones,
    #[error("drone spacing {spacing} m is less than two drone radii plus the margin ({need:.2} m): the drones would start in each other's keep-out")]
    TooClose { spacing: f64, need: f64 },
    #[error("drone {drone}'s {what} {point:?} is outside the workspace (shrunk by the drone's radius): use fewer drones or a smaller --drone-spacing")]
    OutsideWorkspace {
        drone: usize,
        what: &'static str,
        point: Vec<f64>,
    },
    #[error("drone {drone}'s {what} {point:?} is {clearance:.2} m from obstacle {obstacle} at t = 0, inside its keep-out (margin {margin} m): use fewer drones or another --drone-spacing")]
    OnObstacle {
        drone: usize,
        what: &'static str,
        point: Vec<f64>,
        obstacle: usize,
        clearance: f64,
        margin: f64,
    },
}

/// A drone's start and goal.
pub type Lane = (Vec<f64>, Vec<f64>);

/// Starts and goals of an `n`-drone fleet on a scenario's trial (drone i
/// at index i): lanes through the trial's start and goal parallel to the
/// task's start→goal line, `spacing` apart across it (horizontally in 3D)
/// and centred on the trial's, every second
/// drone flying its lane the other way (goal to start), so neighbours meet
/// head-on when they swerve. A fleet of one flies the trial itself.
pub fn fleet_lanes(scenario: &Scenario, world: &TrialWorld, n: usize, spacing: f64) -> Result<Vec<Lane>, FleetError> {
    if n == 0 {
        return Err(FleetError::NoDrones);
    }
    let (r, margin) = (scenario.robot.radius, scenario.safety.margin);
    let need = 2.0 * r + margin;
    if n > 1 && (spacing.is_nan() || spacing < need) {
        return Err(FleetError::TooClose { spacing, need });
    }
    let (s, g) = (&world.start, &world.goal);
    // Across the task's own line (not the trial's jittered one).
    let along: Vec<f64> = scenario
        .task
        .goal
        .iter()
        .zip(&scenario.task.start)
        .map(|(a, b)| a - b)
        .collect();
    let mut across = vec![0.0; s.len()];
    across[0] = -along[1];
    across[1] = along[0];
    let norm = (across[0] * across[0] + across[1] * across[1]).sqrt();
    if norm < 1e-9 {
        across[0] = 1.0;
        across[1] = 0.0;
    } else {
        across[0] /= norm;
        across[1] /= norm;
    }
    let inset = r;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let offset = (i as f64 - (n - 1) as f64 / 2.0) * spacing;
        let shift = |p: &[f64]| -> Vec<f64> { p.iter().zip(&across).map(|(x, a)| x + offset * a).collect() };
        let (a, b) = (shift(s), shift(g));
        let (start, goal) = if i % 2 == 0 { (a, b) } else { (b, a) };
        // A fleet of one flies the trial itself, as `petrel run` would.
        if n == 1 {
            out.push((start, goal));
            break;
        }
        for (what, point) in [("start", &start), ("goal", &goal)] {
            let inside = point
                .iter()
                .zip(&scenario.safety.bounds_min)
                .zip(&scenario.safety.bounds_max)
                .all(|((x, lo), hi)| *x >= lo + inset && *x <= hi - inset);
            if !inside {
                return Err(FleetError::OutsideWorkspace {
                    drone: i,
                    what,
                    point: point.clone(),
                });
            }
            for (j, o) in world.obstacles.iter().enumerate() {
                let clearance = dist(point, &o.motion.reference(0.0).0) - r - o.radius;
                if clearance < margin {
                    return Err(FleetError::OnObstacle {
                        drone: i,
                        what,
                        point: point.clone(),
                        obstacle: j,
                        clearance,
                        margin,
                    });
                }
            }
        }
        out.push((start, goal));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(text: &str) -> Scenario {
        Scenario::parse(text, "open.toml").expect("a valid scenario")
    }

    const OPEN: &str = r#"
name = "open"
dim = 2
dt = 0.1
max_steps = 100
[robot]
radius = 0.2
u_max = 1.0
[task]
start = [1.0, 5.0]
goal = [9.0, 5.0]
goal_tolerance = 0.3
[safety]
margin = 0.2
bounds_min = [0.0, 0.0]
bounds_max = [10.0, 10.0]
[sensing]
position_noise = 0.0
[[obstacle]]
kind = "static"
center = [5.0, 5.0]
radius = 0.5
"#;

    #[test]
    fn a_fleet_flies_parallel_lanes_in_alternating_directions() {
        let sc = scenario(OPEN);
        let (world, _) = sc.draw_trial(0, 0);
        let one = fleet_lanes(&sc, &world, 1, 1.0).unwrap();
        assert_eq!(one, vec![(world.start.clone(), world.goal.clone())]);
        let four = fleet_lanes(&sc, &world, 4, 1.0).unwrap();
        let ys: Vec<f64> = four.iter().map(|(s, _)| s[1]).collect();
        assert_eq!(ys, vec![3.5, 4.5, 5.5, 6.5]);
        assert_eq!(four[0].0[0], 1.0);
        assert_eq!(four[1].0[0], 9.0, "the second drone flies the other way");
        assert_eq!(four[1].1, vec![1.0, 4.5]);
    }

    #[test]
    fn a_fleet_that_does_not_fit_is_refused_naming_the_drone() {
        let sc = scenario(OPEN);
        let (world, _) = sc.draw_trial(0, 0);
        assert_eq!(fleet_lanes(&sc, &world, 0, 1.0), Err(FleetError::NoDrones));
        assert!(matches!(
            fleet_lanes(&sc, &world, 2, 0.3),
            Err(FleetError::TooClose { .. })
        ));
        let e = fleet_lanes(&sc, &world, 12, 1.0).unwrap_err();
        assert!(matches!(e, FleetError::OutsideWorkspace { drone: 0, .. }), "{e}");
        assert!(e.to_string().contains("--drone-spacing"), "{e}");
        // A lane whose end is on the obstacle is refused (drone 1 flies
        // the middle lane back to its start, 0.5 m from the centre).
        let mut on = world.clone();
        on.start = vec![5.0, 4.5];
        on.goal = vec![5.0, 9.0];
        let e = fleet_lanes(&sc, &on, 3, 1.0).unwrap_err();
        assert!(
            matches!(
                e,
                FleetError::OnObstacle {
                    drone: 1,
                    obstacle: 0,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn a_peer_is_forecast_at_constant_velocity_from_its_estimate_with_growing_uncertainty() {
        let mut t = PeerTracks::new(PeerSettings::default(), 2);
        assert!(t.observe("d2", 1.0, &[1.0, 2.0], &[0.5, 0.0]));
        // The tracker forecasts at 1.1 s: the estimate is 0.1 s old.
        let f = t.forecast(1.1, 4, 0.1);
        assert_eq!(f.len(), 1);
        let o = &f[0];
        assert_eq!(o.id, PEER_ID_BASE);
        assert!(is_peer(o.id));
        assert_eq!(o.centers.len(), 5 * 2);
        assert!((o.centers[0] - 1.05).abs() < 1e-12, "{:?}", o.centers);
        assert!((o.centers[8] - (1.0 + 0.5 * 0.5)).abs() < 1e-12, "{:?}", o.centers);
        assert!((o.centers[9] - 2.0).abs() < 1e-12);
        assert!((o.sigma[0] - (0.02 + 0.1 * 0.1)).abs() < 1e-12);
        assert!(o.sigma.windows(2).all(|w| w[1] > w[0]), "{:?}", o.sigma);
        // An estimate newer than the forecast's time is taken back to it.
        assert!(t.observe("d2", 1.2, &[1.1, 2.0], &[0.5, 0.0]));
        let f = t.forecast(1.1, 4, 0.1);
        assert!((f[0].centers[0] - 1.05).abs() < 1e-12, "{:?}", f[0].centers);
        assert!((f[0].sigma[0] - (0.02 + 0.1 * 0.1)).abs() < 1e-12);
    }

    #[test]
    fn stale_older_and_malformed_estimates_are_not_kept() {
        let mut t = PeerTracks::new(PeerSettings::default(), 2);
        assert!(t.observe("d2", 1.0, &[0.0, 0.0], &[0.0, 0.0]));
        assert!(!t.observe("d2", 0.5, &[9.0, 9.0], &[0.0, 0.0]), "older than the last");
        assert!(!t.observe("d3", 1.0, &[f64::NAN, 0.0], &[0.0, 0.0]));
        assert!(!t.observe("d3", 1.0, &[0.0, 0.0, 0.0], &[0.0, 0.0, 0.0]), "3D in 2D");
        assert!(t.observe("d4", 1.0, &[3.0, 0.0], &[0.0, 0.0]));
        assert_eq!(t.live(1.5), 2);
        let f = t.forecast(1.5, 2, 0.1);
        assert_eq!(f[0].centers[..2], [0.0, 0.0]);
        // d4 keeps the id of the second peer heard of.
        assert_eq!(f[1].id, PEER_ID_BASE + 1);
        // More than max_age later, both are gone.
        assert_eq!(t.live(2.5), 0);
        assert!(t.forecast(2.5, 2, 0.1).is_empty());
    }
}
