//! The simulator: the drone integrates the commanded velocity as sent (a
//! command beyond `u_max` is recorded by the outcome checks, never clipped),
//! or, in a realistic scenario, reaches it with the first-order response of
//! `[robot] tau` while the wind of `[disturbance]` carries it;
//! orbit obstacles are double integrators tracking their reference with the PD
//! law, and obstacle measurements carry the scenario's noise. Every draw comes
//! from the trial's one generator.

use crate::geometry::dist;
use crate::scenario::{Motion, Scenario, TrialWorld};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// Integration sub-steps per control period for the obstacles' PD dynamics.
/// The outcome checks sample the obstacles at every one of them
/// ([`Simulator::last_step_obstacle_path`]), so this is also the judge's
/// sub-step count between knot points (`scenarios/FORMAT.md`).
pub const OBSTACLE_SUBSTEPS: usize = 20;

/// The first-order velocity response of time constant `tau` over `h`
/// seconds, as `(e^(-h/tau), 1 - e^(-h/tau))` (the second by `exp_m1`,
/// exact for a long `tau`); None when `tau` is 0 (the command at once).
pub(crate) fn lag_response(tau: f64, h: f64) -> Option<(f64, f64)> {
    (tau > 0.0).then(|| ((-h / tau).exp(), -(-h / tau).exp_m1()))
}

/// One axis flown for `h` seconds commanding `u` from velocity `v` through
/// the response `lag` of [`lag_response`]: the displacement, and the
/// velocity after.
pub(crate) fn lag_step(lag: Option<(f64, f64)>, tau: f64, u: f64, v: f64, h: f64) -> (f64, f64) {
    match lag {
        Some((e, one_minus_e)) => (u * h + (v - u) * tau * one_minus_e, u + (v - u) * e),
        None => (u * h, u),
    }
}

/// One noisy measurement of an obstacle's centre (ids are the scenario's
/// obstacle indices; the tracker service does its own association).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    pub id: usize,
    pub position: Vec<f64>,
    pub radius: f64,
}

#[derive(Clone, Debug)]
struct ObstacleState {
    p: Vec<f64>,
    v: Vec<f64>,
}

/// A running trial.
pub struct Simulator {
    pub world: TrialWorld,
    dim: usize,
    dt: f64,
    time: f64,
    steps: usize,
    drone: Vec<f64>,
    obstacles: Vec<ObstacleState>,
    /// The obstacles' true centres at the sub-steps of the last control
    /// period: `path[s][j]` at `t_k + s dt / OBSTACLE_SUBSTEPS`, s = 0..=N.
    path: Vec<Vec<Vec<f64>>>,
    /// The drone's positions at the same sub-steps.
    drone_path: Vec<Vec<f64>>,
    rng: ChaCha8Rng,
    noise: Option<Normal<f64>>,
    /// The drone's velocity (with `tau > 0` it lags the command).
    velocity: Vec<f64>,
    tau: f64,
    disturbance: crate::scenario::Disturbance,
    /// The gust's current value per axis (m/s).
    gust: Vec<f64>,
}

impl Simulator {
    /// Starts trial `(seed, trial)` of the scenario at t = 0.
    pub fn new(scenario: &Scenario, seed: u64, trial: u64) -> Self {
        let (world, rng) = scenario.draw_trial(seed, trial);
        Self::from_world(scenario, world, rng)
    }

    /// Starts from an already drawn world.
    pub fn from_world(scenario: &Scenario, world: TrialWorld, rng: ChaCha8Rng) -> Self {
        // An orbit obstacle starts on its reference, at the reference's velocity.
        let obstacles = world
            .obstacles
            .iter()
            .map(|o| {
                let (p, v) = o.motion.reference(0.0);
                ObstacleState { p, v }
            })
            .collect::<Vec<ObstacleState>>();
        let path = vec![obstacles.iter().map(|o| o.p.clone()).collect()];
        let drone_path = vec![world.start.clone()];
        let noise = (scenario.sensing.position_noise > 0.0)
            .then(|| Normal::new(0.0, scenario.sensing.position_noise).expect("validated noise"));
        let mut rng = rng;
        let disturbance = scenario.disturbance.clone();
        // The gust starts from its stationary distribution (no draw when
        // there is no gust: a calm scenario's draws are as before).
        let gust = if disturbance.gust > 0.0 {
            let n = Normal::new(0.0, disturbance.gust).expect("validated gust");
            (0..scenario.dim).map(|_| n.sample(&mut rng)).collect()
        } else {
            vec![0.0; scenario.dim]
        };
        Simulator {
            drone: world.start.clone(),
            world,
            dim: scenario.dim,
            dt: scenario.dt,
            time: 0.0,
            steps: 0,
            obstacles,
            path,
            drone_path,
            rng,
            noise,
            velocity: vec![0.0; scenario.dim],
            tau: scenario.robot.tau,
            disturbance,
            gust,
        }
    }

    /// Whether the drone flies exactly the commands (no lag, no wind).
    fn ideal(&self) -> bool {
        self.tau == 0.0 && self.disturbance.is_calm()
    }

    /// The drone's velocity now (the command it last flew when ideal; not
    /// kept by [`Simulator::step_to`], where a vehicle flies and neither the
    /// lag nor the wind is simulated).
    pub fn drone_velocity(&self) -> &[f64] {
        &self.velocity
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    pub fn steps(&self) -> usize {
        self.steps
    }

    pub fn drone_position(&self) -> &[f64] {
        &self.drone
    }

    /// The obstacles' true centres (for outcome checks and plots only: a
    /// planner sees [`Simulator::measure`]).
    pub fn obstacle_positions(&self) -> Vec<Vec<f64>> {
        self.obstacles.iter().map(|o| o.p.clone()).collect()
    }

    /// The obstacles' true centres along the last control period, at its
    /// `OBSTACLE_SUBSTEPS + 1` integration sub-steps from the previous knot
    /// (`[0]`) to the current one (`[OBSTACLE_SUBSTEPS]`): the true motion
    /// between knot points, as simulated. Before the first step, the
    /// current centres only.
    pub fn last_step_obstacle_path(&self) -> &[Vec<Vec<f64>>] {
        &self.path
    }

    /// The drone's positions at the same sub-steps as
    /// [`Simulator::last_step_obstacle_path`]: on a line within a period, or
    /// on two when the command changed within it ([`Simulator::step_split`]).
    pub fn last_step_drone_path(&self) -> &[Vec<f64>] {
        &self.drone_path
    }

    /// Noisy measurements of every obstacle's centre.
    pub fn measure(&mut self) -> Vec<Measurement> {
        let mut out = Vec::with_capacity(self.obstacles.len());
        for (id, (o, inst)) in self.obstacles.iter().zip(&self.world.obstacles).enumerate() {
            let position = match &self.noise {
                Some(n) => o.p.iter().map(|x| x + n.sample(&mut self.rng)).collect(),
                None => o.p.clone(),
            };
            out.push(Measurement {
                id,
                position,
                radius: inst.radius,
            });
        }
        out
    }

    /// Applies the velocity command for one control period.
    pub fn step(&mut self, command: &[f64]) {
        self.step_split(command, command, 0.0);
    }

    /// One control period flown with `first` for `switch` seconds
    /// (`0 <= switch <= dt`), then with `second`: a command that takes effect
    /// part-way through the period (a planner's latency).
    pub fn step_split(&mut self, first: &[f64], second: &[f64], switch: f64) {
        assert_eq!(first.len(), self.dim, "command has the wrong dimension");
        assert_eq!(second.len(), self.dim, "command has the wrong dimension");
        let switch = switch.clamp(0.0, self.dt);
        if !self.ideal() {
            self.fly_realistic(first, second, switch);
            self.advance_obstacles();
            return;
        }
        self.velocity.copy_from_slice(second);
        let from = self.drone.clone();
        // Position at time `tau` into the period.
        let at = |tau: f64| -> Vec<f64> {
            (0..from.len())
                .map(|a| {
                    if switch <= 0.0 {
                        from[a] + tau * second[a]
                    } else if tau <= switch {
                        from[a] + tau * first[a]
                    } else {
                        from[a] + switch * first[a] + (tau - switch) * second[a]
                    }
                })
                .collect()
        };
        let h = self.dt / OBSTACLE_SUBSTEPS as f64;
        self.drone_path.clear();
        self.drone_path
            .extend((0..=OBSTACLE_SUBSTEPS).map(|s| at(s as f64 * h)));
        self.drone = if switch <= 0.0 {
            // Exactly as one command integrates (`p + dt u`).
            from.iter().zip(second).map(|(p, u)| p + self.dt * u).collect()
        } else {
            at(self.dt)
        };
        self.drone_path[OBSTACLE_SUBSTEPS] = self.drone.clone();
        self.advance_obstacles();
    }

    /// One control period of realistic flight, sub-step by sub-step: the
    /// command of each sub-step (`first` where the sub-step's midpoint is
    /// before `switch`, `second` after: a latency rounded to the sub-step)
    /// is reached with the first-order response (exactly integrated over the
    /// sub-step), the wind's mean and gust are added to the velocity (the
    /// gust held over the sub-step), and the gust moves on as an exact
    /// Ornstein–Uhlenbeck step.
    fn fly_realistic(&mut self, first: &[f64], second: &[f64], switch: f64) {
        let h = self.dt / OBSTACLE_SUBSTEPS as f64;
        // `1 - decay^2` by `exp_m1`, as the lag's `1 - e`.
        let lag = lag_response(self.tau, h);
        let (sigma, corr) = (self.disturbance.gust, self.disturbance.gust_time);
        let decay = (-h / corr).exp();
        let kick = Normal::new(0.0, sigma * (-(-2.0 * h / corr).exp_m1()).sqrt()).ok();
        let mut p = self.drone.clone();
        self.drone_path.clear();
        self.drone_path.push(p.clone());
        for s in 0..OBSTACLE_SUBSTEPS {
            let u = if (s as f64 + 0.5) * h < switch { first } else { second };
            for a in 0..self.dim {
                let (moved, v_next) = lag_step(lag, self.tau, u[a], self.velocity[a], h);
                p[a] += moved + h * (self.disturbance.wind_mean[a] + self.gust[a]);
                self.velocity[a] = v_next;
            }
            if let (true, Some(n)) = (sigma > 0.0, &kick) {
                for a in 0..self.dim {
                    self.gust[a] = decay * self.gust[a] + n.sample(&mut self.rng);
                }
            }
            self.drone_path.push(p.clone());
        }
        self.drone = p;
    }

    /// One control period in which the drone went to `to` by a path the
    /// simulator did not fly: a real or stand-in vehicle's measured position
    /// (`petrel run --vehicle`). Within the period the judge takes it on the
    /// line between the two measurements.
    pub fn step_to(&mut self, to: &[f64]) {
        assert_eq!(to.len(), self.dim, "position has the wrong dimension");
        let from = self.drone.clone();
        self.drone_path.clear();
        self.drone_path.extend((0..=OBSTACLE_SUBSTEPS).map(|s| {
            let t = s as f64 / OBSTACLE_SUBSTEPS as f64;
            from.iter().zip(to).map(|(a, b)| a + t * (b - a)).collect::<Vec<f64>>()
        }));
        self.drone = to.to_vec();
        self.drone_path[OBSTACLE_SUBSTEPS] = self.drone.clone();
        self.advance_obstacles();
    }

    /// The obstacles over one control period, and the clock.
    fn advance_obstacles(&mut self) {
        let h = self.dt / OBSTACLE_SUBSTEPS as f64;
        self.path.clear();
        self.path.push(self.obstacle_positions());
        for s in 0..OBSTACLE_SUBSTEPS {
            for (o, inst) in self.obstacles.iter_mut().zip(&self.world.obstacles) {
                if let Motion::Orbit { kp, kd, .. } = inst.motion {
                    let t = self.time + s as f64 * h;
                    let (r, rv) = inst.motion.reference(t);
                    // Semi-implicit Euler on the PD-controlled double integrator.
                    for a in 0..self.dim {
                        let acc = kp * (r[a] - o.p[a]) + kd * (rv[a] - o.v[a]);
                        o.v[a] += h * acc;
                        o.p[a] += h * o.v[a];
                    }
                }
            }
            self.path.push(self.obstacle_positions());
        }
        self.time += self.dt;
        self.steps += 1;
    }

    /// Clearance `|p - c_j| - (r_robot + r_j)` to each obstacle now.
    pub fn clearances(&self, robot_radius: f64) -> Vec<f64> {
        self.obstacles
            .iter()
            .zip(&self.world.obstacles)
            .map(|(o, inst)| dist(&self.drone, &o.p) - robot_radius - inst.radius)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario() -> Scenario {
        Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenarios/dynamic-3.toml")).unwrap()
    }

    #[test]
    fn trials_reproduce_to_the_bit() {
        let s = scenario();
        let run = |seed, trial| {
            let mut sim = Simulator::new(&s, seed, trial);
            let mut log = Vec::new();
            for _ in 0..50 {
                sim.step(&[0.5, 0.1]);
                log.push(sim.measure());
            }
            (sim.obstacle_positions(), log)
        };
        assert_eq!(run(3, 1), run(3, 1));
        assert_ne!(run(3, 1), run(3, 2));
    }

    #[test]
    fn a_measured_step_moves_the_obstacles_as_a_flown_one() {
        let s = scenario();
        let (mut flown, mut measured) = (Simulator::new(&s, 2, 1), Simulator::new(&s, 2, 1));
        for _ in 0..10 {
            flown.step(&[0.3, -0.2]);
            let to = flown.drone_position().to_vec();
            measured.step_to(&to);
            assert_eq!(measured.obstacle_positions(), flown.obstacle_positions());
            assert_eq!(measured.last_step_obstacle_path(), flown.last_step_obstacle_path());
            assert_eq!(measured.time(), flown.time());
            let (a, b) = (measured.last_step_drone_path(), flown.last_step_drone_path());
            for (p, q) in a.iter().zip(b) {
                assert!(dist(p, q) < 1e-12);
            }
        }
    }

    #[test]
    fn orbit_obstacles_track_their_reference() {
        let s = scenario();
        let mut sim = Simulator::new(&s, 0, 0);
        for _ in 0..100 {
            sim.step(&[0.0, 0.0]);
        }
        for (o, inst) in sim.obstacle_positions().iter().zip(&sim.world.obstacles) {
            let (r, _) = inst.motion.reference(sim.time());
            // The PD law lags a circular reference by the steady-state error
            // R w^2 / |kp - w^2 + i kd w| (no acceleration feed-forward).
            let bound = match inst.motion {
                Motion::Orbit {
                    orbit_radius,
                    omega,
                    kp,
                    kd,
                    ..
                } => {
                    let w2 = omega * omega;
                    orbit_radius * w2 / ((kp - w2).powi(2) + kd * kd * w2).sqrt()
                }
                Motion::Static { .. } => 0.0,
            };
            let err = dist(o, &r);
            assert!((err - bound).abs() < 0.01, "tracking error {err} m, expected {bound} m");
        }
    }

    #[test]
    fn the_obstacle_path_runs_from_the_last_knot_to_this_one() {
        let s = scenario();
        let mut sim = Simulator::new(&s, 1, 0);
        assert_eq!(sim.last_step_obstacle_path(), &[sim.obstacle_positions()]);
        for _ in 0..3 {
            let before = sim.obstacle_positions();
            sim.step(&[0.2, 0.0]);
            let path = sim.last_step_obstacle_path();
            assert_eq!(path.len(), OBSTACLE_SUBSTEPS + 1);
            assert_eq!(path[0], before);
            assert_eq!(path[OBSTACLE_SUBSTEPS], sim.obstacle_positions());
            // An orbiting obstacle moves along the sub-steps, not in one jump.
            let j = sim
                .world
                .obstacles
                .iter()
                .position(|o| matches!(o.motion, Motion::Orbit { .. }))
                .unwrap();
            let hop = dist(&path[0][j], &path[OBSTACLE_SUBSTEPS][j]);
            let mid = dist(&path[0][j], &path[OBSTACLE_SUBSTEPS / 2][j]);
            assert!(hop > 0.0 && (mid / hop - 0.5).abs() < 0.05, "hop {hop}, half-way {mid}");
        }
    }

    #[test]
    fn commands_are_integrated_as_sent() {
        let s = scenario();
        let mut sim = Simulator::new(&s, 0, 0);
        let p0 = sim.drone_position().to_vec();
        sim.step(&[3.0, -2.0]); // beyond u_max: not clipped
        let p = sim.drone_position();
        assert!((p[0] - p0[0] - 0.3).abs() < 1e-12 && (p[1] - p0[1] + 0.2).abs() < 1e-12);
    }

    /// `static` with extra lines under `[robot]` and at the end.
    fn realistic(robot: &str, tail: &str) -> Scenario {
        let t = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenarios/static.toml")).unwrap();
        let t = t.replace("u_max = 1.0", &format!("u_max = 1.0\n{robot}")) + tail;
        Scenario::parse(&t, "realistic.toml").unwrap()
    }

    #[test]
    fn a_lagging_drone_reaches_the_command_with_its_time_constant() {
        let tau = 0.15;
        let s = realistic(&format!("tau = {tau}"), "");
        let mut sim = Simulator::new(&s, 0, 0);
        let start = sim.drone_position().to_vec();
        sim.step(&[1.0, 0.0]);
        // From a hover: x(t) = u (t - tau (1 - exp(-t / tau))).
        let dt = s.dt;
        let expect = dt - tau * (1.0 - (-dt / tau).exp());
        assert!((sim.drone_position()[0] - start[0] - expect).abs() < 1e-12);
        assert!((sim.drone_velocity()[0] - (1.0 - (-dt / tau).exp())).abs() < 1e-12);
        assert!(expect < 0.6 * dt, "the lag is felt: {expect} m against {dt} m");
        for _ in 0..20 {
            sim.step(&[1.0, 0.0]);
        }
        assert!((sim.drone_velocity()[0] - 1.0).abs() < 1e-5);
        // The judge's path within a period is the flown one, not a line.
        let path = sim.last_step_drone_path();
        assert_eq!(path.len(), OBSTACLE_SUBSTEPS + 1);
        assert_eq!(path[OBSTACLE_SUBSTEPS], sim.drone_position());
    }

    #[test]
    fn the_wind_carries_a_hovering_drone_and_its_gust_has_the_set_spread() {
        let s = realistic("", "\n[disturbance]\nwind_mean = [0.2, 0.0]\n");
        let mut sim = Simulator::new(&s, 0, 0);
        let start = sim.drone_position().to_vec();
        for _ in 0..10 {
            sim.step(&[0.0, 0.0]);
        }
        // 1 s at 0.2 m/s along x, nothing across.
        assert!((sim.drone_position()[0] - start[0] - 0.2).abs() < 1e-9);
        assert!((sim.drone_position()[1] - start[1]).abs() < 1e-12);

        let s = realistic("", "\n[disturbance]\ngust = 0.2\ngust_time = 1.0\n");
        let fly = |seed| {
            let mut sim = Simulator::new(&s, seed, 0);
            let mut gusts = Vec::new();
            for _ in 0..4000 {
                sim.step(&[0.0, 0.0]);
                gusts.push(sim.gust[0]);
            }
            (sim.drone_position().to_vec(), gusts)
        };
        let (end, gusts) = fly(3);
        assert_eq!(fly(3).0, end, "a trial's gusts are its seed's");
        assert_ne!(fly(4).0, end);
        let mean = gusts.iter().sum::<f64>() / gusts.len() as f64;
        let sd = (gusts.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / gusts.len() as f64).sqrt();
        // 400 s of a 1 s correlation time: about 200 independent draws.
        assert!((sd - 0.2).abs() < 0.04, "gust spread {sd} m/s, set 0.2");
        assert!(mean.abs() < 0.06, "gust mean {mean} m/s");
    }

    #[test]
    fn a_calm_scenario_flies_the_commands_exactly() {
        let s = scenario();
        assert!(s.disturbance.is_calm() && s.robot.tau == 0.0);
        let mut sim = Simulator::new(&s, 0, 0);
        let start = sim.drone_position().to_vec();
        sim.step(&[0.5, -0.25]);
        assert_eq!(
            sim.drone_position(),
            &[start[0] + 0.1 * 0.5, start[1] + 0.1 * -0.25][..]
        );
        assert_eq!(sim.drone_velocity(), &[0.5, -0.25][..]);
    }
}
