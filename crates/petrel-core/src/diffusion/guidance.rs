//! The guidance of the reverse process (DESIGN §1, §2), behind one interface:
//! the discrete-time CBF/CLF of paper eq. (1) (`dsafempc`), CoBL-Diffusion's
//! continuous-time conditions (`cobl`), and the constraint-cost gradient on
//! the clean estimate (`guidance`). Each acts on one candidate's trajectory
//! in the world frame.

use super::schedule::ReverseStep;
use super::settings::{DiffusionSettings, Guidance};
use crate::geometry::dist;
use crate::problem::PlanningProblem;
use crate::safety::{guidance_terms_into, GuidanceScratch};
use crate::trajectory::Trajectory;
use std::cell::RefCell;

/// What a guidance acts on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GuidanceInput {
    /// The clean estimate `x0` of the step.
    CleanEstimate,
    /// What the step projects: the clean estimate
    /// (`project_clean_estimate`) or the posterior mean.
    Target,
}

/// One kind of guidance.
pub trait Guide: Send + Sync {
    /// Whether it acts at reverse step `i`.
    fn acts_at(&self, i: usize) -> bool;
    fn input(&self) -> GuidanceInput;
    /// Guides one candidate at `step`.
    fn guide(&self, problem: &PlanningProblem, t: &mut Trajectory, step: &ReverseStep);
}

/// The guidance of `s`, or None for `Guidance::None`.
pub fn from_settings(s: &DiffusionSettings) -> Option<Box<dyn Guide>> {
    match s.guidance {
        Guidance::None => None,
        Guidance::CbfClf => Some(Box::new(CbfClf {
            gamma: s.gamma,
            alpha: s.alpha,
            kappa: s.kappa,
            lambda_l: s.lambda_l,
            lambda_c0: s.lambda_c0,
            lambda_c_max: s.lambda_c_max,
            violation_scale: s.violation_scale,
            adaptive_lambda_c: s.adaptive_lambda_c,
        })),
        Guidance::Cobl => Some(Box::new(Cobl {
            gamma: s.gamma,
            alpha: s.alpha,
            cost_step: s.cost_step,
        })),
        Guidance::CostGradient => Some(Box::new(CostGradient {
            cost_step: s.cost_step,
            threshold_step: s.threshold_step(),
        })),
    }
}

/// Adds `delta` to the controls and shifts the positions consistently
/// (`p_k += dt sum_{i<k} delta_i`).
fn shift_controls(t: &mut Trajectory, delta: &[f64]) {
    shift_controls_by(t, |i| delta[i]);
}

/// [`shift_controls`] by `delta(i)` for the controls' entry `i`.
fn shift_controls_by(t: &mut Trajectory, delta: impl Fn(usize) -> f64) {
    let d = t.dim;
    assert!(
        d <= 3,
        "a trajectory of {d} dimensions: the guidance is defined in 1 to 3"
    );
    let mut acc = [0.0; 3];
    for k in 0..t.horizon {
        for a in 0..d {
            let x = delta(k * d + a);
            t.controls[k * d + a] += x;
            acc[a] += t.dt * x;
            t.positions[(k + 1) * d + a] += acc[a];
        }
    }
}

thread_local! {
    /// Each thread's buffers for [`CbfClf`]: guiding a candidate allocates
    /// nothing once they have grown to the problem's size.
    static CBF_CLF_SCRATCH: RefCell<GuidanceScratch> = RefCell::new(GuidanceScratch::default());
}

/// Paper eq. (1) on one candidate: `u + lambda_c grad psi - lambda_l grad Phi`
/// (the settings of the same names in [`DiffusionSettings`]).
pub struct CbfClf {
    pub gamma: f64,
    pub alpha: f64,
    pub kappa: f64,
    pub lambda_l: f64,
    pub lambda_c0: f64,
    pub lambda_c_max: f64,
    pub violation_scale: f64,
    pub adaptive_lambda_c: bool,
}

impl Guide for CbfClf {
    fn acts_at(&self, _i: usize) -> bool {
        true
    }

    fn input(&self) -> GuidanceInput {
        GuidanceInput::Target
    }

    fn guide(&self, problem: &PlanningProblem, t: &mut Trajectory, step: &ReverseStep) {
        CBF_CLF_SCRATCH.with_borrow_mut(|g| {
            let (cbf_violation, _) = guidance_terms_into(problem, &t.controls, self.gamma, self.alpha, self.kappa, g);
            let lambda_c = if self.adaptive_lambda_c {
                (self.lambda_c0 * (1.0 + cbf_violation.abs() / self.violation_scale) * step.alpha_bar_prev.sqrt())
                    .min(self.lambda_c_max)
            } else {
                self.lambda_c0
            };
            assert_eq!(g.cbf_grad.len(), t.controls.len(), "one gradient entry per control");
            shift_controls_by(t, |i| lambda_c * g.cbf_grad[i] - self.lambda_l * g.clf_grad[i]);
        });
    }
}

/// CoBL-style guidance on the rolled-out positions (see [`Guidance::Cobl`]).
pub struct Cobl {
    pub gamma: f64,
    pub alpha: f64,
    pub cost_step: f64,
}

impl Guide for Cobl {
    fn acts_at(&self, _i: usize) -> bool {
        true
    }

    fn input(&self) -> GuidanceInput {
        GuidanceInput::Target
    }

    fn guide(&self, problem: &PlanningProblem, t: &mut Trajectory, _step: &ReverseStep) {
        let (d, h, dt) = (problem.dim, problem.horizon, problem.dt);
        let roll = Trajectory::from_controls(&problem.p0, t.controls.clone(), dt);
        let mut grad = vec![0.0; h * d];
        for k in 0..h {
            let p = roll.position(k);
            let u = roll.control(k);
            // Continuous-time CBF per obstacle: grad d . u + gamma d >= 0.
            let mut conds: Vec<(f64, Vec<f64>)> = problem
                .keepouts
                .iter()
                .map(|o| {
                    let c = o.center(k);
                    let r = dist(p, c).max(1e-9);
                    let n: Vec<f64> = p.iter().zip(c).map(|(a, b)| (a - b) / r).collect();
                    let dj = r - o.required[k];
                    (n.iter().zip(u).map(|(a, b)| a * b).sum::<f64>() + self.gamma * dj, n)
                })
                .filter(|(c, _)| *c < 0.0)
                .collect();
            conds.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut gk = vec![0.0; d];
            for (w, (_, n)) in [3.0, 2.0, 1.0].iter().zip(&conds) {
                for a in 0..d {
                    gk[a] += w * n[a];
                }
            }
            // Continuous-time CLF: 2 (p - g) . u + alpha V <= 0.
            let v: f64 = p.iter().zip(&problem.goal).map(|(a, b)| (a - b) * (a - b)).sum();
            let clf = 2.0
                * p.iter()
                    .zip(&problem.goal)
                    .zip(u)
                    .map(|((a, b), c)| (a - b) * c)
                    .sum::<f64>()
                + self.alpha * v;
            if clf > 0.0 {
                let dv = dist(p, &problem.goal).max(1e-9);
                for a in 0..d {
                    gk[a] -= (p[a] - problem.goal[a]) / dv;
                }
            }
            // Rescale this step's gradient to the control's norm.
            let gn = gk.iter().map(|x| x * x).sum::<f64>().sqrt();
            let un = u.iter().map(|x| x * x).sum::<f64>().sqrt();
            if gn > 1e-12 {
                for a in 0..d {
                    grad[k * d + a] = gk[a] / gn * un;
                }
            }
        }
        let delta: Vec<f64> = grad.iter().map(|g| self.cost_step * g).collect();
        shift_controls(t, &delta);
    }
}

/// A gradient step on the constraint cost of the positions (squared keep-out
/// and box violations), on the clean estimate of steps `i <= round(theta K)`
/// (the `guidance` baseline).
pub struct CostGradient {
    pub cost_step: f64,
    pub threshold_step: usize,
}

impl Guide for CostGradient {
    fn acts_at(&self, i: usize) -> bool {
        i <= self.threshold_step
    }

    fn input(&self) -> GuidanceInput {
        GuidanceInput::CleanEstimate
    }

    fn guide(&self, problem: &PlanningProblem, t: &mut Trajectory, _step: &ReverseStep) {
        let d = problem.dim;
        for k in 1..=problem.horizon {
            let mut g = vec![0.0; d];
            let p = t.position(k).to_vec();
            for o in &problem.keepouts {
                let c = o.center(k);
                let r = dist(&p, c).max(1e-9);
                let v = o.required[k] - r;
                if v > 0.0 {
                    for a in 0..d {
                        g[a] -= 2.0 * v * (p[a] - c[a]) / r;
                    }
                }
            }
            for a in 0..d {
                g[a] += 2.0 * ((p[a] - problem.bounds_max[a]).max(0.0) - (problem.bounds_min[a] - p[a]).max(0.0));
                t.positions[k * d + a] -= self.cost_step * g[a];
            }
        }
    }
}
