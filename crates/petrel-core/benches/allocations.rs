//! Heap allocations in the hot path (issue 15 item 1), counted by a global
//! allocator that wraps the system's: per structured projection as the
//! denoising loop calls it (warm, linearised at the previous projection),
//! per batch of B projections on the planner's pool, and per planning call
//! of `dsafempc` (and `dpcc-r`) flying `scenarios/static.toml`'s obstacles
//! toward its goal. Counts do not depend on the machine's load, unlike
//! times. Run: `cargo bench -p petrel-core --bench allocations`.

use petrel_core::planner::{Observation, Planner};
use petrel_core::problem::{MarginSettings, MissionSpec, PlanningProblem};
use petrel_core::projection::{ProjectionSettings, Projector, StructuredProjector};
use petrel_core::registry::{self, PlannerConfig};
use petrel_core::trajectory::Trajectory;
use std::alloc::{GlobalAlloc, Layout, System};

#[path = "support/static_scenario.rs"]
mod support;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use support::{forecast, scenario};

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static BYTES: AtomicU64 = AtomicU64::new(0);

// SAFETY: every call is forwarded to `System` unchanged; the counters are
// atomics and allocate nothing.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Relaxed);
        BYTES.fetch_add(layout.size() as u64, Relaxed);
        // SAFETY: the caller's contract for `alloc` is `System::alloc`'s.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System` through `alloc` or `realloc`.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Relaxed);
        BYTES.fetch_add(new_size as u64, Relaxed);
        // SAFETY: as for `dealloc`, and `new_size` is the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations and bytes while `f` runs.
fn counted<R>(f: impl FnOnce() -> R) -> (R, u64, u64) {
    let (a, b) = (ALLOCATIONS.load(Relaxed), BYTES.load(Relaxed));
    let r = f();
    (r, ALLOCATIONS.load(Relaxed) - a, BYTES.load(Relaxed) - b)
}

fn median(mut v: Vec<u64>) -> u64 {
    v.sort_unstable();
    v[v.len() / 2]
}

fn main() {
    let s = scenario();
    let mission = MissionSpec::from(&s);
    let h = 32;
    let f = forecast(&s, h);
    let (p0, goal) = (s.task.start.clone(), s.task.goal.clone());

    // One projection as the denoising loop calls it: a target near the
    // previous projection, linearised there.
    let problem = PlanningProblem::new(&mission, &p0, &goal, &f, &MarginSettings::default());
    let settings = ProjectionSettings::default();
    let mut proj = StructuredProjector::new();
    let line = Trajectory::straight_line(&p0, &goal, h, s.dt, 1.0);
    let first = proj.project(&problem, &settings, &line, None).trajectory;
    let mut target = first.clone();
    for (j, u) in target.controls.iter_mut().enumerate() {
        *u += 0.05 * ((j * 7919 % 13) as f64 / 13.0 - 0.5);
    }
    let _ = proj.project(&problem, &settings, &target, Some(&first));
    let rounds: Vec<(u64, u64)> = (0..50)
        .map(|_| {
            let (_, a, b) = counted(|| proj.project(&problem, &settings, &target, Some(&first)));
            (a, b)
        })
        .collect();
    println!(
        "structured projection, warm-lin (static, H = 32): {} allocations, {} bytes per call (median of 50)",
        median(rounds.iter().map(|r| r.0).collect()),
        median(rounds.iter().map(|r| r.1).collect())
    );

    // A batch of B = 8 on a 2-thread pool.
    let mut pool = petrel_core::projection::ParallelProjector::new(2);
    let targets = vec![target.clone(); 8];
    let warms = vec![Some(first.clone()); 8];
    let _ = pool.project_batch(&problem, &settings, &targets, &warms);
    let rounds: Vec<(u64, u64)> = (0..20)
        .map(|_| {
            let (_, a, b) = counted(|| pool.project_batch(&problem, &settings, &targets, &warms));
            (a, b)
        })
        .collect();
    println!(
        "batch of 8 projections on a 2-thread pool: {} allocations, {} bytes per batch (median of 20)",
        median(rounds.iter().map(|r| r.0).collect()),
        median(rounds.iter().map(|r| r.1).collect())
    );

    // Planning calls, flying toward the goal on each plan's first control.
    for name in ["dsafempc", "dpcc-r", "mpc-only", "mppi"] {
        let mut planner: Box<dyn Planner> = registry::build(name, &PlannerConfig::default()).expect("a planner");
        planner.reset(0);
        let mut p = p0.clone();
        let mut calls = Vec::new();
        for step in 0..40 {
            let obs = Observation {
                time: step as f64 * s.dt,
                position: &p,
                goal: &goal,
                forecast: &f,
            };
            let (plan, a, b) = counted(|| planner.plan(&mission, &obs).expect("a plan"));
            if step > 0 {
                calls.push((a, b));
            }
            for (x, u) in p.iter_mut().zip(&plan.command) {
                *x += s.dt * u;
            }
        }
        println!(
            "{name} planning call (static, B = 8, H = 32, K = 20): {} allocations, {} bytes per call (median of 39)",
            median(calls.iter().map(|r| r.0).collect()),
            median(calls.iter().map(|r| r.1).collect())
        );
    }
}
