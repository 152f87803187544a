//! The MPC projection of paper eq. (2):
//! `min ||tau - tau~||_Q^2` s.t. the dynamics `p_{k+1} = p_k + dt u_k`, `p_0` fixed,
//! `|u_i| <= u_max`, the workspace box, and `h >= 0` at every horizon step.
//!
//! Each obstacle constraint is linearised at the current iterate into the
//! tangent half-space `n^T (p_k - c_j(k)) >= r_jk`, which lies outside the
//! sphere (an inner approximation: every QP solution is collision-free at the
//! knot points). A run of consecutive knot points inside one obstacle shares
//! one sideways normal (radial normals there push neighbours opposite ways,
//! which the velocity bound cannot follow: DESIGN §5). Sequential convex
//! programming re-linearises at the solution. The reference projector,
//! Clarabel, solves each sparse QP with the states as variables (a solver is
//! kept and updated in place while the sparsity pattern is unchanged); the
//! fast one, [`StructuredProjector`], solves it in the controls by a dual
//! active-set method.
//!
//! Outcomes are data: an infeasible QP is reported, and the fallback is a
//! least-violation solve (obstacle rows relaxed by slacks, with an L1
//! penalty in Clarabel, or a quadratic one in the structured solver), judged
//! like any iterate: `safe` is only set when the returned trajectory
//! satisfies the true nonlinear constraints.

use crate::geometry::{dist, dist2, dot, norm, perpendicular};
use crate::problem::PlanningProblem;
use crate::settings::{check, non_negative, positive, SettingsError};
use crate::trajectory::Trajectory;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
    ZeroConeT,
};
use serde::{Deserialize, Serialize};

/// Tunables of the projection, with their defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProjectionSettings {
    /// Maximum SCP iterations (re-linearisations).
    pub scp_iterations: usize,
    /// Obstacle-step pairs whose clearance at the linearisation point exceeds
    /// this (m) are left out of the QP; the final check covers every pair.
    pub neighbourhood: f64,
    /// Weights of `Q` on positions and controls.
    pub position_weight: f64,
    pub control_weight: f64,
    /// `false` drops the dynamics rows (the `model-free` baseline).
    pub with_dynamics: bool,
    /// L1 penalty on the slacks of the least-violation fallback (per m).
    pub slack_penalty: f64,
    /// Which solver the structured projector's least-violation QP (L1, the
    /// fallback when a linearised QP has no solution) goes to: `structured`
    /// (the dual active-set solver, the default) or `clarabel` (the
    /// reference): the same QP, see `LeastViolation`.
    pub least_violation: LeastViolation,
    /// A trajectory is feasible when every true constraint holds to this.
    pub feasibility_tolerance: f64,
    /// SCP stops once no knot point moves more than this (m).
    pub convergence_tolerance: f64,
    /// Obstacle rows ask for this much more than the required distance, so
    /// that the interior-point solver's tolerance cannot leave a point inside.
    pub row_backoff: f64,
    /// Clarabel's iteration limit per QP.
    pub max_solver_iterations: u32,
    /// Clip the target's controls to the bound before the QP.
    pub clip_target_controls: bool,
    /// The anytime planner's deadline (not a setting: the planner sets it
    /// per call). Past it, SCP stops after its current iteration, the
    /// restart from the hover and the least-violation QP are skipped, and the
    /// best iterate so far is returned (judged as always).
    #[serde(skip)]
    pub deadline: Option<std::time::Instant>,
}

/// Who solves the structured projector's least-violation QP: the obstacle
/// rows relaxed by slacks of L1 penalty `slack_penalty`, the workspace and
/// control rows hard.
///
/// Measured (`docs/results/perf-15/l1/`): the structured solver's answers
/// are Clarabel's to its tolerance (objectives equal to 1e-8 relative,
/// lower by up to ~6e-6: Clarabel's interior point stops short); at 10 x 4
/// with the deadline off the five public scenarios fly with the same SCGR,
/// violations and smallest clearances as with Clarabel's, and `own/deck-3d`
/// (100 spheres), where the fallback was about a fifth of the time, takes
/// less time per action (see there). An earlier structured QP, with
/// quadratically penalised slacks, spread its violations over every
/// active row and lowered smallest clearances: replaced.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LeastViolation {
    /// Clarabel's interior-point method (the reference).
    Clarabel,
    /// The structured solver's dual active-set method, its relaxed rows'
    /// multipliers capped at the penalty.
    #[default]
    Structured,
}

impl ProjectionSettings {
    /// Whether the deadline has passed.
    pub fn past_deadline(&self) -> bool {
        crate::anytime::past(self.deadline)
    }
}

impl Default for ProjectionSettings {
    fn default() -> Self {
        ProjectionSettings {
            scp_iterations: 4,
            neighbourhood: 1.5,
            position_weight: 1.0,
            control_weight: 0.1,
            with_dynamics: true,
            slack_penalty: 1e3,
            least_violation: LeastViolation::Structured,
            feasibility_tolerance: 1e-6,
            convergence_tolerance: 1e-3,
            row_backoff: 1e-6,
            max_solver_iterations: 100,
            clip_target_controls: true,
            deadline: None,
        }
    }
}

impl ProjectionSettings {
    /// The weights and tolerances are finite and not negative; `Q` is
    /// positive definite (`control_weight > 0`: the structured solver inverts
    /// `G`); the slack penalty and the neighbourhood are positive. An
    /// `scp_iterations` of 0 runs one iteration.
    pub fn validate(&self) -> Result<(), SettingsError> {
        positive("neighbourhood", self.neighbourhood)?;
        non_negative("position_weight", self.position_weight)?;
        positive("control_weight", self.control_weight)?;
        positive("slack_penalty", self.slack_penalty)?;
        non_negative("feasibility_tolerance", self.feasibility_tolerance)?;
        non_negative("convergence_tolerance", self.convergence_tolerance)?;
        non_negative("row_backoff", self.row_backoff)?;
        check(
            self.max_solver_iterations > 0,
            "max_solver_iterations",
            self.max_solver_iterations,
            "at least 1",
        )
    }
}

/// How a projection ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProjectionStatus {
    /// The trajectory satisfies every true constraint.
    Solved,
    /// The linearised problem had no solution; the trajectory is the
    /// least-violation fallback.
    Infeasible,
    /// SCP or the solver ran out of iterations before a feasible trajectory.
    IterationLimit,
    /// The solver failed numerically; the trajectory is the last iterate.
    NumericalError,
}

/// The result of one projection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProjectionReport {
    pub trajectory: Trajectory,
    pub status: ProjectionStatus,
    /// True only when `status == Solved`.
    pub safe: bool,
    pub scp_iterations: u32,
    pub solver_iterations: u32,
    /// Largest violation of the true constraints (dynamics, control bound,
    /// workspace box, clearance), >= 0.
    pub max_violation: f64,
    /// `||tau - tau~||_Q^2`.
    pub distance: f64,
    /// Whether the last QP was the slack fallback.
    pub used_fallback: bool,
}

/// Errors of a projector that is not local (a remote one can time out).
#[derive(Debug, thiserror::Error)]
pub enum ProjectionError {
    #[error("projection request failed: {0}")]
    Transport(String),
    #[error("projection input is invalid: {0}")]
    InvalidInput(String),
}

/// A batch handed to [`Projector::submit_batch`]: projected already (a
/// local projector), or on its way (a remote one's requests), to be waited
/// for by [`Projector::wait_batch`] of the same projector.
pub enum Submitted {
    Done(Vec<ProjectionReport>),
    /// What the projector needs to collect the batch, its own type.
    Pending(Box<dyn std::any::Any + Send>),
}

/// Anything that projects candidates: the local Clarabel projector, or a
/// remote one over the bus (services).
pub trait Projector: Send {
    /// Projects `target` (tau~); `warm` is the linearisation point (defaults
    /// to the rollout of the target's controls from `p_0`).
    fn project(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        warm: Option<&Trajectory>,
    ) -> ProjectionReport;

    /// The in-process projector of one worker a pool thread, for a caller
    /// that splits its own work by candidates over that pool (the diffusion
    /// planner's reverse process, [`ParallelProjector::on_workers`]); None
    /// for any other projector (a remote one keeps its batches).
    fn as_parallel(&mut self) -> Option<&mut ParallelProjector> {
        None
    }

    /// Projects a batch, each target with its own linearisation point; a
    /// remote projector shards it, a parallel one spreads it over threads.
    fn project_batch(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        targets: &[Trajectory],
        warms: &[Option<Trajectory>],
    ) -> Result<Vec<ProjectionReport>, ProjectionError> {
        Ok(targets
            .iter()
            .enumerate()
            .map(|(i, t)| self.project(problem, settings, t, warms.get(i).and_then(|w| w.as_ref())))
            .collect())
    }

    /// Starts projecting a batch and returns before it is done where the
    /// projector can (a remote one: its requests are sent, and the caller
    /// may work while the replicas project); a local projector projects it
    /// here. The same reports as [`Self::project_batch`], collected by
    /// [`Self::wait_batch`] with the same arguments.
    fn submit_batch(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        targets: &[Trajectory],
        warms: &[Option<Trajectory>],
    ) -> Result<Submitted, ProjectionError> {
        self.project_batch(problem, settings, targets, warms)
            .map(Submitted::Done)
    }

    /// The reports of a batch this projector's [`Self::submit_batch`]
    /// started, given the same arguments.
    fn wait_batch(
        &mut self,
        _problem: &PlanningProblem,
        _settings: &ProjectionSettings,
        _targets: &[Trajectory],
        _warms: &[Option<Trajectory>],
        _pending: Box<dyn std::any::Any + Send>,
    ) -> Result<Vec<ProjectionReport>, ProjectionError> {
        Err(ProjectionError::InvalidInput(
            "this projector sends no batch off, so it has none to wait for".into(),
        ))
    }
}

/// The reports of a submitted batch: at once when it is done, else from
/// the projector that started it.
pub fn collect_batch(
    projector: &mut dyn Projector,
    problem: &PlanningProblem,
    settings: &ProjectionSettings,
    targets: &[Trajectory],
    warms: &[Option<Trajectory>],
    submitted: Submitted,
) -> Result<Vec<ProjectionReport>, ProjectionError> {
    match submitted {
        Submitted::Done(reports) => Ok(reports),
        Submitted::Pending(p) => projector.wait_batch(problem, settings, targets, warms, p),
    }
}

/// Structured projectors on a small thread pool, one per pool thread: the
/// candidates of a batch are taken one at a time by whichever thread is free
/// (a candidate that needs the slower fallback does not hold up a fixed share
/// of the batch). A projection depends only on its inputs, not on which
/// worker ran it (tested), so the batch's result does not depend on the
/// thread count.
pub struct ParallelProjector {
    workers: Vec<std::sync::Mutex<StructuredProjector>>,
    /// One a pool thread, for the candidates it takes from another
    /// thread's share ([`HelpedWorker`]): never a share's own worker, which
    /// its thread may be holding while it helps.
    helpers: Vec<std::sync::Mutex<StructuredProjector>>,
    pool: std::sync::Arc<rayon::ThreadPool>,
}

/// A pool of `threads` (at least 1) persistent threads: the planner's one
/// pool, shared by its denoiser, its guidance and its projector (two pools on
/// two cores spin against each other between their bursts of work).
pub fn thread_pool(threads: usize) -> std::sync::Arc<rayon::ThreadPool> {
    std::sync::Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .thread_name(|i| format!("petrel-worker-{i}"))
            .build()
            .expect("a thread pool of a few threads can be built"),
    )
}

impl ParallelProjector {
    /// `threads` workers (at least 1) on a pool of their own.
    pub fn new(threads: usize) -> Self {
        Self::on_pool(thread_pool(threads))
    }

    /// One worker per thread of `pool`, a pool shared with other work.
    pub fn on_pool(pool: std::sync::Arc<rayon::ThreadPool>) -> Self {
        let projectors = || {
            (0..pool.current_num_threads())
                .map(|_| std::sync::Mutex::new(StructuredProjector::new()))
                .collect()
        };
        ParallelProjector {
            workers: projectors(),
            helpers: projectors(),
            pool,
        }
    }

    /// Threads of the pool (and workers).
    pub fn threads(&self) -> usize {
        self.workers.len()
    }

    /// `f(i, worker)` for `i = 0..n` (`n` at most [`Self::threads`]) at
    /// once over the pool's threads, each `i` with a worker of its own
    /// (`i`'s, so that no two share one even when one thread runs both);
    /// the results in order of `i`. Each worker's batches are open to the
    /// pool's other threads once they are idle ([`HelpedWorker`]): a share
    /// that finishes first helps the other with its projections instead of
    /// waiting for it.
    pub fn on_workers<T: Send>(&self, n: usize, f: impl Fn(usize, &mut HelpedWorker<'_>) -> T + Sync) -> Vec<T> {
        assert!(n <= self.workers.len(), "{n} shares for {} workers", self.workers.len());
        let mut out: Vec<Option<T>> = (0..n).map(|_| None).collect();
        let (f, workers, helpers) = (&f, &self.workers, &self.helpers[..]);
        self.pool.scope(|scope| {
            for (i, slot) in out.iter_mut().enumerate() {
                scope.spawn(move |_| {
                    let mut w = workers[i].lock().unwrap_or_else(|e| e.into_inner());
                    let mut helped = HelpedWorker { own: &mut w, helpers };
                    *slot = Some(f(i, &mut helped));
                });
            }
        });
        out.into_iter().map(|r| r.expect("every share is run")).collect()
    }

    /// The worker of the calling pool thread.
    fn worker(&self) -> std::sync::MutexGuard<'_, StructuredProjector> {
        let i = rayon::current_thread_index().unwrap_or(0) % self.workers.len();
        // Each pool thread has its own worker, so the lock is never contended;
        // a worker whose projection panicked is still usable.
        self.workers[i].lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Projector for ParallelProjector {
    fn as_parallel(&mut self) -> Option<&mut ParallelProjector> {
        Some(self)
    }

    fn project(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        warm: Option<&Trajectory>,
    ) -> ProjectionReport {
        self.worker().project(problem, settings, target, warm)
    }

    fn project_batch(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        targets: &[Trajectory],
        warms: &[Option<Trajectory>],
    ) -> Result<Vec<ProjectionReport>, ProjectionError> {
        let mut out: Vec<Option<ProjectionReport>> = vec![None; targets.len()];
        let this = &*self;
        this.pool.scope(|scope| {
            for (i, slot) in out.iter_mut().enumerate() {
                let warm = warms.get(i).and_then(|w| w.as_ref());
                scope.spawn(move |_| {
                    *slot = Some(this.worker().project(problem, settings, &targets[i], warm));
                });
            }
        });
        Ok(out.into_iter().map(|r| r.expect("every slot is filled")).collect())
    }
}

/// A share's worker on a [`ParallelProjector`]'s pool
/// ([`ParallelProjector::on_workers`]): its single projections are its
/// own, and a batch's candidates are taken one at a time, by it and by any
/// pool thread that is idle (one whose own share is done) with that
/// thread's helper. The two shares of a planning call differ in how hard
/// their candidates are to project (measured on `static`: the first to
/// finish waited 1.3 ms a call, a quarter of the call, for the other);
/// with the help, no thread waits while candidates of the step are left.
/// A projection depends only on its inputs, not on the worker (tested),
/// so who takes which candidate changes no number.
pub struct HelpedWorker<'a> {
    own: &'a mut StructuredProjector,
    helpers: &'a [std::sync::Mutex<StructuredProjector>],
}

impl HelpedWorker<'_> {
    /// The candidates of `targets` taken in turn by `projector` until none
    /// is left, each report into its slot.
    #[allow(clippy::too_many_arguments)]
    fn take(
        projector: &mut StructuredProjector,
        next: &std::sync::atomic::AtomicUsize,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        targets: &[Trajectory],
        warms: &[Option<Trajectory>],
        slots: &[std::sync::OnceLock<ProjectionReport>],
    ) {
        loop {
            let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            if i >= targets.len() {
                return;
            }
            let warm = warms.get(i).and_then(|w| w.as_ref());
            let _ = slots[i].set(projector.project(problem, settings, &targets[i], warm));
        }
    }
}

impl Projector for HelpedWorker<'_> {
    fn project(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        warm: Option<&Trajectory>,
    ) -> ProjectionReport {
        self.own.project(problem, settings, target, warm)
    }

    /// The worker takes the candidates in order while a second job, left
    /// for an idle pool thread to steal, takes them too: not stolen, it
    /// finds none left when the worker gets back to it (rayon's join runs
    /// it on the worker's thread, with that thread's helper); stolen, the
    /// thief projects with its own helper.
    fn project_batch(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        targets: &[Trajectory],
        warms: &[Option<Trajectory>],
    ) -> Result<Vec<ProjectionReport>, ProjectionError> {
        let n = targets.len();
        let next = std::sync::atomic::AtomicUsize::new(0);
        let slots: Vec<std::sync::OnceLock<ProjectionReport>> = (0..n).map(|_| std::sync::OnceLock::new()).collect();
        let (own, helpers) = (&mut *self.own, self.helpers);
        if n < 2 || rayon::current_thread_index().is_none() {
            Self::take(own, &next, problem, settings, targets, warms, &slots);
        } else {
            rayon::join(
                || Self::take(own, &next, problem, settings, targets, warms, &slots),
                || {
                    // Nothing left: no helper to lock.
                    if next.load(std::sync::atomic::Ordering::Relaxed) < n {
                        let t = rayon::current_thread_index().unwrap_or(0) % helpers.len();
                        let mut h = helpers[t].lock().unwrap_or_else(|e| e.into_inner());
                        Self::take(&mut h, &next, problem, settings, targets, warms, &slots);
                    }
                },
            );
        }
        Ok(slots
            .into_iter()
            .map(|s| s.into_inner().expect("every candidate is taken"))
            .collect())
    }
}

/// One linearised obstacle row `n^T p_k >= rhs`.
#[derive(Clone, Debug, PartialEq)]
struct Row {
    obstacle: usize,
    step: usize,
    /// The first `dim` entries (no allocation per row).
    normal: [f64; 3],
    rhs: f64,
}

/// The QP data in Clarabel's form `min 1/2 x'Px + q'x, Ax + s = b, s in K`.
struct Qp {
    p: CscMatrix<f64>,
    q: Vec<f64>,
    a: CscMatrix<f64>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
}

struct CachedSolver {
    key: (usize, usize, Vec<usize>, Vec<usize>, usize),
    solver: DefaultSolver<f64>,
}

/// The local projector: Clarabel, sparse, states as variables.
#[derive(Default)]
pub struct ClarabelProjector {
    hard: Option<CachedSolver>,
    slack: Option<CachedSolver>,
    /// Counters for benchmarks: QPs solved and solvers built.
    pub qp_solves: u64,
    pub solver_builds: u64,
}

impl ClarabelProjector {
    pub fn new() -> Self {
        Self::default()
    }
}

fn clarabel_settings(max_iter: u32) -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .max_iter(max_iter)
        .build()
        .expect("static Clarabel settings are valid")
}

/// Variable layout: `p_1..p_H` then `u_0..u_{H-1}` then the slacks.
fn p_index(dim: usize, k: usize, a: usize) -> usize {
    (k - 1) * dim + a
}
fn u_index(dim: usize, horizon: usize, k: usize, a: usize) -> usize {
    horizon * dim + k * dim + a
}

/// Linearises every obstacle near `lin` (DESIGN §1, §5).
fn linearise(problem: &PlanningProblem, settings: &ProjectionSettings, lin: &Trajectory) -> Vec<Row> {
    let (dim, horizon) = (problem.dim, problem.horizon);
    let mut rows = Vec::new();
    // Each near obstacle's clearances and offsets from its centre at every
    // knot (`(H+1) x dim` in one buffer), written over in place.
    let mut d = vec![0.0; horizon + 1];
    let mut offsets = vec![0.0; (horizon + 1) * dim];
    let reach = problem.reach_of(lin);
    for (j, o) in problem.keepouts.iter().enumerate() {
        // The clearances first: an obstacle beyond the neighbourhood at
        // every knot (most of a large structure) costs no allocation, and
        // one that the start bound or the knots' box puts beyond it costs
        // no distance.
        if reach.is_some_and(|r| r.clear_of(j, settings.neighbourhood)) {
            continue;
        }
        let near = (1..=horizon).any(|k| {
            let reach = o.required[k] + settings.neighbourhood;
            dist2(lin.position(k), o.center(k)) < reach * reach
        });
        if !near {
            continue;
        }
        for k in 0..=horizon {
            let (p, c) = (lin.position(k), o.center(k));
            d[k] = dist(p, c) - o.required[k];
            for a in 0..dim {
                offsets[k * dim + a] = p[a] - c[a];
            }
        }
        let offset = |k: usize| &offsets[k * dim..(k + 1) * dim];
        let mut k = 1;
        while k <= horizon {
            // A non-finite knot counts as outside (and gets no row), so
            // that the scan always moves on; the true check judges it.
            if d[k] >= 0.0 || d[k].is_nan() {
                if d[k] < settings.neighbourhood {
                    let mut n = [0.0; 3];
                    for (na, x) in n.iter_mut().zip(offset(k)) {
                        *na = x / (d[k] + o.required[k]);
                    }
                    rows.push(row(j, k, n, o.center(k), o.required[k], settings.row_backoff));
                }
                k += 1;
                continue;
            }
            // A run of knot points inside the keep-out shares one sideways
            // direction: each point's normal blends its radial direction
            // (right at the boundary) into the run's sideways normal (at the
            // centre) by its depth, so neighbours are pushed the same way and
            // no point has to jump across the obstacle in one step.
            let start = k;
            while k <= horizon && d[k] < 0.0 {
                k += 1;
            }
            let end = k - 1;
            let side = run_normal(&offsets[(start - 1) * dim..(end.min(horizon) + 1) * dim], dim);
            for s in start..=end {
                let r = norm(offset(s));
                let depth = (-d[s] / o.required[s]).clamp(0.0, 1.0);
                let mut n = [0.0; 3];
                for a in 0..dim {
                    let radial = if r > 1e-9 { offset(s)[a] / r } else { side[a] };
                    n[a] = (1.0 - depth) * radial + depth * side[a];
                }
                let nn = norm(&n[..dim]);
                if nn < 1e-9 {
                    n[..dim].copy_from_slice(&side);
                } else {
                    n[..dim].iter_mut().for_each(|x| *x /= nn);
                }
                rows.push(row(j, s, n, o.center(s), o.required[s], settings.row_backoff));
            }
        }
    }
    rows
}

fn row(obstacle: usize, step: usize, normal: [f64; 3], center: &[f64], required: f64, backoff: f64) -> Row {
    let rhs = dot(&normal[..center.len()], center) + required + backoff;
    Row {
        obstacle,
        step,
        normal,
        rhs,
    }
}

/// The shared normal of a run of offsets from the centre (`dim` each, one
/// after the other; the first one is the point before the run): the run's
/// mean offset with its component along the relative direction of travel
/// removed.
fn run_normal(offsets: &[f64], dim: usize) -> Vec<f64> {
    let count = offsets.len() / dim;
    let first = &offsets[..dim];
    let last = &offsets[(count - 1) * dim..];
    let travel: Vec<f64> = last.iter().zip(first).map(|(a, b)| a - b).collect();
    let tn = norm(&travel);
    let mut mean = vec![0.0; dim];
    for o in offsets.chunks(dim) {
        for a in 0..dim {
            mean[a] += o[a] / count as f64;
        }
    }
    if tn < 1e-9 {
        let mn = norm(&mean);
        if mn < 1e-9 {
            let mut e = vec![0.0; dim];
            e[0] = 1.0;
            return e;
        }
        return mean.iter().map(|x| x / mn).collect();
    }
    let t: Vec<f64> = travel.iter().map(|x| x / tn).collect();
    let along = dot(&mean, &t);
    let side: Vec<f64> = mean.iter().zip(&t).map(|(m, ti)| m - along * ti).collect();
    let sn = norm(&side);
    if sn < 1e-6 {
        perpendicular(&t)
    } else {
        side.iter().map(|x| x / sn).collect()
    }
}

fn build_qp(
    problem: &PlanningProblem,
    settings: &ProjectionSettings,
    target: &Trajectory,
    rows: &[Row],
    with_slack: bool,
) -> Qp {
    let (dim, horizon) = (problem.dim, problem.horizon);
    let nx = 2 * horizon * dim;
    let ns = if with_slack { rows.len() } else { 0 };
    let n = nx + ns;

    // Objective 1/2 (x - x~)' W (x - x~).
    let mut pi = Vec::with_capacity(nx);
    let mut pv = Vec::with_capacity(nx);
    let mut q = vec![0.0; n];
    for k in 1..=horizon {
        for a in 0..dim {
            let i = p_index(dim, k, a);
            pi.push(i);
            pv.push(settings.position_weight);
            q[i] = -settings.position_weight * target.position(k)[a];
        }
    }
    for k in 0..horizon {
        for a in 0..dim {
            let i = u_index(dim, horizon, k, a);
            pi.push(i);
            pv.push(settings.control_weight);
            q[i] = -settings.control_weight * target.control(k)[a];
        }
    }
    for qs in q.iter_mut().skip(nx) {
        *qs = settings.slack_penalty;
    }
    let p = CscMatrix::new_from_triplets(n, n, pi.clone(), pi, pv);

    let (mut ai, mut aj, mut av, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut m = 0;
    let mut push = |row: usize, col: usize, val: f64| {
        ai.push(row);
        aj.push(col);
        av.push(val);
    };
    let mut cones = Vec::new();
    if settings.with_dynamics {
        // p_{k+1} - p_k - dt u_k = 0, with p_0 moved to the right-hand side.
        for k in 0..horizon {
            for a in 0..dim {
                push(m, p_index(dim, k + 1, a), 1.0);
                if k > 0 {
                    push(m, p_index(dim, k, a), -1.0);
                }
                push(m, u_index(dim, horizon, k, a), -problem.dt);
                b.push(if k == 0 { problem.p0[a] } else { 0.0 });
                m += 1;
            }
        }
        cones.push(ZeroConeT(m));
    }
    let first_ineq = m;
    for k in 0..horizon {
        for a in 0..dim {
            let i = u_index(dim, horizon, k, a);
            push(m, i, 1.0);
            b.push(problem.u_max);
            push(m + 1, i, -1.0);
            b.push(problem.u_max);
            m += 2;
        }
    }
    for k in 1..=horizon {
        for a in 0..dim {
            let i = p_index(dim, k, a);
            push(m, i, 1.0);
            b.push(problem.bounds_max[a]);
            push(m + 1, i, -1.0);
            b.push(-problem.bounds_min[a]);
            m += 2;
        }
    }
    // -n'p_k (- s) <= -rhs
    for (r, rw) in rows.iter().enumerate() {
        for a in 0..dim {
            push(m, p_index(dim, rw.step, a), -rw.normal[a]);
        }
        if with_slack {
            push(m, nx + r, -1.0);
        }
        b.push(-rw.rhs);
        m += 1;
    }
    for r in 0..ns {
        push(m, nx + r, -1.0);
        b.push(0.0);
        m += 1;
    }
    cones.push(NonnegativeConeT(m - first_ineq));
    let a = CscMatrix::new_from_triplets(m, n, ai, aj, av);
    Qp { p, q, a, b, cones }
}

/// Solves with a cached solver when the pattern allows, otherwise builds one.
fn solve(cache: &mut Option<CachedSolver>, qp: Qp, max_iter: u32, builds: &mut u64) -> (SolverStatus, Vec<f64>, u32) {
    let key = (qp.a.m, qp.a.n, qp.a.colptr.clone(), qp.a.rowval.clone(), qp.cones.len());
    let reusable = cache.as_ref().is_some_and(|c| c.key == key);
    if reusable {
        let c = cache.as_mut().expect("checked");
        let ok = c.solver.update_q(&qp.q).is_ok()
            && c.solver.update_A(&qp.a.nzval).is_ok()
            && c.solver.update_b(&qp.b).is_ok();
        if !ok {
            *cache = None;
        }
    } else {
        *cache = None;
    }
    if cache.is_none() {
        match DefaultSolver::new(&qp.p, &qp.q, &qp.a, &qp.b, &qp.cones, clarabel_settings(max_iter)) {
            Ok(solver) => {
                *builds += 1;
                *cache = Some(CachedSolver { key, solver });
            }
            Err(_) => return (SolverStatus::NumericalError, Vec::new(), 0),
        }
    }
    let c = cache.as_mut().expect("built above");
    c.solver.solve();
    (
        c.solver.solution.status,
        c.solver.solution.x.clone(),
        c.solver.solution.iterations,
    )
}

/// The trajectory of a QP solution `x`.
fn decode(problem: &PlanningProblem, x: &[f64]) -> Trajectory {
    let (dim, horizon) = (problem.dim, problem.horizon);
    let mut positions = problem.p0.clone();
    positions.extend_from_slice(&x[..horizon * dim]);
    Trajectory {
        dim,
        horizon,
        dt: problem.dt,
        positions,
        controls: x[horizon * dim..2 * horizon * dim].to_vec(),
    }
}

/// Largest violation of the true constraints; dynamics only when required.
pub fn true_violation(problem: &PlanningProblem, t: &Trajectory, with_dynamics: bool) -> f64 {
    let mut worst = 0.0f64;
    if with_dynamics {
        worst = worst.max(t.dynamics_residual());
        for a in 0..problem.dim {
            worst = worst.max((t.position(0)[a] - problem.p0[a]).abs());
        }
    }
    worst = worst.max(t.max_control() - problem.u_max);
    for k in 1..=problem.horizon {
        let p = t.position(k);
        for a in 0..problem.dim {
            worst = worst
                .max(problem.bounds_min[a] - p[a])
                .max(p[a] - problem.bounds_max[a]);
        }
    }
    // A keep-out whose start bound exceeds the knots' reach from `p_0`, or
    // whose centres' box is beyond its reach from the knots' box, has every
    // knot outside it (the maximum does not depend on the order).
    let reach = problem.reach_of(t);
    for (j, o) in problem.keepouts.iter().enumerate() {
        if reach.is_some_and(|r| r.clear_of(j, 0.0)) {
            continue;
        }
        for k in 1..=problem.horizon {
            let p = t.position(k);
            // Only a point inside a keep-out can raise `worst` above 0.
            if dist2(p, o.center(k)) < o.required[k] * o.required[k] {
                worst = worst.max(o.required[k] - dist(p, o.center(k)));
            }
        }
    }
    worst.max(0.0)
}

/// What one SCP run produced.
struct ScpRun {
    /// The best iterate: the last feasible one, else the least violating.
    best: Trajectory,
    violation: f64,
    /// The status of the last QP that produced `best`'s kind of iterate.
    status: ProjectionStatus,
    used_fallback: bool,
    scp: u32,
    iters: u32,
}

/// How one linearised QP ended.
enum QpOutcome {
    Solved(Trajectory),
    Failed(ProjectionStatus),
}

/// A solver of the linearised QPs; the SCP loop around it is shared.
trait QpBackend {
    fn solve_hard(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        lin: &Trajectory,
        rows: &[Row],
    ) -> (QpOutcome, u32);
    /// The least-violation QP (penalised slacks on the obstacle rows), at
    /// the linearisation `lin` of `rows`.
    fn solve_slack(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        lin: &Trajectory,
        rows: &[Row],
    ) -> (Option<Trajectory>, u32);
}

impl QpBackend for ClarabelProjector {
    fn solve_hard(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        _lin: &Trajectory,
        rows: &[Row],
    ) -> (QpOutcome, u32) {
        let qp = build_qp(problem, settings, target, rows, false);
        self.qp_solves += 1;
        let (st, x, it) = solve(
            &mut self.hard,
            qp,
            settings.max_solver_iterations,
            &mut self.solver_builds,
        );
        let outcome = if matches!(st, SolverStatus::Solved | SolverStatus::AlmostSolved) {
            QpOutcome::Solved(decode(problem, &x))
        } else if matches!(st, SolverStatus::MaxIterations | SolverStatus::MaxTime) {
            QpOutcome::Failed(ProjectionStatus::IterationLimit)
        } else if st.is_infeasible_status() {
            QpOutcome::Failed(ProjectionStatus::Infeasible)
        } else {
            QpOutcome::Failed(ProjectionStatus::NumericalError)
        };
        (outcome, it)
    }

    /// L1-penalised slacks (`slack_penalty` per metre).
    fn solve_slack(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        _lin: &Trajectory,
        rows: &[Row],
    ) -> (Option<Trajectory>, u32) {
        let qp = build_qp(problem, settings, target, rows, true);
        self.qp_solves += 1;
        let (st, x, it) = solve(
            &mut self.slack,
            qp,
            settings.max_solver_iterations,
            &mut self.solver_builds,
        );
        let ok = !x.is_empty() && matches!(st, SolverStatus::Solved | SolverStatus::AlmostSolved);
        (ok.then(|| decode(problem, &x)), it)
    }
}

/// Sequential convex programming from the linearisation point `lin`.
fn scp<B: QpBackend>(
    backend: &mut B,
    problem: &PlanningProblem,
    settings: &ProjectionSettings,
    target: &Trajectory,
    mut lin: Trajectory,
    bail_on_first_failure: bool,
) -> ScpRun {
    let tol = settings.feasibility_tolerance;
    let mut run = ScpRun {
        best: lin.clone(),
        violation: f64::INFINITY,
        status: ProjectionStatus::IterationLimit,
        used_fallback: false,
        scp: 0,
        iters: 0,
    };
    if settings.past_deadline() {
        // Past the deadline before any QP: the linearisation point itself
        // (the candidate's previous projection, or the rollout of the
        // target's controls), judged.
        run.violation = true_violation(problem, &lin, settings.with_dynamics);
        if run.violation <= tol && lin.is_finite() {
            run.status = ProjectionStatus::Solved;
        }
        return run;
    }
    for _ in 0..settings.scp_iterations.max(1) {
        if run.scp > 0 && settings.past_deadline() {
            break;
        }
        run.scp += 1;
        let rows = linearise(problem, settings, &lin);
        let (outcome, it) = backend.solve_hard(problem, settings, target, &lin, &rows);
        run.iters += it;
        let (next, fallback, status) = match outcome {
            QpOutcome::Solved(t) => (t, false, ProjectionStatus::Solved),
            QpOutcome::Failed(_) if bail_on_first_failure && run.scp == 1 => {
                // The caller restarts elsewhere before paying for slacks.
                return run;
            }
            QpOutcome::Failed(_) if settings.past_deadline() && run.scp > 1 => break,
            QpOutcome::Failed(status) => {
                // Least-violation fallback at the same linearisation.
                let (t, it2) = backend.solve_slack(problem, settings, target, &lin, &rows);
                run.iters += it2;
                match t {
                    Some(t) => (t, true, status),
                    None => {
                        if run.violation.is_infinite() {
                            run.status = ProjectionStatus::NumericalError;
                        }
                        break;
                    }
                }
            }
        };
        let moved = (0..=problem.horizon)
            .map(|k| dist(next.position(k), lin.position(k)))
            .fold(0.0, f64::max);
        let violation = true_violation(problem, &next, settings.with_dynamics);
        // Judged on the true constraints: a least-violation iterate that
        // satisfies them (the linearisation is only an inner approximation)
        // is as safe as any.
        let feasible = violation <= tol && next.is_finite();
        let have_feasible = run.violation <= tol;
        if feasible || (!have_feasible && violation < run.violation) {
            run.best = next.clone();
            run.violation = violation;
            run.used_fallback = fallback;
            run.status = if feasible {
                ProjectionStatus::Solved
            } else if fallback {
                status
            } else {
                // A solved QP whose iterate breaks a dropped pair.
                ProjectionStatus::IterationLimit
            };
        }
        lin = next;
        if feasible && moved < settings.convergence_tolerance {
            break;
        }
    }
    run
}

/// Hovering at `p_0` over the whole horizon.
fn hover(problem: &PlanningProblem) -> Trajectory {
    Trajectory::from_controls(&problem.p0, vec![0.0; problem.horizon * problem.dim], problem.dt)
}

/// The projection: SCP from the warm start, and if that finds nothing
/// feasible, SCP again from the hover.
fn project_with<B: QpBackend>(
    backend: &mut B,
    problem: &PlanningProblem,
    settings: &ProjectionSettings,
    target: &Trajectory,
    warm: Option<&Trajectory>,
) -> ProjectionReport {
    let tol = settings.feasibility_tolerance;
    if !target.is_finite() {
        // Nothing to project toward: the hover, judged, and never safe.
        let hover = hover(problem);
        return ProjectionReport {
            max_violation: true_violation(problem, &hover, settings.with_dynamics),
            trajectory: hover,
            status: ProjectionStatus::NumericalError,
            safe: false,
            scp_iterations: 0,
            solver_iterations: 0,
            distance: f64::INFINITY,
            used_fallback: false,
        };
    }
    let original = target;
    // The target's controls are first clipped to the bound: the box
    // projection the QP would otherwise reach one active row at a time.
    let clipped;
    let target = if settings.clip_target_controls && target.max_control() > problem.u_max {
        let mut t = target.clone();
        t.controls
            .iter_mut()
            .for_each(|u| *u = u.clamp(-problem.u_max, problem.u_max));
        clipped = t;
        &clipped
    } else {
        target
    };
    // A cold start (no previous projection to linearise at) is linearised at
    // the rollout of the target's controls from `p_0`, not at the target's
    // positions: a sample ties its positions to its controls only loosely,
    // and half-spaces taken at knots no control sequence can reach rarely
    // admit one that can (measured on `static`: the target's linearisation
    // had no solution in 800 of 816 cold starts, each paying a
    // least-violation QP; the rollout's in 28). Where the rollout's QP has no
    // solution either, the least-violation QP still comes first, as before:
    // restarting from the hover instead was faster still but, in front of a
    // wide obstacle, left the plan stuck behind the hover's half-spaces
    // (tests/projection.rs `line_through_a_static_obstacle_goes_around_it`).
    let lin = match warm {
        Some(w) => w.clone(),
        None => Trajectory::from_controls(&problem.p0, target.controls.clone(), problem.dt),
    };
    let mut run = scp(backend, problem, settings, target, lin, false);
    if run.violation > tol && !settings.past_deadline() {
        // Linearised where the iterate cuts through several obstacles, the
        // half-spaces can contradict each other. Restart at the hover
        // `p_k = p_0`: its radial half-spaces all contain the hover, so the
        // first QP is feasible whenever hovering is safe.
        let hover = hover(problem);
        let again = scp(backend, problem, settings, target, hover, false);
        let (n_scp, iters) = (run.scp + again.scp, run.iters + again.iters);
        if again.violation < run.violation {
            run = again;
        }
        run.scp = n_scp;
        run.iters = iters;
    }
    let safe = run.violation <= tol && run.status == ProjectionStatus::Solved;
    let distance = run
        .best
        .weighted_distance2(original, settings.position_weight, settings.control_weight);
    ProjectionReport {
        trajectory: run.best,
        status: run.status,
        safe,
        scp_iterations: run.scp,
        solver_iterations: run.iters,
        max_violation: run.violation,
        distance,
        used_fallback: run.used_fallback,
    }
}

impl Projector for ClarabelProjector {
    fn project(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        warm: Option<&Trajectory>,
    ) -> ProjectionReport {
        project_with(self, problem, settings, target, warm)
    }
}

/// The fast projector: the same SCP, each QP (hard, and least-violation
/// unless `least_violation = "clarabel"`) solved in the controls by the
/// structured dual active-set solver of [`crate::qp`]; Clarabel solves the
/// QPs it cannot (no dynamics rows, an iteration limit).
#[derive(Default)]
pub struct StructuredProjector {
    pub clarabel: ClarabelProjector,
    factor: Option<crate::qp::Factor>,
    /// The QP's buffers, kept between solves.
    workspace: crate::qp::GiWorkspace,
    rows: Vec<crate::qp::GiRow>,
    b: Vec<f64>,
    a: Vec<f64>,
    hint: Vec<usize>,
    /// QPs solved by the structured solver (hard, and least-violation),
    /// and handed to Clarabel.
    pub fast_solves: u64,
    pub slack_solves: u64,
    pub handed_over: u64,
}

impl StructuredProjector {
    pub fn new() -> Self {
        Self::default()
    }

    /// The QP of [`QpBackend::solve_hard`] in the controls, into `factor`,
    /// `a`, `rows` and `b`: the control box, the workspace rows near the
    /// target or `lin`, then the obstacle rows (the last `rows.len()`).
    fn build(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        lin: &Trajectory,
        rows: &[Row],
        relaxed: bool,
    ) {
        use crate::qp::{Factor, GiRow};
        let (dim, h, dt) = (problem.dim, problem.horizon, problem.dt);
        let (wp, wu) = (settings.position_weight, settings.control_weight);
        if !self.factor.as_ref().is_some_and(|f| f.matches(h, dt, wp, wu)) {
            self.factor = Some(Factor::new(h, dt, wp, wu));
        }
        // Linear term: -wp dt L'(p~ - p0) - wu u~, per axis.
        let a = &mut self.a;
        a.clear();
        a.resize(h * dim, 0.0);
        for ax in 0..dim {
            let mut acc = 0.0;
            for i in (0..h).rev() {
                acc += target.position(i + 1)[ax] - problem.p0[ax];
                a[i * dim + ax] = -wp * dt * acc - wu * target.control(i)[ax];
            }
        }
        let (gi_rows, b) = (&mut self.rows, &mut self.b);
        gi_rows.clear();
        b.clear();
        for i in 0..h * dim {
            gi_rows.push(GiRow::Control { index: i, sign: 1.0 });
            b.push(-problem.u_max);
            gi_rows.push(GiRow::Control { index: i, sign: -1.0 });
            b.push(-problem.u_max);
        }
        // Workspace rows only where the target or the iterate comes within
        // the neighbourhood of the box (the true check covers the rest), but
        // every one in a least-violation QP: its obstacle rows' capped
        // pushes may carry knots far from both, through the box (as
        // Clarabel's, which has them all).
        let near = if relaxed { f64::INFINITY } else { settings.neighbourhood };
        let unit = |ax: usize, sign: f64| {
            let mut n = [0.0; 3];
            n[ax] = sign;
            n
        };
        for k in 1..=h {
            for ax in 0..dim {
                let (pt, pl) = (target.position(k)[ax], lin.position(k)[ax]);
                if pt.min(pl) < problem.bounds_min[ax] + near {
                    gi_rows.push(GiRow::Position {
                        step: k,
                        normal: unit(ax, 1.0),
                    });
                    b.push(problem.bounds_min[ax] - problem.p0[ax]);
                }
                if pt.max(pl) > problem.bounds_max[ax] - near {
                    gi_rows.push(GiRow::Position {
                        step: k,
                        normal: unit(ax, -1.0),
                    });
                    b.push(problem.p0[ax] - problem.bounds_max[ax]);
                }
            }
        }
        for r in rows {
            b.push(r.rhs - dot(&r.normal[..dim], &problem.p0));
            gi_rows.push(GiRow::Position {
                step: r.step,
                normal: r.normal,
            });
        }
    }

    /// The QP of [`build`](Self::build), its obstacle rows relaxed by
    /// L1-penalised slacks of penalty `relax` (per m) if given, solved by the dual
    /// active-set method within `limit` iterations; the rows tight at the
    /// linearisation point (where it solved the previous QP, its active set)
    /// are tried first.
    #[allow(clippy::too_many_arguments)]
    fn solve_in_controls(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        lin: &Trajectory,
        rows: &[Row],
        relax: Option<f64>,
        limit: u32,
    ) -> crate::qp::GiResult {
        use crate::qp::{GiProblem, Relax};
        self.build(problem, settings, target, lin, rows, relax.is_some());
        let qp = GiProblem {
            factor: self.factor.as_ref().expect("set by build"),
            dim: problem.dim,
            a: &self.a,
            rows: &self.rows,
            b: &self.b,
            relax: relax.map(|penalty| Relax {
                from: self.rows.len() - rows.len(),
                penalty,
            }),
        };
        qp.tight_rows(&mut self.workspace, &lin.controls, HINT_BAND, &mut self.hint);
        qp.solve_in(&mut self.workspace, &self.hint, limit)
    }
}

impl QpBackend for StructuredProjector {
    fn solve_hard(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        lin: &Trajectory,
        rows: &[Row],
    ) -> (QpOutcome, u32) {
        use crate::qp::GiStatus;
        if !settings.with_dynamics && settings.position_weight > 0.0 {
            // Without the dynamics rows the QP separates by knot point.
            if let Some(t) = solve_separable(problem, target, rows) {
                self.fast_solves += 1;
                return (QpOutcome::Solved(t), 1);
            }
            // An empty knot polytope: let Clarabel say so (and the SCP
            // goes on with the least-violation QP).
            self.handed_over += 1;
            return self.clarabel.solve_hard(problem, settings, target, lin, rows);
        }
        if !settings.with_dynamics || settings.control_weight <= 0.0 {
            self.handed_over += 1;
            return self.clarabel.solve_hard(problem, settings, target, lin, rows);
        }
        let dt = problem.dt;
        let limit = 20 * (problem.horizon * problem.dim) as u32;
        let gi = self.solve_in_controls(problem, settings, target, lin, rows, None, limit);
        match gi.status {
            GiStatus::Solved => {
                self.fast_solves += 1;
                (
                    QpOutcome::Solved(Trajectory::from_controls(&problem.p0, gi.u, dt)),
                    gi.iterations,
                )
            }
            // The dual is unbounded: the QP is infeasible (the SCP goes on
            // with the least-violation QP).
            GiStatus::Infeasible => (QpOutcome::Failed(ProjectionStatus::Infeasible), gi.iterations),
            GiStatus::IterationLimit => {
                self.handed_over += 1;
                let (o, it) = self.clarabel.solve_hard(problem, settings, target, lin, rows);
                (o, it + gi.iterations)
            }
        }
    }

    /// The obstacle rows relaxed by slacks of L1 penalty `slack_penalty`,
    /// solved by the same dual active-set method, its relaxed rows'
    /// multipliers capped at the penalty (see [`crate::qp::Relax`]); every
    /// workspace row is kept (the capped pushes may carry knots far from
    /// the target and the linearisation point). Clarabel's QP with
    /// `least_violation = "clarabel"`, and where the dual method cannot (no
    /// dynamics rows, an iteration limit, contradictory workspace rows).
    fn solve_slack(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        lin: &Trajectory,
        rows: &[Row],
    ) -> (Option<Trajectory>, u32) {
        use crate::qp::GiStatus;
        if settings.least_violation == LeastViolation::Clarabel {
            return self.clarabel.solve_slack(problem, settings, target, lin, rows);
        }
        if !settings.with_dynamics || settings.control_weight <= 0.0 {
            self.handed_over += 1;
            return self.clarabel.solve_slack(problem, settings, target, lin, rows);
        }
        let limit = (20 * problem.horizon * problem.dim + 2 * rows.len()) as u32;
        let gi = self.solve_in_controls(
            problem,
            settings,
            target,
            lin,
            rows,
            Some(settings.slack_penalty),
            limit,
        );
        if gi.status == GiStatus::Solved {
            self.slack_solves += 1;
            return (
                Some(Trajectory::from_controls(&problem.p0, gi.u, problem.dt)),
                gi.iterations,
            );
        }
        self.handed_over += 1;
        let (t, it) = self.clarabel.solve_slack(problem, settings, target, lin, rows);
        (t, it + gi.iterations)
    }
}

/// The slack (m, or m/s for a control row) within which a row of the QP
/// counts as tight at the linearisation point, and is offered to the
/// structured solver first.
const HINT_BAND: f64 = 1e-3;

/// The hard QP without dynamics rows (the `model-free` baseline), exactly:
/// it separates into the controls, each clipped to the bound, and one
/// projection per knot point onto its polytope (the workspace box and the
/// linearised rows of that step). The projection of a point onto a polytope
/// in `dim <= 3` is the closest feasible one among its projections onto the
/// affine hulls of at most `dim` of the rows (the optimum is one of them, and
/// any feasible one is no closer), so they are enumerated. None when a knot's
/// polytope is empty.
fn solve_separable(problem: &PlanningProblem, target: &Trajectory, rows: &[Row]) -> Option<Trajectory> {
    let (dim, horizon) = (problem.dim, problem.horizon);
    let mut positions = problem.p0.clone();
    let mut knot_rows: Vec<(Vec<f64>, f64)> = Vec::new();
    for k in 1..=horizon {
        knot_rows.clear();
        for a in 0..dim {
            let mut e = vec![0.0; dim];
            e[a] = 1.0;
            knot_rows.push((e.clone(), problem.bounds_min[a]));
            e[a] = -1.0;
            knot_rows.push((e, -problem.bounds_max[a]));
        }
        knot_rows.extend(
            rows.iter()
                .filter(|r| r.step == k)
                .map(|r| (r.normal[..dim].to_vec(), r.rhs)),
        );
        positions.extend(project_onto_polytope(target.position(k), &knot_rows)?);
    }
    let controls = target
        .controls
        .iter()
        .map(|u| u.clamp(-problem.u_max, problem.u_max))
        .collect();
    Some(Trajectory {
        dim,
        horizon,
        dt: problem.dt,
        positions,
        controls,
    })
}

/// The closest point to `x` of `{y : n' y >= b for every (n, b)}`, `dim <= 3`.
fn project_onto_polytope(x: &[f64], rows: &[(Vec<f64>, f64)]) -> Option<Vec<f64>> {
    let dim = x.len();
    let feasible = |y: &[f64]| rows.iter().all(|(n, b)| dot(n, y) >= b - 1e-12 * (1.0 + b.abs()));
    if feasible(x) {
        return Some(x.to_vec());
    }
    let mut best: Option<(f64, Vec<f64>)> = None;
    let mut consider = |set: &[usize]| {
        if let Some(y) = project_onto_affine(x, rows, set) {
            let d = dist(&y, x);
            if best.as_ref().is_none_or(|(bd, _)| d < *bd) && feasible(&y) {
                best = Some((d, y));
            }
        }
    };
    let m = rows.len();
    for i in 0..m {
        consider(&[i]);
        for j in i + 1..m {
            if dim >= 2 {
                consider(&[i, j]);
            }
            if dim >= 3 {
                for l in j + 1..m {
                    consider(&[i, j, l]);
                }
            }
        }
    }
    best.map(|(_, y)| y)
}

/// The projection of `x` onto `{y : n_i' y = b_i, i in set}`, or None when
/// the rows are (nearly) dependent.
fn project_onto_affine(x: &[f64], rows: &[(Vec<f64>, f64)], set: &[usize]) -> Option<Vec<f64>> {
    // y = x + sum_i lambda_i n_i with (N N') lambda = b - N x.
    let q = set.len();
    let mut m = [[0.0f64; 4]; 3];
    for (a, &i) in set.iter().enumerate() {
        for (c, &j) in set.iter().enumerate() {
            m[a][c] = dot(&rows[i].0, &rows[j].0);
        }
        m[a][3] = rows[i].1 - dot(&rows[i].0, x);
    }
    // Gaussian elimination with partial pivoting on the q x q system.
    for col in 0..q {
        let piv = (col..q).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))?;
        if m[piv][col].abs() < 1e-9 {
            return None;
        }
        m.swap(col, piv);
        for r in 0..q {
            if r != col {
                let f = m[r][col] / m[col][col];
                for c in col..4 {
                    m[r][c] -= f * m[col][c];
                }
            }
        }
    }
    let mut y = x.to_vec();
    for (a, &i) in set.iter().enumerate() {
        let lambda = m[a][3] / m[a][a];
        for (yk, nk) in y.iter_mut().zip(&rows[i].0) {
            *yk += lambda * nk;
        }
    }
    Some(y)
}

impl Projector for StructuredProjector {
    fn project(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        warm: Option<&Trajectory>,
    ) -> ProjectionReport {
        project_with(self, problem, settings, target, warm)
    }
}

trait InfeasibleStatus {
    fn is_infeasible_status(&self) -> bool;
}

impl InfeasibleStatus for SolverStatus {
    fn is_infeasible_status(&self) -> bool {
        matches!(
            self,
            SolverStatus::PrimalInfeasible
                | SolverStatus::AlmostPrimalInfeasible
                | SolverStatus::DualInfeasible
                | SolverStatus::AlmostDualInfeasible
        )
    }
}
