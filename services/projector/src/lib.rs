//! `petrel-projector`: a stateless projection queryable
//! (`petrel/svc/projector/<id>`, ProjectRequest -> ProjectReply), announced by
//! the liveliness token `petrel/alive/projector/<id>`. Any number of replicas;
//! the sampler shards each batch over the ones alive. The projection is the
//! core's structured projector, the one the sampler runs locally.
//!
//! A replica also answers `petrel/svc/projector/<id>/reverse`
//! (ReverseRequest -> ReverseReply): a share of a planning call's whole
//! reverse process — the candidates denoised (it holds the shipped models),
//! guided and projected at every step — one round trip a planning call
//! instead of one a denoising step. The noise is the sampler's (the share
//! carries the state of the generator that drew it, and the replica draws
//! it again), so the share's numbers are the ones its own run would give.

use anyhow::{Context, Result};
use petrel_core::diffusion::model::DiffusionModel;
use petrel_core::diffusion::planner::{check_job, load_model, run_job};
use petrel_core::diffusion::settings::DiffusionSettings;
use petrel_core::diffusion::shard::{GuideCache, NoiseDraw};
use petrel_core::projection::{thread_pool, ParallelProjector, Projector};
use petrel_msgs::{keys, pb, ProjectJob};
use petrel_service::{announce, Shutdown, Stats, ZContext};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};
use zenoh::query::Query;
use zenoh::{Session, Wait};

#[derive(Clone, Debug)]
pub struct ProjectorConfig {
    pub id: String,
    /// Threads of this replica's projection pool.
    pub threads: usize,
    /// Where the models for the reverse-process shares are (none: the
    /// planner's default places, `PETREL_MODEL_DIR` first).
    pub model_dir: Option<PathBuf>,
}

/// What a replica keeps between reverse-process shares: the models, loaded
/// once per dimension (a dimension with no model refuses its shares, and
/// says so), the last settings read, the last global-guide fields built.
#[derive(Default)]
pub struct Models {
    dir: Option<PathBuf>,
    loaded: [Option<Result<Arc<DiffusionModel>, String>>; 2],
    /// The last settings read, and their TOML (a sampler sends the same
    /// every call).
    settings: Option<(String, DiffusionSettings)>,
    /// The last few global-guide fields built for geodesic-guided shares.
    guides: GuideCache,
    /// What one share may ask of this replica.
    pub limits: ShareLimits,
    /// The noise of the share expected next, drawn while waiting for it.
    predraw: Predraw,
}

/// The noise a replica draws ahead: after a share sent with its draw, the
/// draw of the sampler's next call ([`NoiseDraw::rows_and_next`]), for the
/// same rows, made between shares (the replica is idle while the sampler's
/// plan flies a step) rather than before the next share's first denoising
/// step. Used only for a share whose draw, settings, sample length and
/// rows are exactly the ones expected: the same numbers either way.
#[derive(Default)]
struct Predraw {
    expected: Option<Expected>,
    /// The expected share's noise, and the draw after it.
    drawn: Option<(Vec<f32>, NoiseDraw)>,
}

struct Expected {
    draw: NoiseDraw,
    settings: DiffusionSettings,
    d: usize,
    rows: std::ops::Range<usize>,
}

impl Predraw {
    /// The noise of `draw`'s `rows` (sample length `d`), drawn ahead if it
    /// was the one expected and drawn already (and whether it was), the
    /// next one expected.
    fn take(
        &mut self,
        draw: &NoiseDraw,
        settings: &DiffusionSettings,
        d: usize,
        rows: std::ops::Range<usize>,
    ) -> (Vec<f32>, bool) {
        let expected = self.expected.take();
        let drawn = self.drawn.take();
        let hit = expected
            .as_ref()
            .is_some_and(|e| e.draw == *draw && e.d == d && e.rows == rows && e.settings == *settings);
        let (noise, next, ahead) = match drawn {
            Some((noise, next)) if hit => (noise, next, true),
            // Not the draw expected, or expected but not drawn yet (the
            // share came before the replica had a moment to draw it).
            _ => {
                let (noise, next) = draw.rows_and_next(settings, d, rows.clone());
                (noise, next, false)
            }
        };
        self.expected = Some(Expected {
            draw: next,
            settings: settings.clone(),
            d,
            rows,
        });
        (noise, ahead)
    }

    /// Draws the expected share's noise, if not drawn yet.
    fn fill(&mut self) {
        if let (Some(e), None) = (&self.expected, &self.drawn) {
            self.drawn = Some(e.draw.rows_and_next(&e.settings, e.d, e.rows.clone()));
        }
    }
}

/// What a share may ask of a replica that serves every sampler on the bus:
/// the settings come with the request, and a share asking for more (a
/// sampler's mistake, or a message made to stall the replica) is refused
/// by name or cut short, so that the replica keeps serving the others.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShareLimits {
    /// The largest global-guide grid it builds (nodes): the planner's own
    /// default; a share asking for a larger `guide.max_cells` is refused.
    pub max_cells: usize,
    /// The longest a share runs: its deadline is at most this after it
    /// arrives (a share with the deadline off, or one far away, included).
    /// A share past it stops as any share at its deadline does, with what
    /// its candidates have, judged; no sampler waits this long in flight.
    pub max_share: Duration,
}

impl Default for ShareLimits {
    fn default() -> Self {
        ShareLimits {
            max_cells: petrel_core::global_guide::GlobalGuideSettings::default().max_cells,
            max_share: Duration::from_secs(10),
        }
    }
}

impl Models {
    pub fn new(dir: Option<PathBuf>) -> Self {
        Models {
            dir,
            loaded: [None, None],
            settings: None,
            guides: GuideCache::default(),
            limits: ShareLimits::default(),
            predraw: Predraw::default(),
        }
    }

    /// Draws the noise of the share expected next (between shares: see
    /// [`Predraw`]).
    pub fn draw_ahead(&mut self) {
        self.predraw.fill();
    }

    /// The model for `dim` (2 or 3), loaded the first time it is asked for
    /// (and asked for again after a failure: a model put in place later is
    /// found).
    pub fn get(&mut self, dim: usize) -> Result<Arc<DiffusionModel>, String> {
        let slot = match dim {
            2 => 0,
            3 => 1,
            _ => return Err(format!("no {dim}D model")),
        };
        if let Some(Ok(m)) = &self.loaded[slot] {
            return Ok(m.clone());
        }
        let loaded = load_model(dim, self.dir.as_ref())
            .map(Arc::new)
            .map_err(|e| format!("this replica has no {dim}D model: {e}"));
        self.loaded[slot] = Some(loaded.clone());
        loaded
    }
}

/// Answers one reverse-process share (the pure part, tested without the
/// network): the job checked against this replica's model, run on `pool`.
pub fn answer_reverse(
    models: &mut Models,
    projector: &mut ParallelProjector,
    pool: &rayon::ThreadPool,
    request: &[u8],
    stats: &Stats,
) -> pb::ReverseReply {
    let started = Instant::now();
    let refuse = |header: Option<pb::Header>, why: String| {
        tracing::warn!("refused a reverse-process share: {why}");
        stats.add("refused_shares", 1.0);
        pb::ReverseReply {
            header,
            error: why,
            ..Default::default()
        }
    };
    let req: pb::ReverseRequest = match petrel_msgs::decode(request) {
        Ok(r) => r,
        Err(e) => return refuse(None, e.to_string()),
    };
    let settings = match &models.settings {
        Some((text, s)) if *text == req.settings_toml => Ok(s.clone()),
        _ => petrel_msgs::settings_from_toml(&req.settings_toml).inspect(|s| {
            models.settings = Some((req.settings_toml.clone(), s.clone()));
        }),
    };
    let mut ahead = None;
    let predraw = &mut models.predraw;
    let job = settings.and_then(|s| {
        petrel_msgs::reverse_job_drawing(&req, s, |draw, s, d, rows| {
            let (noise, hit) = predraw.take(draw, s, d, rows);
            ahead = Some(hit);
            noise
        })
    });
    match ahead {
        Some(true) => stats.add("noise_drawn_ahead", 1.0),
        Some(false) => stats.add("noise_drawn_on_arrival", 1.0),
        None => {}
    }
    let mut job = match job {
        Ok(j) => j,
        Err(e) => return refuse(req.header, e.to_string()),
    };
    let limits = models.limits;
    if job.settings.guide.max_cells > limits.max_cells {
        return refuse(
            req.header,
            format!(
                "the share asks for a global-guide grid of up to guide.max_cells = {} nodes; this replica builds at most {}",
                job.settings.guide.max_cells, limits.max_cells
            ),
        );
    }
    let latest = started + limits.max_share;
    job.deadline = Some(job.deadline.map_or(latest, |d| d.min(latest)));
    let model = match models.get(job.problem.dim) {
        Ok(m) => m,
        Err(e) => return refuse(req.header, e),
    };
    // The job checked against the model before any guide is built for it.
    if let Err(e) = check_job(&job, &model).and_then(|()| models.guides.attach(&mut job)) {
        return refuse(req.header, e.to_string());
    }
    match run_job(&job, &model, projector, Some(pool)) {
        Ok(outcome) => {
            let ms = started.elapsed().as_secs_f64() * 1e3;
            stats.add("shares", 1.0);
            stats.add("share_candidates", job.rows as f64);
            stats.add("share_ms", ms);
            stats.set("last_ms", ms);
            petrel_msgs::reverse_reply(req.header, &outcome, ms)
        }
        Err(e) => refuse(req.header, e.to_string()),
    }
}

/// A query of either of the replica's queryables.
enum Request {
    Project(Query),
    Reverse(Query),
}

/// Answers one request (the pure part, tested without the network).
pub fn answer(projector: &mut ParallelProjector, request: &[u8], stats: &Stats) -> pb::ProjectReply {
    let refuse = |why: String| {
        tracing::warn!("refused a projection request: {why}");
        stats.add("malformed", 1.0);
        pb::ProjectReply {
            header: None,
            reports: Vec::new(),
            error: why,
            compute_ms: 0.0,
        }
    };
    let req: pb::ProjectRequest = match petrel_msgs::decode(request) {
        Ok(r) => r,
        Err(e) => return refuse(e.to_string()),
    };
    let job = match ProjectJob::try_from(&req) {
        Ok(j) => j,
        Err(e) => return refuse(e.to_string()),
    };
    let started = Instant::now();
    match projector.project_batch(&job.problem, &job.settings, &job.targets, &job.warms) {
        Ok(reports) => {
            stats.add("requests", 1.0);
            stats.add("projected", reports.len() as f64);
            let ms = started.elapsed().as_secs_f64() * 1e3;
            stats.set("last_ms", ms);
            stats.add("project_ms", ms);
            pb::ProjectReply {
                header: req.header,
                reports: reports.iter().map(Into::into).collect(),
                error: String::new(),
                compute_ms: ms,
            }
        }
        Err(e) => refuse(e.to_string()),
    }
}

pub async fn run(session: Session, config: ProjectorConfig, shutdown: Shutdown) -> Result<()> {
    let stats = Stats::default();
    stats.set_state("ready", "");
    let key = keys::projector(&config.id);
    let reverse_key = keys::reverse(&config.id);
    // Both queryables hand their queries to one channel, which the
    // projection thread takes them from in order.
    let (tx, requests) = mpsc::channel();
    let project_tx = tx.clone();
    let _queryable = session
        .declare_queryable(key.clone())
        .callback(move |q| {
            let _ = project_tx.send(Request::Project(q));
        })
        .await
        .zctx(|| format!("declaring the projection queryable {key}"))?;
    let _reverse = session
        .declare_queryable(reverse_key.clone())
        .callback(move |q| {
            let _ = tx.send(Request::Reverse(q));
        })
        .await
        .zctx(|| format!("declaring the reverse-process queryable {reverse_key}"))?;
    let _presence = announce(
        &session,
        "projector",
        &config.id,
        "svc",
        format!("{key}/status"),
        stats.clone(),
    )
    .await?;
    tracing::info!("projector {} ready on {key}", config.id);
    // Requests are taken, projected and answered on one thread of their own,
    // with no hop through the async runtime: every denoising step of a
    // sampler waits on this path, and each hand-over between threads is a
    // wake-up on the way (a `spawn_blocking` per request cost two).
    let stop = Arc::new(AtomicBool::new(false));
    let mut worker = {
        let (stop, stats, config) = (stop.clone(), stats.clone(), config.clone());
        tokio::task::spawn_blocking(move || serve_requests(requests, &config, &stats, &stop))
    };
    // Until shutdown, or until the queryable closes under the loop.
    tokio::select! {
        _ = shutdown.wait() => {
            stop.store(true, Ordering::Relaxed);
            worker.await.context("the projection thread")?;
        }
        done = &mut worker => done.context("the projection thread")?,
    }
    Ok(())
}

/// The projection loop: until `stop`, answers every query handed over.
fn serve_requests(requests: mpsc::Receiver<Request>, config: &ProjectorConfig, stats: &Stats, stop: &AtomicBool) {
    // The loop runs on one of the projector's own pool threads: a batch's
    // projections then start there, and the other threads join in, instead
    // of this thread handing each batch to the pool and sleeping until it
    // is done (two wake-ups a batch, as the planner's call had).
    let pool = thread_pool(config.threads);
    let mut projector = ParallelProjector::on_pool(pool.clone());
    // The models loaded before the first share comes (it would otherwise
    // wait for the load, past its deadline on a slow machine); a missing
    // one is said now and looked for again when a share needs it.
    let mut models = Models::new(config.model_dir.clone());
    for dim in [2, 3] {
        if let Err(e) = models.get(dim) {
            tracing::warn!("{e}");
        }
    }
    let reply = |query: &Query, key: String, bytes: Vec<u8>| {
        if let Err(e) = query.reply(key, bytes).wait() {
            tracing::warn!("could not send a reply: {e}");
        }
    };
    let (key, reverse_key) = (keys::projector(&config.id), keys::reverse(&config.id));
    let on = pool.clone();
    pool.install(move || {
        let mut waiting = None;
        while !stop.load(Ordering::Relaxed) {
            let request = match waiting
                .take()
                .map_or_else(|| requests.recv_timeout(Duration::from_millis(100)), Ok)
            {
                Ok(r) => r,
                Err(mpsc::RecvTimeoutError::Timeout) => continue,
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            };
            match request {
                Request::Project(query) => {
                    let bytes = query.payload().map(|p| p.to_bytes());
                    let answer = answer(&mut projector, bytes.as_deref().unwrap_or_default(), stats);
                    reply(&query, key.clone(), petrel_msgs::encode(&answer));
                }
                Request::Reverse(query) => {
                    let bytes = query.payload().map(|p| p.to_bytes());
                    let answer = answer_reverse(
                        &mut models,
                        &mut projector,
                        &on,
                        bytes.as_deref().unwrap_or_default(),
                        stats,
                    );
                    reply(&query, reverse_key.clone(), petrel_msgs::encode(&answer));
                    // Unless another request waits already.
                    match requests.try_recv() {
                        Ok(r) => waiting = Some(r),
                        Err(_) => models.draw_ahead(),
                    }
                }
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use petrel_core::diffusion::settings::DiffusionSettings;
    use petrel_core::diffusion::shard::ReverseJob;
    use petrel_core::problem::{Keepout, PlanningProblem};
    use petrel_core::projection::ProjectionSettings;
    use petrel_core::trajectory::Trajectory;
    use std::time::Duration;

    /// A straight line at full speed through a disc in its way.
    fn through_an_obstacle() -> (PlanningProblem, Trajectory) {
        let horizon = 32;
        let problem = PlanningProblem {
            dim: 2,
            horizon,
            dt: 0.1,
            u_max: 1.0,
            p0: vec![1.0, 5.0],
            goal: vec![9.0, 5.0],
            bounds_min: vec![0.0; 2],
            bounds_max: vec![10.0; 2],
            keepouts: vec![Keepout {
                centers: (0..=horizon).flat_map(|_| [2.8, 5.05]).collect(),
                required: vec![0.8; horizon + 1],
            }],
            cost_to_go: None,
            start: Default::default(),
        }
        .with_start_bounds();
        let target = Trajectory::straight_line(&problem.p0, &problem.goal, horizon, 0.1, 1.0);
        (problem, target)
    }

    fn ask(settings: &ProjectionSettings) -> pb::ProjectReply {
        let (problem, target) = through_an_obstacle();
        let request = petrel_msgs::project_request(
            petrel_msgs::header("d1", 1, 0.0),
            &problem,
            settings,
            &[target.clone(), target],
            &[None, None],
        );
        answer(
            &mut ParallelProjector::new(1),
            &petrel_msgs::encode(&request),
            &Stats::default(),
        )
    }

    /// A reverse-process share of two candidates on the line past the disc,
    /// the deadline off, with D-SafeMPC's settings as `edit` leaves them,
    /// drawn for the shipped 2D model.
    fn reverse_share(models: &mut Models, edit: impl FnOnce(&mut DiffusionSettings)) -> Vec<u8> {
        let model = models.get(2).expect("the shipped 2D model");
        let (problem, _) = through_an_obstacle();
        let mut settings = petrel_core::diffusion::presets::preset("dsafempc").unwrap();
        settings.anytime.deadline_fraction = f64::INFINITY;
        edit(&mut settings);
        let d = model.layout().len();
        let job = ReverseJob {
            position: problem.p0.clone(),
            target: problem.goal.clone(),
            dt: problem.dt,
            first: 0,
            rows: 2,
            x: (0..2 * d).map(|i| ((i % 7) as f32 - 3.0) / 3.0).collect(),
            noise: vec![0.0; settings.steps * 2 * d],
            noise_draw: None,
            deadline: None,
            model_sha256: model.manifest.weights_sha256.clone(),
            guide: None,
            problem,
            settings: settings.clone(),
        };
        let text = petrel_msgs::settings_toml(&settings);
        petrel_msgs::encode(&petrel_msgs::reverse_request(
            petrel_msgs::header("d1", 1, 0.0),
            &job,
            &text,
        ))
    }

    /// A share of two candidates sent with its draw (not its noise), the
    /// draw `rng` is about to make.
    fn drawn_share(models: &mut Models, rng: &rand_chacha::ChaCha8Rng) -> Vec<u8> {
        let request: pb::ReverseRequest = petrel_msgs::decode(&reverse_share(models, |_| {})).unwrap();
        let mut job = petrel_msgs::reverse_job(
            &request,
            petrel_msgs::settings_from_toml(&request.settings_toml).unwrap(),
        )
        .unwrap();
        job.noise = Vec::new();
        job.noise_draw = Some(NoiseDraw::of(rng, 2));
        petrel_msgs::encode(&petrel_msgs::reverse_request(
            petrel_msgs::header("d1", 1, 0.0),
            &job,
            &request.settings_toml,
        ))
    }

    #[test]
    fn the_next_calls_noise_is_drawn_between_shares_and_gives_the_same_answer() {
        use rand::SeedableRng;
        let mut models = Models::new(None);
        let pool = thread_pool(1);
        let mut projector = ParallelProjector::on_pool(pool.clone());
        let stats = Stats::default();
        // The sampler's generator through two calls: each call's noise,
        // then the next call's first sample.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let settings = petrel_core::diffusion::presets::preset("dsafempc").unwrap();
        let d = models.get(2).unwrap().layout().len();
        let first = drawn_share(&mut models, &rng);
        petrel_core::diffusion::shard::draw_noise(
            &mut rng,
            &settings,
            &petrel_core::diffusion::schedule::CosineSchedule::new(settings.steps),
            2,
            d,
        );
        petrel_core::diffusion::shard::draw_start(&mut rng, 2, d);
        let second = drawn_share(&mut models, &rng);
        let one = answer_reverse(&mut models, &mut projector, &pool, &first, &stats);
        assert!(one.error.is_empty(), "{}", one.error);
        assert_eq!(stats.get("noise_drawn_on_arrival"), 1.0);
        models.draw_ahead();
        let two = answer_reverse(&mut models, &mut projector, &pool, &second, &stats);
        assert_eq!(
            stats.get("noise_drawn_ahead"),
            1.0,
            "the second call's draw was the one expected"
        );
        // A replica that drew nothing ahead answers the same.
        let fresh = answer_reverse(
            &mut Models::new(None),
            &mut projector,
            &pool,
            &second,
            &Stats::default(),
        );
        assert_eq!(two.x, fresh.x);
        assert_eq!(two.safe, fresh.safe);
        // A share not expected (the first again) is drawn when it comes.
        models.draw_ahead();
        let again = answer_reverse(&mut models, &mut projector, &pool, &first, &stats);
        assert_eq!(again.x, one.x);
        assert_eq!(stats.get("noise_drawn_on_arrival"), 2.0);
    }

    #[test]
    fn a_share_asking_for_more_than_a_replica_gives_is_refused_or_cut_short() {
        let mut models = Models::new(None);
        let pool = thread_pool(1);
        let mut projector = ParallelProjector::on_pool(pool.clone());
        let stats = Stats::default();
        let mut answer = |models: &mut Models, request: &[u8]| {
            let started = Instant::now();
            let reply = answer_reverse(models, &mut projector, &pool, request, &stats);
            (reply, started.elapsed())
        };
        // A global-guide grid larger than the planner's own default: refused
        // by name before anything is built.
        let huge = reverse_share(&mut models, |s| s.guide.max_cells = usize::MAX / 2);
        let (refused, _) = answer(&mut models, &huge);
        assert!(
            refused.error.contains("guide.max_cells") && refused.x.is_empty(),
            "{}",
            refused.error
        );
        // A share whose last projection can never converge (a million SCP
        // iterations to a tolerance of 0) with the deadline off: cut short
        // at the replica's limit, its candidates judged as at any deadline.
        models.limits.max_share = Duration::from_millis(200);
        let endless = reverse_share(&mut models, |s| {
            s.projection.scp_iterations = 1_000_000;
            s.projection.convergence_tolerance = 0.0;
        });
        let (cut, took) = answer(&mut models, &endless);
        assert!(cut.error.is_empty(), "{}", cut.error);
        assert_eq!(cut.safe.len(), 2);
        assert!(took < Duration::from_secs(30), "the share ran {took:?}");
        // And the replica goes on serving: an ordinary share is answered.
        models.limits = ShareLimits::default();
        let plain = reverse_share(&mut models, |_| {});
        let (ok, _) = answer(&mut models, &plain);
        assert!(ok.error.is_empty(), "{}", ok.error);
        assert_eq!(ok.safe.len(), 2);
        assert_eq!(stats.get("refused_shares"), 1.0);
        assert_eq!(stats.get("shares"), 2.0);
    }

    #[test]
    fn a_replica_stops_at_the_planners_deadline_and_judges_what_it_has() {
        // No deadline: the SCP runs and the line is pushed round the disc.
        let free = ask(&ProjectionSettings::default());
        assert!(free.error.is_empty(), "{}", free.error);
        for r in &free.reports {
            assert!(r.scp_iterations >= 1 && r.safe, "{r:?}");
        }
        // The planner's deadline already past when the request is sent: no QP
        // starts, and the unprojected line is judged, so it is not safe.
        let late = ask(&ProjectionSettings {
            deadline: Some(Instant::now() - Duration::from_millis(1)),
            ..ProjectionSettings::default()
        });
        assert!(late.error.is_empty(), "{}", late.error);
        assert_eq!(late.reports.len(), 2);
        for r in &late.reports {
            assert_eq!(r.scp_iterations, 0, "{r:?}");
            assert!(!r.safe && r.max_violation > 0.1, "{r:?}");
        }
    }
}
