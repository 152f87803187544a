//! Safety functions of DESIGN §1: the log-sum-exp safety function
//! `h(p, k) = -(1/kappa) ln sum_j exp(-kappa d_j(p, k))`, the discrete-time
//! CBF condition `psi_h(k) = h(p_{k+1}, k+1) - (1 - gamma) h(p_k, k)`, the
//! discrete-time CLF condition `Phi_V(k) = V(p_{k+1}) - (1 - alpha) V(p_k)` with
//! `V(p) = |p - g|^2` (or `T(p)^2`, the geodesic distance, see [`clf_value`]), and their analytic gradients with respect to the controls
//! through the cumulative-sum dynamics `p_k = p_0 + dt sum_{i<k} u_i`.

use crate::geometry::dist;
use crate::problem::{PlanningProblem, BOUND_SLACK};

/// `d(p) = |p - c| - required`.
pub fn clearance(p: &[f64], center: &[f64], required: f64) -> f64 {
    dist(p, center) - required
}

/// Keep-outs whose clearance exceeds the smallest by more than this many
/// `1/kappa` weigh less than `exp(-10) < 4.6e-5` of the nearest one in the
/// log-sum-exp, and are left out of `h` and its gradient. Leaving `n` of
/// them out raises `h` by less than `n 4.6e-5 / kappa` (0.46 mm for 100
/// keep-outs at `kappa = 10`, 28 µm for six) and moves its gradient by less
/// than `n 4.6e-5` of its length; `h` stays a lower bound on the smallest
/// clearance (the nearest keep-out's term is always in the sum). The
/// guidance only steers: the projection and the judge use the true
/// clearances, not `h`. Under a structure this is most of its primitives
/// (measured: `guided_step/cbf_clf_8_candidates_deck100_3d` 346-436 µs at
/// `exp(-40)`, 208-354 at `exp(-20)` on an older machine; 92 -> 60-63 µs
/// from `exp(-20)` to `exp(-10)` on a later one, the six discs 14.9 ->
/// 11.1-11.4 µs), and the 10 x 4 outcomes were no worse at each step
/// (`docs/results/perf-15/negligible/`, `docs/results/perf-15/cut-off-10/`).
const NEGLIGIBLE_EXPONENT: f64 = 10.0;

/// Scratch of the obstacle loops of [`safety_into`], kept across the knots of
/// one trajectory (and, through [`GuidanceScratch`], across trajectories).
#[derive(Default)]
struct Scratch {
    /// Each keep-out's distance from the knot's point where a loop computed
    /// it (NaN where a bound let it skip the distance).
    dist: Vec<f64>,
    /// The keep-out nearest at the last knot.
    nearest: Option<usize>,
    /// The keep-outs the knot's sum may take, in their order.
    near: Vec<usize>,
    /// The sum's terms: their keep-outs, in order, and their exponents,
    /// then their weights.
    terms: Vec<usize>,
    weights: Vec<f64>,
}

impl Scratch {
    fn new(n: usize) -> Self {
        let mut s = Scratch::default();
        s.reset(n);
        s
    }

    /// Ready for a trajectory among `n` keep-outs: no nearest one yet, room
    /// for every keep-out. The entries left from an earlier trajectory are
    /// never read (every distance the sum reads was written, or set NaN, at
    /// its own knot), so reusing the scratch gives the same numbers.
    fn reset(&mut self, n: usize) {
        self.nearest = None;
        self.dist.resize(n, f64::NAN);
        self.near.clear();
        self.near.reserve(n);
        self.terms.resize(n, 0);
        self.weights.resize(n, 0.0);
    }
}

/// `h(p, k)`, its gradient with respect to `p` written into `grad`, without
/// allocating. With no obstacles `h` is `+inf` and the gradient zero.
fn safety_into(
    problem: &PlanningProblem,
    p: &[f64],
    k: usize,
    kappa: f64,
    grad: &mut [f64],
    scratch: &mut Scratch,
) -> f64 {
    // The loops compiled for the point's dimension: the distances and the
    // gradient's terms unrolled, no slice lengths to check.
    match p.len() {
        2 => safety_in::<2>(problem, fixed(p), k, kappa, fixed_mut(grad), scratch),
        3 => safety_in::<3>(problem, fixed(p), k, kappa, fixed_mut(grad), scratch),
        1 => safety_in::<1>(problem, fixed(p), k, kappa, fixed_mut(grad), scratch),
        d => panic!("a point of {d} dimensions: the safety function is defined in 1 to 3"),
    }
}

#[inline(always)]
fn fixed<const D: usize>(v: &[f64]) -> &[f64; D] {
    v.try_into().expect("a point of the problem's dimension")
}

#[inline(always)]
fn fixed_mut<const D: usize>(v: &mut [f64]) -> &mut [f64; D] {
    v.try_into().expect("a gradient of the problem's dimension")
}

/// `|p - c|` in `D` dimensions (the first `D` entries of `c`).
#[inline(always)]
fn dist_to<const D: usize>(p: &[f64; D], c: &[f64]) -> f64 {
    let c: &[f64; D] = fixed(&c[..D]);
    let mut s = 0.0;
    for a in 0..D {
        let x = p[a] - c[a];
        s += x * x;
    }
    s.sqrt()
}

/// [`safety_into`] in `D` dimensions.
#[inline(always)]
fn safety_in<const D: usize>(
    problem: &PlanningProblem,
    p: &[f64; D],
    k: usize,
    kappa: f64,
    grad: &mut [f64; D],
    scratch: &mut Scratch,
) -> f64 {
    *grad = [0.0; D];
    if problem.keepouts.is_empty() {
        return f64::INFINITY;
    }
    // Keep-out `j`'s clearance here is at least its start bound less
    // `|p - p0|` (`problem.rs`): a keep-out whose bound cannot lower the
    // minimum, or whose term the bound already makes negligible, is
    // skipped without its distance; the result is the same. With the
    // bounds, the knot's keep-outs are read from the bounds' contiguous copy
    // of them (the same numbers).
    let from_start = dist_to(p, &problem.p0);
    match problem.start_bounds().filter(|_| from_start.is_finite()) {
        Some(b) => {
            let (bounds, required, centers) = b.knot(k);
            log_sum_exp_into(
                bounds.len(),
                |j| bounds[j] - from_start - BOUND_SLACK,
                |j| (&centers[j * D..(j + 1) * D], required[j]),
                p,
                kappa,
                grad,
                scratch,
            )
        }
        None => log_sum_exp_into(
            problem.keepouts.len(),
            |_| f64::NEG_INFINITY,
            |j| {
                let o = &problem.keepouts[j];
                (o.center(k), o.required[k])
            },
            p,
            kappa,
            grad,
            scratch,
        ),
    }
}

/// The stable log-sum-exp of [`safety_into`] over `n` keep-outs, each
/// given by its lower bound on the clearance at `p` and its centre and
/// required distance, with its gradient added into `grad` (zeroed).
///
/// The smallest clearance `m` is searched for first at `scratch.nearest`,
/// the keep-out nearest at the previous knot, so that the bounds skip more
/// of the others (a minimum is the same in any order); the distances
/// computed are left in `scratch.dist` and reused by the sum, which adds
/// its terms in the keep-outs' order: the same numbers whichever keep-outs
/// the bounds skip. Each term costs one exponential and one division (its
/// weight over its distance); the sum is normalised by one more.
#[inline(always)]
fn log_sum_exp_into<'a, const D: usize>(
    n: usize,
    bound: impl Fn(usize) -> f64,
    keepout: impl Fn(usize) -> (&'a [f64], f64),
    p: &[f64; D],
    kappa: f64,
    grad: &mut [f64; D],
    scratch: &mut Scratch,
) -> f64 {
    let dists = &mut scratch.dist[..n];
    let near = &mut scratch.near;
    near.clear();
    let mut m = f64::INFINITY;
    // Keep-out `j`'s distance, kept, and `m` lowered to its clearance (as
    // `min` does, a NaN clearance leaves `m` as it is).
    let measure = |j: usize, dists: &mut [f64], m: &mut f64, nearest: &mut Option<usize>| {
        let (c, required) = keepout(j);
        dists[j] = dist_to(p, c);
        let d = dists[j] - required;
        if d < *m {
            *m = d;
            *nearest = Some(j);
        }
    };
    // The last knot's nearest first, its clearance the first `m`.
    let first = scratch.nearest.filter(|&j| j < n);
    scratch.nearest = None;
    if let Some(j) = first {
        measure(j, dists, &mut m, &mut scratch.nearest);
    }
    // The others in order: a keep-out whose bound is `m` or more cannot
    // lower it, and one whose bound is past the sum's reach of `m` (a
    // reach that only shrinks as `m` does) adds no term: neither is kept
    // for the sum.
    // (With a margin for rounding: the sum's own test decides.)
    let reach = NEGLIGIBLE_EXPONENT / kappa * (1.0 + 1e-9);
    for j in 0..n {
        if Some(j) == first {
            near.push(j);
            continue;
        }
        let b = bound(j);
        if b >= m {
            // (A NaN keeps it: the sum's test decides.)
            if (b - m).partial_cmp(&reach) != Some(std::cmp::Ordering::Greater) {
                dists[j] = f64::NAN;
                near.push(j);
            }
            continue;
        }
        near.push(j);
        measure(j, dists, &mut m, &mut scratch.nearest);
    }
    // Stable log-sum-exp around the smallest clearance, in three passes
    // over the terms: their exponents, their exponentials (one call after
    // the other, with nothing else held across the calls), then the sums
    // in the keep-outs' order — the numbers of one pass doing all three.
    let (terms, weights) = (&mut scratch.terms[..near.len()], &mut scratch.weights[..near.len()]);
    let mut t = 0;
    for &j in near.iter() {
        if kappa * (bound(j) - m) > NEGLIGIBLE_EXPONENT {
            continue;
        }
        let (c, required) = keepout(j);
        if dists[j].is_nan() {
            dists[j] = dist_to(p, c);
        }
        let x = kappa * (dists[j] - required - m);
        if x > NEGLIGIBLE_EXPONENT {
            continue;
        }
        terms[t] = j;
        weights[t] = -x;
        t += 1;
    }
    let (terms, weights) = (&terms[..t], &mut weights[..t]);
    for w in weights.iter_mut() {
        *w = w.exp();
    }
    let mut total = 0.0;
    let mut g = [0.0; D];
    for (&j, &w) in terms.iter().zip(weights.iter()) {
        let (c, _) = keepout(j);
        total += w;
        let s = w / dists[j].max(1e-12);
        for a in 0..D {
            g[a] += s * (p[a] - c[a]);
        }
    }
    let inv = 1.0 / total;
    for a in 0..D {
        grad[a] = g[a] * inv;
    }
    m - total.ln() / kappa
}

/// `h(p, k)` and its gradient with respect to `p`. With no obstacles `h` is
/// `+inf` and the gradient zero.
pub fn safety_function_with_gradient(problem: &PlanningProblem, p: &[f64], k: usize, kappa: f64) -> (f64, Vec<f64>) {
    let mut grad = vec![0.0; p.len()];
    let mut scratch = Scratch::new(problem.keepouts.len());
    let h = safety_into(problem, p, k, kappa, &mut grad, &mut scratch);
    (h, grad)
}

/// `h(p, k)`.
pub fn safety_function(problem: &PlanningProblem, p: &[f64], k: usize, kappa: f64) -> f64 {
    safety_function_with_gradient(problem, p, k, kappa).0
}

/// The knots of a rolled-out horizon: positions, then one value and one
/// position gradient per knot, in one allocation.
#[derive(Default)]
struct Knots {
    dim: usize,
    horizon: usize,
    buf: Vec<f64>,
}

impl Knots {
    fn rolled_out(problem: &PlanningProblem, controls: &[f64]) -> Self {
        let mut k = Knots::default();
        k.roll_out(problem, controls);
        k
    }

    /// The knots of `controls` rolled out, in this buffer (grown, never
    /// shrunk). Every position is written here, and every value and
    /// gradient by [`Knots::safety`] or [`Knots::clf`] before it is read.
    fn roll_out(&mut self, problem: &PlanningProblem, controls: &[f64]) {
        let (dim, horizon) = (problem.dim, controls.len() / problem.dim);
        let n = (horizon + 1) * dim;
        self.dim = dim;
        self.horizon = horizon;
        self.buf.resize(2 * n + horizon + 1, 0.0);
        // The guidance acts on the controls: the sample's own positions are
        // ignored, the knots rolled out from `p_0`.
        crate::trajectory::rollout_into(&problem.p0, controls, problem.dt, &mut self.buf[..n]);
    }

    /// The positions, and the values and gradients to fill.
    fn parts(&mut self) -> (&[f64], &mut [f64], &mut [f64]) {
        let n = (self.horizon + 1) * self.dim;
        let (pos, rest) = self.buf.split_at_mut(n);
        let (grads, values) = rest.split_at_mut(n);
        (pos, values, grads)
    }

    /// `h` at every knot and its position gradients, in one pass over the
    /// obstacles per knot.
    fn safety(&mut self, problem: &PlanningProblem, kappa: f64, scratch: &mut Scratch) {
        let dim = self.dim;
        scratch.reset(problem.keepouts.len());
        let (pos, h, grads) = self.parts();
        for (k, (hk, g)) in h.iter_mut().zip(grads.chunks_exact_mut(dim)).enumerate() {
            *hk = safety_into(problem, &pos[k * dim..(k + 1) * dim], k, kappa, g, scratch);
        }
    }

    /// `V` at every knot and its position gradients.
    fn clf(&mut self, problem: &PlanningProblem) {
        let dim = self.dim;
        let (pos, v, grads) = self.parts();
        for (k, (vk, g)) in v.iter_mut().zip(grads.chunks_exact_mut(dim)).enumerate() {
            *vk = clf_value_and_gradient(problem, &pos[k * dim..(k + 1) * dim], g);
        }
    }

    fn values(&self) -> &[f64] {
        &self.buf[2 * (self.horizon + 1) * self.dim..]
    }

    /// The condition `c(k) = f(k+1) - (1 - rate) f(k)` of the values `f`
    /// at step `k = 0..H-1`.
    fn condition(&self, rate: f64, k: usize) -> f64 {
        let f = self.values();
        f[k + 1] - (1.0 - rate) * f[k]
    }

    /// `d/du sum_k w(k) c(k)` for the condition of [`Knots::condition`],
    /// by the chain rule through `p_m = p_0 + dt sum_{i<m} u_i`:
    /// `dF/du_i = dt sum_{m>i} dF/dp_m`, with
    /// `dF/dp_m = w(m-1) df_m - w(m) (1 - rate) df_m`. Steps of weight 0
    /// add nothing (not even a NaN of their knots').
    fn condition_gradient(&self, dt: f64, rate: f64, weight: impl Fn(usize) -> f64) -> Vec<f64> {
        let mut out = Vec::new();
        self.condition_gradient_into(dt, rate, weight, &mut out);
        out
    }

    /// [`Knots::condition_gradient`] into `out` (every entry written).
    fn condition_gradient_into(&self, dt: f64, rate: f64, weight: impl Fn(usize) -> f64, out: &mut Vec<f64>) {
        let (dim, horizon) = (self.dim, self.horizon);
        let grads = &self.buf[(horizon + 1) * dim..2 * (horizon + 1) * dim];
        out.resize(horizon * dim, 0.0);
        let mut acc = [0.0; 3];
        for i in (0..horizon).rev() {
            let m = i + 1;
            let (before, at) = (weight(i), if m < horizon { weight(m) } else { 0.0 });
            for a in 0..dim {
                let df = grads[m * dim + a];
                let mut g = 0.0;
                if before != 0.0 {
                    g += before * df;
                }
                if at != 0.0 {
                    g -= at * (1.0 - rate) * df;
                }
                acc[a] += g;
                out[i * dim + a] = dt * acc[a];
            }
        }
    }
}

/// `psi_h(k)` for `k = 0..H-1`; all zero when there is no obstacle.
pub fn cbf_condition(problem: &PlanningProblem, controls: &[f64], gamma: f64, kappa: f64) -> Vec<f64> {
    let mut knots = Knots::rolled_out(problem, controls);
    if problem.keepouts.is_empty() {
        return vec![0.0; knots.horizon];
    }
    knots.safety(problem, kappa, &mut Scratch::default());
    (0..knots.horizon).map(|k| knots.condition(gamma, k)).collect()
}

/// The CLF `V(p)`: `|p - g|^2`, or `T(p)^2` with `T` the geodesic distance
/// of the problem's cost-to-go (`guide = "geodesic"`). The square keeps the
/// Euclidean CLF's scale where the straight line is free (`T = |p - g|`
/// there), so `alpha` and `lambda_l` mean the same under both guides.
pub fn clf_value(problem: &PlanningProblem, p: &[f64]) -> f64 {
    problem.goal_distance(p).powi(2)
}

/// `V(p)`, writing `dV/dp` into `grad` (`2 (p - g)`, or `2 T grad T`): the
/// value is [`clf_value`]'s.
pub fn clf_value_and_gradient(problem: &PlanningProblem, p: &[f64], grad: &mut [f64]) -> f64 {
    match &problem.cost_to_go {
        Some(c) => {
            let t = c.0.value_and_gradient(p, grad);
            for g in grad.iter_mut() {
                *g *= 2.0 * t;
            }
            t * t
        }
        None => {
            for a in 0..p.len() {
                grad[a] = 2.0 * (p[a] - problem.goal[a]);
            }
            dist(p, &problem.goal).powi(2)
        }
    }
}

/// `Phi_V(k)` for `k = 0..H-1`.
pub fn clf_condition(problem: &PlanningProblem, controls: &[f64], alpha: f64) -> Vec<f64> {
    let mut knots = Knots::rolled_out(problem, controls);
    knots.clf(problem);
    (0..knots.horizon).map(|k| knots.condition(alpha, k)).collect()
}

/// `d/du sum_k w_k psi_h(k)`.
pub fn cbf_gradient(problem: &PlanningProblem, controls: &[f64], gamma: f64, kappa: f64, weights: &[f64]) -> Vec<f64> {
    let mut knots = Knots::rolled_out(problem, controls);
    assert_eq!(weights.len(), knots.horizon, "one weight per step of the horizon");
    if problem.keepouts.is_empty() {
        return vec![0.0; knots.horizon * problem.dim];
    }
    knots.safety(problem, kappa, &mut Scratch::default());
    knots.condition_gradient(problem.dt, gamma, |k| weights[k])
}

/// `d/du sum_k w_k Phi_V(k)`.
pub fn clf_gradient(problem: &PlanningProblem, controls: &[f64], alpha: f64, weights: &[f64]) -> Vec<f64> {
    let mut knots = Knots::rolled_out(problem, controls);
    assert_eq!(weights.len(), knots.horizon, "one weight per step of the horizon");
    knots.clf(problem);
    knots.condition_gradient(problem.dt, alpha, |k| weights[k])
}

/// The guidance terms of paper eq. (1): the summed violations
/// `sum_k min(0, psi_h(k))` and `sum_k max(0, Phi_V(k))` and their control gradients.
#[derive(Clone, Debug)]
pub struct GuidanceTerms {
    pub cbf_violation: f64,
    pub clf_violation: f64,
    pub cbf_grad: Vec<f64>,
    pub clf_grad: Vec<f64>,
}

/// Paper eq. (1)'s terms, the violated steps weighted 1: one rollout, `h`
/// and `V` once per knot (each condition and its gradient from the same
/// values), the gradients accumulated from the horizon's end.
pub fn guidance_terms(
    problem: &PlanningProblem,
    controls: &[f64],
    gamma: f64,
    alpha: f64,
    kappa: f64,
) -> GuidanceTerms {
    let mut scratch = GuidanceScratch::default();
    let (cbf_violation, clf_violation) = guidance_terms_into(problem, controls, gamma, alpha, kappa, &mut scratch);
    GuidanceTerms {
        cbf_violation,
        clf_violation,
        cbf_grad: scratch.cbf_grad,
        clf_grad: scratch.clf_grad,
    }
}

/// What [`guidance_terms_into`] keeps from one call to the next: the
/// knots, the obstacle loops' scratch and the two gradients. Reused, a call
/// allocates nothing once the buffers have grown to the problem's size.
#[derive(Default)]
pub struct GuidanceScratch {
    knots: Knots,
    scratch: Scratch,
    /// `d/du sum_k min(0, psi_h(k))`'s violated steps, as [`GuidanceTerms::cbf_grad`].
    pub cbf_grad: Vec<f64>,
    /// As [`GuidanceTerms::clf_grad`].
    pub clf_grad: Vec<f64>,
}

/// [`guidance_terms`] in `scratch`: returns the CBF and CLF violations and
/// leaves the gradients in `scratch.cbf_grad` and `scratch.clf_grad` (the
/// same numbers as [`guidance_terms`]'s, whatever the scratch held before).
pub fn guidance_terms_into(
    problem: &PlanningProblem,
    controls: &[f64],
    gamma: f64,
    alpha: f64,
    kappa: f64,
    scratch: &mut GuidanceScratch,
) -> (f64, f64) {
    let GuidanceScratch {
        knots,
        scratch,
        cbf_grad,
        clf_grad,
    } = scratch;
    knots.roll_out(problem, controls);
    let (horizon, dt) = (knots.horizon, problem.dt);
    let cbf_violation = if problem.keepouts.is_empty() {
        cbf_grad.clear();
        cbf_grad.resize(horizon * problem.dim, 0.0);
        0.0
    } else {
        knots.safety(problem, kappa, scratch);
        let violation = (0..horizon).map(|k| knots.condition(gamma, k).min(0.0)).sum();
        knots.condition_gradient_into(
            dt,
            gamma,
            |k| if knots.condition(gamma, k) < 0.0 { 1.0 } else { 0.0 },
            cbf_grad,
        );
        violation
    };
    knots.clf(problem);
    let clf_violation = (0..horizon).map(|k| knots.condition(alpha, k).max(0.0)).sum();
    knots.condition_gradient_into(
        dt,
        alpha,
        |k| if knots.condition(alpha, k) > 0.0 { 1.0 } else { 0.0 },
        clf_grad,
    );
    (cbf_violation, clf_violation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::Keepout;
    use rand::{Rng, SeedableRng};

    /// A problem with several obstacles, some moving, in `dim` dimensions.
    fn fixture(dim: usize, seed: u64) -> (PlanningProblem, Vec<f64>, Vec<f64>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let horizon = 12;
        let mut keepouts = Vec::new();
        for _ in 0..4 {
            let c0: Vec<f64> = (0..dim).map(|_| rng.random_range(0.5..2.5)).collect();
            let v: Vec<f64> = (0..dim).map(|_| rng.random_range(-0.5..0.5)).collect();
            let mut centers = Vec::new();
            for k in 0..=horizon {
                for a in 0..dim {
                    centers.push(c0[a] + v[a] * 0.1 * k as f64);
                }
            }
            keepouts.push(Keepout {
                centers,
                required: (0..=horizon).map(|k| 0.5 + 0.01 * k as f64).collect(),
            });
        }
        let problem = PlanningProblem {
            dim,
            horizon,
            dt: 0.1,
            u_max: 1.0,
            p0: vec![0.0; dim],
            goal: vec![3.0; dim],
            bounds_min: vec![-10.0; dim],
            bounds_max: vec![10.0; dim],
            keepouts,
            cost_to_go: None,
            start: Default::default(),
        };
        let controls: Vec<f64> = (0..horizon * dim).map(|_| rng.random_range(-1.0..1.5)).collect();
        let weights: Vec<f64> = (0..horizon).map(|_| rng.random_range(-1.0..1.0)).collect();
        (problem, controls, weights)
    }

    fn check_gradient(f: impl Fn(&[f64]) -> f64, grad: &[f64], x: &[f64]) {
        let eps = 1e-6;
        for i in 0..x.len() {
            let mut xp = x.to_vec();
            let mut xm = x.to_vec();
            xp[i] += eps;
            xm[i] -= eps;
            let fd = (f(&xp) - f(&xm)) / (2.0 * eps);
            assert!(
                (fd - grad[i]).abs() <= 1e-5 * (1.0 + fd.abs()),
                "component {i}: analytic {} vs finite difference {fd}",
                grad[i]
            );
        }
    }

    #[test]
    fn cbf_gradient_matches_finite_differences_2d_and_3d() {
        for dim in [2, 3] {
            for seed in 0..5 {
                let (p, u, w) = fixture(dim, seed);
                for kappa in [2.0, 10.0] {
                    let g = cbf_gradient(&p, &u, 0.3, kappa, &w);
                    let f = |u: &[f64]| -> f64 {
                        cbf_condition(&p, u, 0.3, kappa)
                            .iter()
                            .zip(&w)
                            .map(|(a, b)| a * b)
                            .sum()
                    };
                    check_gradient(f, &g, &u);
                }
            }
        }
    }

    #[test]
    fn clf_gradient_matches_finite_differences_2d_and_3d() {
        for dim in [2, 3] {
            for seed in 0..5 {
                let (p, u, w) = fixture(dim, seed);
                let g = clf_gradient(&p, &u, 0.1, &w);
                let f = |u: &[f64]| -> f64 { clf_condition(&p, u, 0.1).iter().zip(&w).map(|(a, b)| a * b).sum() };
                check_gradient(f, &g, &u);
            }
        }
    }

    #[test]
    fn geodesic_clf_gradient_matches_finite_differences_2d_and_3d() {
        for dim in [2, 3] {
            for seed in 0..3 {
                let (mut p, u, w) = fixture(dim, seed);
                // A wall of static spheres between start and goal: the geodesic
                // distance bends around it.
                let obstacles: Vec<(Vec<f64>, f64)> = (0..5)
                    .map(|j| {
                        let mut c = vec![1.6; dim];
                        c[1] = 0.6 + 0.35 * j as f64;
                        (c, 0.3)
                    })
                    .collect();
                let settings = crate::guide::GuideSettings {
                    resolution: Some(if dim == 2 { 0.05 } else { 0.1 }),
                    ..Default::default()
                };
                let lo = vec![-1.0; dim];
                let hi = vec![4.0; dim];
                let c = crate::guide::CostToGo::build(&lo, &hi, &obstacles, 0.2, &p.goal, &settings).expect("a guide");
                p.cost_to_go = Some(crate::problem::SharedCostToGo(std::sync::Arc::new(c)));
                // Keep the rollout inside the grid, in smaller steps.
                let u: Vec<f64> = u.iter().map(|x| 0.5 * x).collect();
                let g = clf_gradient(&p, &u, 0.1, &w);
                let f = |u: &[f64]| -> f64 { clf_condition(&p, u, 0.1).iter().zip(&w).map(|(a, b)| a * b).sum() };
                // The interpolant is multilinear per cell: with eps = 1e-6 no
                // knot crosses a cell face for these draws.
                check_gradient(f, &g, &u);
                // And it differs from the Euclidean CLF (the wall is in the way).
                let mut e = p.clone();
                e.cost_to_go = None;
                let ge = clf_gradient(&e, &u, 0.1, &w);
                assert!(g.iter().zip(&ge).any(|(a, b)| (a - b).abs() > 1e-3));
            }
        }
    }

    #[test]
    fn safety_gradient_matches_finite_differences() {
        for dim in [2, 3] {
            let (p, _, _) = fixture(dim, 11);
            let x: Vec<f64> = (0..dim).map(|a| 1.0 + 0.3 * a as f64).collect();
            let (_, g) = safety_function_with_gradient(&p, &x, 4, 5.0);
            check_gradient(|y| safety_function(&p, y, 4, 5.0), &g, &x);
        }
    }

    #[test]
    fn safety_function_under_approximates_min_clearance() {
        let (p, _, _) = fixture(2, 3);
        let x = [1.2, 0.7];
        let min = p.clearances(&x, 2).fold(f64::INFINITY, f64::min);
        for kappa in [1.0, 5.0, 50.0] {
            let h = safety_function(&p, &x, 2, kappa);
            assert!(h <= min + 1e-12);
            // ln(n)/kappa is the largest gap.
            assert!(min - h <= (4.0f64).ln() / kappa + 1e-12);
        }
    }

    #[test]
    fn the_guidance_terms_are_the_gradients_of_the_violated_steps() {
        let mut mixed = 0;
        for dim in [2, 3] {
            for seed in 0..40 {
                let (p, u, _) = fixture(dim, seed);
                let g = guidance_terms(&p, &u, 0.3, 0.1, 5.0);
                let psi = cbf_condition(&p, &u, 0.3, 5.0);
                let phi = clf_condition(&p, &u, 0.1);
                let wc: Vec<f64> = psi.iter().map(|x| if *x < 0.0 { 1.0 } else { 0.0 }).collect();
                let wl: Vec<f64> = phi.iter().map(|x| if *x > 0.0 { 1.0 } else { 0.0 }).collect();
                mixed += usize::from(wc.contains(&1.0) && wc.contains(&0.0) && wl.contains(&1.0));
                assert_eq!(g.cbf_grad, cbf_gradient(&p, &u, 0.3, 5.0, &wc));
                assert_eq!(g.clf_grad, clf_gradient(&p, &u, 0.1, &wl));
                assert_eq!(g.cbf_violation, psi.iter().map(|x| x.min(0.0)).sum::<f64>());
                assert_eq!(g.clf_violation, phi.iter().map(|x| x.max(0.0)).sum::<f64>());
            }
        }
        assert!(mixed >= 3, "too few draws violate some steps and not others: {mixed}");
    }

    #[test]
    fn a_reused_guidance_scratch_gives_the_numbers_of_a_fresh_one() {
        // One scratch across problems of both dimensions, with and without
        // obstacles, larger and smaller than the last: every call's terms
        // are those of a call on its own.
        let mut scratch = GuidanceScratch::default();
        let mut calls = 0;
        for seed in 0..60 {
            for dim in [3, 2] {
                let (mut p, u, _) = fixture(dim, seed);
                p.keepouts.truncate(seed as usize % 5);
                if seed % 3 == 1 {
                    p = p.with_start_bounds();
                }
                let fresh = guidance_terms(&p, &u, 0.3, 0.1, 5.0);
                let (cbf, clf) = guidance_terms_into(&p, &u, 0.3, 0.1, 5.0, &mut scratch);
                assert_eq!((cbf, clf), (fresh.cbf_violation, fresh.clf_violation));
                assert_eq!(scratch.cbf_grad, fresh.cbf_grad);
                assert_eq!(scratch.clf_grad, fresh.clf_grad);
                calls += usize::from(fresh.cbf_grad.iter().any(|g| *g != 0.0));
            }
        }
        assert!(calls >= 6, "too few calls with a CBF gradient to compare: {calls}");
    }

    #[test]
    fn guidance_violations_have_the_right_sign() {
        let (p, u, _) = fixture(2, 2);
        let g = guidance_terms(&p, &u, 0.3, 0.1, 5.0);
        assert!(g.cbf_violation <= 0.0 && g.clf_violation >= 0.0);
        // A step along +grad psi (CBF) reduces the violation to first order.
        let step: Vec<f64> = u.iter().zip(&g.cbf_grad).map(|(a, b)| a + 1e-4 * b).collect();
        let after = guidance_terms(&p, &step, 0.3, 0.1, 5.0);
        assert!(after.cbf_violation >= g.cbf_violation - 1e-12);
    }
}
