//! The settings of the diffusion planners (DESIGN §2): which guidance, when
//! the projection runs, which sampler and how one candidate is selected,
//! with the paper-faithful defaults of D-SafeMPC. Every row of Table I is a
//! preset of these (`presets.rs`).

pub use super::schedule::Sampler;
use crate::anytime::AnytimeSettings;
use crate::global_guide::GlobalGuideSettings;
use crate::problem::MarginSettings;
use crate::projection::ProjectionSettings;
use crate::settings::{check, non_negative, positive, SettingsError};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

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

impl ProjectionMode {
    /// Whether the projection runs at reverse step `i` (`threshold_step = round(theta K)`).
    pub fn acts_at(self, i: usize, threshold_step: usize) -> bool {
        match self {
            ProjectionMode::None => false,
            ProjectionMode::EveryStep => true,
            ProjectionMode::Threshold => i <= threshold_step,
            ProjectionMode::PostProcess => i == 1,
        }
    }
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

/// An [`DiffusionSettings::intermediate_convergence_tolerance`] that stops
/// each projection before the last denoising step at its first feasible
/// iterate (any move counts as converged).
pub const STOP_WHEN_FEASIBLE: f64 = f64::MAX;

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
    /// The projected trajectory replaces the sample the next step starts
    /// from (true, D-SafeMPC and DPCC). False, for the ablation: the same
    /// projections run (they still count toward the selection, and the last
    /// one is flown) but each step continues from the unprojected sample.
    pub feed_back_projection: bool,
    pub projection: ProjectionSettings,
    /// SCP iterations of the projections at the denoising steps before the
    /// last (unset: `projection.scp_iterations`). Each of them is still
    /// judged on the true constraints; the last step's projection, whose
    /// trajectory is flown, always runs the full SCP.
    #[serde(with = "crate::settings::unset")]
    pub intermediate_scp_iterations: Option<usize>,
    /// SCP's convergence tolerance (m) at the denoising steps before the
    /// last (unset: `projection.convergence_tolerance`). SCP stops at the
    /// first feasible iterate that moved less than this from its
    /// linearisation point; a tolerance larger than the workspace stops each
    /// intermediate projection at its first feasible iterate. An infeasible
    /// iterate still re-linearises, up to the iteration limit, and the last
    /// step's projection, whose trajectory is flown, keeps the full SCP.
    ///
    /// D-SafeMPC's default is [`STOP_WHEN_FEASIBLE`]: an intermediate
    /// projection is there to hand the next denoising step a sample that
    /// meets the dynamics and the constraints, and the next step moves the
    /// target by more than SCP's last refinements would (issue 15: 0.67-0.78x
    /// the call on `static`; at 10 x 4 no goal, violation or clearance lost on
    /// eleven scenarios, nor with the global guide on the four traps, at the
    /// default deadline; with the deadline off it times out on `own/tower-3d`
    /// in 37 of 40 trials against 35 converged, `docs/results/perf-15/feasible-stop/`).
    /// The DPCC baselines keep SCP to convergence at every step (unset;
    /// in TOML `"unset"`, see [`crate::settings::unset`]).
    #[serde(with = "crate::settings::unset")]
    pub intermediate_convergence_tolerance: Option<f64>,
    /// Threads the candidates' projections are spread over.
    pub projection_threads: usize,
    /// Batches in flight at each denoising step (D-SafeMPC's order): the
    /// candidates are split into this many lanes of consecutive rows, and
    /// each lane's projections are handed to the projector before the next
    /// lane is denoised, so that a remote projector works on one lane while
    /// the planner denoises and guides the other. With the anytime deadline
    /// off every candidate gets the same numbers for any count (each is
    /// computed on its own, the noise in the same order); at the deadline
    /// each lane stops on its own (after its current step), so the lanes
    /// may stop at different steps. The DPCC order (`project_clean_estimate
    /// = false`) has one batch a step and ignores this. 1, the default: a local projector gains nothing from
    /// it, and on one 2-core machine the services' replica did not either
    /// (`petrel run` on `static`, 1 replica: 18.4-19.5 ms a step with 2
    /// lanes against 13.5-16.0 with 1; the replica, zenoh and the planner
    /// share the cores, so a hidden wait is taken by their work,
    /// `docs/results/perf-15/lanes/`). Meant for replicas on other machines.
    pub lanes: usize,
    pub selection: Selection,
    pub cost: CostWeights,
    pub margins: MarginSettings,
    /// Model manifests (default: `petrel-2d.json` / `petrel-3d.json` in the model directory).
    pub model_dir: Option<PathBuf>,
    /// The global guide (`kind = "euclidean"`, the paper, in every paper
    /// preset; `"geodesic"` in `petrel`): the CLF, the model's condition
    /// (a subgoal) and the selection cost on the geodesic distance.
    pub guide: GlobalGuideSettings,
    /// The deadline per call and the evasive fallback (`anytime.rs`; the
    /// fallback only in the presets that project).
    pub anytime: AnytimeSettings,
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
            feed_back_projection: true,
            projection: ProjectionSettings::default(),
            intermediate_scp_iterations: None,
            intermediate_convergence_tolerance: Some(STOP_WHEN_FEASIBLE),
            projection_threads: 2,
            lanes: 1,
            selection: Selection::FeasibleLowestCost,
            cost: CostWeights::default(),
            margins: MarginSettings::default(),
            model_dir: None,
            guide: GlobalGuideSettings::default(),
            anytime: AnytimeSettings::default(),
        }
    }
}

impl DiffusionSettings {
    /// The step `round(theta K)` at and below which thresholded guidance and
    /// projection act.
    pub fn threshold_step(&self) -> usize {
        (self.threshold * self.steps as f64).round() as usize
    }

    /// Positive sizes, `theta` in [0, 1], `gamma` and `alpha` in (0, 1],
    /// finite non-negative gains, and valid nested settings.
    pub fn validate(&self) -> Result<(), SettingsError> {
        check(self.candidates > 0, "candidates", self.candidates, "at least 1")?;
        check(self.horizon > 0, "horizon", self.horizon, "at least 1")?;
        check(self.steps > 0, "steps", self.steps, "at least 1")?;
        non_negative("noise_scale", self.noise_scale)?;
        check(
            self.gamma > 0.0 && self.gamma <= 1.0,
            "gamma",
            self.gamma,
            "a number in (0, 1]",
        )?;
        check(
            self.alpha > 0.0 && self.alpha <= 1.0,
            "alpha",
            self.alpha,
            "a number in (0, 1]",
        )?;
        positive("kappa", self.kappa)?;
        non_negative("lambda_l", self.lambda_l)?;
        non_negative("lambda_c0", self.lambda_c0)?;
        non_negative("lambda_c_max", self.lambda_c_max)?;
        positive("violation_scale", self.violation_scale)?;
        non_negative("cost_step", self.cost_step)?;
        check(
            (0.0..=1.0).contains(&self.threshold),
            "threshold",
            self.threshold,
            "a number in [0, 1]",
        )?;
        self.projection.validate().map_err(|e| e.within("projection"))?;
        if let Some(t) = self.intermediate_convergence_tolerance {
            non_negative("intermediate_convergence_tolerance", t)?;
        }
        check(
            self.projection_threads > 0,
            "projection_threads",
            self.projection_threads,
            "at least 1",
        )?;
        check(
            (1..=self.candidates).contains(&self.lanes),
            "lanes",
            self.lanes,
            "between 1 and the number of candidates",
        )?;
        non_negative("cost.goal", self.cost.goal)?;
        non_negative("cost.projection", self.cost.projection)?;
        self.guide.validate().map_err(|e| e.within("guide"))?;
        self.anytime.validate().map_err(|e| e.within("anytime"))?;
        self.margins.validate().map_err(|e| e.within("margins"))
    }
}
