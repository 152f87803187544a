//! The zenoh round trip of one projection request, against the same batch
//! projected in-process; and of one planning call's whole reverse process
//! sent to a replica (`reverse_call`), against the same job run in-process.
//! The batches are real: recorded from D-SafeMPC's reverse process on the
//! static scenario (B = 8, H = 32). The remote path is
//! the sampler's own (`RemoteProjector`: encode, query, project on a replica,
//! reply, decode, verify), through an in-process router on loopback TCP;
//! and, as the floor under any transport, a request's bytes echoed by
//! another thread over one loopback TCP connection.

use criterion::{criterion_group, criterion_main, Criterion};
use petrel_core::diffusion::model::DiffusionModel;
use petrel_core::diffusion::planner::{load_model, run_job, DiffusionPlanner};
use petrel_core::diffusion::presets::preset;
use petrel_core::diffusion::shard::{ReverseExecutor, ReverseJob, ShardOutcome};
use petrel_core::eval::{run_trial, TrialOptions};
use petrel_core::planner::PlannerError;
use petrel_core::problem::PlanningProblem;
use petrel_core::projection::{
    thread_pool, ParallelProjector, ProjectionError, ProjectionReport, ProjectionSettings, Projector,
};
use petrel_core::scenario::Scenario;
use petrel_core::trajectory::Trajectory;
use petrel_mission::Services;
use petrel_sampler::{RemoteProjector, RemoteReverse, Replicas};
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::{Arc, Mutex};
use std::time::Duration;

type Batch = (
    PlanningProblem,
    ProjectionSettings,
    Vec<Trajectory>,
    Vec<Option<Trajectory>>,
);

/// Projects locally and keeps a copy of every batch.
struct Recorder {
    inner: ParallelProjector,
    batches: Arc<Mutex<Vec<Batch>>>,
}

impl Projector for Recorder {
    fn project(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        target: &Trajectory,
        warm: Option<&Trajectory>,
    ) -> ProjectionReport {
        self.inner.project(problem, settings, target, warm)
    }

    fn project_batch(
        &mut self,
        problem: &PlanningProblem,
        settings: &ProjectionSettings,
        targets: &[Trajectory],
        warms: &[Option<Trajectory>],
    ) -> Result<Vec<ProjectionReport>, ProjectionError> {
        self.batches
            .lock()
            .unwrap()
            .push((problem.clone(), settings.clone(), targets.to_vec(), warms.to_vec()));
        self.inner.project_batch(problem, settings, targets, warms)
    }
}

fn recorded_batches() -> Vec<Batch> {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    std::env::set_current_dir(&root).unwrap();
    let sc = Scenario::load(root.join("scenarios/static.toml")).unwrap();
    let batches = Arc::new(Mutex::new(Vec::new()));
    let rec = Recorder {
        inner: ParallelProjector::new(2),
        batches: batches.clone(),
    };
    let mut planner = DiffusionPlanner::with_projector("dsafempc", preset("dsafempc").unwrap(), Box::new(rec)).unwrap();
    let mut short = sc.clone();
    short.max_steps = 5;
    run_trial(&short, &mut planner, 0, 0, &TrialOptions::default()).unwrap();
    let all = batches.lock().unwrap().clone();
    // Every 10th batch: early (noisy) and late (nearly clean) denoising steps.
    all.into_iter().step_by(10).collect()
}

/// Runs every job here and keeps a copy of it.
struct KeepJobs(Arc<Mutex<Vec<ReverseJob>>>);

impl ReverseExecutor for KeepJobs {
    fn run(
        &mut self,
        job: &ReverseJob,
        local: &mut dyn FnMut(&ReverseJob) -> Result<ShardOutcome, PlannerError>,
    ) -> Result<ShardOutcome, PlannerError> {
        self.0.lock().unwrap().push(job.clone());
        local(job)
    }
}

/// The reverse jobs of D-SafeMPC's first calls on the static scenario (the
/// deadline off, so that every job runs all its steps wherever it runs),
/// and the model they were drawn for.
fn recorded_jobs() -> (Vec<ReverseJob>, Arc<DiffusionModel>) {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let sc = Scenario::load(root.join("scenarios/static.toml")).unwrap();
    let model = Arc::new(load_model(2, None).unwrap());
    let mut settings = preset("dsafempc").unwrap();
    settings.anytime.deadline_fraction = f64::INFINITY;
    let mut planner = DiffusionPlanner::new("dsafempc", settings).unwrap();
    planner.set_model(model.clone());
    let jobs = Arc::new(Mutex::new(Vec::new()));
    planner.set_executor(Box::new(KeepJobs(jobs.clone())));
    let mut short = sc.clone();
    short.max_steps = 4;
    run_trial(&short, &mut planner, 0, 0, &TrialOptions::default()).unwrap();
    let all = jobs.lock().unwrap().clone();
    (all, model)
}

fn roundtrip(c: &mut Criterion) {
    let batches = recorded_batches();
    let (jobs, model) = recorded_jobs();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    let mut services = rt.block_on(Services::new(None)).unwrap();
    for id in ["a", "b", "c"] {
        rt.block_on(services.start_projector(id)).unwrap();
    }
    let session = rt.block_on(services.session()).unwrap();
    let stats = petrel_service::Stats::default();
    let replicas = Replicas::watch(&session, &stats).unwrap();
    let mut remote = RemoteProjector::with_replicas(
        &session,
        "d1",
        replicas.clone(),
        Duration::from_secs(5),
        1,
        stats.clone(),
    );
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(stats.get("projectors"), 3.0, "the replicas are not all alive");

    let mut g = c.benchmark_group("projection_request");
    g.sample_size(30).measurement_time(Duration::from_secs(4));
    let mut local1 = ParallelProjector::new(1);
    g.bench_function("in_process_1_thread", |b| {
        b.iter(|| {
            for (p, s, t, w) in &batches {
                local1.project_batch(p, s, t, w).unwrap();
            }
        })
    });
    let mut local2 = ParallelProjector::new(2);
    g.bench_function("in_process_2_threads", |b| {
        b.iter(|| {
            for (p, s, t, w) in &batches {
                local2.project_batch(p, s, t, w).unwrap();
            }
        })
    });
    g.bench_function("zenoh_3_replicas", |b| {
        b.iter(|| {
            for (p, s, t, w) in &batches {
                remote.project_batch(p, s, t, w).unwrap();
            }
        })
    });
    for id in ["projector-b", "projector-c"] {
        let r = services.take(id).unwrap();
        rt.block_on(r.stop()).unwrap();
    }
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(stats.get("projectors"), 1.0);
    g.bench_function("zenoh_1_replica", |b| {
        b.iter(|| {
            for (p, s, t, w) in &batches {
                remote.project_batch(p, s, t, w).unwrap();
            }
        })
    });
    // The transport alone: a batch of one trivial candidate (the goal itself).
    let (p, s, t, _) = &batches[0];
    let mut hover = t[0].clone();
    for k in 0..=hover.horizon {
        for a in 0..hover.dim {
            hover.positions[k * hover.dim + a] = p.p0[a];
        }
    }
    hover.controls.iter_mut().for_each(|u| *u = 0.0);
    let one = vec![hover];
    let before = stats.counters();
    g.bench_function("zenoh_1_replica_trivial_candidate", |b| {
        b.iter(|| remote.project_batch(p, s, &one, &[None]).unwrap())
    });
    // Where a trivial request's time went: the counters of its bench alone.
    let only: std::collections::BTreeMap<String, f64> = stats
        .counters()
        .into_iter()
        .map(|(k, v)| {
            let b = before.get(&k).copied().unwrap_or(0.0);
            (k, v - b)
        })
        .collect();
    if let Some(line) = petrel_sampler::remote_breakdown(&only) {
        eprintln!("trivial candidate: {line}");
    }
    g.bench_function("in_process_trivial_candidate", |b| {
        b.iter(|| local1.project_batch(p, s, &one, &[None]).unwrap())
    });
    // The floor under any transport on this machine: the bytes of a real
    // request (the first recorded batch of 8) to another thread and back
    // over one loopback TCP connection, no zenoh and no router (one hop
    // each way, where a query through the router takes two).
    let (_, _, t, w) = &batches[0];
    let request = petrel_msgs::encode(&petrel_msgs::project_request(
        petrel_msgs::header("d1", 1, 0.0),
        p,
        s,
        t,
        w,
    ));
    let (mut client, echo) = loopback_echo(request.len());
    let mut back = vec![0u8; request.len()];
    g.bench_function("tcp_loopback_echo_of_a_request", |b| {
        b.iter(|| {
            client.write_all(&request).unwrap();
            client.read_exact(&mut back).unwrap();
        })
    });
    drop(client);
    echo.join().unwrap();
    eprintln!("a request of 8 candidates is {} bytes", request.len());
    g.finish();
    eprintln!(
        "{} batches per iteration; fallbacks {}",
        batches.len(),
        stats.get("fallback_shards")
    );
    // One planning call's whole reverse process (B = 8, K = 20): run
    // in-process as the planner runs it (from a thread of its pool of 2,
    // which the denoiser's rows and the projections share); sent whole to
    // a replica of 2 threads on the same cores (as `petrel run` starts
    // one), the reply decoded and its verdicts checked again as the sampler
    // does; and, as before the reverse path, run in the sampler with each
    // denoising step's projections sent to the replica (20 round trips a
    // call).
    let r = services.take("projector-a").unwrap();
    rt.block_on(r.stop()).unwrap();
    rt.block_on(services.start_projector_with("r", 2)).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(stats.get("projectors"), 1.0);
    let mut rg = c.benchmark_group("reverse_call");
    rg.sample_size(20).measurement_time(Duration::from_secs(6));
    let pool = thread_pool(2);
    let mut here = ParallelProjector::on_pool(pool.clone());
    rg.bench_function("in_process_2_threads", |b| {
        b.iter(|| {
            pool.install(|| {
                for job in &jobs {
                    run_job(job, &model, &mut here, Some(pool.as_ref())).unwrap();
                }
            })
        })
    });
    let mut reverse = RemoteReverse::new(&session, "d1", replicas, Duration::from_secs(5), stats.clone());
    let mut ran_here = 0;
    rg.bench_function("zenoh_1_replica", |b| {
        b.iter(|| {
            for job in &jobs {
                reverse
                    .run(job, &mut |j| {
                        ran_here += 1;
                        pool.install(|| run_job(j, &model, &mut here, Some(pool.as_ref())))
                    })
                    .unwrap();
            }
        })
    });
    rg.bench_function("zenoh_1_replica_per_step", |b| {
        b.iter(|| {
            pool.install(|| {
                for job in &jobs {
                    run_job(job, &model, &mut remote, Some(pool.as_ref())).unwrap();
                }
            })
        })
    });
    rg.finish();
    eprintln!(
        "{} reverse calls per iteration; shares run in the sampler {ran_here}",
        jobs.len()
    );
    drop(remote);
    rt.block_on(services.shutdown()).unwrap();
}

/// A connected loopback TCP pair: the client end, and a thread that
/// echoes every `n` bytes it reads until the client closes.
fn loopback_echo(n: usize) -> (TcpStream, std::thread::JoinHandle<()>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let client = TcpStream::connect(listener.local_addr().unwrap()).unwrap();
    client.set_nodelay(true).unwrap();
    let (mut server, _) = listener.accept().unwrap();
    server.set_nodelay(true).unwrap();
    let echo = std::thread::spawn(move || {
        let mut buf = vec![0u8; n];
        while server.read_exact(&mut buf).is_ok() {
            if server.write_all(&buf).is_err() {
                break;
            }
        }
    });
    (client, echo)
}

criterion_group!(benches, roundtrip);
criterion_main!(benches);
