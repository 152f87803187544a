//! The global guide (DESIGN §1, "Beyond the paper: the global guide"): the
//! cost-to-go `T(p)`, the geodesic distance to the goal through the workspace
//! box minus the static spheres inflated by `r_robot + m`, on a grid, with its
//! multilinear interpolant, the interpolant's analytic gradient and the
//! geodesic path (gradient descent on `T`) that gives the model its subgoal.
//!
//! Solver: fast marching with second-order upwind differences (FMM2, the
//! default): on the analytic cases at h = 0.05 m it is within 0.012 m of the
//! Euclidean distance (first order 0.072, 8-connected Dijkstra 0.64: a
//! metrication error of up to 8 % that no grid refinement removes) and within
//! 0.14 m of tangent-arc-tangent behind a disc, converging like h there (first
//! order like h^0.6), for the same time as first order (tests/guide.rs,
//! benches/guide.rs). Nodes within 2.5 h of the goal start at their exact
//! distance; heap with lazy deletion over a flat grid.

use crate::scenario::{ObstacleKind, Scenario};
use serde::{Deserialize, Serialize};
use std::collections::BinaryHeap;

/// The eikonal or graph solver that sweeps the grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GuideSolver {
    /// Fast marching, first-order upwind differences.
    FastMarching,
    /// Fast marching, second-order upwind differences where two upwind
    /// nodes are known (Sethian's FMM2), first order elsewhere (the default).
    FastMarching2,
    /// Dijkstra on the 8-connected (2D) or 26-connected (3D) grid graph.
    Dijkstra,
}

/// Tunables of the cost-to-go.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GuideSettings {
    /// Grid spacing (m); unset: 0.05 in 2D and 0.1 in 3D. Each axis uses the
    /// largest spacing not above it that puts nodes on both bounds.
    pub resolution: Option<f64>,
    /// The solver (default `fast_marching2`).
    pub solver: GuideSolver,
    /// The build refuses a grid with more nodes than this (default 20 M,
    /// 160 MB of values).
    pub max_cells: usize,
}

impl Default for GuideSettings {
    fn default() -> Self {
        GuideSettings {
            resolution: None,
            solver: GuideSolver::FastMarching2,
            max_cells: 20_000_000,
        }
    }
}

/// The default grid spacing in `dim` dimensions (m).
pub fn default_resolution(dim: usize) -> f64 {
    if dim == 2 {
        0.05
    } else {
        0.1
    }
}

impl GuideSettings {
    /// Checks every field; the error names the field, its value and what was expected.
    pub fn validate(&self) -> Result<(), GuideError> {
        if let Some(r) = self.resolution {
            if !(r.is_finite() && r > 0.0) {
                return Err(GuideError::Settings {
                    field: "resolution",
                    value: r.to_string(),
                    expected: "a positive, finite spacing in metres (or unset)",
                });
            }
        }
        if self.max_cells < 8 {
            return Err(GuideError::Settings {
                field: "max_cells",
                value: self.max_cells.to_string(),
                expected: "at least 8 grid nodes",
            });
        }
        Ok(())
    }

    /// The spacing for `dim` dimensions: the setting or the default.
    pub fn resolution_for(&self, dim: usize) -> f64 {
        self.resolution.unwrap_or_else(|| default_resolution(dim))
    }
}

/// Why a start cannot reach the goal on the grid.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Unreachable {
    /// The start's free region is not connected to the goal's.
    #[error("its free region is enclosed by the inflated obstacles (the goal's region holds {goal_region} of the {free} free grid nodes)")]
    Enclosed { goal_region: usize, free: usize },
    /// Every node of the start's grid cell is blocked.
    #[error("every grid node around it is inside an inflated obstacle: the free space there is narrower than the grid spacing {spacing} m")]
    NarrowerThanGrid { spacing: f64 },
}

/// What is wrong with a cost-to-go request.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum GuideError {
    #[error("guide setting `{field}` = {value}: expected {expected}")]
    Settings {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error("guide input `{field}`: {problem}")]
    Input { field: String, problem: String },
    #[error("the grid would hold {nodes} nodes ({shape}), more than max_cells = {max_cells}: coarsen the resolution or shrink the workspace")]
    GridTooLarge {
        nodes: u128,
        shape: String,
        max_cells: usize,
    },
    #[error("the goal {goal:?} is outside the workspace on axis {axis}: {value} is not in [{lo}, {hi}]")]
    GoalOutsideWorkspace {
        goal: Vec<f64>,
        axis: usize,
        value: f64,
        lo: f64,
        hi: f64,
    },
    #[error("the goal {goal:?} is inside obstacle {index} inflated by {inflation} m (clearance {clearance:.3} m)")]
    GoalInObstacle {
        goal: Vec<f64>,
        index: usize,
        inflation: f64,
        clearance: f64,
    },
    #[error("no free grid node within {radius:.3} m of the goal {goal:?} has a clear line to it: the goal's free space is narrower than the grid spacing")]
    GoalNotResolved { goal: Vec<f64>, radius: f64 },
    #[error("the start {start:?} is outside the workspace on axis {axis}: {value} is not in [{lo}, {hi}]")]
    StartOutsideWorkspace {
        start: Vec<f64>,
        axis: usize,
        value: f64,
        lo: f64,
        hi: f64,
    },
    #[error("the start {start:?} is inside obstacle {index} inflated by {inflation} m (clearance {clearance:.3} m)")]
    StartInObstacle {
        start: Vec<f64>,
        index: usize,
        inflation: f64,
        clearance: f64,
    },
    #[error("the goal {goal:?} cannot be reached from the start {start:?}: {reason}")]
    StartUnreachable {
        start: Vec<f64>,
        goal: Vec<f64>,
        reason: Unreachable,
    },
}

// Node states: not yet reached, in the heap, accepted while marching through
// the free space from the goal, and the two kinds the sweep cannot reach.
const FAR: u8 = 0;
const TRIAL: u8 = 1;
const FREE_KNOWN: u8 = 2;
/// Free but not connected to the goal (after the sweep).
const POCKET: u8 = 3;
/// Inside an inflated obstacle.
const BLOCKED: u8 = 4;

/// Nodes within this many grid spacings of the goal with a clear line to it
/// start with their exact distance (removes the point source's error).
const SEED_RADIUS_CELLS: f64 = 2.5;

/// A heap entry packed in 8 bytes: the value rounded to `f32` (whose bits
/// order like the value for `t >= 0`) above the node index, reversed for
/// std's max-heap. Only the order uses the rounded value; the node keeps its
/// `f64`, and ties within the `f32` rounding (1e-7 relative) pop in either
/// order, which fast marching tolerates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct HeapItem(std::cmp::Reverse<u64>);

impl HeapItem {
    fn new(t: f64, idx: u32) -> Self {
        HeapItem(std::cmp::Reverse(((t as f32).to_bits() as u64) << 32 | idx as u64))
    }
    fn t(&self) -> f32 {
        f32::from_bits((self.0 .0 >> 32) as u32)
    }
    fn idx(&self) -> usize {
        (self.0 .0 & 0xffff_ffff) as usize
    }
}

/// The cost-to-go over the static structure: node values of the geodesic
/// distance to the goal on a regular grid over the workspace box.
///
/// Queries are defined at every point of space and always finite:
/// * in the free space connected to the goal: the interpolated geodesic distance;
/// * inside an inflated obstacle or an enclosed pocket: the value of the
///   nearest node reached from the goal plus the distance to it (a distance
///   transform: it grows by 1 per metre into an obstacle and its descent
///   leads out); not a path length, see [`CostToGo::distance_from`];
/// * outside the box: the value at the nearest point of the box plus the
///   distance to it (continuous, gradient pointing back in).
#[derive(Clone, Debug)]
pub struct CostToGo {
    dim: usize,
    /// Nodes per axis (1 on the third axis in 2D).
    n: [usize; 3],
    stride: [usize; 3],
    /// Spacing per axis (m).
    h: [f64; 3],
    lo: [f64; 3],
    hi: [f64; 3],
    shape: Shape,
    values: Vec<f64>,
    state: Vec<u8>,
    goal: Vec<f64>,
    obstacles: Vec<(Vec<f64>, f64)>,
    inflation: f64,
    solver: GuideSolver,
    free_nodes: usize,
    reached_nodes: usize,
}

impl CostToGo {
    /// Builds the cost-to-go to `goal` in the box `[bounds_min, bounds_max]`
    /// (2 or 3 axes), around the static spheres `(centre, radius)` inflated
    /// by `inflation` (robot radius plus margin). A point exactly on an
    /// inflated boundary is free.
    pub fn build(
        bounds_min: &[f64],
        bounds_max: &[f64],
        obstacles: &[(Vec<f64>, f64)],
        inflation: f64,
        goal: &[f64],
        settings: &GuideSettings,
    ) -> Result<CostToGo, GuideError> {
        settings.validate()?;
        let dim = bounds_min.len();
        let input = |field: &str, problem: String| GuideError::Input {
            field: field.to_string(),
            problem,
        };
        if dim != 2 && dim != 3 {
            return Err(input("bounds_min", format!("has {dim} axes, expected 2 or 3")));
        }
        if bounds_max.len() != dim {
            return Err(input(
                "bounds_max",
                format!("has {} axes but bounds_min has {dim}", bounds_max.len()),
            ));
        }
        for a in 0..dim {
            let (l, u) = (bounds_min[a], bounds_max[a]);
            if !(l.is_finite() && u.is_finite() && l < u) {
                return Err(input(
                    "bounds_max",
                    format!("axis {a}: expected finite bounds with min < max, got [{l}, {u}]"),
                ));
            }
        }
        if !(inflation.is_finite() && inflation >= 0.0) {
            return Err(input(
                "inflation",
                format!("expected a finite value >= 0, got {inflation}"),
            ));
        }
        for (j, (c, r)) in obstacles.iter().enumerate() {
            if c.len() != dim || c.iter().any(|x| !x.is_finite()) {
                return Err(input(
                    &format!("obstacles[{j}].center"),
                    format!("expected {dim} finite numbers, got {c:?}"),
                ));
            }
            if !(r.is_finite() && *r >= 0.0) {
                return Err(input(
                    &format!("obstacles[{j}].radius"),
                    format!("expected a finite value >= 0, got {r}"),
                ));
            }
        }
        if goal.len() != dim || goal.iter().any(|x| !x.is_finite()) {
            return Err(input("goal", format!("expected {dim} finite numbers, got {goal:?}")));
        }
        for a in 0..dim {
            if goal[a] < bounds_min[a] || goal[a] > bounds_max[a] {
                return Err(GuideError::GoalOutsideWorkspace {
                    goal: goal.to_vec(),
                    axis: a,
                    value: goal[a],
                    lo: bounds_min[a],
                    hi: bounds_max[a],
                });
            }
        }
        if let Some((index, clearance)) = deepest_obstacle(obstacles, inflation, goal) {
            return Err(GuideError::GoalInObstacle {
                goal: goal.to_vec(),
                index,
                inflation,
                clearance,
            });
        }

        // The grid: nodes on both bounds of every axis.
        let res = settings.resolution_for(dim);
        let mut n = [1usize; 3];
        let mut counts = [1u128; 3];
        for a in 0..dim {
            let cells = ((bounds_max[a] - bounds_min[a]) / res * (1.0 - 1e-12)).ceil().max(1.0);
            counts[a] = if cells < 1e15 { cells as u128 + 1 } else { u128::MAX / 4 };
        }
        let nodes = counts[0].saturating_mul(counts[1]).saturating_mul(counts[2]);
        if nodes > settings.max_cells as u128 || nodes > u32::MAX as u128 {
            let shape = counts[..dim]
                .iter()
                .map(|c| c.to_string())
                .collect::<Vec<_>>()
                .join(" x ");
            return Err(GuideError::GridTooLarge {
                nodes,
                shape,
                max_cells: settings.max_cells,
            });
        }
        let mut h = [1.0; 3];
        let mut lo = [0.0; 3];
        let mut hi = [0.0; 3];
        for a in 0..dim {
            n[a] = counts[a] as usize;
            lo[a] = bounds_min[a];
            hi[a] = bounds_max[a];
            h[a] = (hi[a] - lo[a]) / (n[a] - 1) as f64;
        }
        let stride = [1, n[0], n[0] * n[1]];
        let total = n[0] * n[1] * n[2];

        let mut grid = CostToGo {
            dim,
            n,
            stride,
            h,
            lo,
            hi,
            shape: CostToGo::shape_info(dim, n, stride, h),
            values: vec![f64::INFINITY; total],
            state: vec![FAR; total],
            goal: goal.to_vec(),
            obstacles: obstacles.to_vec(),
            inflation,
            solver: settings.solver,
            free_nodes: 0,
            reached_nodes: 0,
        };
        grid.mark_blocked();
        grid.free_nodes = grid.state.iter().filter(|&&s| s == FAR).count();
        // The front of a sweep is a surface of the grid; lazy deletion adds
        // a few entries per node on it.
        let mut heap = BinaryHeap::with_capacity(8 * total / n[0].min(n[1]).max(1));
        grid.seed(&mut heap)?;
        grid.march(&mut heap);
        grid.reached_nodes = grid.state.iter().filter(|&&s| s == FREE_KNOWN).count();
        grid.extend(&mut heap);
        Ok(grid)
    }

    /// The cost-to-go to `goal` around a scenario's static obstacles in its
    /// workspace box, inflated by the robot radius plus the safety margin
    /// (orbiting obstacles are left out: they are the local planner's).
    pub fn from_scenario(scenario: &Scenario, goal: &[f64], settings: &GuideSettings) -> Result<CostToGo, GuideError> {
        let obstacles: Vec<(Vec<f64>, f64)> = scenario
            .obstacles
            .iter()
            .filter_map(|o| match &o.kind {
                ObstacleKind::Static { center } => Some((center.clone(), o.radius)),
                ObstacleKind::Orbit(_) => None,
            })
            .collect();
        CostToGo::build(
            &scenario.safety.bounds_min,
            &scenario.safety.bounds_max,
            &obstacles,
            scenario.robot.radius + scenario.safety.margin,
            goal,
            settings,
        )
    }

    /// 2 or 3.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// The goal it was built for.
    pub fn goal(&self) -> &[f64] {
        &self.goal
    }
    /// The static spheres `(centre, radius)` it was built around (not inflated).
    pub fn obstacles(&self) -> &[(Vec<f64>, f64)] {
        &self.obstacles
    }
    /// The inflation of every obstacle (robot radius plus margin).
    pub fn inflation(&self) -> f64 {
        self.inflation
    }
    /// The grid spacing of each axis (m), at most the resolution setting.
    pub fn spacing(&self) -> &[f64] {
        &self.h[..self.dim]
    }
    /// Nodes per axis.
    pub fn shape(&self) -> &[usize] {
        &self.n[..self.dim]
    }
    /// The solver that built it.
    pub fn solver(&self) -> GuideSolver {
        self.solver
    }
    /// Free nodes, and the free nodes connected to the goal.
    pub fn free_nodes(&self) -> (usize, usize) {
        (self.free_nodes, self.reached_nodes)
    }

    /// Whether it was built for these inputs (a planner rebuilds when the
    /// static obstacles change or the goal moves by more than `tolerance`).
    pub fn is_built_for(&self, obstacles: &[(Vec<f64>, f64)], inflation: f64, goal: &[f64], tolerance: f64) -> bool {
        let close = |a: &[f64], b: &[f64]| a.len() == b.len() && crate::geometry::dist(a, b) <= tolerance;
        close(goal, &self.goal)
            && (inflation - self.inflation).abs() <= tolerance
            && obstacles.len() == self.obstacles.len()
            && obstacles
                .iter()
                .zip(&self.obstacles)
                .all(|((c, r), (c0, r0))| close(c, c0) && (r - r0).abs() <= tolerance)
    }

    /// `T(p)`; see the type's documentation for points outside the free
    /// space. Panics if `p.len() != dim`.
    pub fn value(&self, p: &[f64]) -> f64 {
        let mut g = [0.0; 3];
        self.value_and_gradient(p, &mut g[..self.dim])
    }

    /// The analytic gradient of `T` at `p` (of the multilinear interpolant:
    /// continuous inside a cell, one-sided on a cell face, taken from the
    /// cell above).
    pub fn gradient(&self, p: &[f64]) -> Vec<f64> {
        let mut g = vec![0.0; self.dim];
        self.value_and_gradient(p, &mut g);
        g
    }

    /// `T(p)`, writing its gradient into `grad` (`dim` entries), with no
    /// allocation. Panics if `p.len()` or `grad.len()` is not `dim`.
    pub fn value_and_gradient(&self, p: &[f64], grad: &mut [f64]) -> f64 {
        assert_eq!(p.len(), self.dim, "point of the wrong dimension");
        assert_eq!(grad.len(), self.dim, "gradient of the wrong dimension");
        let mut q = [0.0; 3];
        let mut out = [0.0; 3];
        let mut out_sq = 0.0;
        for a in 0..self.dim {
            // NaN stays NaN through clamp: map it to the box's lower bound.
            q[a] = if p[a].is_nan() {
                self.lo[a]
            } else {
                p[a].clamp(self.lo[a], self.hi[a])
            };
            out[a] = p[a] - q[a];
            out_sq += out[a] * out[a];
        }
        let mut g = [0.0; 3];
        let v = self.interpolate(&q, &mut g);
        if out_sq > 0.0 {
            let d = out_sq.sqrt();
            for a in 0..self.dim {
                grad[a] = if out[a] != 0.0 { out[a] / d } else { g[a] };
            }
            v + d
        } else {
            grad.copy_from_slice(&g[..self.dim]);
            v
        }
    }

    /// The geodesic distance from `start` to the goal, or why the goal cannot
    /// be reached from it: outside the box, inside an inflated obstacle, or
    /// in free space that the grid does not connect to the goal.
    pub fn distance_from(&self, start: &[f64]) -> Result<f64, GuideError> {
        if start.len() != self.dim || start.iter().any(|x| !x.is_finite()) {
            return Err(GuideError::Input {
                field: "start".into(),
                problem: format!("expected {} finite numbers, got {start:?}", self.dim),
            });
        }
        for a in 0..self.dim {
            if start[a] < self.lo[a] || start[a] > self.hi[a] {
                return Err(GuideError::StartOutsideWorkspace {
                    start: start.to_vec(),
                    axis: a,
                    value: start[a],
                    lo: self.lo[a],
                    hi: self.hi[a],
                });
            }
        }
        if let Some((index, clearance)) = deepest_obstacle(&self.obstacles, self.inflation, start) {
            return Err(GuideError::StartInObstacle {
                start: start.to_vec(),
                index,
                inflation: self.inflation,
                clearance,
            });
        }
        let (base, _) = self.cell(start);
        let mut any_free = false;
        let mut any_reached = false;
        for corner in 0..(1usize << self.dim) {
            let idx = self.corner_index(base, corner);
            let free = self.state[idx] != BLOCKED;
            any_free |= free;
            any_reached |= free && self.state[idx] == FREE_KNOWN;
        }
        if any_reached {
            return Ok(self.value(start));
        }
        let reason = if any_free {
            Unreachable::Enclosed {
                goal_region: self.reached_nodes,
                free: self.free_nodes,
            }
        } else {
            Unreachable::NarrowerThanGrid {
                spacing: self.h[..self.dim].iter().cloned().fold(0.0, f64::max),
            }
        };
        Err(GuideError::StartUnreachable {
            start: start.to_vec(),
            goal: self.goal.clone(),
            reason,
        })
    }

    /// The geodesic path from `from` toward the goal, at most `max_len` of
    /// arc: points every half grid spacing by descent along `-grad T`
    /// (midpoint rule), each pushed out of any inflated obstacle it entered
    /// and clamped to the box; the first point is `from` clamped to the box,
    /// the last is the goal when it is reached within `max_len`. From a
    /// point that [`CostToGo::distance_from`] refuses, it is the descent of
    /// the extended field, not a path.
    pub fn path(&self, from: &[f64], max_len: f64) -> Vec<Vec<f64>> {
        let mut out = Vec::new();
        self.trace(from, max_len, |p| out.push(p.to_vec()));
        out
    }

    /// The point `arc_length` along the geodesic path from `from` (the goal
    /// if the path is shorter): the subgoal at the horizon's reach.
    pub fn point_along(&self, from: &[f64], arc_length: f64) -> Vec<f64> {
        let mut last = [0.0; 3];
        self.trace(from, arc_length, |p| last[..p.len()].copy_from_slice(p));
        last[..self.dim].to_vec()
    }

    // ---- the sweep ------------------------------------------------------

    fn coords(&self, idx: usize) -> [usize; 3] {
        let i = idx % self.n[0];
        let r = idx / self.n[0];
        [i, r % self.n[1], r / self.n[1]]
    }

    fn node_position(&self, idx: usize) -> [f64; 3] {
        let c = self.coords(idx);
        let mut x = [0.0; 3];
        for a in 0..self.dim {
            x[a] = self.lo[a] + c[a] as f64 * self.h[a];
        }
        x
    }

    /// Marks the nodes strictly inside an inflated obstacle, visiting each
    /// obstacle's bounding box only.
    fn mark_blocked(&mut self) {
        let dim = self.dim;
        for (c, r) in &self.obstacles {
            let big_r = r + self.inflation;
            let mut lo_i = [0usize; 3];
            let mut hi_i = [0usize; 3];
            let mut empty = false;
            for a in 0..dim {
                let l = ((c[a] - big_r - self.lo[a]) / self.h[a]).floor().max(0.0);
                let u = ((c[a] + big_r - self.lo[a]) / self.h[a])
                    .ceil()
                    .min((self.n[a] - 1) as f64);
                if u < l {
                    empty = true;
                }
                lo_i[a] = l as usize;
                hi_i[a] = u as usize;
            }
            if empty {
                continue;
            }
            let r2 = big_r * big_r;
            for k in lo_i[2]..=hi_i[2] {
                let dz = if dim == 3 {
                    self.lo[2] + k as f64 * self.h[2] - c[2]
                } else {
                    0.0
                };
                for j in lo_i[1]..=hi_i[1] {
                    let dy = self.lo[1] + j as f64 * self.h[1] - c[1];
                    let base = j * self.stride[1] + k * self.stride[2];
                    for i in lo_i[0]..=hi_i[0] {
                        let dx = self.lo[0] + i as f64 * self.h[0] - c[0];
                        if dx * dx + dy * dy + dz * dz < r2 {
                            self.state[base + i] = BLOCKED;
                        }
                    }
                }
            }
        }
    }

    /// The free nodes near the goal with a clear line to it start accepted
    /// with their exact distance; their neighbours enter the heap.
    fn seed(&mut self, heap: &mut BinaryHeap<HeapItem>) -> Result<(), GuideError> {
        let dim = self.dim;
        let hmax = self.h[..dim].iter().cloned().fold(0.0, f64::max);
        let radius = SEED_RADIUS_CELLS * hmax;
        let mut lo_i = [0usize; 3];
        let mut hi_i = [0usize; 3];
        for a in 0..dim {
            lo_i[a] = ((self.goal[a] - radius - self.lo[a]) / self.h[a]).floor().max(0.0) as usize;
            hi_i[a] = (((self.goal[a] + radius - self.lo[a]) / self.h[a]).ceil().max(0.0) as usize).min(self.n[a] - 1);
        }
        let mut seeds: Vec<usize> = Vec::new();
        for k in lo_i[2]..=hi_i[2] {
            for j in lo_i[1]..=hi_i[1] {
                for i in lo_i[0]..=hi_i[0] {
                    let idx = i + j * self.stride[1] + k * self.stride[2];
                    if self.state[idx] == BLOCKED {
                        continue;
                    }
                    let x = self.node_position(idx);
                    let d = crate::geometry::dist(&x[..dim], &self.goal);
                    if d <= radius && self.segment_clear(&self.goal, &x[..dim]) {
                        self.values[idx] = d;
                        self.state[idx] = FREE_KNOWN;
                        seeds.push(idx);
                    }
                }
            }
        }
        if seeds.is_empty() {
            return Err(GuideError::GoalNotResolved {
                goal: self.goal.clone(),
                radius,
            });
        }
        for &s in &seeds {
            self.relax_neighbours(s, heap);
        }
        Ok(())
    }

    /// Whether the segment `a`-`b` stays out of every inflated obstacle's interior.
    fn segment_clear(&self, a: &[f64], b: &[f64]) -> bool {
        self.obstacles.iter().all(|(c, r)| {
            let big_r = r + self.inflation;
            let mut ab2 = 0.0;
            let mut t = 0.0;
            for k in 0..self.dim {
                ab2 += (b[k] - a[k]) * (b[k] - a[k]);
                t += (c[k] - a[k]) * (b[k] - a[k]);
            }
            let t = if ab2 > 0.0 { (t / ab2).clamp(0.0, 1.0) } else { 0.0 };
            let d2: f64 = (0..self.dim)
                .map(|k| {
                    let e = a[k] + t * (b[k] - a[k]) - c[k];
                    e * e
                })
                .sum();
            d2 >= big_r * big_r
        })
    }

    fn accepted(&self, idx: usize) -> bool {
        self.state[idx] == FREE_KNOWN
    }

    fn shape_info(dim: usize, n: [usize; 3], stride: [usize; 3], h: [f64; 3]) -> Shape {
        let mut offset_len = [0.0; 27];
        for dk in -1isize..=1 {
            for dj in -1isize..=1 {
                for di in -1isize..=1 {
                    let (a, b, c) = ((di * di) as f64, (dj * dj) as f64, (dk * dk) as f64);
                    offset_len[((di + 1) + 3 * (dj + 1) + 9 * (dk + 1)) as usize] =
                        (a * h[0] * h[0] + b * h[1] * h[1] + c * h[2] * h[2]).sqrt();
                }
            }
        }
        Shape {
            dim,
            n,
            stride,
            h,
            offset_len,
        }
    }

    /// Gives every node not reached from the goal (blocked, or free in an
    /// enclosed pocket) the value of its nearest reached node plus the
    /// distance to it: a distance transform by propagation of the nearest
    /// source (Danielsson-style, over the 8/26 neighbours). Near a free point
    /// the blocked corners thus sit above their free neighbours, so the
    /// descent never leads into an obstacle.
    fn extend(&mut self, heap: &mut BinaryHeap<HeapItem>) {
        const NONE: u32 = u32::MAX;
        let total = self.values.len();
        let mut source = vec![NONE; total];
        let shape = &self.shape;
        heap.clear();
        for idx in 0..total {
            if self.state[idx] == FREE_KNOWN {
                continue;
            }
            if self.state[idx] == FAR {
                self.state[idx] = POCKET;
            }
            let mut best = (f64::INFINITY, NONE);
            shape.for_each_neighbour(idx, shape.coords(idx), |nb, _, len| {
                if self.state[nb] == FREE_KNOWN && len < best.0 {
                    best = (len, nb as u32);
                }
            });
            if best.1 != NONE {
                self.values[idx] = best.0;
                source[idx] = best.1;
                heap.push(HeapItem::new(best.0, idx as u32));
            }
        }
        while let Some(item) = heap.pop() {
            let idx = item.idx();
            if item.t() > self.values[idx] as f32 {
                continue; // stale entry (lazy deletion)
            }
            let src = source[idx];
            let sc = shape.coords(src as usize);
            let (state, values) = (&self.state, &mut self.values);
            shape.for_each_neighbour(idx, shape.coords(idx), |nb, nc, _| {
                if state[nb] == FREE_KNOWN {
                    return;
                }
                let d = shape.node_distance(nc, sc);
                if d < values[nb] {
                    values[nb] = d;
                    source[nb] = src;
                    heap.push(HeapItem::new(d, nb as u32));
                }
            });
        }
        for idx in 0..total {
            let src = source[idx];
            if src != NONE {
                self.values[idx] += self.values[src as usize];
            }
        }
        // With no node reached at all the seed would have failed; every
        // grid is connected, so every node has a source.
        debug_assert!(self.values.iter().all(|v| v.is_finite()));
    }

    /// Pops the heap in order, accepting each node and updating
    /// its neighbours, until it is empty.
    fn march(&mut self, heap: &mut BinaryHeap<HeapItem>) {
        while let Some(item) = heap.pop() {
            let idx = item.idx();
            if self.state[idx] != TRIAL {
                continue; // stale entry (lazy deletion): accepted at its lowest value
            }
            self.state[idx] = FREE_KNOWN;
            self.relax_neighbours(idx, heap);
        }
    }

    /// Recomputes every open neighbour of the just accepted node `idx`.
    fn relax_neighbours(&mut self, idx: usize, heap: &mut BinaryHeap<HeapItem>) {
        let c = self.coords(idx);
        match self.solver {
            GuideSolver::Dijkstra => {
                let t0 = self.values[idx];
                let shape = &self.shape;
                let (state, values) = (&mut self.state, &mut self.values);
                shape.for_each_neighbour(idx, c, |nb, _, len| {
                    let s = state[nb];
                    if s != FAR && s != TRIAL {
                        return;
                    }
                    let t = t0 + len;
                    if t < values[nb] {
                        values[nb] = t;
                        state[nb] = TRIAL;
                        heap.push(HeapItem::new(t, nb as u32));
                    }
                });
            }
            GuideSolver::FastMarching | GuideSolver::FastMarching2 => {
                for a in 0..self.dim {
                    for up in [false, true] {
                        let nb = if up {
                            if c[a] + 1 >= self.n[a] {
                                continue;
                            }
                            idx + self.stride[a]
                        } else {
                            if c[a] == 0 {
                                continue;
                            }
                            idx - self.stride[a]
                        };
                        let s = self.state[nb];
                        // A trial value at or below this node's cannot improve
                        // (the update is above every value it uses).
                        if (s != FAR && s != TRIAL) || self.values[nb] <= self.values[idx] {
                            continue;
                        }
                        let mut nc = c;
                        if up {
                            nc[a] += 1;
                        } else {
                            nc[a] -= 1;
                        }
                        let t = self.update(nb, nc);
                        if t < self.values[nb] {
                            self.values[nb] = t;
                            self.state[nb] = TRIAL;
                            heap.push(HeapItem::new(t, nb as u32));
                        }
                    }
                }
            }
        }
    }

    /// The upwind value of node `idx` from its accepted neighbours.
    fn update(&self, idx: usize, c: [usize; 3]) -> f64 {
        match self.solver {
            GuideSolver::Dijkstra => f64::INFINITY, // relaxed edge by edge instead
            GuideSolver::FastMarching | GuideSolver::FastMarching2 => {
                let second = self.solver == GuideSolver::FastMarching2;
                // Per axis the upwind term alpha (T - beta)^2, first order
                // alpha = 1/h^2, beta = T1; second order alpha = 9/(4h^2),
                // beta = (4 T1 - T2) / 3.
                let mut terms = [(0.0f64, 0.0f64, 0.0f64); 3]; // (T1, alpha, beta)
                let mut m = 0;
                for a in 0..self.dim {
                    let mut best = (f64::INFINITY, 0.0, 0.0);
                    for up in [false, true] {
                        let (ok1, ok2) = if up {
                            (c[a] + 1 < self.n[a], c[a] + 2 < self.n[a])
                        } else {
                            (c[a] >= 1, c[a] >= 2)
                        };
                        if !ok1 {
                            continue;
                        }
                        let nb = if up { idx + self.stride[a] } else { idx - self.stride[a] };
                        if !self.accepted(nb) {
                            continue;
                        }
                        let t1 = self.values[nb];
                        if t1 >= best.0 {
                            continue;
                        }
                        let inv_h2 = 1.0 / (self.h[a] * self.h[a]);
                        best = (t1, inv_h2, t1);
                        if second && ok2 {
                            let nb2 = if up { nb + self.stride[a] } else { nb - self.stride[a] };
                            if self.accepted(nb2) && self.values[nb2] <= t1 {
                                best = (t1, 2.25 * inv_h2, (4.0 * t1 - self.values[nb2]) / 3.0);
                            }
                        }
                    }
                    if best.0.is_finite() {
                        terms[m] = best;
                        m += 1;
                    }
                }
                let terms = &mut terms[..m];
                terms.sort_unstable_by(|x, y| x.0.total_cmp(&y.0));
                solve_upwind(terms)
            }
        }
    }

    // ---- the queries ----------------------------------------------------

    /// The cell holding the point `q` (inside the box): its lowest node and
    /// the fractional position in it per axis.
    fn cell(&self, q: &[f64]) -> (usize, [f64; 3]) {
        let mut base = 0;
        let mut t = [0.0; 3];
        for a in 0..self.dim {
            let s = ((q[a] - self.lo[a]) / self.h[a]).clamp(0.0, (self.n[a] - 1) as f64);
            let i = (s.floor() as usize).min(self.n[a] - 2);
            t[a] = s - i as f64;
            base += i * self.stride[a];
        }
        (base, t)
    }

    fn corner_index(&self, base: usize, corner: usize) -> usize {
        let mut idx = base;
        for a in 0..self.dim {
            if corner >> a & 1 == 1 {
                idx += self.stride[a];
            }
        }
        idx
    }

    /// The multilinear interpolant at `q` (inside the box) and its gradient.
    fn interpolate(&self, q: &[f64; 3], grad: &mut [f64; 3]) -> f64 {
        let (base, t) = self.cell(&q[..self.dim]);
        let mut v = 0.0;
        *grad = [0.0; 3];
        for corner in 0..(1usize << self.dim) {
            let tv = self.values[self.corner_index(base, corner)];
            let mut w = [0.0; 3]; // the corner's weight factor per axis
            let mut dw = [0.0; 3];
            for a in 0..self.dim {
                if corner >> a & 1 == 1 {
                    w[a] = t[a];
                    dw[a] = 1.0;
                } else {
                    w[a] = 1.0 - t[a];
                    dw[a] = -1.0;
                }
            }
            let weight: f64 = w[..self.dim].iter().product();
            v += weight * tv;
            for a in 0..self.dim {
                let others: f64 = (0..self.dim).filter(|&b| b != a).map(|b| w[b]).product();
                grad[a] += tv * dw[a] * others / self.h[a];
            }
        }
        v
    }

    /// Descends `T` from `from` for at most `max_len` of arc, handing every
    /// point to `emit` (the first is `from` clamped to the box).
    fn trace(&self, from: &[f64], max_len: f64, mut emit: impl FnMut(&[f64])) {
        assert_eq!(from.len(), self.dim, "point of the wrong dimension");
        let dim = self.dim;
        let step = 0.5 * self.h[..dim].iter().cloned().fold(f64::INFINITY, f64::min);
        let mut x = [0.0; 3];
        for a in 0..dim {
            x[a] = if from[a].is_nan() {
                self.lo[a]
            } else {
                from[a].clamp(self.lo[a], self.hi[a])
            };
        }
        emit(&x[..dim]);
        let max_len = if max_len.is_finite() { max_len.max(0.0) } else { 0.0 };
        let mut arc = 0.0;
        let mut g = [0.0; 3];
        // Every iteration moves by at most `step`; a stalled descent ends at
        // the iteration cap.
        // (bounded by the grid's size too, for a huge `max_len` from a pocket).
        let cap = ((4.0 * max_len / step).ceil() as usize).min(4 * self.values.len()) + 8;
        for _ in 0..cap {
            let left = max_len - arc;
            if left <= 1e-12 {
                return;
            }
            let to_goal = crate::geometry::dist(&x[..dim], &self.goal);
            if to_goal <= step.min(left) {
                emit(&self.goal);
                return;
            }
            let s = step.min(left);
            // Midpoint rule: the direction at half a step.
            let dir = |p: &[f64; 3], g: &mut [f64; 3]| -> bool {
                self.value_and_gradient(&p[..dim], &mut g[..dim]);
                let n = g[..dim].iter().map(|v| v * v).sum::<f64>().sqrt();
                if n < 1e-12 {
                    return false;
                }
                for v in g[..dim].iter_mut() {
                    *v /= n;
                }
                true
            };
            if !dir(&x, &mut g) {
                return;
            }
            let mut mid = x;
            for a in 0..dim {
                mid[a] -= 0.5 * s * g[a];
            }
            if !dir(&mid, &mut g) {
                return;
            }
            let mut y = x;
            for a in 0..dim {
                y[a] -= s * g[a];
            }
            self.push_out(&mut y);
            let moved = crate::geometry::dist(&y[..dim], &x[..dim]);
            arc += moved;
            x = y;
            emit(&x[..dim]);
        }
    }

    /// Moves `y` radially out of every inflated obstacle it is inside, and
    /// back into the box.
    fn push_out(&self, y: &mut [f64; 3]) {
        let dim = self.dim;
        for (c, r) in &self.obstacles {
            let big_r = r + self.inflation;
            let d = crate::geometry::dist(&y[..dim], c);
            if d < big_r && d > 1e-12 {
                for a in 0..dim {
                    y[a] = c[a] + (y[a] - c[a]) * big_r / d;
                }
            }
        }
        for a in 0..dim {
            y[a] = y[a].clamp(self.lo[a], self.hi[a]);
        }
    }
}

/// The grid's shape, copied out so that a neighbour visitor can borrow the
/// node arrays mutably.
#[derive(Clone, Copy, Debug)]
struct Shape {
    dim: usize,
    n: [usize; 3],
    stride: [usize; 3],
    h: [f64; 3],
    /// Length of each of the 27 offsets, indexed by `(di+1) + 3(dj+1) + 9(dk+1)`.
    offset_len: [f64; 27],
}

impl Shape {
    fn coords(&self, idx: usize) -> [usize; 3] {
        let i = idx % self.n[0];
        let r = idx / self.n[0];
        [i, r % self.n[1], r / self.n[1]]
    }

    /// Calls `f(neighbour, its coordinates, offset length)` for the 8 (2D)
    /// or 26 (3D) neighbours inside the grid of node `idx` at coordinates `c`.
    #[inline]
    fn for_each_neighbour(&self, idx: usize, c: [usize; 3], mut f: impl FnMut(usize, [usize; 3], f64)) {
        let range = |a: usize| -> (isize, isize) {
            if a >= self.dim {
                (0, 0)
            } else {
                (-isize::from(c[a] > 0), isize::from(c[a] + 1 < self.n[a]))
            }
        };
        let (r0, r1, r2) = (range(0), range(1), range(2));
        for dk in r2.0..=r2.1 {
            for dj in r1.0..=r1.1 {
                for di in r0.0..=r0.1 {
                    if di == 0 && dj == 0 && dk == 0 {
                        continue;
                    }
                    let nb = (idx as isize + di + dj * self.stride[1] as isize + dk * self.stride[2] as isize) as usize;
                    let nc = [
                        (c[0] as isize + di) as usize,
                        (c[1] as isize + dj) as usize,
                        (c[2] as isize + dk) as usize,
                    ];
                    f(
                        nb,
                        nc,
                        self.offset_len[((di + 1) + 3 * (dj + 1) + 9 * (dk + 1)) as usize],
                    );
                }
            }
        }
    }

    /// `|x(a) - x(b)|` for nodes at coordinates `a`, `b`.
    #[inline]
    fn node_distance(&self, a: [usize; 3], b: [usize; 3]) -> f64 {
        let mut s = 0.0;
        for k in 0..self.dim {
            let d = (a[k] as f64 - b[k] as f64) * self.h[k];
            s += d * d;
        }
        s.sqrt()
    }
}

/// A point counts as on an inflated boundary (free) down to this clearance
/// (m), so that a point computed to lie on it is not refused for rounding.
pub const BOUNDARY_TOLERANCE: f64 = 1e-9;

/// The obstacle whose inflated sphere holds `p` most deeply, with the
/// clearance `|p - c_j| - (r_j + inflation)` (< 0); `None` when `p` is free
/// (a point on a boundary is free, see [`BOUNDARY_TOLERANCE`]).
fn deepest_obstacle(obstacles: &[(Vec<f64>, f64)], inflation: f64, p: &[f64]) -> Option<(usize, f64)> {
    obstacles
        .iter()
        .enumerate()
        .map(|(j, (c, r))| (j, crate::geometry::dist(p, c) - r - inflation))
        .filter(|(_, d)| *d < -BOUNDARY_TOLERANCE)
        .min_by(|x, y| x.1.total_cmp(&y.1))
}

/// Solves `sum alpha_k (T - beta_k)^2 = 1` over the upwind terms
/// `(T1_k, alpha_k, beta_k)` sorted by `T1`, adding a term only while the
/// solution is above its `T1` (causality).
fn solve_upwind(terms: &[(f64, f64, f64)]) -> f64 {
    if terms.is_empty() {
        return f64::INFINITY;
    }
    // One term: T = beta + 1/sqrt(alpha).
    let mut t = terms[0].2 + 1.0 / terms[0].1.sqrt();
    let (mut a, mut b, mut c) = (0.0, 0.0, -1.0);
    for (k, &(t1, alpha, beta)) in terms.iter().enumerate() {
        if k > 0 && t <= t1 {
            break;
        }
        a += alpha;
        b += -2.0 * alpha * beta;
        c += alpha * beta * beta;
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            break; // keep the solution with fewer terms
        }
        t = (-b + disc.sqrt()) / (2.0 * a);
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn free_2d(settings: &GuideSettings) -> CostToGo {
        CostToGo::build(&[0.0, 0.0], &[4.0, 3.0], &[], 0.0, &[1.0, 1.2], settings).unwrap()
    }

    #[test]
    fn settings_defaults_and_validate() {
        let s = GuideSettings::default();
        assert_eq!(s.resolution_for(2), 0.05);
        assert_eq!(s.resolution_for(3), 0.1);
        assert_eq!(s.solver, GuideSolver::FastMarching2);
        s.validate().unwrap();
        let bad = GuideSettings {
            resolution: Some(-0.1),
            ..GuideSettings::default()
        };
        match bad.validate() {
            Err(GuideError::Settings { field, value, .. }) => {
                assert_eq!((field, value.as_str()), ("resolution", "-0.1"))
            }
            other => panic!("{other:?}"),
        }
        let s: GuideSettings = toml::from_str("resolution = 0.1\nsolver = \"dijkstra\"").unwrap();
        assert_eq!((s.resolution, s.solver), (Some(0.1), GuideSolver::Dijkstra));
        assert!(toml::from_str::<GuideSettings>("resolutoin = 0.1").is_err());
    }

    #[test]
    fn grid_puts_nodes_on_both_bounds() {
        let g = free_2d(&GuideSettings::default());
        assert_eq!(g.shape(), &[81, 61]);
        assert!((g.spacing()[0] - 0.05).abs() < 1e-12 && (g.spacing()[1] - 0.05).abs() < 1e-12);
        let s = GuideSettings {
            resolution: Some(0.07),
            ..GuideSettings::default()
        };
        let g = free_2d(&s);
        // 4 / 0.07 = 57.1 cells -> 58 cells of 0.0690 m.
        assert_eq!(g.shape()[0], 59);
        assert!(g.spacing()[0] <= 0.07 && g.spacing()[0] > 0.068);
    }

    #[test]
    fn upwind_solver_matches_closed_forms() {
        // One term: T = T1 + h.
        assert!((solve_upwind(&[(1.0, 1.0 / 0.01, 1.0)]) - 1.1).abs() < 1e-12);
        // Two equal terms: T = T1 + h / sqrt(2).
        let t = solve_upwind(&[(1.0, 100.0, 1.0), (1.0, 100.0, 1.0)]);
        assert!((t - (1.0 + 0.1 / 2f64.sqrt())).abs() < 1e-12);
        // A far second term is left out (causality).
        assert!((solve_upwind(&[(1.0, 100.0, 1.0), (5.0, 100.0, 5.0)]) - 1.1).abs() < 1e-12);
    }

    #[test]
    fn interpolation_reproduces_node_values_and_is_finite_everywhere() {
        let g = CostToGo::build(
            &[0.0, 0.0],
            &[4.0, 3.0],
            &[(vec![2.5, 1.5], 0.4)],
            0.3,
            &[1.0, 1.2],
            &GuideSettings::default(),
        )
        .unwrap();
        for idx in [0, 17, 1234, g.values.len() - 1] {
            let x = g.node_position(idx);
            assert!((g.value(&x[..2]) - g.values[idx]).abs() < 1e-9);
        }
        for p in [[2.5, 1.5], [2.5, 2.2], [-1.0, 5.0], [4.0, 3.0], [2.5 + 0.7, 1.5]] {
            let v = g.value(&p);
            let gr = g.gradient(&p);
            assert!(v.is_finite() && gr.iter().all(|x| x.is_finite()), "{p:?}: {v} {gr:?}");
        }
        // Inside the obstacle the extension grows by ~1 per metre from the
        // nearest free node: 0.2 m in from the side facing the goal, it is
        // 0.2 m above the boundary (to a grid spacing).
        let (c, goal) = ([2.5, 1.5], [1.0, 1.2]);
        let d = crate::geometry::dist(&c, &goal);
        let at = |depth: f64| {
            [
                c[0] + (0.7 - depth) * (goal[0] - c[0]) / d,
                c[1] + (0.7 - depth) * (goal[1] - c[1]) / d,
            ]
        };
        let rise = g.value(&at(0.2)) - g.value(&at(0.0));
        assert!((rise - 0.2).abs() < 0.05, "{rise}");
    }

    #[test]
    fn outside_the_box_adds_the_distance_to_it() {
        let g = free_2d(&GuideSettings::default());
        let inside = g.value(&[4.0, 2.0]);
        assert!((g.value(&[5.5, 2.0]) - inside - 1.5).abs() < 1e-12);
        let gr = g.gradient(&[5.5, 2.0]);
        assert!((gr[0] - 1.0).abs() < 1e-12);
        assert!((gr[1] - g.gradient(&[4.0, 2.0])[1]).abs() < 1e-12);
    }

    #[test]
    fn seeds_are_exact() {
        let g = free_2d(&GuideSettings::default());
        // Within 2.5 h = 0.125 m of the goal.
        for p in [[1.05, 1.2], [1.0, 1.3], [1.05, 1.15], [0.9, 1.25]] {
            let exact = crate::geometry::dist(&p, &[1.0, 1.2]);
            assert!((g.value(&p) - exact).abs() < 1e-12, "{p:?}");
        }
    }

    #[test]
    fn grid_too_large_names_the_count() {
        let s = GuideSettings {
            resolution: Some(1e-3),
            ..GuideSettings::default()
        };
        let e = CostToGo::build(&[0.0, 0.0], &[10.0, 10.0], &[], 0.0, &[1.0, 1.0], &s).unwrap_err();
        assert!(matches!(e, GuideError::GridTooLarge { nodes: 100_020_001, .. }), "{e}");
        assert!(e.to_string().contains("100020001 nodes (10001 x 10001)"), "{e}");
    }
}
