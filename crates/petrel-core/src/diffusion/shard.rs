//! A share of one planning call's reverse process, as plain data: what a
//! worker needs to run the denoising steps of some of the call's candidates
//! (their starting noise, every step's noise, the problem, the settings),
//! and what it gives back (the candidates' last samples and what their
//! projections said). The planner runs its whole batch as one such job
//! (`planner::run_job`); a [`ReverseExecutor`] may send shares of it to
//! other machines instead (the services' projection replicas), so that a
//! remote candidate costs one round trip per planning call, not one per
//! denoising step. Each candidate is computed on its own from its own rows
//! of the job, so a share gives the numbers the whole batch gives its rows.

use super::schedule::{CosineSchedule, ReverseStep};
use super::settings::DiffusionSettings;
use crate::guide::{CostToGo, GuideSettings};
use crate::planner::{PlannerError, StageTimes};
use crate::problem::{PlanningProblem, SharedCostToGo};
use crate::trajectory::Trajectory;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::ops::Range;
use std::sync::Arc;
use std::time::Instant;

/// The reverse process of `rows` candidates of one planning call.
#[derive(Clone, Debug)]
pub struct ReverseJob {
    pub settings: DiffusionSettings,
    /// The problem in the world (its global guide's cost-to-go does not
    /// travel: a worker builds it again from [`ReverseJob::guide`]).
    pub problem: PlanningProblem,
    /// The measured position (the model's frame origin) and the model's
    /// condition (the goal, or the guide's subgoal).
    pub position: Vec<f64>,
    pub target: Vec<f64>,
    pub dt: f64,
    /// The batch row of this share's first candidate (for the logs and the
    /// replies' order), and how many candidates it has.
    pub first: usize,
    pub rows: usize,
    /// `x_K` of the rows, in-painted, one sample vector after the other.
    pub x: Vec<f32>,
    /// The re-noising `sigma_i z` of each step `i = K..1`, a block of
    /// `rows` sample vectors per step (zeros where `sigma_i = 0`).
    pub noise: Vec<f32>,
    /// How the call's noise was drawn, when it is known: a share sent to
    /// another machine carries it instead of `noise`, which the worker
    /// draws again ([`NoiseDraw::rows`]).
    pub noise_draw: Option<NoiseDraw>,
    /// The call's anytime deadline.
    pub deadline: Option<Instant>,
    /// The weights' hash of the model the samples were drawn for.
    pub model_sha256: String,
    /// What the global guide's cost-to-go was built from (a geodesic-guided
    /// call): a worker builds the same from it ([`GuideCache`]) instead of
    /// receiving the grid.
    pub guide: Option<GuideBuild>,
}

/// The inputs of a cost-to-go build (`CostToGo::build`), with the grid
/// settings of the job's `settings.guide`: the build is a function of them,
/// so the same inputs give the same field to the bit.
#[derive(Clone, Debug, PartialEq)]
pub struct GuideBuild {
    pub bounds_min: Vec<f64>,
    pub bounds_max: Vec<f64>,
    pub obstacles: Vec<(Vec<f64>, f64)>,
    pub inflation: f64,
    pub goal: Vec<f64>,
}

impl GuideBuild {
    /// The inputs `c` was built from in the box `[bounds_min, bounds_max]`.
    pub fn of(c: &CostToGo, bounds_min: &[f64], bounds_max: &[f64]) -> GuideBuild {
        GuideBuild {
            bounds_min: bounds_min.to_vec(),
            bounds_max: bounds_max.to_vec(),
            obstacles: c.obstacles().to_vec(),
            inflation: c.inflation(),
            goal: c.goal().to_vec(),
        }
    }
}

/// A worker's last few cost-to-go fields and what each was built from: a
/// job whose build inputs are those of one reuses it, any other is built
/// anew (and the oldest forgotten): several drones' samplers can share a
/// replica.
#[derive(Default)]
pub struct GuideCache {
    kept: Vec<(GuideBuild, GuideSettings, Arc<CostToGo>)>,
    /// Builds so far.
    pub builds: usize,
}

/// Fields a [`GuideCache`] keeps.
const GUIDES_KEPT: usize = 4;

impl GuideCache {
    /// Gives `job` the cost-to-go its [`ReverseJob::guide`] describes
    /// (nothing to do for a job without one).
    pub fn attach(&mut self, job: &mut ReverseJob) -> Result<(), PlannerError> {
        let Some(build) = &job.guide else {
            return Ok(());
        };
        let grid = job.settings.guide.grid(job.problem.dim);
        let cached = self
            .kept
            .iter()
            .find(|(b, g, _)| b == build && *g == grid)
            .map(|(_, _, c)| c.clone());
        let c = match cached {
            Some(c) => c,
            None => {
                let c = Arc::new(
                    CostToGo::build(
                        &build.bounds_min,
                        &build.bounds_max,
                        &build.obstacles,
                        build.inflation,
                        &build.goal,
                        &grid,
                    )
                    .map_err(PlannerError::Guide)?,
                );
                self.builds += 1;
                if self.kept.len() == GUIDES_KEPT {
                    self.kept.remove(0);
                }
                self.kept.push((build.clone(), grid, c.clone()));
                c
            }
        };
        job.problem.cost_to_go = Some(SharedCostToGo(c));
        Ok(())
    }
}

/// What a job's reverse process said of each of its candidates.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ShardOutcome {
    /// The candidates' samples after the last step run.
    pub x: Vec<f32>,
    /// Summed projection distances over the steps (the selection's).
    pub distance: Vec<f64>,
    /// The last projection's verdict.
    pub safe: Vec<bool>,
    /// The last projection of each candidate (exact, not through f32).
    pub last: Vec<Option<Trajectory>>,
    /// Whether the candidate's last step run was projected (its last
    /// projection is then the candidate).
    pub projected_last: Vec<bool>,
    /// Whether a lane stopped at the deadline.
    pub at_deadline: bool,
    /// The stages' wall times of the job.
    pub times: StageTimes,
}

impl ShardOutcome {
    /// Number of candidates.
    pub fn rows(&self) -> usize {
        self.safe.len()
    }

    /// The outcomes of consecutive shares as one, in order (the stage
    /// times of shares run at once: the longest of each).
    pub fn concat(parts: Vec<ShardOutcome>) -> ShardOutcome {
        let mut all = ShardOutcome::default();
        for p in parts {
            all.x.extend(p.x);
            all.distance.extend(p.distance);
            all.safe.extend(p.safe);
            all.last.extend(p.last);
            all.projected_last.extend(p.projected_last);
            all.at_deadline |= p.at_deadline;
            all.times = StageTimes {
                denoise: all.times.denoise.max(p.times.denoise),
                guidance: all.times.guidance.max(p.times.guidance),
                projection: all.times.projection.max(p.times.projection),
                selection: all.times.selection.max(p.times.selection),
            };
        }
        all
    }
}

impl ReverseJob {
    /// Length of one candidate's sample vector.
    pub fn len(&self) -> usize {
        self.x.len().checked_div(self.rows).unwrap_or(0)
    }

    /// Whether the job has no candidate.
    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// The share of candidates `rows` (relative to this job's first).
    pub fn share(&self, rows: Range<usize>) -> ReverseJob {
        let mut share = self.share_without_noise(rows.clone());
        share.noise = self.noise_of(rows);
        share
    }

    /// [`ReverseJob::share`] but for its noise, left empty (not copied): for
    /// a share run where this job's noise can be read in place
    /// (`planner::run_job`).
    pub fn share_without_noise(&self, rows: Range<usize>) -> ReverseJob {
        let d = self.len();
        ReverseJob {
            settings: self.settings.clone(),
            problem: self.problem.clone(),
            position: self.position.clone(),
            target: self.target.clone(),
            dt: self.dt,
            first: self.first + rows.start,
            rows: rows.len(),
            x: self.x[rows.start * d..rows.end * d].to_vec(),
            noise: Vec::new(),
            noise_draw: self.noise_draw.clone(),
            deadline: self.deadline,
            model_sha256: self.model_sha256.clone(),
            guide: self.guide.clone(),
        }
    }

    /// The noise of the share of candidates `rows` (relative to this job's
    /// first), as [`ReverseJob::share`] lays it out.
    pub fn noise_of(&self, rows: Range<usize>) -> Vec<f32> {
        rows_of(&self.noise, self.rows, self.len(), rows)
    }

    /// The job's shape against the model's layout (sample length `d`,
    /// horizon, steps, dimension) and its values, or what is wrong.
    pub fn check(&self, d: usize, dim: usize) -> Result<(), PlannerError> {
        let s = &self.settings;
        let bad = |why: String| Err(PlannerError::InvalidJob(why));
        if self.rows == 0 {
            return bad("a reverse job with no candidate".into());
        }
        if self.x.len() != self.rows * d {
            return bad(format!(
                "{} values of x_K for {} candidates of {d}",
                self.x.len(),
                self.rows
            ));
        }
        if self.noise.len() != s.steps * self.rows * d {
            return bad(format!(
                "{} noise values for {} steps of {} candidates of {d}",
                self.noise.len(),
                s.steps,
                self.rows
            ));
        }
        if self.problem.dim != dim || self.position.len() != dim || self.target.len() != dim {
            return bad(format!(
                "a {dim}D model for a {}D problem (position {:?}, target {:?})",
                self.problem.dim, self.position, self.target
            ));
        }
        if self.problem.horizon != s.horizon {
            return bad(format!(
                "a problem of horizon {} for the planner's {}",
                self.problem.horizon, s.horizon
            ));
        }
        let finite = self.x.iter().chain(&self.noise).all(|v| v.is_finite())
            && self.position.iter().chain(&self.target).all(|v| v.is_finite())
            && self.dt.is_finite()
            && self.dt > 0.0;
        if !finite {
            return bad("a reverse job with a value that is not finite (or dt <= 0)".into());
        }
        Ok(())
    }
}

/// The noise of `rows` of a job's `b` rows of length `d` (`noise`, a
/// block of `b` rows per step), a block of `rows.len()` rows per step.
fn rows_of(noise: &[f32], b: usize, d: usize, rows: Range<usize>) -> Vec<f32> {
    let block = (b * d).max(1);
    let mut out = Vec::with_capacity(noise.len().div_ceil(block) * rows.len() * d);
    for step in noise.chunks(block) {
        out.extend_from_slice(&step[rows.start * d..rows.end * d]);
    }
    out
}

/// Where a planning call's noise came from: the planner's generator as it
/// was before [`draw_noise`] drew the call's noise for its `batch`
/// candidates. Enough to draw the same noise again, to the bit: a share
/// sent with it instead of its noise is a tenth of the message.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NoiseDraw {
    pub seed: [u8; 32],
    pub stream: u64,
    pub word_pos: u128,
    pub batch: usize,
}

impl NoiseDraw {
    /// The draw that `rng` is about to make for `batch` candidates.
    pub fn of(rng: &ChaCha8Rng, batch: usize) -> Self {
        NoiseDraw {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos(),
            batch,
        }
    }

    /// The noise of the call's candidates `rows` (of its `batch`), sample
    /// vectors of length `d`, as [`ReverseJob::share`] lays out a share's:
    /// the whole call's drawn again (a call's noise is drawn step by step,
    /// candidate by candidate), the rows taken out.
    pub fn rows(&self, s: &DiffusionSettings, d: usize, rows: Range<usize>) -> Vec<f32> {
        self.drawn(s, d, rows).0
    }

    /// [`NoiseDraw::rows`], and the draw the planner's next call makes if
    /// it draws as this one did: after this call's noise, the next call's
    /// first sample ([`draw_start`], `batch` vectors of length `d`). A
    /// replica draws that one while it waits for the next share.
    pub fn rows_and_next(&self, s: &DiffusionSettings, d: usize, rows: Range<usize>) -> (Vec<f32>, NoiseDraw) {
        let (noise, mut rng) = self.drawn(s, d, rows);
        draw_start(&mut rng, self.batch, d);
        (noise, NoiseDraw::of(&rng, self.batch))
    }

    /// The rows of this draw, and the generator after the whole call's noise.
    fn drawn(&self, s: &DiffusionSettings, d: usize, rows: Range<usize>) -> (Vec<f32>, ChaCha8Rng) {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos);
        let all = draw_noise(&mut rng, s, &CosineSchedule::new(s.steps), self.batch, d);
        if rows == (0..self.batch) {
            // The whole call's (one replica's share): as drawn.
            return (all, rng);
        }
        (rows_of(&all, self.batch, d, rows), rng)
    }
}

/// A call's first sample `x_K`: `b` vectors of length `d` of standard
/// normals, drawn just before the call's noise ([`NoiseDraw::of`]).
pub fn draw_start(rng: &mut ChaCha8Rng, b: usize, d: usize) -> Vec<f32> {
    (0..b * d)
        .map(|_| {
            let z: f64 = StandardNormal.sample(rng);
            z as f32
        })
        .collect()
}

/// Every step's re-noising for `b` sample vectors of length `d`, drawn in
/// the order the reverse process adds it (step by step from `K`, candidate
/// by candidate): the same numbers as drawing each step's when it is taken.
pub fn draw_noise(
    rng: &mut ChaCha8Rng,
    s: &DiffusionSettings,
    schedule: &CosineSchedule,
    b: usize,
    d: usize,
) -> Vec<f32> {
    let mut noise = Vec::with_capacity(s.steps * b * d);
    for i in (1..=s.steps).rev() {
        let sigma = s.sampler.noise_std(&ReverseStep::new(schedule, i), s.noise_scale);
        if sigma > 0.0 {
            noise.extend((0..b * d).map(|_| {
                let z: f64 = StandardNormal.sample(rng);
                (sigma * z) as f32
            }));
        } else {
            noise.resize(noise.len() + b * d, 0.0);
        }
    }
    noise
}

/// Where a planning call's reverse process runs: the services' executor
/// sends shares of the job to the projection replicas and runs here
/// (`local`) what does not come back, checked, in time.
pub trait ReverseExecutor: Send {
    /// The outcome of `job` (all of the call's candidates), in row order.
    fn run(
        &mut self,
        job: &ReverseJob,
        local: &mut dyn FnMut(&ReverseJob) -> Result<ShardOutcome, PlannerError>,
    ) -> Result<ShardOutcome, PlannerError>;

    /// [`ReverseExecutor::run`] of a `job` whose noise is not drawn yet
    /// (its [`ReverseJob::noise_draw`] says how it will be): `draw` draws
    /// it, called at most once, when the noise is needed here. By default
    /// it is drawn first; an executor whose shares carry the draw instead
    /// of the noise draws it only for a share that fails and runs
    /// `local`ly (the planner moves its generator past it otherwise).
    fn run_drawing(
        &mut self,
        job: &mut ReverseJob,
        draw: &mut dyn FnMut() -> Vec<f32>,
        local: &mut dyn FnMut(&ReverseJob) -> Result<ShardOutcome, PlannerError>,
    ) -> Result<ShardOutcome, PlannerError> {
        job.noise = draw();
        self.run(job, local)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngCore, SeedableRng};

    /// A draw made again from its generator's state is the planner's draw
    /// to the bit, for the whole call and for any share of its rows, from
    /// a generator anywhere in its stream (here mid-block).
    #[test]
    fn a_noise_draw_gives_the_noise_again() {
        let s = crate::diffusion::presets::preset("dsafempc").unwrap();
        let (b, d) = (8, 66);
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        rng.set_stream(5);
        for _ in 0..7 {
            rng.next_u32();
        }
        let draw = NoiseDraw::of(&rng, b);
        let noise = draw_noise(&mut rng, &s, &CosineSchedule::new(s.steps), b, d);
        assert_eq!(noise.len(), s.steps * b * d);
        assert!(noise.iter().any(|v| *v != 0.0));
        assert_eq!(draw.rows(&s, d, 0..b), noise);
        let whole = ReverseJob {
            settings: s.clone(),
            problem: crate::problem::PlanningProblem {
                dim: 2,
                horizon: s.horizon,
                dt: 0.1,
                u_max: 1.0,
                p0: vec![0.0; 2],
                goal: vec![1.0; 2],
                bounds_min: vec![-1.0; 2],
                bounds_max: vec![2.0; 2],
                keepouts: Vec::new(),
                cost_to_go: None,
                start: Default::default(),
            },
            position: vec![0.0; 2],
            target: vec![1.0; 2],
            dt: 0.1,
            first: 0,
            rows: b,
            x: vec![0.5; b * d],
            noise,
            noise_draw: Some(draw.clone()),
            deadline: None,
            model_sha256: String::new(),
            guide: None,
        };
        for rows in [0..1, 3..5, 4..8] {
            let share = whole.share(rows.clone());
            assert_eq!(share.noise, draw.rows(&s, d, rows), "rows {}..", share.first);
            assert_eq!(share.noise_draw.as_ref(), Some(&draw));
        }
    }
}
