//! `mppi` and `cem`: the classical sampling MPC a drone engineer would pick
//! instead of a learned prior (issue 12 item 4). Both plan on the same single
//! integrator `p_{k+1} = p_k + dt u_k`, with the same obstacle prediction
//! and margins (`PlanningProblem`) and the same cost terms as the CBF/CLF
//! guidance and the selection of D-SafeMPC, and neither is projected: what
//! they fly is what their samples found.
//!
//! * `mppi`, model-predictive path integral (Williams et al., information
//!   theoretic MPC): the nominal control sequence perturbed by Gaussian
//!   noise, each perturbed sequence rolled out and costed, the nominal
//!   replaced by the exponentially weighted mean `sum w_n V_n / sum w_n`,
//!   `w_n = exp(-(S_n - min S) / temperature)`. Defaults in the range of
//!   Nav2's MPPI controller: 1000 samples, temperature 0.3, one iteration,
//!   and the horizon `H` of the diffusion planners (32 steps of 0.1 s);
//!   noise 0.3 m/s per axis (Nav2 0.2) and no control-cost term (Nav2's
//!   `gamma` 0.015): see the fields for why.
//! * `cem`, the cross-entropy method: the same rollouts in `iterations`
//!   rounds of `samples / iterations`, the mean and the standard deviation
//!   refitted to the lowest-cost `elite_fraction` each round.
//!
//! The cost of a rolled-out sequence (positions `p_1..p_H` from the measured
//! `p_0`):
//! `S = goal * mean_k D(p_k)` (D-SafeMPC's selection cost, `D` the distance
//! to the goal, geodesic under `guide = "geodesic"`)
//! `+ clf * sum_k max(0, Phi_V(k))` (the discrete-time CLF condition)
//! `+ cbf * sum_k max(0, -psi_h(k))` (the discrete-time CBF condition on
//! the log-sum-exp `h`)
//! `+ collision * #{k : some keep-out or the box is broken at p_k}`
//! `+ gamma * sum_k u_k^T Sigma^-1 eps_k` (MPPI's control cost).
//! Each sampled control is clamped to the per-axis bound `u_max` before its
//! rollout, so the command never breaks it.
//!
//! Stage times: drawing the noise is `denoise` (the sampling), the rollouts
//! and costs `guidance`, the weighting and the update `selection`.

use crate::global_guide::{GeodesicGuide, GlobalGuideSettings};
use crate::planner::{prepare_problem, Observation, Plan, Planner, PlannerError, Stage, StageTimes};
use crate::problem::{MarginSettings, MissionSpec, PlanningProblem};
use crate::projection::true_violation;
use crate::settings::{check, non_negative, positive, SettingsError};
use crate::trajectory::Trajectory;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Which sampling MPC.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SamplingMethod {
    Mppi,
    Cem,
}

/// Settings of `mppi` and `cem`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MppiSettings {
    pub method: SamplingMethod,
    pub horizon: usize,
    /// Rollouts per planning call (in all iterations together).
    pub samples: usize,
    /// MPPI: updates of the nominal per call (Nav2: 1). CEM: refits.
    pub iterations: usize,
    /// MPPI's temperature `lambda` (Nav2: 0.3).
    pub temperature: f64,
    /// MPPI's control-cost weight `gamma sum_k u_k^T Sigma^-1 eps_k`.
    /// Nav2 has 0.015 on its costs; on ours (the goal term a mean over the
    /// horizon) 0.015 held the drone to about a third of its speed and it
    /// timed out on `static` in 6 of 6 trials (3 seeds x 2), so 0.
    pub gamma: f64,
    /// Standard deviation of the control noise per axis (m/s; Nav2 0.2:
    /// 0.3 here got through `static`'s 0.1 m gaps in 3 of 6 trials, 0.2 in
    /// none).
    pub noise_std: f64,
    /// CEM: the share of the samples refitted to; the spread never falls
    /// below `min_std`.
    pub elite_fraction: f64,
    pub min_std: f64,
    /// Weights of the cost terms (module docs). The goal term's 10 puts the
    /// spread of the samples' costs near the temperature (a sample 0.1 m
    /// nearer on average weighs e^(10 * 0.1 / 0.3) = 28x more): with
    /// weight 1 the weights were nearly flat and the nominal stalled in
    /// front of an obstacle on the line (tried: 200 steps, no goal).
    pub goal: f64,
    pub clf: f64,
    pub cbf: f64,
    pub collision: f64,
    /// The CBF and CLF rates and the log-sum-exp sharpness, as D-SafeMPC's.
    pub cbf_gamma: f64,
    pub clf_alpha: f64,
    pub kappa: f64,
    /// Threads the rollouts are spread over.
    pub threads: usize,
    pub margins: MarginSettings,
    pub guide: GlobalGuideSettings,
}

impl Default for MppiSettings {
    fn default() -> Self {
        MppiSettings {
            method: SamplingMethod::Mppi,
            horizon: 32,
            samples: 1000,
            iterations: 1,
            temperature: 0.3,
            gamma: 0.0,
            noise_std: 0.3,
            elite_fraction: 0.1,
            min_std: 0.02,
            goal: 10.0,
            clf: 0.02,
            cbf: 20.0,
            collision: 1000.0,
            cbf_gamma: 0.2,
            clf_alpha: 0.05,
            kappa: 10.0,
            threads: 2,
            margins: MarginSettings::default(),
            guide: GlobalGuideSettings::default(),
        }
    }
}

impl MppiSettings {
    /// The defaults of `cem`: four refits of 250 samples (the same 1000
    /// rollouts per call as `mppi`), the best 10 % each.
    pub fn cem() -> Self {
        MppiSettings {
            method: SamplingMethod::Cem,
            iterations: 4,
            noise_std: 0.3,
            ..MppiSettings::default()
        }
    }

    pub fn validate(&self) -> Result<(), SettingsError> {
        check(self.horizon > 0, "horizon", self.horizon, "at least 1")?;
        check(self.samples >= 2, "samples", self.samples, "at least 2")?;
        check(self.iterations > 0, "iterations", self.iterations, "at least 1")?;
        check(
            self.samples >= 2 * self.iterations,
            "samples",
            self.samples,
            "at least 2 per iteration",
        )?;
        positive("temperature", self.temperature)?;
        non_negative("gamma", self.gamma)?;
        positive("noise_std", self.noise_std)?;
        check(
            self.elite_fraction > 0.0 && self.elite_fraction <= 1.0,
            "elite_fraction",
            self.elite_fraction,
            "a number in (0, 1]",
        )?;
        non_negative("min_std", self.min_std)?;
        for (name, w) in [
            ("goal", self.goal),
            ("clf", self.clf),
            ("cbf", self.cbf),
            ("collision", self.collision),
        ] {
            non_negative(name, w)?;
        }
        check(
            self.cbf_gamma > 0.0 && self.cbf_gamma <= 1.0,
            "cbf_gamma",
            self.cbf_gamma,
            "a number in (0, 1]",
        )?;
        check(
            self.clf_alpha > 0.0 && self.clf_alpha <= 1.0,
            "clf_alpha",
            self.clf_alpha,
            "a number in (0, 1]",
        )?;
        positive("kappa", self.kappa)?;
        check(self.threads > 0, "threads", self.threads, "at least 1")?;
        self.margins.validate().map_err(|e| e.within("margins"))?;
        self.guide.validate().map_err(|e| e.within("guide"))
    }
}

/// The sampling MPC planner (`mppi` or `cem`).
pub struct SamplingMpc {
    name: String,
    settings: MppiSettings,
    /// The nominal control sequence, `H x dim`, shifted between calls.
    nominal: Option<Vec<f64>>,
    rng: ChaCha8Rng,
    pool: std::sync::Arc<rayon::ThreadPool>,
    geodesic: GeodesicGuide,
}

impl SamplingMpc {
    pub fn new(name: &str, settings: MppiSettings) -> Self {
        let pool = crate::projection::thread_pool(settings.threads);
        SamplingMpc {
            name: name.to_string(),
            settings,
            nominal: None,
            rng: ChaCha8Rng::seed_from_u64(0),
            pool,
            geodesic: GeodesicGuide::default(),
        }
    }
}

/// `h(p, k)`, the log-sum-exp safety function (`safety.rs`), and the
/// smallest plain clearance, without allocating; `+inf` without obstacles.
fn safety_and_clearance(problem: &PlanningProblem, p: &[f64], k: usize, kappa: f64) -> (f64, f64) {
    let m = problem.clearances(p, k).fold(f64::INFINITY, f64::min);
    if !m.is_finite() {
        return (m, m);
    }
    let total: f64 = problem.clearances(p, k).map(|d| (-kappa * (d - m)).exp()).sum();
    (m - total.ln() / kappa, m)
}

/// The cost `S` of the controls `u` (`H x dim`, already within the bound)
/// without the control-cost term, and whether the rollout breaks a
/// constraint.
fn rollout_cost(s: &MppiSettings, problem: &PlanningProblem, u: &[f64], p: &mut [f64]) -> f64 {
    let dim = problem.dim;
    let h = u.len() / dim;
    p.copy_from_slice(&problem.p0);
    let (mut h_prev, _) = safety_and_clearance(problem, p, 0, s.kappa);
    let mut v_prev = crate::safety::clf_value(problem, p);
    let (mut goal, mut clf, mut cbf, mut broken) = (0.0, 0.0, 0.0, 0usize);
    for k in 0..h {
        for a in 0..dim {
            p[a] += problem.dt * u[k * dim + a];
        }
        let d = problem.goal_distance(p);
        goal += d;
        let v = d * d;
        clf += (v - (1.0 - s.clf_alpha) * v_prev).max(0.0);
        v_prev = v;
        let (hk, clearance) = safety_and_clearance(problem, p, k + 1, s.kappa);
        if h_prev.is_finite() {
            cbf += (-(hk - (1.0 - s.cbf_gamma) * h_prev)).max(0.0);
        }
        h_prev = hk;
        let outside = (0..dim).any(|a| p[a] < problem.bounds_min[a] || p[a] > problem.bounds_max[a]);
        if clearance < 0.0 || outside {
            broken += 1;
        }
    }
    s.goal * goal / h as f64 + s.clf * clf + s.cbf * cbf + s.collision * broken as f64
}

impl Planner for SamplingMpc {
    fn name(&self) -> &str {
        &self.name
    }

    fn horizon(&self) -> usize {
        self.settings.horizon
    }

    fn reset(&mut self, seed: u64) {
        self.nominal = None;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.geodesic.reset();
    }

    fn plan(&mut self, mission: &MissionSpec, obs: &Observation) -> Result<Plan, PlannerError> {
        let s = self.settings.clone();
        let (h, dim) = (s.horizon, mission.dim);
        let mut times = StageTimes::default();
        let builds = self.geodesic.builds;
        let problem = prepare_problem(mission, obs, h, &s.margins, &s.guide, &mut self.geodesic, &mut times)?;
        let u_max = mission.u_max;
        // The nominal: the last plan shifted by one step (its last control
        // repeated), or the straight line toward the goal at the first call.
        let mut mean = match self.nominal.take() {
            Some(mut n) if n.len() == h * dim => {
                n.copy_within(dim.., 0);
                n
            }
            _ => Trajectory::straight_line(obs.position, obs.goal, h, mission.dt, u_max).controls,
        };
        let mut std = vec![s.noise_std; h * dim];
        let per_round = s.samples / s.iterations;
        let mut best: Option<(f64, Vec<f64>)> = None;
        let mut shown: Vec<(f64, Vec<f64>)> = Vec::new();
        for _ in 0..s.iterations {
            // Sample 0 is the nominal itself; the others perturb it.
            let noise: Vec<f64> = times.time(Stage::Denoise, || {
                let mut z = vec![0.0; per_round * h * dim];
                for x in z[h * dim..].iter_mut() {
                    *x = StandardNormal.sample(&mut self.rng);
                }
                z
            });
            let (mean_ref, std_ref, problem_ref, s_ref) = (&mean, &std, &problem, &s);
            let rollouts: Vec<(f64, Vec<f64>)> = times.time(Stage::Guidance, || {
                self.pool.install(|| {
                    noise
                        .par_chunks(h * dim)
                        .map_init(
                            || vec![0.0; dim],
                            |p, z| {
                                let mut control_cost = 0.0;
                                let v: Vec<f64> = (0..h * dim)
                                    .map(|j| {
                                        let eps = std_ref[j] * z[j];
                                        control_cost += mean_ref[j] * eps / (std_ref[j] * std_ref[j]);
                                        (mean_ref[j] + eps).clamp(-u_max, u_max)
                                    })
                                    .collect();
                                let cost = rollout_cost(s_ref, problem_ref, &v, p);
                                let cost = match s_ref.method {
                                    SamplingMethod::Mppi => cost + s_ref.gamma * control_cost,
                                    SamplingMethod::Cem => cost,
                                };
                                (cost, v)
                            },
                        )
                        .collect()
                })
            });
            times.time(Stage::Selection, || {
                let min = rollouts.iter().map(|r| r.0).fold(f64::INFINITY, f64::min);
                match s.method {
                    SamplingMethod::Mppi => {
                        let w: Vec<f64> = rollouts.iter().map(|r| (-(r.0 - min) / s.temperature).exp()).collect();
                        let total: f64 = w.iter().sum();
                        mean.iter_mut().for_each(|m| *m = 0.0);
                        for (wi, (_, v)) in w.iter().zip(&rollouts) {
                            for (m, x) in mean.iter_mut().zip(v) {
                                *m += wi / total * x;
                            }
                        }
                    }
                    SamplingMethod::Cem => {
                        let mut order: Vec<usize> = (0..rollouts.len()).collect();
                        order.sort_by(|a, b| rollouts[*a].0.total_cmp(&rollouts[*b].0));
                        let elite =
                            ((s.elite_fraction * rollouts.len() as f64).ceil() as usize).clamp(1, rollouts.len());
                        for j in 0..h * dim {
                            let m = order[..elite].iter().map(|i| rollouts[*i].1[j]).sum::<f64>() / elite as f64;
                            let var = order[..elite]
                                .iter()
                                .map(|i| (rollouts[*i].1[j] - m).powi(2))
                                .sum::<f64>()
                                / elite as f64;
                            mean[j] = m;
                            std[j] = var.sqrt().max(s.min_std);
                        }
                    }
                }
                if let Some(r) = rollouts.iter().min_by(|a, b| a.0.total_cmp(&b.0)) {
                    if best.as_ref().is_none_or(|b| r.0 < b.0) {
                        best = Some(r.clone());
                    }
                }
                let mut sorted: Vec<&(f64, Vec<f64>)> = rollouts.iter().collect();
                sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
                shown = sorted.into_iter().take(8).cloned().collect();
            });
        }
        // The update is flown (MPPI's mean, CEM's elite mean), unless the
        // best single rollout costs less than it (CEM on a narrow elite).
        let mut p = vec![0.0; dim];
        let mean_cost = rollout_cost(&s, &problem, &mean, &mut p);
        let controls = match best {
            Some((c, v)) if c < mean_cost && s.method == SamplingMethod::Cem => v,
            _ => mean.clone(),
        };
        let trajectory = Trajectory::from_controls(obs.position, controls.clone(), mission.dt);
        let safe = true_violation(&problem, &trajectory, false) <= 1e-9;
        self.nominal = Some(controls);
        let mut candidates = vec![trajectory.clone()];
        candidates.extend(
            shown
                .into_iter()
                .map(|(_, v)| Trajectory::from_controls(obs.position, v, mission.dt)),
        );
        Ok(Plan {
            command: trajectory.control(0).to_vec(),
            safe,
            candidates,
            trajectory,
            times,
            at_deadline: false,
            evasive: false,
            backup: false,
            guide_built: self.geodesic.builds != builds,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prediction::{ObstacleForecast, PredictedObstacle};

    fn mission() -> MissionSpec {
        MissionSpec {
            dim: 2,
            dt: 0.1,
            u_max: 1.0,
            robot_radius: 0.2,
            safety_margin: 0.2,
            bounds_min: vec![0.0, 0.0],
            bounds_max: vec![10.0, 10.0],
            goal_tolerance: 0.2,
            wind: 0.0,
            gust: 0.0,
            tau: 0.0,
        }
    }

    fn forecast(obstacles: &[([f64; 2], f64)], horizon: usize) -> ObstacleForecast {
        ObstacleForecast {
            dim: 2,
            dt: 0.1,
            horizon,
            obstacles: obstacles
                .iter()
                .enumerate()
                .map(|(i, (c, r))| PredictedObstacle {
                    id: i,
                    radius: *r,
                    centers: (0..=horizon).flat_map(|_| c.to_vec()).collect(),
                    sigma: vec![0.0; horizon + 1],
                })
                .collect(),
        }
    }

    /// Flies the single integrator on the planner's commands; returns the
    /// closest clearance on the way and whether the goal was reached.
    fn fly(planner: &mut SamplingMpc, obstacles: &[([f64; 2], f64)], steps: usize) -> (f64, bool) {
        let m = mission();
        let (goal, mut p) = (vec![9.0, 5.0], vec![1.0, 5.0]);
        let f = forecast(obstacles, planner.horizon());
        planner.reset(3);
        let mut closest = f64::INFINITY;
        for step in 0..steps {
            let obs = Observation {
                time: step as f64 * m.dt,
                position: &p,
                goal: &goal,
                forecast: &f,
            };
            let plan = planner.plan(&m, &obs).expect("a plan");
            assert!(
                plan.command.iter().all(|u| u.abs() <= m.u_max + 1e-12),
                "{:?}",
                plan.command
            );
            for a in 0..2 {
                p[a] += m.dt * plan.command[a];
            }
            for (c, r) in obstacles {
                closest = closest.min(crate::geometry::dist(&p, c) - r - m.robot_radius);
            }
            if crate::geometry::dist(&p, &goal) < m.goal_tolerance {
                return (closest, true);
            }
        }
        (closest, false)
    }

    #[test]
    fn mppi_and_cem_go_round_an_obstacle_in_the_way_to_the_goal() {
        for settings in [MppiSettings::default(), MppiSettings::cem()] {
            let method = settings.method;
            let mut planner = SamplingMpc::new("mppi", settings);
            let (closest, reached) = fly(&mut planner, &[([5.0, 5.0], 1.0)], 200);
            assert!(reached, "{method:?} did not reach the goal");
            assert!(closest >= 0.2 - 1e-6, "{method:?} came within {closest} m (margin 0.2)");
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_flight_and_another_seed_another() {
        let run = |seed| {
            let mut planner = SamplingMpc::new("mppi", MppiSettings::default());
            planner.reset(seed);
            let m = mission();
            let f = forecast(&[([5.0, 5.0], 1.0)], 32);
            let obs = Observation {
                time: 0.0,
                position: &[1.0, 5.0],
                goal: &[9.0, 5.0],
                forecast: &f,
            };
            planner.plan(&m, &obs).unwrap().trajectory
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
    }

    #[test]
    fn the_collision_cost_is_what_keeps_it_off_the_obstacle() {
        // Without the collision and barrier terms it flies the straight line
        // into the keep-out: the cost terms are what make it safe.
        let bare = MppiSettings {
            collision: 0.0,
            cbf: 0.0,
            ..MppiSettings::default()
        };
        let (closest, _) = fly(&mut SamplingMpc::new("mppi", bare), &[([5.0, 5.0], 1.0)], 200);
        assert!(closest < 0.2, "closest {closest}");
    }

    #[test]
    fn bad_settings_are_refused_with_the_field_named() {
        let cases: [(MppiSettings, &str); 4] = [
            (
                MppiSettings {
                    samples: 1,
                    ..MppiSettings::default()
                },
                "samples",
            ),
            (
                MppiSettings {
                    temperature: 0.0,
                    ..MppiSettings::default()
                },
                "temperature",
            ),
            (
                MppiSettings {
                    noise_std: f64::NAN,
                    ..MppiSettings::default()
                },
                "noise_std",
            ),
            (
                MppiSettings {
                    elite_fraction: 1.5,
                    ..MppiSettings::cem()
                },
                "elite_fraction",
            ),
        ];
        for (s, field) in cases {
            assert_eq!(s.validate().unwrap_err().field, field);
        }
    }
}
