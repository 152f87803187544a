//! The diffusion planners of DESIGN §2, as presets of one pipeline.
//!
//! D-SafeMPC: B candidates from noise; at every reverse step `i = K..1`:
//! predict the noise, take the posterior mean `mu_theta`, guide it with the
//! discrete-time CBF/CLF gradients (paper eq. 1, `mu + lambda_c grad psi -
//! lambda_l grad Phi`, on the controls through the cumulative-sum dynamics),
//! add the step's noise, project with the MPC (paper eq. 2) and feed the
//! projected trajectory to the next step. Select (feasible first, then the
//! lowest cost), execute the first control, replan next step.
//!
//! The other rows of Table I change only settings: where guidance and
//! projection act, whether the projection has the dynamics rows, how one
//! candidate is selected, and the tightening.

use super::frame::{Frame, Layout};
use super::model::DiffusionModel;
use super::schedule::{CosineSchedule, NoiseSchedule};
use crate::geometry::dist;
use crate::planner::{truncate_forecast, validate_observation, Observation, Plan, Planner, PlannerError, StageTimes};
use crate::problem::{MarginSettings, MissionSpec, PlanningProblem};
use crate::projection::{true_violation, ParallelProjector, ProjectionSettings, Projector};
use crate::safety::guidance_terms;
use crate::trajectory::Trajectory;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// Which guidance acts on the reverse process.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Guidance {
    None,
    /// Discrete-time CBF/CLF on the posterior mean, every step (eq. 1).
    CbfClf,
    /// CoBL-Diffusion's form: continuous-time CBF/CLF conditions on the
    /// rolled-out positions, the three most violated obstacles weighted
    /// 3, 2, 1, each step's gradient rescaled to the control's norm, on a DDIM
    /// sampler. The curvature term of `d/du (grad h . u)` is dropped.
    Cobl,
    /// Gradient of a constraint cost (squared keep-out and box violations) on
    /// the predicted clean trajectory, steps `i <= threshold * K`.
    CostGradient,
}

/// When the projection runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProjectionMode {
    None,
    EveryStep,
    /// Steps `i <= threshold * K` (DPCC).
    Threshold,
    /// Once, after the last step.
    PostProcess,
}

/// How one candidate is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Selection {
    /// Candidate 0.
    First,
    /// Feasible candidates first, then the lowest cost (see `CostWeights`).
    FeasibleLowestCost,
    /// The least accumulated projection distance (DPCC-C).
    LeastProjection,
    /// Closest to the previous plan shifted by one step (DPCC-T).
    ClosestToPrevious,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sampler {
    Ddpm,
    Ddim,
}

/// The selection cost `J = goal * mean_k |p_k - g| + projection * sum_i ||tau_i - tau~_i||^2_Q / K`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CostWeights {
    pub goal: f64,
    pub projection: f64,
}

impl Default for CostWeights {
    fn default() -> Self {
        CostWeights {
            goal: 1.0,
            projection: 0.05,
        }
    }
}

/// Every setting of a diffusion planner, with the paper-faithful defaults of
/// D-SafeMPC.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiffusionSettings {
    /// Candidates B.
    pub candidates: usize,
    /// Horizon H and diffusion steps K (must match the model).
    pub horizon: usize,
    pub steps: usize,
    pub sampler: Sampler,
    /// Scale of the sampling noise (DPCC's public code uses 0.5).
    pub noise_scale: f64,
    pub guidance: Guidance,
    /// CBF rate `gamma`, CLF rate `alpha`, log-sum-exp sharpness `kappa`.
    pub gamma: f64,
    pub alpha: f64,
    pub kappa: f64,
    /// `lambda_l` (fixed).
    pub lambda_l: f64,
    /// `lambda_c = lambda_c0 * (1 + |sum_k min(0, psi_k)| / violation_scale) * sqrt(alpha_bar_{i-1})`,
    /// capped at `lambda_c_max`: it grows with the size of the violation and
    /// shrinks with the noise level.
    pub lambda_c0: f64,
    pub lambda_c_max: f64,
    pub violation_scale: f64,
    /// Adaptive `lambda_c` (false: `lambda_c0` at every step; for the ablation).
    pub adaptive_lambda_c: bool,
    /// Step size of the constraint-cost and CoBL guidance.
    pub cost_step: f64,
    /// `theta`: guidance/projection acts on steps `i <= theta * K` where it is thresholded.
    pub threshold: f64,
    pub projection_mode: ProjectionMode,
    /// Guide and project the clean estimate `x0` of each step and put the
    /// projected trajectory back through the posterior `q(x_{i-1} | x_i, x0)`
    /// (true, D-SafeMPC: the next step's input stays at its noise level), or
    /// project the noisy sample `x_{i-1}` itself (false, DPCC's code).
    pub project_clean_estimate: bool,
    pub projection: ProjectionSettings,
    /// SCP iterations of the projections at the denoising steps before the
    /// last (unset: `projection.scp_iterations`). Each of them is still
    /// judged on the true constraints; the last step's projection, whose
    /// trajectory is flown, always runs the full SCP.
    pub intermediate_scp_iterations: Option<usize>,
    /// Threads the candidates' projections are spread over.
    pub projection_threads: usize,
    pub selection: Selection,
    pub cost: CostWeights,
    pub margins: MarginSettings,
    /// Model manifests (default: `petrel-2d.json` / `petrel-3d.json` in the model directory).
    pub model_dir: Option<PathBuf>,
}

impl Default for DiffusionSettings {
    fn default() -> Self {
        DiffusionSettings {
            candidates: 8,
            horizon: 32,
            steps: 20,
            sampler: Sampler::Ddpm,
            noise_scale: 0.5,
            guidance: Guidance::CbfClf,
            gamma: 0.2,
            alpha: 0.05,
            kappa: 10.0,
            lambda_l: 0.02,
            lambda_c0: 2.0,
            lambda_c_max: 20.0,
            violation_scale: 0.1,
            adaptive_lambda_c: true,
            cost_step: 0.5,
            threshold: 0.5,
            projection_mode: ProjectionMode::EveryStep,
            project_clean_estimate: true,
            projection: ProjectionSettings::default(),
            intermediate_scp_iterations: None,
            projection_threads: 2,
            selection: Selection::FeasibleLowestCost,
            cost: CostWeights::default(),
            margins: MarginSettings::default(),
            model_dir: None,
        }
    }
}

/// The clean estimate is clipped to this many standard deviations (as
/// Diffuser's `clip_denoised`).
const CLIP_X0: f64 = 3.0;

/// The tightening `delta` of the `*-tight` presets (m).
pub const TIGHTENING: f64 = 0.1;

/// The diffusion presets (DESIGN §2).
pub const DIFFUSION_PLANNERS: &[&str] = &[
    "dsafempc",
    "dpcc-r",
    "dpcc-c",
    "dpcc-t",
    "cobl",
    "diffuser",
    "guidance",
    "model-free",
    "post-proc",
    "dpcc-r-tight",
    "dpcc-c-tight",
    "dpcc-t-tight",
    "guidance-tight",
    "model-free-tight",
    "post-proc-tight",
];

/// The settings of a preset, or None for an unknown name.
pub fn preset(name: &str) -> Option<DiffusionSettings> {
    let (base, tight) = match name.strip_suffix("-tight") {
        Some(b) => (b, true),
        None => (name, false),
    };
    let d = DiffusionSettings::default();
    let no_guidance = DiffusionSettings {
        guidance: Guidance::None,
        selection: Selection::First,
        project_clean_estimate: false,
        ..d.clone()
    };
    let mut s = match base {
        "dsafempc" => d,
        "dpcc-r" => DiffusionSettings {
            projection_mode: ProjectionMode::Threshold,
            ..no_guidance
        },
        "dpcc-c" => DiffusionSettings {
            projection_mode: ProjectionMode::Threshold,
            selection: Selection::LeastProjection,
            ..no_guidance
        },
        "dpcc-t" => DiffusionSettings {
            projection_mode: ProjectionMode::Threshold,
            selection: Selection::ClosestToPrevious,
            ..no_guidance
        },
        "cobl" => DiffusionSettings {
            guidance: Guidance::Cobl,
            sampler: Sampler::Ddim,
            projection_mode: ProjectionMode::None,
            selection: Selection::First,
            ..d
        },
        "diffuser" => DiffusionSettings {
            projection_mode: ProjectionMode::None,
            ..no_guidance
        },
        "guidance" => DiffusionSettings {
            guidance: Guidance::CostGradient,
            projection_mode: ProjectionMode::None,
            ..no_guidance
        },
        "model-free" => DiffusionSettings {
            projection_mode: ProjectionMode::Threshold,
            projection: ProjectionSettings {
                with_dynamics: false,
                ..ProjectionSettings::default()
            },
            ..no_guidance
        },
        "post-proc" => DiffusionSettings {
            projection_mode: ProjectionMode::PostProcess,
            ..no_guidance
        },
        _ => return None,
    };
    if tight {
        if !matches!(
            base,
            "dpcc-r" | "dpcc-c" | "dpcc-t" | "guidance" | "model-free" | "post-proc"
        ) {
            return None;
        }
        s.margins.tightening = TIGHTENING;
    }
    Some(s)
}

/// Where the shipped models are looked for.
pub fn model_dirs(explicit: Option<&PathBuf>) -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Some(d) = explicit {
        dirs.push(d.clone());
    }
    if let Some(d) = std::env::var_os("PETREL_MODEL_DIR") {
        dirs.push(PathBuf::from(d));
    }
    dirs.push(PathBuf::from("assets/models"));
    if let Ok(exe) = std::env::current_exe() {
        // target/<profile>/petrel -> the repository's assets/models.
        if let Some(root) = exe.parent().and_then(|p| p.parent()).and_then(|p| p.parent()) {
            dirs.push(root.join("assets/models"));
        }
        if let Some(dir) = exe.parent() {
            dirs.push(dir.join("models"));
        }
    }
    dirs.push(PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../assets/models"
    )));
    dirs
}

/// Loads the model for `dim` from the first directory that has it.
pub fn load_model(dim: usize, explicit: Option<&PathBuf>) -> Result<DiffusionModel, PlannerError> {
    let name = format!("petrel-{dim}d.json");
    let dirs = model_dirs(explicit);
    for d in &dirs {
        let p = d.join(&name);
        if p.exists() {
            return DiffusionModel::load(&p).map_err(|e| PlannerError::Model(e.to_string()));
        }
    }
    Err(PlannerError::Model(format!(
        "no {name} in {} (set PETREL_MODEL_DIR or model_dir)",
        dirs.iter()
            .map(|d| d.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    )))
}

/// A diffusion planner.
pub struct DiffusionPlanner {
    name: String,
    settings: DiffusionSettings,
    models: [Option<Arc<DiffusionModel>>; 2],
    schedule: CosineSchedule,
    projector: Box<dyn Projector>,
    /// Threads for the denoiser's batch and the guidance of the candidates
    /// (`projection_threads` of them; none when that is 1). Each candidate's
    /// numbers are the same whichever thread computes them.
    pool: Option<rayon::ThreadPool>,
    rng: ChaCha8Rng,
    previous: Option<Trajectory>,
}

impl DiffusionPlanner {
    pub fn new(name: &str, settings: DiffusionSettings) -> Result<Self, PlannerError> {
        let threads = settings.projection_threads;
        Self::with_projector(name, settings, Box::new(ParallelProjector::new(threads)))
    }

    pub fn with_projector(
        name: &str,
        settings: DiffusionSettings,
        projector: Box<dyn Projector>,
    ) -> Result<Self, PlannerError> {
        if settings.candidates == 0 || settings.steps == 0 || settings.horizon == 0 {
            return Err(PlannerError::InvalidSettings(
                "candidates, steps and horizon must be positive".into(),
            ));
        }
        if !((0.0..=1.0).contains(&settings.threshold) && settings.gamma > 0.0 && settings.gamma <= 1.0) {
            return Err(PlannerError::InvalidSettings(format!(
                "threshold must be in [0, 1] and gamma in (0, 1], got {} and {}",
                settings.threshold, settings.gamma
            )));
        }
        let pool = (settings.projection_threads > 1).then(|| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(settings.projection_threads)
                .thread_name(|i| format!("petrel-denoise-{i}"))
                .build()
                .expect("a thread pool of a few threads can be built")
        });
        Ok(DiffusionPlanner {
            name: name.to_string(),
            schedule: CosineSchedule::new(settings.steps),
            settings,
            models: [None, None],
            projector,
            pool,
            rng: ChaCha8Rng::seed_from_u64(0),
            previous: None,
        })
    }

    /// Uses an already loaded model (tests, services).
    pub fn set_model(&mut self, model: Arc<DiffusionModel>) {
        let slot = if model.layout().dim == 2 { 0 } else { 1 };
        self.models[slot] = Some(model);
    }

    pub fn settings(&self) -> &DiffusionSettings {
        &self.settings
    }

    fn model(&mut self, dim: usize) -> Result<Arc<DiffusionModel>, PlannerError> {
        let slot = if dim == 2 { 0 } else { 1 };
        if self.models[slot].is_none() {
            self.models[slot] = Some(Arc::new(load_model(dim, self.settings.model_dir.as_ref())?));
        }
        let m = self.models[slot].clone().expect("loaded above");
        let l = m.layout();
        if l.horizon != self.settings.horizon || m.manifest.diffusion_steps != self.settings.steps || l.dim != dim {
            return Err(PlannerError::Model(format!(
                "the model has dim {}, H = {}, K = {}; the planner wants dim {dim}, H = {}, K = {}",
                l.dim, l.horizon, m.manifest.diffusion_steps, self.settings.horizon, self.settings.steps
            )));
        }
        Ok(m)
    }
}

/// The denoiser on a batch, split into one share of rows per pool thread
/// (the network treats rows independently, so the result is the same).
fn predict_eps_split(
    pool: Option<&rayon::ThreadPool>,
    model: &DiffusionModel,
    x: &[f32],
    i: usize,
    cond: &[f32],
    b: usize,
) -> candle_core::Result<Vec<f32>> {
    let Some(pool) = pool.filter(|p| b >= 2 && p.current_num_threads() > 1) else {
        return model.predict_eps(x, i, cond, b);
    };
    let (d, c) = (model.layout().len(), model.layout().cond_len());
    let rows = b.div_ceil(pool.current_num_threads());
    let shares: Vec<(usize, usize)> = (0..b).step_by(rows).map(|r| (r, rows.min(b - r))).collect();
    let mut parts: Vec<Option<candle_core::Result<Vec<f32>>>> = (0..shares.len()).map(|_| None).collect();
    pool.scope(|scope| {
        for (slot, &(r, n)) in parts.iter_mut().zip(&shares) {
            scope.spawn(move |_| {
                *slot = Some(model.predict_eps(&x[r * d..(r + n) * d], i, &cond[r * c..(r + n) * c], n));
            });
        }
    });
    let mut eps = Vec::with_capacity(b * d);
    for part in parts {
        eps.extend(part.expect("every share is computed")?);
    }
    Ok(eps)
}

/// Converts between normalised local sample vectors and world trajectories.
struct Codec<'a> {
    model: &'a DiffusionModel,
    layout: Layout,
    frame: Frame,
    dt: f64,
}

impl Codec<'_> {
    fn to_world(&self, x: &[f32]) -> Trajectory {
        let l = self.layout;
        let mut v: Vec<f64> = x.iter().map(|&a| a as f64).collect();
        self.model.manifest.normalizer.denormalize(&mut v);
        let mut positions = vec![0.0; (l.horizon + 1) * l.dim];
        let mut controls = vec![0.0; l.horizon * l.dim];
        for k in 0..=l.horizon {
            self.frame
                .point_to_world(&v[l.position(k)], &mut positions[k * l.dim..(k + 1) * l.dim]);
        }
        for k in 0..l.horizon {
            self.frame
                .vec_to_world(&v[l.control(k)], &mut controls[k * l.dim..(k + 1) * l.dim]);
        }
        Trajectory {
            dim: l.dim,
            horizon: l.horizon,
            dt: self.dt,
            positions,
            controls,
        }
    }

    fn to_sample(&self, t: &Trajectory, x: &mut [f32]) {
        let l = self.layout;
        let mut v = vec![0.0; l.len()];
        for k in 0..=l.horizon {
            self.frame.point_to_local(t.position(k), &mut v[l.position(k)]);
        }
        for k in 0..l.horizon {
            self.frame.vec_to_local(t.control(k), &mut v[l.control(k)]);
        }
        self.model.manifest.normalizer.normalize(&mut v);
        for (a, b) in x.iter_mut().zip(&v) {
            *a = *b as f32;
        }
    }

    /// In-paints the current position (the frame's origin).
    fn inpaint(&self, x: &mut [f32]) {
        let n = &self.model.manifest.normalizer;
        for j in self.layout.inpainted() {
            x[j] = ((0.0 - n.mean[j]) / n.std[j]) as f32;
        }
    }
}

/// `x += sigma z`, `z ~ N(0, I)`.
fn add_noise(x: &mut [f32], sigma: f64, rng: &mut ChaCha8Rng) {
    if sigma > 0.0 {
        for v in x.iter_mut() {
            let z: f64 = StandardNormal.sample(rng);
            *v += (sigma * z) as f32;
        }
    }
}

/// Adds `delta` to the controls and shifts the positions consistently
/// (`p_k += dt sum_{i<k} delta_i`).
fn shift_controls(t: &mut Trajectory, delta: &[f64]) {
    let d = t.dim;
    let mut acc = vec![0.0; d];
    for k in 0..t.horizon {
        for a in 0..d {
            t.controls[k * d + a] += delta[k * d + a];
            acc[a] += t.dt * delta[k * d + a];
            t.positions[(k + 1) * d + a] += acc[a];
        }
    }
}

/// Paper eq. (1) on one candidate's mean: `u + lambda_c grad psi - lambda_l grad Phi`.
fn cbf_clf_guidance(problem: &PlanningProblem, s: &DiffusionSettings, t: &mut Trajectory, ab_prev: f64) {
    let g = guidance_terms(problem, &t.controls, s.gamma, s.alpha, s.kappa);
    let lambda_c = if s.adaptive_lambda_c {
        (s.lambda_c0 * (1.0 + g.cbf_violation.abs() / s.violation_scale) * ab_prev.sqrt()).min(s.lambda_c_max)
    } else {
        s.lambda_c0
    };
    let delta: Vec<f64> = g
        .cbf_grad
        .iter()
        .zip(&g.clf_grad)
        .map(|(c, l)| lambda_c * c - s.lambda_l * l)
        .collect();
    shift_controls(t, &delta);
}

/// CoBL-style guidance on the rolled-out positions (see [`Guidance::Cobl`]).
fn cobl_guidance(problem: &PlanningProblem, s: &DiffusionSettings, t: &mut Trajectory) {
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
                (n.iter().zip(u).map(|(a, b)| a * b).sum::<f64>() + s.gamma * dj, n)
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
            + s.alpha * v;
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
    let delta: Vec<f64> = grad.iter().map(|g| s.cost_step * g).collect();
    shift_controls(t, &delta);
}

/// Gradient step on the constraint cost of the positions (the `guidance` baseline).
fn cost_guidance(problem: &PlanningProblem, s: &DiffusionSettings, t: &mut Trajectory) {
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
            t.positions[k * d + a] -= s.cost_step * g[a];
        }
    }
}

/// `J` of a candidate (lower is better).
fn selection_cost(problem: &PlanningProblem, s: &DiffusionSettings, t: &Trajectory, projection_distance: f64) -> f64 {
    let h = problem.horizon;
    let progress = (1..=h).map(|k| dist(t.position(k), &problem.goal)).sum::<f64>() / h as f64;
    s.cost.goal * progress + s.cost.projection * projection_distance / s.steps as f64
}

impl Planner for DiffusionPlanner {
    fn name(&self) -> &str {
        &self.name
    }

    fn horizon(&self) -> usize {
        self.settings.horizon
    }

    fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.previous = None;
    }

    fn plan(&mut self, mission: &MissionSpec, obs: &Observation) -> Result<Plan, PlannerError> {
        let s = self.settings.clone();
        validate_observation(mission, obs, s.horizon)?;
        let model = self.model(mission.dim)?;
        let forecast = truncate_forecast(obs.forecast, s.horizon);
        let problem = PlanningProblem::new(mission, obs.position, obs.goal, &forecast, &s.margins);
        let layout = model.layout();
        let codec = Codec {
            model: &model,
            layout,
            frame: Frame::new(obs.position, obs.goal),
            dt: mission.dt,
        };
        let (b, dlen, k_steps) = (s.candidates, layout.len(), s.steps);
        let mut times = StageTimes::default();

        let mut local_goal = vec![0.0; layout.cond_len()];
        codec.frame.point_to_local(obs.goal, &mut local_goal);
        let cond1: Vec<f32> = local_goal
            .iter()
            .map(|v| (v / model.manifest.normalizer.cond_scale) as f32)
            .collect();
        let cond: Vec<f32> = (0..b).flat_map(|_| cond1.iter().copied()).collect();

        let mut x: Vec<f32> = (0..b * dlen)
            .map(|_| {
                let z: f64 = StandardNormal.sample(&mut self.rng);
                z as f32
            })
            .collect();
        for c in 0..b {
            codec.inpaint(&mut x[c * dlen..(c + 1) * dlen]);
        }
        let mut proj_distance = vec![0.0; b];
        let mut safe = vec![false; b];
        let mut projected_last = false;
        // The last projection of each candidate, exact (not through f32).
        let mut last_projection: Vec<Option<Trajectory>> = vec![None; b];
        let threshold_step = (s.threshold * k_steps as f64).round() as usize;
        for i in (1..=k_steps).rev() {
            // 1. Predict the noise, and from it the clean trajectory.
            let t0 = Instant::now();
            let eps = predict_eps_split(self.pool.as_ref(), &model, &x, i, &cond, b)
                .map_err(|e| PlannerError::Model(e.to_string()))?;
            let (ab, ab_prev, beta) = (
                self.schedule.alpha_bar(i),
                self.schedule.alpha_bar_prev(i),
                self.schedule.beta(i),
            );
            let alpha = 1.0 - beta;
            let mut x0s: Vec<Vec<f32>> = (0..b)
                .map(|c| {
                    let xs = &x[c * dlen..(c + 1) * dlen];
                    let es = &eps[c * dlen..(c + 1) * dlen];
                    xs.iter()
                        .zip(es)
                        .map(|(&xi, &ei)| {
                            ((xi as f64 - (1.0 - ab).sqrt() * ei as f64) / ab.sqrt()).clamp(-CLIP_X0, CLIP_X0) as f32
                        })
                        .collect()
                })
                .collect();
            times.denoise += t0.elapsed().as_secs_f64() * 1e3;

            let guide_now = match s.guidance {
                Guidance::None => false,
                Guidance::CbfClf | Guidance::Cobl => true,
                Guidance::CostGradient => i <= threshold_step,
            };
            let project_now = match s.projection_mode {
                ProjectionMode::None => false,
                ProjectionMode::EveryStep => true,
                ProjectionMode::Threshold => i <= threshold_step,
                ProjectionMode::PostProcess => i == 1,
            };
            let sigma = if i > 1 && s.sampler == Sampler::Ddpm {
                s.noise_scale * self.schedule.posterior_variance(i).sqrt()
            } else {
                0.0
            };
            // The posterior mean (DDPM) or the deterministic DDIM update, from x0.
            let next_from_x0 = |xs: &[f32], es: &[f32], x0: &[f32]| -> Vec<f32> {
                match s.sampler {
                    Sampler::Ddpm => {
                        let c1 = ab_prev.sqrt() * beta / (1.0 - ab);
                        let c2 = alpha.sqrt() * (1.0 - ab_prev) / (1.0 - ab);
                        xs.iter()
                            .zip(x0)
                            .map(|(&xi, &x0i)| (c1 * x0i as f64 + c2 * xi as f64) as f32)
                            .collect()
                    }
                    Sampler::Ddim => x0
                        .iter()
                        .zip(es)
                        .map(|(&x0i, &ei)| (ab_prev.sqrt() * x0i as f64 + (1.0 - ab_prev).sqrt() * ei as f64) as f32)
                        .collect(),
                }
            };

            // 2. Guide. The constraint-cost baseline acts on the clean estimate.
            let t1 = Instant::now();
            if guide_now && s.guidance == Guidance::CostGradient {
                for x0 in x0s.iter_mut() {
                    let mut t = codec.to_world(x0);
                    cost_guidance(&problem, &s, &mut t);
                    codec.to_sample(&t, x0);
                }
            }
            // What guidance and projection act on: the clean estimate
            // (`project_clean_estimate`) or the posterior mean.
            let mut targets: Vec<Trajectory> = (0..b)
                .map(|c| {
                    if s.project_clean_estimate {
                        codec.to_world(&x0s[c])
                    } else {
                        let mean = next_from_x0(&x[c * dlen..(c + 1) * dlen], &eps[c * dlen..(c + 1) * dlen], &x0s[c]);
                        codec.to_world(&mean)
                    }
                })
                .collect();
            if guide_now {
                let guide = |t: &mut Trajectory| match s.guidance {
                    Guidance::CbfClf => cbf_clf_guidance(&problem, &s, t, ab_prev),
                    Guidance::Cobl => cobl_guidance(&problem, &s, t),
                    _ => {}
                };
                match self.pool.as_ref() {
                    Some(pool) => {
                        use rayon::prelude::*;
                        pool.install(|| targets.par_iter_mut().for_each(guide));
                    }
                    None => targets.iter_mut().for_each(guide),
                }
            }
            times.guidance += t1.elapsed().as_secs_f64() * 1e3;

            // 3. Project (eq. 2), warm-started by the guided trajectory, and
            // feed the result to the next step.
            let mut project = |targets: &mut [Trajectory], times: &mut StageTimes| -> Result<(), PlannerError> {
                let t2 = Instant::now();
                // Each candidate is linearised at its previous projection
                // (feasible, so its first QP is too); the first time at the
                // guided trajectory itself, which is also the QP's target.
                let warms: Vec<Option<Trajectory>> = last_projection.iter_mut().map(|p| p.take()).collect();
                let settings = match s.intermediate_scp_iterations {
                    Some(n) if i > 1 => &ProjectionSettings {
                        scp_iterations: n,
                        ..s.projection.clone()
                    },
                    _ => &s.projection,
                };
                let reports = self.projector.project_batch(&problem, settings, targets, &warms)?;
                for (c, r) in reports.into_iter().enumerate() {
                    proj_distance[c] += r.distance;
                    safe[c] = r.safe;
                    last_projection[c] = Some(r.trajectory.clone());
                    targets[c] = r.trajectory;
                }
                times.projection += t2.elapsed().as_secs_f64() * 1e3;
                Ok(())
            };
            if s.project_clean_estimate {
                if project_now {
                    project(&mut targets, &mut times)?;
                }
                let t4 = Instant::now();
                for c in 0..b {
                    let mut x0 = vec![0f32; dlen];
                    codec.to_sample(&targets[c], &mut x0);
                    codec.inpaint(&mut x0);
                    let next = next_from_x0(&x[c * dlen..(c + 1) * dlen], &eps[c * dlen..(c + 1) * dlen], &x0);
                    x[c * dlen..(c + 1) * dlen].copy_from_slice(&next);
                }
                add_noise(&mut x, sigma, &mut self.rng);
                for c in 0..b {
                    codec.inpaint(&mut x[c * dlen..(c + 1) * dlen]);
                }
                times.guidance += t4.elapsed().as_secs_f64() * 1e3;
            } else {
                // DPCC's order: sample x_{i-1} around the mean, then project it.
                let t4 = Instant::now();
                for c in 0..b {
                    let xs = &mut x[c * dlen..(c + 1) * dlen];
                    codec.to_sample(&targets[c], xs);
                }
                add_noise(&mut x, sigma, &mut self.rng);
                for c in 0..b {
                    codec.inpaint(&mut x[c * dlen..(c + 1) * dlen]);
                }
                times.guidance += t4.elapsed().as_secs_f64() * 1e3;
                if project_now {
                    let mut noisy: Vec<Trajectory> =
                        (0..b).map(|c| codec.to_world(&x[c * dlen..(c + 1) * dlen])).collect();
                    project(&mut noisy, &mut times)?;
                    for (c, t) in noisy.iter().enumerate() {
                        let xs = &mut x[c * dlen..(c + 1) * dlen];
                        codec.to_sample(t, xs);
                        codec.inpaint(xs);
                    }
                }
            }
            projected_last = project_now && i == 1;
        }

        let t3 = Instant::now();
        let mut candidates: Vec<Trajectory> = (0..b).map(|c| codec.to_world(&x[c * dlen..(c + 1) * dlen])).collect();
        for (c, t) in candidates.iter_mut().enumerate() {
            if projected_last {
                if let Some(p) = last_projection[c].take() {
                    *t = p;
                }
                continue;
            }
            // p_0 is exactly the measured position.
            t.positions[..mission.dim].copy_from_slice(obs.position);
            {
                // Without a final projection, judge what flying the controls does.
                let roll = Trajectory::from_controls(obs.position, t.controls.clone(), mission.dt);
                safe[c] = true_violation(&problem, &roll, true) <= s.projection.feasibility_tolerance;
            }
        }
        let chosen = match s.selection {
            Selection::First => 0,
            Selection::LeastProjection => (0..b)
                .min_by(|&a, &c| proj_distance[a].total_cmp(&proj_distance[c]))
                .unwrap_or(0),
            Selection::ClosestToPrevious => match &self.previous {
                Some(prev) => {
                    let shifted = prev.shifted(obs.position);
                    (0..b)
                        .min_by(|&a, &c| {
                            let da = candidates[a].weighted_distance2(&shifted, 1.0, 0.0);
                            let dc = candidates[c].weighted_distance2(&shifted, 1.0, 0.0);
                            da.total_cmp(&dc)
                        })
                        .unwrap_or(0)
                }
                None => 0,
            },
            Selection::FeasibleLowestCost => (0..b)
                .min_by(|&a, &c| {
                    let ka = (!safe[a], selection_cost(&problem, &s, &candidates[a], proj_distance[a]));
                    let kc = (!safe[c], selection_cost(&problem, &s, &candidates[c], proj_distance[c]));
                    ka.0.cmp(&kc.0).then(ka.1.total_cmp(&kc.1))
                })
                .unwrap_or(0),
        };
        let trajectory = candidates[chosen].clone();
        times.selection += t3.elapsed().as_secs_f64() * 1e3;
        self.previous = Some(trajectory.clone());
        Ok(Plan {
            command: trajectory.control(0).to_vec(),
            safe: safe[chosen],
            trajectory,
            candidates: std::mem::take(&mut candidates),
            times,
        })
    }
}
