//! One planning problem: the drone, its goal, the workspace box and, for every
//! predicted obstacle, a keep-out over the horizon (DESIGN §1: the clearance
//! `d_j(p, k) = |p - c_j(k)| - (r_robot + r_j + m)`).

use crate::prediction::ObstacleForecast;
use crate::scenario::Scenario;
use crate::settings::{non_negative, SettingsError};
use serde::{Deserialize, Serialize};

/// What a planner knows of the mission besides the obstacles: the vehicle,
/// the required margin and the workspace.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MissionSpec {
    pub dim: usize,
    pub dt: f64,
    pub u_max: f64,
    pub robot_radius: f64,
    pub safety_margin: f64,
    pub bounds_min: Vec<f64>,
    pub bounds_max: Vec<f64>,
    pub goal_tolerance: f64,
    /// What the planner is told of the flight it cannot plan (0 each: the
    /// single integrator, flown exactly): the mean wind's speed (m/s), the
    /// gust's standard deviation per axis (m/s) and the vehicle's velocity
    /// time constant (s). The margins take them ([`MarginSettings::drift`]).
    #[serde(default)]
    pub wind: f64,
    #[serde(default)]
    pub gust: f64,
    #[serde(default)]
    pub tau: f64,
}

impl From<&Scenario> for MissionSpec {
    fn from(s: &Scenario) -> Self {
        MissionSpec {
            dim: s.dim,
            dt: s.dt,
            u_max: s.robot.u_max,
            robot_radius: s.robot.radius,
            safety_margin: s.safety.margin,
            bounds_min: s.safety.bounds_min.clone(),
            bounds_max: s.safety.bounds_max.clone(),
            goal_tolerance: s.task.goal_tolerance,
            wind: crate::geometry::norm(&s.disturbance.wind_mean),
            gust: s.disturbance.gust,
            tau: s.robot.tau,
        }
    }
}

/// How the planning margin is built from the scenario's margin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MarginSettings {
    /// Added to the scenario margin for moving obstacles (predicted faster
    /// than 0.05 m/s): the plan holds at the knot points, and they move
    /// within a control period.
    pub extra: f64,
    /// The tightening `delta` of the `*-tight` variants (success is still
    /// judged on the nominal radii).
    pub tightening: f64,
    /// The prediction's position uncertainty enters the margin as
    /// `min(cap, sigmas * sigma_j(k))`.
    pub uncertainty_sigmas: f64,
    pub uncertainty_cap: f64,
    /// The workspace box is shrunk by this much while planning.
    pub bounds_inset: f64,
    /// The gust the margins allow for, in standard deviations of the gust
    /// the mission declares ([`MarginSettings::drift`]).
    pub gust_sigmas: f64,
    /// The share of a period's declared wind, `dt (wind + gust_sigmas
    /// gust)`, the margins keep: the edge's wind observer takes the rest
    /// off (the per-period deviation left in realistic wind was at most
    /// half of it, `edge.rs`
    /// `with_the_observer_a_period_of_realistic_wind_stays_within_the_planners_allowance`).
    /// 1 for a vehicle flown without the observer.
    pub wind_share: f64,
    /// The velocity error (m/s) the margins allow the vehicle's lag: a drone
    /// of time constant `tau` flying `u` from velocity `v` ends the period
    /// `tau (1 - e^(-dt/tau)) |v - u|` short of where the single integrator
    /// puts it.
    pub lag_speed_error: f64,
}

impl Default for MarginSettings {
    fn default() -> Self {
        MarginSettings {
            extra: 0.03,
            tightening: 0.0,
            uncertainty_sigmas: 2.0,
            uncertainty_cap: 0.25,
            bounds_inset: 0.02,
            gust_sigmas: 2.0,
            wind_share: 0.6,
            lag_speed_error: 0.5,
        }
    }
}

impl MarginSettings {
    /// Every margin is a finite length `>= 0`.
    pub fn validate(&self) -> Result<(), SettingsError> {
        non_negative("extra", self.extra)?;
        non_negative("tightening", self.tightening)?;
        non_negative("uncertainty_sigmas", self.uncertainty_sigmas)?;
        non_negative("uncertainty_cap", self.uncertainty_cap)?;
        non_negative("bounds_inset", self.bounds_inset)?;
        non_negative("gust_sigmas", self.gust_sigmas)?;
        non_negative("wind_share", self.wind_share)?;
        non_negative("lag_speed_error", self.lag_speed_error)
    }

    /// How far (m) the drone may end a control period from where the
    /// single integrator puts it, by what the mission declares: the share
    /// of the wind over the period the edge's observer leaves,
    /// `wind_share dt (wind + gust_sigmas gust)`, and the lag's
    /// `tau (1 - e^(-dt/tau)) lag_speed_error`. 0 for a calm mission flown
    /// exactly. Added to every keep-out and to the box's inset: the plan
    /// then keeps the scenario's margin after a period of what it cannot
    /// plan.
    pub fn drift(&self, mission: &MissionSpec) -> f64 {
        let wind = self.wind_share * mission.dt * (mission.wind + self.gust_sigmas * mission.gust);
        let lag = if mission.tau > 0.0 {
            -mission.tau * (-mission.dt / mission.tau).exp_m1() * self.lag_speed_error
        } else {
            0.0
        };
        wind + lag
    }
}

/// One obstacle's keep-out: its predicted centre at every horizon step and the
/// smallest allowed distance from it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Keepout {
    /// `(H+1) x dim`, step 0 is now.
    pub centers: Vec<f64>,
    /// `H+1` required distances `r_robot + r_j + m(k)`.
    pub required: Vec<f64>,
}

impl Keepout {
    pub fn center(&self, k: usize) -> &[f64] {
        let dim = self.centers.len() / self.required.len();
        &self.centers[k * dim..(k + 1) * dim]
    }
}

/// Everything the projection and the guidance need for one planning call.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanningProblem {
    pub dim: usize,
    pub horizon: usize,
    pub dt: f64,
    pub u_max: f64,
    pub p0: Vec<f64>,
    pub goal: Vec<f64>,
    pub bounds_min: Vec<f64>,
    pub bounds_max: Vec<f64>,
    pub keepouts: Vec<Keepout>,
    /// The global guide's cost-to-go to `goal` (`guide = "geodesic"`): the
    /// CLF and the selection cost then use the geodesic distance instead of
    /// `|p - goal|`. Local to the planner: not sent to remote projectors
    /// (the projection does not use the goal).
    #[serde(skip)]
    pub cost_to_go: Option<SharedCostToGo>,
    /// Lower bounds on the keep-outs' clearances from `p0` (see
    /// [`StartBounds`]); derived data, not sent: `new` and the message
    /// decoder compute it, a problem built field by field leaves it empty.
    #[serde(skip)]
    pub start: StartBounds,
}

/// Slack (m) on the triangle-inequality bounds of [`StartBounds`], far above
/// the rounding of a distance between points metres apart, so that a keep-out
/// skipped by a bound is one the exact test would also have passed over.
pub const BOUND_SLACK: f64 = 1e-9;

/// Every keep-out's clearance from the start, `|p_0 - c_j(k)| - required_j(k)`
/// at each knot, and its smallest over the knots `1..=H`. By the triangle
/// inequality a point `p` at knot `k` has clearance at least
/// `at(j, k) - |p - p_0|`, so the obstacle loops (the projection's
/// linearisation and judge, the CBF guidance) skip the keep-outs that a
/// bound already puts out of reach, without computing their distances: most
/// of a large structure's primitives at any time. The skips are exact: the
/// loops return what they return without them (tests/start_bounds.rs).
#[derive(Clone, Debug, Default)]
pub struct StartBounds {
    p0: Vec<f64>,
    knots: usize,
    /// Keep-outs.
    n: usize,
    /// The bounds knot by knot: `per_knot[k * n + j]`.
    per_knot: Vec<f64>,
    min: Vec<f64>,
    /// The keep-outs' centres and required distances knot by knot, copied
    /// from the keep-outs (`centers[(k * n + j) * dim ..]`,
    /// `required[k * n + j]`): the CBF guidance reads one knot's keep-outs
    /// from one contiguous run instead of one allocation per keep-out.
    centers: Vec<f64>,
    required: Vec<f64>,
    /// Each keep-out's centres over the knots `1..=H`, boxed
    /// (`lo[j * dim + a]`, `hi[..]`), and its largest required distance
    /// there: a trajectory whose knots' box is farther from the centres' box
    /// than that is outside the keep-out at every knot.
    lo: Vec<f64>,
    hi: Vec<f64>,
    max_required: Vec<f64>,
}

impl StartBounds {
    /// The bounds of `problem`'s keep-outs from its `p0`.
    pub fn of(problem: &PlanningProblem) -> Self {
        let knots = problem.horizon + 1;
        let n = problem.keepouts.len();
        let mut per_knot = vec![0.0; n * knots];
        let mut required = vec![0.0; n * knots];
        let mut centers = Vec::with_capacity(n * knots * problem.p0.len());
        let mut min = Vec::with_capacity(n);
        let dim = problem.p0.len();
        let (mut lo, mut hi) = (vec![f64::INFINITY; n * dim], vec![f64::NEG_INFINITY; n * dim]);
        let mut max_required = vec![f64::NEG_INFINITY; n];
        for (j, o) in problem.keepouts.iter().enumerate() {
            let mut m = f64::INFINITY;
            for k in 0..knots {
                let c = crate::geometry::dist(&problem.p0, o.center(k)) - o.required[k];
                per_knot[k * n + j] = c;
                required[k * n + j] = o.required[k];
                if k > 0 {
                    m = m.min(c);
                    max_required[j] = max_required[j].max(o.required[k]);
                    for (a, x) in o.center(k).iter().enumerate() {
                        lo[j * dim + a] = lo[j * dim + a].min(*x);
                        hi[j * dim + a] = hi[j * dim + a].max(*x);
                    }
                }
            }
            min.push(m);
        }
        for k in 0..knots {
            for o in &problem.keepouts {
                centers.extend_from_slice(o.center(k));
            }
        }
        StartBounds {
            p0: problem.p0.clone(),
            knots,
            n,
            per_knot,
            min,
            centers,
            required,
            lo,
            hi,
            max_required,
        }
    }

    /// Whether every knot of a trajectory whose knots `1..=H` lie in the box
    /// `lo..hi` is farther than keep-out `j`'s required distance plus
    /// `beyond` from its centre at that knot: the distance between the two
    /// boxes exceeds it (with [`BOUND_SLACK`]). A non-finite box never is.
    #[inline]
    pub fn boxed_out(&self, j: usize, lo: &[f64], hi: &[f64], beyond: f64) -> bool {
        let dim = self.p0.len();
        let (clo, chi) = (&self.lo[j * dim..(j + 1) * dim], &self.hi[j * dim..(j + 1) * dim]);
        let mut gap2 = 0.0;
        for a in 0..dim {
            let gap = (clo[a] - hi[a]).max(lo[a] - chi[a]).max(0.0);
            gap2 += gap * gap;
        }
        let reach = self.max_required[j] + beyond + BOUND_SLACK;
        reach >= 0.0 && gap2 > reach * reach
    }
    #[inline]
    pub fn min(&self, j: usize) -> f64 {
        self.min[j]
    }

    /// Knot `k`'s bounds, required distances and centres (`dim` each), in
    /// the keep-outs' order.
    #[inline]
    pub fn knot(&self, k: usize) -> (&[f64], &[f64], &[f64]) {
        let (n, dim) = (self.n, self.p0.len());
        (
            &self.per_knot[k * n..(k + 1) * n],
            &self.required[k * n..(k + 1) * n],
            &self.centers[k * n * dim..(k + 1) * n * dim],
        )
    }
}

/// Derived from the rest of the problem: two problems with the same fields
/// are equal whether or not one has its bounds computed.
impl PartialEq for StartBounds {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// Where a trajectory's knots `1..=H` lie ([`PlanningProblem::reach_of`]).
#[derive(Clone, Copy, Debug)]
pub struct Reach<'a> {
    pub bounds: &'a StartBounds,
    /// The knots' largest distance from `p0`.
    pub r: f64,
    /// The knots' box (the first `dim` axes).
    pub lo: [f64; 3],
    pub hi: [f64; 3],
    pub dim: usize,
}

impl Reach<'_> {
    /// Whether every knot is farther than keep-out `j`'s required distance
    /// plus `beyond` from its centre: by the start bound (the knots' reach
    /// from `p0`), or by the boxes of the knots and of the centres.
    #[inline]
    pub fn clear_of(&self, j: usize, beyond: f64) -> bool {
        self.bounds.min(j) > self.r + beyond + BOUND_SLACK
            || self
                .bounds
                .boxed_out(j, &self.lo[..self.dim], &self.hi[..self.dim], beyond)
    }
}

/// A shared cost-to-go in a problem; equal when it is the same build.
#[derive(Clone, Debug)]
pub struct SharedCostToGo(pub std::sync::Arc<crate::guide::CostToGo>);

impl PartialEq for SharedCostToGo {
    fn eq(&self, other: &Self) -> bool {
        std::sync::Arc::ptr_eq(&self.0, &other.0)
    }
}

impl PlanningProblem {
    /// The distance to the goal the CLF and the selection use: the
    /// geodesic one when the problem has a cost-to-go, else `|p - goal|`.
    pub fn goal_distance(&self, p: &[f64]) -> f64 {
        match &self.cost_to_go {
            Some(c) => c.0.value(p),
            None => crate::geometry::dist(p, &self.goal),
        }
    }

    /// The problem with its [`StartBounds`] computed (after building it
    /// field by field, or after changing its keep-outs or `p0`).
    pub fn with_start_bounds(mut self) -> Self {
        self.start = StartBounds::of(&self);
        self
    }

    /// The start bounds, when they were computed for this problem's `p0`,
    /// horizon and keep-outs (else none, and the loops test every keep-out).
    pub fn start_bounds(&self) -> Option<&StartBounds> {
        let b = &self.start;
        (b.knots == self.horizon + 1
            && b.n == self.keepouts.len()
            && b.min.len() == b.n
            && b.per_knot.len() == b.knots * b.n
            && b.centers.len() == b.per_knot.len() * self.p0.len()
            && b.lo.len() == b.n * self.p0.len()
            && b.hi.len() == b.lo.len()
            && b.max_required.len() == b.n
            && b.p0 == self.p0)
            .then_some(b)
    }

    /// Where `t`'s knots `1..=H` lie: their largest distance from `p0` and
    /// their box, paired with the start bounds when both are known (none
    /// for a non-finite knot).
    pub fn reach_of(&self, t: &crate::trajectory::Trajectory) -> Option<Reach<'_>> {
        let bounds = self.start_bounds()?;
        let dim = self.dim.min(3);
        let mut reach = Reach {
            bounds,
            r: 0.0,
            lo: [f64::INFINITY; 3],
            hi: [f64::NEG_INFINITY; 3],
            dim,
        };
        for k in 1..=self.horizon.min(t.horizon) {
            let p = t.position(k);
            let d = crate::geometry::dist(p, &self.p0);
            if !d.is_finite() {
                return None;
            }
            reach.r = reach.r.max(d);
            for (a, x) in p.iter().take(dim).enumerate() {
                reach.lo[a] = reach.lo[a].min(*x);
                reach.hi[a] = reach.hi[a].max(*x);
            }
        }
        Some(reach)
    }

    /// Builds the problem from the mission, the measured position, the goal and
    /// the obstacle forecast (whose horizon sets `H`).
    pub fn new(
        mission: &MissionSpec,
        p0: &[f64],
        goal: &[f64],
        forecast: &ObstacleForecast,
        margins: &MarginSettings,
    ) -> Self {
        let dim = mission.dim;
        let dt = forecast.dt.max(1e-9);
        let drift = margins.drift(mission);
        let keepouts = forecast
            .obstacles
            .iter()
            .map(|o| {
                let steps = o.sigma.len();
                let required = (0..steps)
                    .map(|k| {
                        let (a, b) = (k.min(steps.saturating_sub(2)), (k + 1).min(steps - 1));
                        let speed = crate::geometry::dist(
                            &o.centers[a * dim..(a + 1) * dim],
                            &o.centers[b * dim..(b + 1) * dim],
                        ) / dt;
                        let extra = if speed > 0.05 { margins.extra } else { 0.0 };
                        mission.robot_radius
                            + o.radius
                            + mission.safety_margin
                            + extra
                            + margins.tightening
                            + drift
                            + (margins.uncertainty_sigmas * o.sigma[k]).min(margins.uncertainty_cap)
                    })
                    .collect();
                Keepout {
                    centers: o.centers.clone(),
                    required,
                }
            })
            .collect();
        let inset = margins.bounds_inset + drift;
        PlanningProblem {
            dim: mission.dim,
            horizon: forecast.horizon,
            dt: mission.dt,
            u_max: mission.u_max,
            p0: p0.to_vec(),
            goal: goal.to_vec(),
            bounds_min: mission.bounds_min.iter().map(|b| b + inset).collect(),
            bounds_max: mission.bounds_max.iter().map(|b| b - inset).collect(),
            keepouts,
            cost_to_go: None,
            start: StartBounds::default(),
        }
        .with_start_bounds()
    }

    /// `d_j(p, k)` for every keep-out.
    pub fn clearances<'a>(&'a self, p: &'a [f64], k: usize) -> impl Iterator<Item = f64> + 'a {
        self.keepouts
            .iter()
            .map(move |o| crate::geometry::dist(p, o.center(k)) - o.required[k])
    }
}
