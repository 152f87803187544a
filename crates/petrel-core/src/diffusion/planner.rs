//! The loop of the diffusion planners (DESIGN §1 "The loop"), one pipeline
//! for every row of Table I (`presets.rs`).
//!
//! B candidates from noise; at every reverse step `i = K..1`: predict the
//! noise and the clean estimate, guide (paper eq. 1, `guidance.rs`), project
//! with the MPC (paper eq. 2), re-noise through the sampler's update
//! (`schedule.rs`); then select (`select.rs`), execute the first control,
//! replan next step. The model works in its normalised local frame, the
//! guidance, projection and selection in the world: `Codec` converts at the
//! edges of those stages, once each way.

use super::codec::Codec;
use super::frame::Frame;
use super::guidance::{self, GuidanceInput, Guide};
use super::model::DiffusionModel;
use super::schedule::{CosineSchedule, ReverseStep};
use super::select::{select, Candidates};
use super::settings::{DiffusionSettings, ProjectionMode, Selection};
use super::shard::{draw_noise, draw_start, GuideBuild, NoiseDraw, ReverseExecutor, ReverseJob, ShardOutcome};
use crate::anytime;
use crate::global_guide::{reach, subgoal, GeodesicGuide};
use crate::planner::{prepare_problem, Observation, Plan, Planner, PlannerError, Stage, StageTimes};
use crate::problem::{MissionSpec, PlanningProblem};
use crate::projection::{
    collect_batch, thread_pool, true_violation, ParallelProjector, ProjectionError, ProjectionSettings, Projector,
    Submitted,
};
use crate::trajectory::Trajectory;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::ops::Range;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// The clean estimate is clipped to this many standard deviations (as
/// Diffuser's `clip_denoised`).
const CLIP_X0: f64 = 3.0;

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
    /// The noise schedule (the noise of each call is drawn before it runs).
    schedule: CosineSchedule,
    projector: Box<dyn Projector>,
    /// Threads for the denoiser's batch and the guidance of the candidates
    /// (`projection_threads` of them; none when that is 1), the same pool as
    /// the local projector's. Each candidate's numbers are the same whichever
    /// thread computes them.
    pool: Option<Arc<rayon::ThreadPool>>,
    /// The pool a planning call runs on (the local projector's, also when
    /// it has one thread; else the denoiser's): its fork-joins — with the
    /// local projector one a call, each thread then running its share of
    /// the candidates' whole reverse process ([`run_job`]); with a remote
    /// one the denoiser's shares with their guidance, two a denoising step —
    /// then start from one of the pool's own threads, which takes its share
    /// at once, instead of from the caller's thread, which would hand each
    /// over and sleep until it is done (two thread wake-ups each).
    home: Option<Arc<rayon::ThreadPool>>,
    rng: ChaCha8Rng,
    /// The last call's noise not drawn yet (`B`, `d`): its shares ran on
    /// the replicas, which drew it from the generator's state they were
    /// sent, so it was not needed here. `rng` is moved past it between
    /// calls ([`Planner::catch_up`]) or at the next call's start.
    undrawn: Option<(usize, usize)>,
    previous: Option<Trajectory>,
    /// Where the reverse process runs (none: here; the services' remote
    /// executor sends it to the projection replicas).
    executor: Option<Box<dyn ReverseExecutor>>,
    /// The cached cost-to-go of the global guide (`guide.kind = "geodesic"`).
    geodesic: GeodesicGuide,
}

impl DiffusionPlanner {
    /// The planner with its local projector; one pool of
    /// `projection_threads` threads serves the denoiser, the guidance and the
    /// projection.
    pub fn new(name: &str, settings: DiffusionSettings) -> Result<Self, PlannerError> {
        settings.validate()?;
        let pool = thread_pool(settings.projection_threads);
        let projector = Box::new(ParallelProjector::on_pool(pool.clone()));
        let split = (pool.current_num_threads() > 1).then(|| pool.clone());
        Self::build(name, settings, projector, split, Some(pool))
    }

    /// The planner with another projector (the services' remote one); the
    /// denoiser and the guidance get a pool of their own.
    pub fn with_projector(
        name: &str,
        settings: DiffusionSettings,
        projector: Box<dyn Projector>,
    ) -> Result<Self, PlannerError> {
        settings.validate()?;
        let pool = (settings.projection_threads > 1).then(|| thread_pool(settings.projection_threads));
        let home = pool.clone();
        Self::build(name, settings, projector, pool, home)
    }

    fn build(
        name: &str,
        settings: DiffusionSettings,
        projector: Box<dyn Projector>,
        pool: Option<Arc<rayon::ThreadPool>>,
        home: Option<Arc<rayon::ThreadPool>>,
    ) -> Result<Self, PlannerError> {
        Ok(DiffusionPlanner {
            name: name.to_string(),
            schedule: CosineSchedule::new(settings.steps),
            settings,
            models: [None, None],
            projector,
            pool,
            home,
            rng: ChaCha8Rng::seed_from_u64(0),
            undrawn: None,
            previous: None,
            executor: None,
            geodesic: GeodesicGuide::default(),
        })
    }

    /// Uses an already loaded model (tests, services).
    pub fn set_model(&mut self, model: Arc<DiffusionModel>) {
        let slot = if model.layout().dim == 2 { 0 } else { 1 };
        self.models[slot] = Some(model);
    }

    /// Runs the reverse process through `executor` (the services').
    pub fn set_executor(&mut self, executor: Box<dyn ReverseExecutor>) {
        self.executor = Some(executor);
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

/// `f` on a batch of `b` rows, split into one share of rows per pool thread
/// (`f(first row, rows)`), the shares' results in row order; on the calling
/// thread alone without a pool of several threads.
fn split_rows<T: Send>(pool: Option<&rayon::ThreadPool>, b: usize, f: impl Fn(usize, usize) -> T + Sync) -> Vec<T> {
    let Some(pool) = pool.filter(|p| b >= 2 && p.current_num_threads() > 1) else {
        return vec![f(0, b)];
    };
    let rows = b.div_ceil(pool.current_num_threads());
    let shares: Vec<(usize, usize)> = (0..b).step_by(rows).map(|r| (r, rows.min(b - r))).collect();
    let mut parts: Vec<Option<T>> = (0..shares.len()).map(|_| None).collect();
    let f = &f;
    pool.scope(|scope| {
        for (slot, &(r, n)) in parts.iter_mut().zip(&shares) {
            scope.spawn(move |_| *slot = Some(f(r, n)));
        }
    });
    parts.into_iter().map(|p| p.expect("every share is computed")).collect()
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
    let (d, c) = (model.layout().len(), model.layout().cond_len());
    let parts = split_rows(pool, b, |r, n| {
        model.predict_eps(&x[r * d..(r + n) * d], i, &cond[r * c..(r + n) * c], n)
    });
    let mut eps = Vec::with_capacity(b * d);
    for part in parts {
        eps.extend(part?);
    }
    Ok(eps)
}

/// `b` candidates in `n` lanes of consecutive rows, as even as can be.
fn lanes(b: usize, n: usize) -> Vec<Range<usize>> {
    let n = n.clamp(1, b.max(1));
    (0..n)
        .map(|l| l * b / n..(l + 1) * b / n)
        .filter(|r| !r.is_empty())
        .collect()
}

/// Projections handed to the projector, with what they were handed over
/// with (a remote projector's fallback projects the same again).
struct Pending {
    submitted: Submitted,
    settings: ProjectionSettings,
    warms: Vec<Option<Trajectory>>,
}

/// A lane's denoising step begun ([`ReverseProcess::begin`]), to be ended.
struct Begun {
    i: usize,
    rows: Range<usize>,
    eps: Vec<f32>,
    x0: Vec<f32>,
    /// The guided candidates, the projections' targets.
    tau: Vec<Trajectory>,
    projection: Option<Pending>,
}

/// What the projections said of each candidate over the reverse process.
struct ProjectionRecord {
    distance: Vec<f64>,
    safe: Vec<bool>,
    /// The last projection of each candidate, exact (not through f32).
    last: Vec<Option<Trajectory>>,
}

/// One planning call's reverse process: the planner's parts it uses, the
/// problem in the world, the codec of this step's frame, and the batch.
/// `StageTimes::guidance` also holds the frame conversions, the sampler's
/// update and the noise: everything but the network (and the clean
/// estimate) and the QPs; in D-SafeMPC's fused phase also the wait for a
/// share's thread and the imbalance between the shares
/// ([`ReverseProcess::predict_and_guide`]).
struct ReverseProcess<'a> {
    s: &'a DiffusionSettings,
    schedule: &'a CosineSchedule,
    guidance: Option<&'a dyn Guide>,
    projector: &'a mut dyn Projector,
    pool: Option<&'a rayon::ThreadPool>,
    /// Every step's re-noising ([`draw_noise`]): of the job's rows, or of a
    /// larger job this one is a share of, read in place.
    noise: NoiseRows<'a>,
    model: &'a DiffusionModel,
    problem: &'a PlanningProblem,
    codec: Codec<'a>,
    cond: Vec<f32>,
    /// The B samples `x_i`, one after the other.
    x: Vec<f32>,
    record: ProjectionRecord,
    times: StageTimes,
    /// The anytime deadline of this call.
    deadline: Option<Instant>,
}

impl ReverseProcess<'_> {
    /// Whether every candidate of `rows` has a projection to fall back on.
    fn has_projections(&self, rows: Range<usize>) -> bool {
        self.record.last[rows].iter().all(|p| p.is_some())
    }

    /// The rows of the sample vectors of the candidates `rows`.
    fn values(&self, rows: &Range<usize>) -> Range<usize> {
        let d = self.model.layout().len();
        rows.start * d..rows.end * d
    }

    /// The reverse process in D-SafeMPC's order (the clean estimate guided,
    /// projected and put back through the sampler's update), the candidates
    /// in `lanes` of consecutive rows: each lane's step is begun (denoised,
    /// guided, its projections handed to the projector) before the previous
    /// lane's is ended (its projections collected, the update, the noise), so
    /// that a remote projector works on one lane while the planner computes
    /// the next. With one lane it is the plain loop; with any number every
    /// candidate gets the same numbers, each step's noise of each candidate
    /// drawn before the call ([`draw_noise`]). Anytime: past the
    /// deadline, a lane whose candidates all have a projection stops at its
    /// last one (so lanes may stop at different steps). Returns, per
    /// candidate, whether its last step projected, and whether a lane stopped
    /// at the deadline.
    fn run_lanes(&mut self, lanes: &[Range<usize>]) -> Result<(Vec<bool>, bool), PlannerError> {
        let k = self.s.steps;
        let mut begun = Vec::with_capacity(lanes.len());
        for rows in lanes {
            begun.push(Some(self.begin(k, rows.clone())?));
        }
        let mut projected_last = vec![false; self.record.safe.len()];
        let mut at_deadline = false;
        for i in (1..=k).rev() {
            for (lane, rows) in begun.iter_mut().zip(lanes) {
                let Some(b) = lane.take() else { continue };
                let last = self.end(b)?;
                projected_last[rows.clone()].fill(last);
                if i == 1 {
                    continue;
                }
                if anytime::past(self.deadline) && self.has_projections(rows.clone()) {
                    at_deadline = true;
                    projected_last[rows.clone()].fill(true);
                    continue;
                }
                *lane = Some(self.begin(i - 1, rows.clone())?);
            }
        }
        Ok((projected_last, at_deadline))
    }

    /// D-SafeMPC's step `i` for the candidates `rows`, up to its projections
    /// handed to the projector: predict, guide, submit.
    fn begin(&mut self, i: usize, rows: Range<usize>) -> Result<Begun, PlannerError> {
        let step = ReverseStep::new(self.schedule, i);
        let guide = self.guidance.filter(|g| g.acts_at(i));
        let project = self.s.projection_mode.acts_at(i, self.s.threshold_step());
        let (eps, x0, tau) = self.predict_and_guide(&step, guide, rows.clone())?;
        let projection = if project {
            Some(self.submit(i, &tau, rows.clone())?)
        } else {
            None
        };
        Ok(Begun {
            i,
            rows,
            eps,
            x0,
            tau,
            projection,
        })
    }

    /// The rest of a begun step: the projections collected (fed back, or
    /// for the ablation only recorded), the sampler's update from the
    /// projected clean estimate, the noise. Returns whether it was the last
    /// step and projected.
    fn end(&mut self, begun: Begun) -> Result<bool, PlannerError> {
        let Begun {
            i,
            rows,
            eps,
            x0,
            mut tau,
            projection,
        } = begun;
        let projected = projection.is_some();
        if let Some(p) = projection {
            if self.s.feed_back_projection {
                self.complete(&mut tau, rows.clone(), p)?;
            } else {
                // The ablation: the projections recorded, the step continued
                // from the guided sample.
                self.complete(&mut tau.clone(), rows.clone(), p)?;
            }
        }
        let step = ReverseStep::new(self.schedule, i);
        let values = self.values(&rows);
        self.times.time(Stage::Guidance, || {
            let mut x0 = x0;
            self.codec.encode_batch(&tau, &mut x0, true);
            let next = self.s.sampler.update(&step, &self.x[values.clone()], &eps, &x0);
            self.x[values.clone()].copy_from_slice(&next);
        });
        self.renoise(&step, values);
        Ok(projected && i == 1)
    }

    /// DPCC's reverse step `i`: predict, guide, re-noise, project. Returns
    /// whether it was the last step and projected.
    fn step(&mut self, i: usize) -> Result<bool, PlannerError> {
        let step = ReverseStep::new(self.schedule, i);
        let guide = self.guidance.filter(|g| g.acts_at(i));
        let project = self.s.projection_mode.acts_at(i, self.s.threshold_step());
        // Sample x_{i-1} around the (guided) mean, then project it.
        let (eps, mut x0) = self.predict(&step)?;
        if let Some(g) = guide.filter(|g| g.input() == GuidanceInput::CleanEstimate) {
            self.guide_in_world(g, &mut x0, &step);
        }
        let mut mean = self
            .times
            .time(Stage::Guidance, || self.s.sampler.update(&step, &self.x, &eps, &x0));
        if let Some(g) = guide.filter(|g| g.input() == GuidanceInput::Target) {
            self.guide_in_world(g, &mut mean, &step);
        }
        self.x = mean;
        self.renoise(&step, 0..self.x.len());
        if project {
            let mut tau = self.times.time(Stage::Guidance, || self.codec.decode_batch(&self.x));
            let rows = 0..tau.len();
            let p = self.submit(i, &tau, rows.clone())?;
            self.complete(&mut tau, rows, p)?;
            if self.s.feed_back_projection {
                self.times
                    .time(Stage::Guidance, || self.codec.encode_batch(&tau, &mut self.x, true));
            }
        }
        Ok(project && i == 1)
    }

    /// Predict: the predicted noise and, from it, the clean estimate of every candidate.
    fn predict(&mut self, step: &ReverseStep) -> Result<(Vec<f32>, Vec<f32>), PlannerError> {
        let (pool, model, x, cond, b) = (self.pool, self.model, &self.x, &self.cond, self.record.safe.len());
        self.times.time(Stage::Denoise, || {
            let eps =
                predict_eps_split(pool, model, x, step.i, cond, b).map_err(|e| PlannerError::Model(e.to_string()))?;
            let x0 = step.x0_estimate(x, &eps, CLIP_X0);
            Ok((eps, x0))
        })
    }

    /// Predict, then guide (D-SafeMPC's order): the predicted noise, the
    /// clean estimate of every candidate of `rows`, and each decoded into
    /// the world and guided by `guide`. Each pool thread guides the
    /// candidates of its own share of the denoiser's rows right after
    /// computing them, with no second fork-join between the two phases: the
    /// numbers are those of [`Self::predict`] followed by [`Self::guide`]
    /// (each row and each candidate is computed alone). Of the phase's wall
    /// time, the longest denoiser time among the shares counts as
    /// denoising and the rest — the guidance, a share's wait for its
    /// thread, the imbalance between the shares, the joining — as guidance.
    #[allow(clippy::type_complexity)]
    fn predict_and_guide(
        &mut self,
        step: &ReverseStep,
        guide: Option<&dyn Guide>,
        rows: Range<usize>,
    ) -> Result<(Vec<f32>, Vec<f32>, Vec<Trajectory>), PlannerError> {
        let (model, codec, problem) = (self.model, &self.codec, self.problem);
        let (d, c) = (model.layout().len(), model.layout().cond_len());
        let x = &self.x[self.values(&rows)];
        let cond = &self.cond[rows.start * c..rows.end * c];
        let started = Instant::now();
        let parts = split_rows(self.pool, rows.len(), |r, n| {
            let share = Instant::now();
            let xs = &x[r * d..(r + n) * d];
            let eps = model.predict_eps(xs, step.i, &cond[r * c..(r + n) * c], n)?;
            let x0 = step.x0_estimate(xs, &eps, CLIP_X0);
            let denoised = share.elapsed();
            let mut tau = codec.decode_batch(&x0);
            if let Some(g) = guide {
                tau.iter_mut().for_each(|t| g.guide(problem, t, step));
            }
            Ok((eps, x0, tau, denoised))
        });
        let (b, mut denoised) = (rows.len(), std::time::Duration::ZERO);
        let (mut eps, mut x0, mut tau) = (
            Vec::with_capacity(b * d),
            Vec::with_capacity(b * d),
            Vec::with_capacity(b),
        );
        for part in parts {
            let (e, x, t, dn) = part.map_err(|e: candle_core::Error| PlannerError::Model(e.to_string()))?;
            eps.extend(e);
            x0.extend(x);
            tau.extend(t);
            denoised = denoised.max(dn);
        }
        let wall = started.elapsed();
        let denoised = denoised.min(wall);
        self.times.denoise += denoised.as_secs_f64() * 1e3;
        self.times.guidance += (wall - denoised).as_secs_f64() * 1e3;
        Ok((eps, x0, tau))
    }

    /// Guide: the guidance of every candidate (over the pool's threads: each
    /// candidate's numbers are the same whichever thread computes them).
    fn guide(&mut self, g: &dyn Guide, tau: &mut [Trajectory], step: &ReverseStep) {
        let (problem, pool) = (self.problem, self.pool);
        self.times.time(Stage::Guidance, || {
            let guide = |t: &mut Trajectory| g.guide(problem, t, step);
            match pool {
                Some(pool) => {
                    use rayon::prelude::*;
                    pool.install(|| tau.par_iter_mut().for_each(guide));
                }
                None => tau.iter_mut().for_each(guide),
            }
        });
    }

    /// Guidance of sample vectors that stay in the model's frame (DPCC's
    /// order): decoded, guided, encoded back (not in-painted).
    fn guide_in_world(&mut self, g: &dyn Guide, x: &mut [f32], step: &ReverseStep) {
        let mut tau = self.times.time(Stage::Guidance, || self.codec.decode_batch(x));
        self.guide(g, &mut tau, step);
        self.times
            .time(Stage::Guidance, || self.codec.encode_batch(&tau, x, false));
    }

    /// The projection settings of step `i` (the intermediate steps' own
    /// SCP limits), under the call's deadline.
    fn step_settings(&self, i: usize) -> ProjectionSettings {
        let s = self.s;
        ProjectionSettings {
            scp_iterations: match s.intermediate_scp_iterations {
                Some(n) if i > 1 => n,
                _ => s.projection.scp_iterations,
            },
            convergence_tolerance: match s.intermediate_convergence_tolerance {
                Some(t) if i > 1 => t,
                _ => s.projection.convergence_tolerance,
            },
            deadline: self.deadline,
            ..s.projection.clone()
        }
    }

    /// Project, first half: the projections (eq. 2) of the candidates `rows`
    /// (`tau`) handed to the projector. Each candidate is linearised at its
    /// previous projection (feasible, so its first QP is too); the first
    /// time at the rollout of the guided trajectory's controls (the guided
    /// trajectory is the QP's target).
    fn submit(&mut self, i: usize, tau: &[Trajectory], rows: Range<usize>) -> Result<Pending, PlannerError> {
        let settings = self.step_settings(i);
        let warms: Vec<Option<Trajectory>> = self.record.last[rows].iter_mut().map(|p| p.take()).collect();
        let (problem, projector) = (self.problem, &mut *self.projector);
        let submitted = self.times.time(Stage::Projection, || {
            projector.submit_batch(problem, &settings, tau, &warms)
        })?;
        Ok(Pending {
            submitted,
            settings,
            warms,
        })
    }

    /// Project, second half: the projections of `rows` collected, recorded,
    /// and put in `tau` (the targets they were submitted with).
    fn complete(&mut self, tau: &mut [Trajectory], rows: Range<usize>, p: Pending) -> Result<(), PlannerError> {
        let (problem, projector, record) = (self.problem, &mut *self.projector, &mut self.record);
        self.times.time(Stage::Projection, || {
            let reports = collect_batch(projector, problem, &p.settings, tau, &p.warms, p.submitted)?;
            if reports.len() != tau.len() {
                // A candidate without its report would keep an older step's
                // verdict: refuse the call rather than fly it.
                return Err(ProjectionError::InvalidInput(format!(
                    "{} projections for {} candidates",
                    reports.len(),
                    tau.len()
                ))
                .into());
            }
            for ((c, slot), r) in rows.zip(tau.iter_mut()).zip(reports) {
                record.distance[c] += r.distance;
                record.safe[c] = r.safe;
                record.last[c] = Some(r.trajectory.clone());
                *slot = r.trajectory;
            }
            Ok(())
        })
    }

    /// Re-noise: `x_{i-1} = update + sigma_i z`, the current position in-painted.
    /// Of the sample vectors' `values` (whole candidates); `sigma_i z` drawn
    /// before the call ([`draw_noise`]).
    fn renoise(&mut self, step: &ReverseStep, values: Range<usize>) {
        let sigma = self.s.sampler.noise_std(step, self.s.noise_scale);
        let d = self.model.layout().len();
        let block = (self.s.steps - step.i) * self.noise.rows * d + self.noise.first * d;
        let noise = &self.noise.values[block + values.start..block + values.end];
        self.times.time(Stage::Guidance, || {
            if sigma > 0.0 {
                for (v, z) in self.x[values.clone()].iter_mut().zip(noise) {
                    *v += *z;
                }
            }
            self.codec.inpaint_batch(&mut self.x[values]);
        });
    }

    /// The job's outcome: each candidate's last sample and what its
    /// projections said.
    fn outcome(self, projected_last: Vec<bool>, at_deadline: bool) -> ShardOutcome {
        ShardOutcome {
            x: self.x,
            distance: self.record.distance,
            safe: self.record.safe,
            last: self.record.last,
            projected_last,
            at_deadline,
            times: self.times,
        }
    }
}

/// The candidates in the world after the reverse process, and which are
/// safe: the last projection of each whose last step projected
/// (`projected_last`); otherwise the decoded sample with `p_0` the measured
/// position, judged by what flying its controls does.
fn finish(
    s: &DiffusionSettings,
    problem: &PlanningProblem,
    codec: &Codec,
    outcome: &mut ShardOutcome,
    position: &[f64],
) -> Vec<Trajectory> {
    let mut candidates = codec.decode_batch(&outcome.x);
    for (c, t) in candidates.iter_mut().enumerate() {
        if outcome.projected_last[c] {
            if let Some(p) = outcome.last[c].take() {
                *t = p;
            }
            continue;
        }
        t.positions[..position.len()].copy_from_slice(position);
        let roll = Trajectory::from_controls(position, t.controls.clone(), t.dt);
        outcome.safe[c] = true_violation(problem, &roll, true) <= s.projection.feasibility_tolerance;
    }
    candidates
}

/// The reverse process of `job` (the planning call's candidates, or a share
/// of them) with `model`, projecting through `projector`, the denoiser's
/// rows and the guidance over `pool`'s threads: the planner runs its whole
/// batch through this, a projection replica the share it is sent. Checks
/// the job against the model first (a typed error names what is wrong).
///
/// With the in-process projector on a pool of several threads, the job's
/// candidates are split into one share a thread, and each thread runs its
/// share's whole reverse process with its own worker: no hand-over between
/// the threads at each denoising step (two fork-joins a step otherwise),
/// the same numbers (each candidate's are its own, and each share stops at
/// the deadline as a lane does).
pub fn run_job(
    job: &ReverseJob,
    model: &DiffusionModel,
    projector: &mut dyn Projector,
    pool: Option<&rayon::ThreadPool>,
) -> Result<ShardOutcome, PlannerError> {
    check_job(job, model)?;
    let threads = pool.map_or(1, |p| p.current_num_threads()).min(job.rows);
    let all = NoiseRows {
        values: &job.noise,
        rows: job.rows,
        first: 0,
    };
    if let Some(parallel) = projector
        .as_parallel()
        .filter(|p| threads > 1 && p.threads() >= threads)
    {
        // Each share reads its rows of the job's noise in place.
        let rows = lanes(job.rows, threads);
        let shares: Vec<ReverseJob> = rows.iter().map(|r| job.share_without_noise(r.clone())).collect();
        let parts = parallel.on_workers(shares.len(), |i, worker| {
            let noise = NoiseRows {
                first: rows[i].start,
                ..all
            };
            run_share(&shares[i], noise, model, worker, None)
        });
        return Ok(ShardOutcome::concat(parts.into_iter().collect::<Result<_, _>>()?));
    }
    run_share(job, all, model, projector, pool)
}

/// Every step's noise of a job (`values`, a block of `rows` sample vectors
/// a step), of which a share's candidates are the rows from `first` on.
#[derive(Clone, Copy)]
struct NoiseRows<'a> {
    values: &'a [f32],
    rows: usize,
    first: usize,
}

/// [`run_job`] of a checked job, all its candidates through `projector`,
/// their noise read from `noise`.
fn run_share(
    job: &ReverseJob,
    noise: NoiseRows<'_>,
    model: &DiffusionModel,
    projector: &mut dyn Projector,
    pool: Option<&rayon::ThreadPool>,
) -> Result<ShardOutcome, PlannerError> {
    let s = &job.settings;
    let schedule = CosineSchedule::new(s.steps);
    let guidance = guidance::from_settings(s);
    let codec = Codec::new(model, Frame::new(&job.position, &job.target), job.dt);
    let b = job.rows;
    let mut run = ReverseProcess {
        s,
        schedule: &schedule,
        guidance: guidance.as_deref(),
        projector,
        pool,
        noise,
        model,
        problem: &job.problem,
        cond: codec.condition(&job.target, b),
        codec,
        x: job.x.clone(),
        record: ProjectionRecord {
            distance: vec![0.0; b],
            safe: vec![false; b],
            last: vec![None; b],
        },
        times: StageTimes::default(),
        deadline: job.deadline,
    };
    let (projected_last, at_deadline) = if s.project_clean_estimate {
        run.run_lanes(&lanes(b, s.lanes))?
    } else {
        let mut projected_last = false;
        let mut at_deadline = false;
        for i in (1..=s.steps).rev() {
            // Anytime: past the deadline, once every candidate has a
            // projection (the planners that project), stop and select
            // among the last projections.
            if anytime::past(run.deadline) && run.has_projections(0..b) {
                at_deadline = true;
                projected_last = true;
                break;
            }
            projected_last = run.step(i)?;
        }
        (vec![projected_last; b], at_deadline)
    };
    Ok(run.outcome(projected_last, at_deadline))
}

/// Whether `job` fits `model`: drawn for its weights, its horizon, steps,
/// dimension and sample length (what [`run_job`] checks first).
pub fn check_job(job: &ReverseJob, model: &DiffusionModel) -> Result<(), PlannerError> {
    let s = &job.settings;
    let layout = model.layout();
    if job.model_sha256 != model.manifest.weights_sha256 {
        return Err(PlannerError::InvalidJob(format!(
            "drawn for the model with weights {}, this one has {}",
            short(&job.model_sha256),
            short(&model.manifest.weights_sha256)
        )));
    }
    if layout.horizon != s.horizon || model.manifest.diffusion_steps != s.steps {
        return Err(PlannerError::InvalidJob(format!(
            "the model has H = {}, K = {}; the job's settings H = {}, K = {}",
            layout.horizon, model.manifest.diffusion_steps, s.horizon, s.steps
        )));
    }
    job.check(layout.len(), layout.dim)
}

/// The first characters of a hash, for messages (any text: a hash off the
/// wire may not be one).
fn short(sha: &str) -> String {
    sha.chars().take(12).collect()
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
        self.undrawn = None;
        self.previous = None;
        self.geodesic.reset();
    }

    fn plan(&mut self, mission: &MissionSpec, obs: &Observation) -> Result<Plan, PlannerError> {
        self.catch_up();
        match self.home.clone() {
            Some(home) => home.install(|| self.plan_on_pool(mission, obs)),
            None => self.plan_on_pool(mission, obs),
        }
    }

    /// The generator moved past the last call's noise, if the call did not
    /// draw it: the same state as if it had (the next call's numbers do not
    /// depend on where this runs).
    fn catch_up(&mut self) {
        if let Some((b, d)) = self.undrawn.take() {
            draw_noise(&mut self.rng, &self.settings, &self.schedule, b, d);
        }
    }
}

impl DiffusionPlanner {
    /// One planning call ([`Planner::plan`]), on a thread of `home`.
    fn plan_on_pool(&mut self, mission: &MissionSpec, obs: &Observation) -> Result<Plan, PlannerError> {
        let started = Instant::now();
        let model = self.model(mission.dim)?;
        let s = &self.settings;
        // The model's condition: the goal, or with the global guide the
        // subgoal where the geodesic path leaves the horizon's reach (the
        // CLF and the selection then follow the geodesic distance). The
        // (cached) cost-to-go counts as guidance time; none (the straight
        // line) with the euclidean guide, or for a while when the static
        // tracks enclose the goal.
        let mut times = StageTimes::default();
        let builds = self.geodesic.builds;
        let problem = prepare_problem(
            mission,
            obs,
            s.horizon,
            &s.margins,
            &s.guide,
            &mut self.geodesic,
            &mut times,
        )?;
        let target = match &problem.cost_to_go {
            Some(c) => subgoal(&c.0, obs.position, reach(&s.guide, mission, s.horizon)),
            None => obs.goal.to_vec(),
        };
        let b = s.candidates;
        let codec = Codec::new(&model, Frame::new(obs.position, &target), mission.dt);
        let d = codec.layout.len();
        let mut x = draw_start(&mut self.rng, b, d);
        codec.inpaint_batch(&mut x);
        let deadline = s.anytime.deadline(started, mission.dt);
        // The noise is drawn here (where it counts as guidance time, as it
        // did drawn step by step), or by the executor if it needs it; if
        // not, the generator is moved past it later.
        let noise_draw = NoiseDraw::of(&self.rng, b);
        let (rng, schedule) = (&mut self.rng, &self.schedule);
        let mut drawn = false;
        let mut draw = || {
            drawn = true;
            draw_noise(rng, s, schedule, b, d)
        };
        let mut job = ReverseJob {
            settings: s.clone(),
            position: obs.position.to_vec(),
            target,
            dt: mission.dt,
            first: 0,
            rows: b,
            x,
            noise: Vec::new(),
            noise_draw: Some(noise_draw),
            deadline,
            model_sha256: model.manifest.weights_sha256.clone(),
            guide: problem
                .cost_to_go
                .as_ref()
                .map(|c| GuideBuild::of(&c.0, &mission.bounds_min, &mission.bounds_max)),
            problem,
        };
        let (projector, pool) = (self.projector.as_mut(), self.pool.as_deref());
        let mut local = |job: &ReverseJob| run_job(job, &model, &mut *projector, pool);
        let outcome = match self.executor.as_mut() {
            // A geodesic-guided job carries its field's inputs (`guide`,
            // set above whenever there is a field): any job can go.
            Some(e) => e.run_drawing(&mut job, &mut draw, &mut local),
            None => {
                job.noise = times.time(Stage::Guidance, &mut draw);
                local(&job)
            }
        };
        // (Failed or not, the call's noise is the generator's past.)
        if !drawn {
            self.undrawn = Some((b, d));
        }
        let mut outcome = outcome?;
        let lengths = [
            outcome.x.len() / d.max(1),
            outcome.distance.len(),
            outcome.safe.len(),
            outcome.last.len(),
            outcome.projected_last.len(),
        ];
        if lengths.iter().any(|&n| n != b) || outcome.x.len() != b * d {
            return Err(PlannerError::InvalidJob(format!(
                "the reverse process gave back {lengths:?} (samples, distances, verdicts, projections, flags) for {b} candidates"
            )));
        }
        let ReverseJob { problem, .. } = job;
        times.add(&outcome.times);
        let mut at_deadline = outcome.at_deadline;
        let candidates = times.time(Stage::Selection, || {
            finish(s, &problem, &codec, &mut outcome, obs.position)
        });
        let record = outcome;
        let chosen = times.time(Stage::Selection, || {
            let previous = (s.selection == Selection::ClosestToPrevious)
                .then(|| self.previous.as_ref().map(|p| p.shifted(obs.position)))
                .flatten();
            let c = Candidates {
                trajectories: &candidates,
                safe: &record.safe,
                projection_distance: &record.distance,
            };
            select(s.selection, &problem, &s.cost, s.steps, &c, previous.as_ref())
        });
        let mut trajectory = candidates[chosen].clone();
        let mut safe = record.safe[chosen];
        let mut candidates = candidates;
        // No feasible candidate: the evasive fallback (the presets that project).
        let evasive = !safe && s.anytime.evasive && s.projection_mode != ProjectionMode::None;
        let mut backup = false;
        if evasive {
            let settings = ProjectionSettings {
                deadline: s.anytime.evasion_deadline(started, mission.dt),
                ..s.projection.clone()
            };
            let projector = self.projector.as_mut();
            let previous = self.previous.as_ref().filter(|_| s.anytime.backup);
            let f = times.time(Stage::Projection, || {
                anytime::evade(
                    &problem,
                    &settings,
                    s.anytime.evasion_scale,
                    projector,
                    &candidates,
                    previous,
                )
            });
            candidates.push(f.trajectory.clone());
            (trajectory, safe, backup) = (f.trajectory, f.safe, f.backup);
        }
        at_deadline |= anytime::past(deadline);
        self.previous = Some(trajectory.clone());
        Ok(Plan {
            command: trajectory.control(0).to_vec(),
            safe,
            trajectory,
            candidates,
            times,
            at_deadline,
            evasive,
            backup,
            guide_built: self.geodesic.builds != builds,
        })
    }
}
