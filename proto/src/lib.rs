//! Petrel's wire messages (`proto/petrel/v1/petrel.proto`), compiled once by
//! prost-build with protox, so no `protoc` is needed. One [`encode`]/[`decode`]
//! pair for every message, and validated conversions to the core's types:
//! decoding refuses what is not a valid message (wrong type, NaN or infinite
//! numbers, a vector of the wrong dimension, an unknown drone id) with a
//! typed [`MessageError`].

#[cfg(feature = "keys")]
pub mod keys;

pub mod pb {
    include!(concat!(env!("OUT_DIR"), "/petrel.v1.rs"));
}

/// The compiled `petrel.proto` as an encoded `google.protobuf.FileDescriptorSet`:
/// the protobuf schema of every wire message (a recording's channels carry
/// it, so any protobuf reader decodes them without Petrel's sources).
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/petrel.fds"));

/// The protobuf package of every wire message: `petrel.v1.Plan` is [`pb::Plan`].
pub const PACKAGE: &str = "petrel.v1";

use petrel_core::prediction::{ObstacleForecast, PredictedObstacle};
use petrel_core::problem::{Keepout, PlanningProblem};
use petrel_core::projection::{LeastViolation, ProjectionReport, ProjectionSettings, ProjectionStatus};
use petrel_core::trajectory::Trajectory;
use prost::Message;

/// What is wrong with a message.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MessageError {
    #[error("not a valid {kind} message: {reason}")]
    Malformed { kind: &'static str, reason: String },
    #[error("{field} is not finite")]
    NonFinite { field: String },
    #[error("{field} has {got} numbers, expected {expected}")]
    Dimension { field: String, expected: usize, got: usize },
    #[error("message for drone `{got}`, this service serves `{expected}`")]
    UnknownDrone { expected: String, got: String },
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Settings(#[from] petrel_core::SettingsError),
}

/// Encodes any wire message.
pub fn encode<M: Message>(m: &M) -> Vec<u8> {
    m.encode_to_vec()
}

/// Decodes a wire message, naming its type on failure.
pub fn decode<M: Message + Default>(bytes: &[u8]) -> Result<M, MessageError> {
    M::decode(bytes).map_err(|e| MessageError::Malformed {
        kind: short_type::<M>(),
        reason: e.to_string(),
    })
}

fn short_type<M>() -> &'static str {
    let full = std::any::type_name::<M>();
    full.rsplit("::").next().unwrap_or(full)
}

/// Every number finite.
pub fn finite(field: &str, v: &[f64]) -> Result<(), MessageError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(MessageError::NonFinite {
            field: field.to_string(),
        })
    }
}

/// Finite and of length `expected`.
pub fn vector(field: &str, v: &[f64], expected: usize) -> Result<(), MessageError> {
    if v.len() != expected {
        return Err(MessageError::Dimension {
            field: field.to_string(),
            expected,
            got: v.len(),
        });
    }
    finite(field, v)
}

/// The header is present and for `drone`.
pub fn check_header(h: &Option<pb::Header>, drone: &str) -> Result<(), MessageError> {
    let h = h
        .as_ref()
        .ok_or_else(|| MessageError::Invalid("missing header".into()))?;
    if h.drone_id != drone {
        return Err(MessageError::UnknownDrone {
            expected: drone.into(),
            got: h.drone_id.clone(),
        });
    }
    Ok(())
}

impl From<&Trajectory> for pb::Trajectory {
    fn from(t: &Trajectory) -> Self {
        pb::Trajectory {
            dim: t.dim as u32,
            horizon: t.horizon as u32,
            dt: t.dt,
            positions: t.positions.clone(),
            controls: t.controls.clone(),
        }
    }
}

impl TryFrom<&pb::Trajectory> for Trajectory {
    type Error = MessageError;
    fn try_from(t: &pb::Trajectory) -> Result<Self, MessageError> {
        let (d, h) = (t.dim as usize, t.horizon as usize);
        if !(d == 2 || d == 3) || h == 0 || !(t.dt.is_finite() && t.dt > 0.0) {
            return Err(MessageError::Invalid(format!(
                "trajectory with dim {d}, horizon {h}, dt {}",
                t.dt
            )));
        }
        vector("trajectory.positions", &t.positions, (h + 1) * d)?;
        vector("trajectory.controls", &t.controls, h * d)?;
        Ok(Trajectory {
            dim: d,
            horizon: h,
            dt: t.dt,
            positions: t.positions.clone(),
            controls: t.controls.clone(),
        })
    }
}

impl From<&ObstacleForecast> for pb::ObstacleForecast {
    fn from(f: &ObstacleForecast) -> Self {
        pb::ObstacleForecast {
            header: None,
            dim: f.dim as u32,
            horizon: f.horizon as u32,
            dt: f.dt,
            obstacles: f
                .obstacles
                .iter()
                .map(|o| pb::PredictedObstacle {
                    id: o.id as u32,
                    radius: o.radius,
                    centers: o.centers.clone(),
                    sigma: o.sigma.clone(),
                })
                .collect(),
        }
    }
}

impl TryFrom<&pb::ObstacleForecast> for ObstacleForecast {
    type Error = MessageError;
    fn try_from(f: &pb::ObstacleForecast) -> Result<Self, MessageError> {
        let (d, h) = (f.dim as usize, f.horizon as usize);
        if !(d == 2 || d == 3) || !(f.dt.is_finite() && f.dt > 0.0) {
            return Err(MessageError::Invalid(format!("forecast with dim {d} and dt {}", f.dt)));
        }
        let obstacles = f
            .obstacles
            .iter()
            .map(|o| {
                vector(&format!("obstacle {} centers", o.id), &o.centers, (h + 1) * d)?;
                vector(&format!("obstacle {} sigma", o.id), &o.sigma, h + 1)?;
                if !(o.radius.is_finite() && o.radius > 0.0) {
                    return Err(MessageError::Invalid(format!("obstacle {} radius {}", o.id, o.radius)));
                }
                Ok(PredictedObstacle {
                    id: o.id as usize,
                    radius: o.radius,
                    centers: o.centers.clone(),
                    sigma: o.sigma.clone(),
                })
            })
            .collect::<Result<_, _>>()?;
        Ok(ObstacleForecast {
            dim: d,
            horizon: h,
            dt: f.dt,
            obstacles,
        })
    }
}

impl From<&PlanningProblem> for pb::PlanningProblem {
    fn from(p: &PlanningProblem) -> Self {
        pb::PlanningProblem {
            dim: p.dim as u32,
            horizon: p.horizon as u32,
            dt: p.dt,
            u_max: p.u_max,
            p0: p.p0.clone(),
            goal: p.goal.clone(),
            bounds_min: p.bounds_min.clone(),
            bounds_max: p.bounds_max.clone(),
            keepouts: p
                .keepouts
                .iter()
                .map(|k| pb::Keepout {
                    centers: k.centers.clone(),
                    required: k.required.clone(),
                })
                .collect(),
        }
    }
}

impl TryFrom<&pb::PlanningProblem> for PlanningProblem {
    type Error = MessageError;
    fn try_from(p: &pb::PlanningProblem) -> Result<Self, MessageError> {
        let (d, h) = (p.dim as usize, p.horizon as usize);
        if !(d == 2 || d == 3) || h == 0 {
            return Err(MessageError::Invalid(format!("problem with dim {d} and horizon {h}")));
        }
        if !(p.dt.is_finite() && p.dt > 0.0 && p.u_max.is_finite() && p.u_max > 0.0) {
            return Err(MessageError::Invalid(format!(
                "problem with dt {} and u_max {}",
                p.dt, p.u_max
            )));
        }
        for (f, v) in [
            ("p0", &p.p0),
            ("goal", &p.goal),
            ("bounds_min", &p.bounds_min),
            ("bounds_max", &p.bounds_max),
        ] {
            vector(f, v, d)?;
        }
        let keepouts = p
            .keepouts
            .iter()
            .enumerate()
            .map(|(j, k)| {
                vector(&format!("keepout {j} centers"), &k.centers, (h + 1) * d)?;
                vector(&format!("keepout {j} required"), &k.required, h + 1)?;
                Ok(Keepout {
                    centers: k.centers.clone(),
                    required: k.required.clone(),
                })
            })
            .collect::<Result<_, MessageError>>()?;
        Ok(PlanningProblem {
            dim: d,
            horizon: h,
            dt: p.dt,
            u_max: p.u_max,
            p0: p.p0.clone(),
            goal: p.goal.clone(),
            bounds_min: p.bounds_min.clone(),
            bounds_max: p.bounds_max.clone(),
            keepouts,
            cost_to_go: None,
            start: Default::default(),
        }
        .with_start_bounds())
    }
}

fn status_name(s: ProjectionStatus) -> &'static str {
    match s {
        ProjectionStatus::Solved => "solved",
        ProjectionStatus::Infeasible => "infeasible",
        ProjectionStatus::IterationLimit => "iteration_limit",
        ProjectionStatus::NumericalError => "numerical_error",
    }
}

impl From<&ProjectionReport> for pb::ProjectionReport {
    fn from(r: &ProjectionReport) -> Self {
        pb::ProjectionReport {
            trajectory: Some((&r.trajectory).into()),
            status: status_name(r.status).into(),
            safe: r.safe,
            scp_iterations: r.scp_iterations,
            solver_iterations: r.solver_iterations,
            max_violation: r.max_violation,
            distance: r.distance,
            used_fallback: r.used_fallback,
        }
    }
}

impl TryFrom<&pb::ProjectionReport> for ProjectionReport {
    type Error = MessageError;
    fn try_from(r: &pb::ProjectionReport) -> Result<Self, MessageError> {
        let status = match r.status.as_str() {
            "solved" => ProjectionStatus::Solved,
            "infeasible" => ProjectionStatus::Infeasible,
            "iteration_limit" => ProjectionStatus::IterationLimit,
            "numerical_error" => ProjectionStatus::NumericalError,
            other => return Err(MessageError::Invalid(format!("unknown projection status `{other}`"))),
        };
        let trajectory = r
            .trajectory
            .as_ref()
            .ok_or_else(|| MessageError::Invalid("report without a trajectory".into()))?;
        finite("report numbers", &[r.max_violation, r.distance])?;
        // A report is only safe when it says solved.
        Ok(ProjectionReport {
            trajectory: trajectory.try_into()?,
            status,
            safe: r.safe && status == ProjectionStatus::Solved,
            scp_iterations: r.scp_iterations,
            solver_iterations: r.solver_iterations,
            max_violation: r.max_violation,
            distance: r.distance,
            used_fallback: r.used_fallback,
        })
    }
}

impl From<&ProjectionSettings> for pb::ProjectionSettings {
    fn from(s: &ProjectionSettings) -> Self {
        pb::ProjectionSettings {
            scp_iterations: s.scp_iterations.min(u32::MAX as usize) as u32,
            neighbourhood: s.neighbourhood,
            position_weight: s.position_weight,
            control_weight: s.control_weight,
            with_dynamics: s.with_dynamics,
            slack_penalty: s.slack_penalty,
            feasibility_tolerance: s.feasibility_tolerance,
            convergence_tolerance: s.convergence_tolerance,
            row_backoff: s.row_backoff,
            max_solver_iterations: s.max_solver_iterations,
            clip_target_controls: s.clip_target_controls,
            budget_us: budget_us(s.deadline),
            structured_least_violation: s.least_violation == LeastViolation::Structured,
        }
    }
}

/// The time left before `deadline`, in µs, for the wire: 0 for none, and at
/// least 1 for a deadline already past (so it stays a deadline).
fn budget_us(deadline: Option<std::time::Instant>) -> u64 {
    deadline.map_or(0, |d| {
        let left = d.saturating_duration_since(std::time::Instant::now());
        (left.as_micros().min(u64::MAX as u128) as u64).max(1)
    })
}

/// The deadline `budget_us` from now ([`budget_us`] off the wire): none for
/// 0, and none for a budget too far out to be an instant.
fn deadline_in(budget_us: u64) -> Option<std::time::Instant> {
    (budget_us > 0)
        .then(|| std::time::Instant::now().checked_add(std::time::Duration::from_micros(budget_us)))
        .flatten()
}

impl TryFrom<&pb::ProjectionSettings> for ProjectionSettings {
    type Error = MessageError;
    /// The settings off the wire, validated as the core validates its own.
    fn try_from(m: &pb::ProjectionSettings) -> Result<Self, MessageError> {
        let s = ProjectionSettings {
            scp_iterations: m.scp_iterations as usize,
            neighbourhood: m.neighbourhood,
            position_weight: m.position_weight,
            control_weight: m.control_weight,
            with_dynamics: m.with_dynamics,
            slack_penalty: m.slack_penalty,
            feasibility_tolerance: m.feasibility_tolerance,
            convergence_tolerance: m.convergence_tolerance,
            row_backoff: m.row_backoff,
            max_solver_iterations: m.max_solver_iterations,
            clip_target_controls: m.clip_target_controls,
            least_violation: if m.structured_least_violation {
                LeastViolation::Structured
            } else {
                LeastViolation::Clarabel
            },
            deadline: deadline_in(m.budget_us),
        };
        s.validate()?;
        Ok(s)
    }
}

/// A projection request for a batch of candidates.
pub fn project_request(
    header: pb::Header,
    problem: &PlanningProblem,
    settings: &ProjectionSettings,
    targets: &[Trajectory],
    warms: &[Option<Trajectory>],
) -> pb::ProjectRequest {
    pb::ProjectRequest {
        header: Some(header),
        problem: Some(problem.into()),
        settings: Some(settings.into()),
        targets: targets.iter().map(Into::into).collect(),
        warms: warms
            .iter()
            .map(|w| w.as_ref().map(Into::into).unwrap_or_default())
            .collect(),
    }
}

/// The validated contents of a projection request.
pub struct ProjectJob {
    pub problem: PlanningProblem,
    pub settings: ProjectionSettings,
    pub targets: Vec<Trajectory>,
    pub warms: Vec<Option<Trajectory>>,
}

impl TryFrom<&pb::ProjectRequest> for ProjectJob {
    type Error = MessageError;
    fn try_from(r: &pb::ProjectRequest) -> Result<Self, MessageError> {
        let problem: PlanningProblem = r
            .problem
            .as_ref()
            .ok_or_else(|| MessageError::Invalid("request without a problem".into()))?
            .try_into()?;
        let settings: ProjectionSettings = r
            .settings
            .as_ref()
            .ok_or_else(|| MessageError::Invalid("request without projection settings".into()))?
            .try_into()?;
        let targets: Vec<Trajectory> = r.targets.iter().map(TryInto::try_into).collect::<Result<_, _>>()?;
        let warms: Vec<Option<Trajectory>> = r
            .warms
            .iter()
            .map(|w| {
                if w.horizon == 0 {
                    Ok(None)
                } else {
                    Trajectory::try_from(w).map(Some)
                }
            })
            .collect::<Result<_, _>>()?;
        if !warms.is_empty() && warms.len() != targets.len() {
            return Err(MessageError::Dimension {
                field: "request.warms (one per target, or none)".into(),
                expected: targets.len(),
                got: warms.len(),
            });
        }
        for t in targets.iter().chain(warms.iter().flatten()) {
            if t.dim != problem.dim || t.horizon != problem.horizon {
                return Err(MessageError::Dimension {
                    field: "trajectory".into(),
                    expected: problem.horizon * problem.dim,
                    got: t.horizon * t.dim,
                });
            }
        }
        Ok(ProjectJob {
            problem,
            settings,
            targets,
            warms,
        })
    }
}

/// Microseconds since the Unix epoch, now.
pub fn now_us() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as i64)
        .unwrap_or(0)
}

/// A header stamped now.
pub fn header(drone: &str, seq: u64, time_s: f64) -> pb::Header {
    pb::Header {
        drone_id: drone.to_string(),
        seq,
        stamp_us: now_us(),
        time_s,
    }
}

/// The header's fields once checked: present, for `drone`, a finite clock.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stamp {
    pub seq: u64,
    pub stamp_us: i64,
    pub time_s: f64,
}

impl Stamp {
    /// Seconds between the message's wall stamp and now (>= 0).
    pub fn age_s(&self) -> f64 {
        ((now_us() - self.stamp_us) as f64 * 1e-6).max(0.0)
    }
}

/// Checks the header and returns its stamp.
pub fn stamp(h: &Option<pb::Header>, drone: &str) -> Result<Stamp, MessageError> {
    check_header(h, drone)?;
    let h = h.as_ref().expect("checked above");
    finite("header.time_s", &[h.time_s])?;
    Ok(Stamp {
        seq: h.seq,
        stamp_us: h.stamp_us,
        time_s: h.time_s,
    })
}

/// A drone state (raw or estimated), validated for a mission of `dim`.
#[derive(Clone, Debug, PartialEq)]
pub struct State {
    pub stamp: Stamp,
    pub position: Vec<f64>,
    /// Empty when the source gave none.
    pub velocity: Vec<f64>,
    /// The estimate's age (s); 0 for a raw state.
    pub age_s: f64,
}

fn state_parts(
    h: &Option<pb::Header>,
    position: &[f64],
    velocity: &[f64],
    drone: &str,
    dim: usize,
) -> Result<(Stamp, Vec<f64>, Vec<f64>), MessageError> {
    let stamp = stamp(h, drone)?;
    vector("position", position, dim)?;
    if !velocity.is_empty() {
        vector("velocity", velocity, dim)?;
    }
    Ok((stamp, position.to_vec(), velocity.to_vec()))
}

pub fn raw_state(m: &pb::DroneState, drone: &str, dim: usize) -> Result<State, MessageError> {
    let (stamp, position, velocity) = state_parts(&m.header, &m.position, &m.velocity, drone, dim)?;
    Ok(State {
        stamp,
        position,
        velocity,
        age_s: 0.0,
    })
}

pub fn state_estimate(m: &pb::StateEstimate, drone: &str, dim: usize) -> Result<State, MessageError> {
    let (stamp, position, velocity) = state_parts(&m.header, &m.position, &m.velocity, drone, dim)?;
    if !(m.age_s.is_finite() && m.age_s >= 0.0) {
        return Err(MessageError::Invalid(format!("estimate age {}", m.age_s)));
    }
    Ok(State {
        stamp,
        position,
        velocity,
        age_s: m.age_s,
    })
}

/// Detections as the core's measurements.
pub fn detections(
    m: &pb::Detections,
    drone: &str,
    dim: usize,
) -> Result<(Stamp, Vec<petrel_core::sim::Measurement>), MessageError> {
    let stamp = stamp(&m.header, drone)?;
    let ms = m
        .detections
        .iter()
        .map(|d| {
            vector(&format!("detection {} position", d.id), &d.position, dim)?;
            if !(d.radius.is_finite() && d.radius > 0.0) {
                return Err(MessageError::Invalid(format!("detection {} radius {}", d.id, d.radius)));
            }
            Ok(petrel_core::sim::Measurement {
                id: d.id as usize,
                position: d.position.clone(),
                radius: d.radius,
            })
        })
        .collect::<Result<_, _>>()?;
    Ok((stamp, ms))
}

/// A forecast for a mission of `dim`.
pub fn forecast(m: &pb::ObstacleForecast, drone: &str, dim: usize) -> Result<(Stamp, ObstacleForecast), MessageError> {
    let stamp = stamp(&m.header, drone)?;
    let f = ObstacleForecast::try_from(m)?;
    if f.dim != dim {
        return Err(MessageError::Dimension {
            field: "forecast.dim".into(),
            expected: dim,
            got: f.dim,
        });
    }
    Ok((stamp, f))
}

pub fn goal(m: &pb::Goal, drone: &str, dim: usize) -> Result<(Stamp, Vec<f64>), MessageError> {
    let stamp = stamp(&m.header, drone)?;
    vector("goal.position", &m.position, dim)?;
    Ok((stamp, m.position.clone()))
}

/// A plan: the trajectory and whether the sampler knows it safe.
pub fn plan(m: &pb::Plan, drone: &str, dim: usize) -> Result<(Stamp, Trajectory, bool), MessageError> {
    let stamp = stamp(&m.header, drone)?;
    let t: Trajectory = m
        .trajectory
        .as_ref()
        .ok_or_else(|| MessageError::Invalid("plan without a trajectory".into()))?
        .try_into()?;
    if t.dim != dim {
        return Err(MessageError::Dimension {
            field: "plan.trajectory.dim".into(),
            expected: dim,
            got: t.dim,
        });
    }
    Ok((stamp, t, m.safe))
}

pub fn velocity_command(m: &pb::VelocityCommand, drone: &str, dim: usize) -> Result<(Stamp, Vec<f64>), MessageError> {
    let stamp = stamp(&m.header, drone)?;
    vector("cmd.velocity", &m.velocity, dim)?;
    Ok((stamp, m.velocity.clone()))
}

/// A projection reply's reports, checked against the request: one per
/// target, each of the problem's size.
pub fn project_reply(
    m: &pb::ProjectReply,
    problem: &PlanningProblem,
    expected: usize,
) -> Result<Vec<ProjectionReport>, MessageError> {
    if !m.error.is_empty() {
        return Err(MessageError::Invalid(format!("the projector refused: {}", m.error)));
    }
    if m.reports.len() != expected {
        return Err(MessageError::Dimension {
            field: "reply.reports".into(),
            expected,
            got: m.reports.len(),
        });
    }
    m.reports
        .iter()
        .map(|r| {
            let r = ProjectionReport::try_from(r)?;
            if r.trajectory.dim != problem.dim || r.trajectory.horizon != problem.horizon {
                return Err(MessageError::Invalid("a report of another problem's size".into()));
            }
            // The check of the true constraints integrates the trajectory's
            // own step: one of another step would be checked, and flown,
            // as another motion.
            if r.trajectory.dt != problem.dt {
                return Err(MessageError::Invalid(format!(
                    "a report with dt {} for a problem of dt {}",
                    r.trajectory.dt, problem.dt
                )));
            }
            Ok(r)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn arb_traj() -> impl Strategy<Value = Trajectory> {
        (2usize..=3, 1usize..=40).prop_flat_map(|(d, h)| {
            (
                proptest::collection::vec(-100.0f64..100.0, (h + 1) * d),
                proptest::collection::vec(-5.0f64..5.0, h * d),
                0.01f64..1.0,
            )
                .prop_map(move |(positions, controls, dt)| Trajectory {
                    dim: d,
                    horizon: h,
                    dt,
                    positions,
                    controls,
                })
        })
    }

    fn arb_problem() -> impl Strategy<Value = PlanningProblem> {
        (2usize..=3, 1usize..=16, 0usize..5).prop_flat_map(|(d, h, n)| {
            (
                proptest::collection::vec(-10.0f64..10.0, 4 * d),
                proptest::collection::vec(
                    (
                        proptest::collection::vec(-10.0f64..10.0, (h + 1) * d),
                        proptest::collection::vec(0.1f64..3.0, h + 1),
                    ),
                    n,
                ),
                0.01f64..1.0,
                0.1f64..5.0,
            )
                .prop_map(move |(v, ks, dt, u_max)| PlanningProblem {
                    dim: d,
                    horizon: h,
                    dt,
                    u_max,
                    p0: v[..d].to_vec(),
                    goal: v[d..2 * d].to_vec(),
                    bounds_min: v[2 * d..3 * d].to_vec(),
                    bounds_max: v[3 * d..].to_vec(),
                    keepouts: ks
                        .into_iter()
                        .map(|(centers, required)| Keepout { centers, required })
                        .collect(),
                    cost_to_go: None,
                    start: Default::default(),
                })
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

        #[test]
        fn trajectories_round_trip(t in arb_traj()) {
            let bytes = encode(&pb::Trajectory::from(&t));
            let back: pb::Trajectory = decode(&bytes).unwrap();
            prop_assert_eq!(Trajectory::try_from(&back).unwrap(), t);
        }

        #[test]
        fn problems_and_requests_round_trip(p in arb_problem(), t in arb_traj()) {
            let settings = ProjectionSettings::default();
            let t = Trajectory { dim: p.dim, horizon: p.horizon, dt: p.dt,
                positions: t.positions.iter().cycle().take((p.horizon + 1) * p.dim).copied().collect(),
                controls: t.controls.iter().cycle().take(p.horizon * p.dim).copied().collect() };
            if t.positions.len() == (p.horizon + 1) * p.dim && t.controls.len() == p.horizon * p.dim {
                let req = project_request(pb::Header::default(), &p, &settings, std::slice::from_ref(&t), &[None]);
                let back: pb::ProjectRequest = decode(&encode(&req)).unwrap();
                let job = ProjectJob::try_from(&back).unwrap();
                prop_assert_eq!(job.problem, p);
                prop_assert_eq!(job.settings, settings);
                prop_assert_eq!(job.targets, vec![t]);
                prop_assert_eq!(job.warms, vec![None]);
                // Warms are one per target or none: two for one target is refused.
                let mut two = back.clone();
                two.warms.push(pb::Trajectory::default());
                let refused = matches!(ProjectJob::try_from(&two), Err(MessageError::Dimension { .. }));
                prop_assert!(refused, "two warms for one target were accepted");
                let mut none = back;
                none.warms.clear();
                prop_assert_eq!(ProjectJob::try_from(&none).unwrap().warms, vec![]);
            }
        }
    }

    #[test]
    fn the_least_violation_qp_travels_to_the_replica() {
        for lv in [LeastViolation::Clarabel, LeastViolation::Structured] {
            let s = ProjectionSettings {
                least_violation: lv,
                ..ProjectionSettings::default()
            };
            let back = ProjectionSettings::try_from(&pb::ProjectionSettings::from(&s)).unwrap();
            assert_eq!(back, s);
        }
        // A sender that predates the field asks for the default.
        let old = pb::ProjectionSettings {
            structured_least_violation: false,
            ..pb::ProjectionSettings::from(&ProjectionSettings::default())
        };
        assert_eq!(
            ProjectionSettings::try_from(&old).unwrap().least_violation,
            LeastViolation::Clarabel
        );
    }

    #[test]
    fn the_anytime_deadline_travels_as_the_time_left() {
        use std::time::{Duration, Instant};
        let mut s = ProjectionSettings::default();
        let wire = pb::ProjectionSettings::from(&s);
        assert_eq!(wire.budget_us, 0, "no deadline is no budget");
        assert_eq!(ProjectionSettings::try_from(&wire).unwrap().deadline, None);

        s.deadline = Some(Instant::now() + Duration::from_millis(40));
        let wire = pb::ProjectionSettings::from(&s);
        assert!(
            wire.budget_us > 30_000 && wire.budget_us <= 40_000,
            "{}",
            wire.budget_us
        );
        let back = ProjectionSettings::try_from(&wire).unwrap();
        let left = back
            .deadline
            .expect("a deadline")
            .saturating_duration_since(Instant::now());
        assert!(
            left > Duration::from_millis(30) && left <= Duration::from_millis(40),
            "{left:?}"
        );

        // A deadline already past stays a deadline (it is not read as none).
        s.deadline = Some(Instant::now() - Duration::from_millis(5));
        let wire = pb::ProjectionSettings::from(&s);
        assert_eq!(wire.budget_us, 1);
        let back = ProjectionSettings::try_from(&wire).unwrap();
        let d = back.deadline.expect("still a deadline");
        assert!(d.saturating_duration_since(Instant::now()) <= Duration::from_micros(1));

        // A budget too large for an instant is refused as a deadline, without a panic.
        let huge = pb::ProjectionSettings {
            budget_us: u64::MAX,
            ..wire
        };
        let _ = ProjectionSettings::try_from(&huge).unwrap();
    }

    #[test]
    fn garbage_and_wrong_types_are_refused() {
        let e = decode::<pb::Trajectory>(&[0xff, 0xff, 0xff]).unwrap_err();
        assert!(matches!(e, MessageError::Malformed { kind: "Trajectory", .. }), "{e}");
        // A Goal's bytes read as a trajectory give a trajectory that fails validation.
        let goal = pb::Goal {
            header: None,
            position: vec![1.0, 2.0],
        };
        let as_traj: pb::Trajectory = decode(&encode(&goal)).unwrap_or_default();
        assert!(Trajectory::try_from(&as_traj).is_err());
    }

    #[test]
    fn nan_wrong_dimension_and_unknown_drone_are_typed_errors() {
        let mut t = pb::Trajectory {
            dim: 2,
            horizon: 1,
            dt: 0.1,
            positions: vec![0.0, 0.0, 0.1, 0.0],
            controls: vec![1.0, 0.0],
        };
        assert!(Trajectory::try_from(&t).is_ok());
        t.controls[1] = f64::NAN;
        assert_eq!(
            Trajectory::try_from(&t).unwrap_err(),
            MessageError::NonFinite {
                field: "trajectory.controls".into()
            }
        );
        t.controls = vec![1.0];
        assert!(matches!(
            Trajectory::try_from(&t).unwrap_err(),
            MessageError::Dimension {
                expected: 2,
                got: 1,
                ..
            }
        ));
        let h = Some(pb::Header {
            drone_id: "d2".into(),
            seq: 1,
            stamp_us: 0,
            time_s: 0.0,
        });
        assert!(matches!(check_header(&h, "d1"), Err(MessageError::UnknownDrone { .. })));
        assert!(check_header(&h, "d2").is_ok() && check_header(&None, "d2").is_err());
    }

    #[test]
    fn a_report_is_never_safe_unless_solved() {
        let t = pb::Trajectory {
            dim: 2,
            horizon: 1,
            dt: 0.1,
            positions: vec![0.0; 4],
            controls: vec![0.0; 2],
        };
        let r = pb::ProjectionReport {
            trajectory: Some(t),
            status: "infeasible".into(),
            safe: true,
            ..Default::default()
        };
        assert!(!ProjectionReport::try_from(&r).unwrap().safe);
    }
}

/// The reverse-process shares on the wire (`petrel/svc/projector/<id>/reverse`).
#[cfg(feature = "reverse")]
mod reverse {
    use super::*;
    use petrel_core::diffusion::settings::DiffusionSettings;
    use petrel_core::diffusion::shard::{GuideBuild, NoiseDraw, ReverseJob, ShardOutcome};
    use petrel_core::planner::StageTimes;

    /// The settings as a request carries them: TOML (an unset optional
    /// setting written `"unset"`, see `petrel_core::settings::unset`). A
    /// sender that sends the same settings every call makes this once.
    pub fn settings_toml(settings: &DiffusionSettings) -> String {
        toml::to_string(settings).expect("the settings are plain data")
    }

    /// Settings off the wire ([`settings_toml`]), validated as the core
    /// validates its own.
    pub fn settings_from_toml(text: &str) -> Result<DiffusionSettings, MessageError> {
        let settings: DiffusionSettings =
            toml::from_str(text).map_err(|e| MessageError::Invalid(format!("reverse request settings: {e}")))?;
        settings
            .validate()
            .map_err(|e| MessageError::Invalid(format!("reverse request settings: {e}")))?;
        Ok(settings)
    }

    /// A request for the share `job`, its settings as `settings_toml` wrote
    /// them.
    pub fn reverse_request(header: pb::Header, job: &ReverseJob, settings_toml: &str) -> pb::ReverseRequest {
        reverse_request_of(header, job, 0..job.rows, settings_toml)
    }

    /// A request for the share of `job`'s candidates `rows` (relative to
    /// its first): [`reverse_request`] of `job.share(rows)`, without the
    /// share's copy of the job.
    pub fn reverse_request_of(
        header: pb::Header,
        job: &ReverseJob,
        rows: std::ops::Range<usize>,
        settings_toml: &str,
    ) -> pb::ReverseRequest {
        let d = job.len();
        pb::ReverseRequest {
            header: Some(header),
            problem: Some((&job.problem).into()),
            settings_toml: settings_toml.to_string(),
            position: job.position.clone(),
            target: job.target.clone(),
            dt: job.dt,
            first: (job.first + rows.start) as u32,
            rows: rows.len() as u32,
            x: job.x[rows.start * d..rows.end * d].to_vec(),
            noise: match job.noise_draw {
                Some(_) => Vec::new(),
                None => job.noise_of(rows),
            },
            noise_draw: job.noise_draw.as_ref().map(|n| pb::NoiseDraw {
                seed: n.seed.to_vec(),
                stream: n.stream,
                word_pos_low: n.word_pos as u64,
                word_pos_high: (n.word_pos >> 64) as u64,
                batch: n.batch as u32,
            }),
            budget_us: budget_us(job.deadline),
            model_sha256: job.model_sha256.clone(),
            guide: job.guide.as_ref().map(|g| pb::GuideBuild {
                bounds_min: g.bounds_min.clone(),
                bounds_max: g.bounds_max.clone(),
                obstacles: g
                    .obstacles
                    .iter()
                    .map(|(c, r)| pb::Sphere {
                        center: c.clone(),
                        radius: *r,
                    })
                    .collect(),
                inflation: g.inflation,
                goal: g.goal.clone(),
            }),
        }
    }

    impl TryFrom<&pb::ReverseRequest> for ReverseJob {
        type Error = MessageError;
        /// The share off the wire: the problem and the settings validated as
        /// the core validates its own; the sizes against the model are the
        /// core's check (`ReverseJob::check`).
        fn try_from(r: &pb::ReverseRequest) -> Result<Self, MessageError> {
            reverse_job(r, settings_from_toml(&r.settings_toml)?)
        }
    }

    /// The share of `r` with its settings already read (`settings`, from
    /// `r.settings_toml`: a replica keeps the last ones it read).
    pub fn reverse_job(r: &pb::ReverseRequest, settings: DiffusionSettings) -> Result<ReverseJob, MessageError> {
        reverse_job_drawing(r, settings, |draw, s, d, rows| draw.rows(s, d, rows))
    }

    /// [`reverse_job`], the noise of a share sent with its draw made by
    /// `noise` (the draw, the settings, the sample length and the rows): a
    /// replica takes it from what it drew ahead when it is that draw.
    pub fn reverse_job_drawing(
        r: &pb::ReverseRequest,
        settings: DiffusionSettings,
        noise: impl FnOnce(&NoiseDraw, &DiffusionSettings, usize, std::ops::Range<usize>) -> Vec<f32>,
    ) -> Result<ReverseJob, MessageError> {
        let problem: PlanningProblem = r
            .problem
            .as_ref()
            .ok_or_else(|| MessageError::Invalid("reverse request without a problem".into()))?
            .try_into()?;
        let d = problem.dim;
        let guide = match &r.guide {
            None => None,
            Some(g) => {
                vector("reverse request guide bounds_min", &g.bounds_min, d)?;
                vector("reverse request guide bounds_max", &g.bounds_max, d)?;
                vector("reverse request guide goal", &g.goal, d)?;
                finite("reverse request guide inflation", &[g.inflation])?;
                let obstacles = g
                    .obstacles
                    .iter()
                    .enumerate()
                    .map(|(j, o)| {
                        vector(&format!("reverse request guide sphere {j}"), &o.center, d)?;
                        finite(&format!("reverse request guide sphere {j} radius"), &[o.radius])?;
                        Ok((o.center.clone(), o.radius))
                    })
                    .collect::<Result<_, MessageError>>()?;
                Some(GuideBuild {
                    bounds_min: g.bounds_min.clone(),
                    bounds_max: g.bounds_max.clone(),
                    obstacles,
                    inflation: g.inflation,
                    goal: g.goal.clone(),
                })
            }
        };
        vector("reverse request position", &r.position, problem.dim)?;
        vector("reverse request target", &r.target, problem.dim)?;
        finite("reverse request dt", &[r.dt])?;
        let (first, rows) = (r.first as usize, r.rows as usize);
        let (noise, noise_draw) = match &r.noise_draw {
            None => (r.noise.clone(), None),
            Some(n) => {
                let draw = noise_draw(n, &r.noise, &r.x, first, rows, settings.steps)?;
                (
                    noise(&draw, &settings, r.x.len() / rows, first..first + rows),
                    Some(draw),
                )
            }
        };
        Ok(ReverseJob {
            settings,
            problem,
            position: r.position.clone(),
            target: r.target.clone(),
            dt: r.dt,
            first,
            rows,
            x: r.x.clone(),
            noise,
            noise_draw,
            deadline: deadline_in(r.budget_us),
            model_sha256: r.model_sha256.clone(),
            guide,
        })
    }

    /// The most noise values a request may have drawn again (for all of
    /// its call's candidates): 16 MiB of them.
    pub const MAX_NOISE_DRAWN: usize = 1 << 22;

    /// A request's noise draw, checked against the share it comes with:
    /// no noise values beside it, a seed of 32 bytes, a batch holding the
    /// share's rows, whole sample vectors, and no more to draw than
    /// [`MAX_NOISE_DRAWN`].
    fn noise_draw(
        n: &pb::NoiseDraw,
        noise: &[f32],
        x: &[f32],
        first: usize,
        rows: usize,
        steps: usize,
    ) -> Result<NoiseDraw, MessageError> {
        let bad = |why: String| Err(MessageError::Invalid(format!("reverse request noise draw: {why}")));
        if !noise.is_empty() {
            return bad(format!("{} noise values beside it: one or the other", noise.len()));
        }
        let Ok(seed) = <[u8; 32]>::try_from(n.seed.as_slice()) else {
            return bad(format!("a seed of {} bytes, not 32", n.seed.len()));
        };
        let batch = n.batch as usize;
        if rows == 0 || first + rows > batch {
            return bad(format!(
                "rows {first}..{} of a call of {batch} candidates",
                first + rows
            ));
        }
        if !x.len().is_multiple_of(rows) {
            return bad(format!("{} values of x_K for {rows} candidates", x.len()));
        }
        let drawn = (steps.saturating_mul(batch)).saturating_mul(x.len() / rows);
        if drawn > MAX_NOISE_DRAWN {
            return bad(format!(
                "{drawn} values to draw ({steps} steps of {batch} candidates), more than {MAX_NOISE_DRAWN}"
            ));
        }
        Ok(NoiseDraw {
            seed,
            stream: n.stream,
            word_pos: (n.word_pos_high as u128) << 64 | n.word_pos_low as u128,
            batch,
        })
    }

    /// The reply carrying `outcome`.
    pub fn reverse_reply(header: Option<pb::Header>, outcome: &ShardOutcome, compute_ms: f64) -> pb::ReverseReply {
        pb::ReverseReply {
            header,
            error: String::new(),
            x: outcome.x.clone(),
            distance: outcome.distance.clone(),
            safe: outcome.safe.clone(),
            last: outcome
                .last
                .iter()
                .map(|t| t.as_ref().map(Into::into).unwrap_or_default())
                .collect(),
            projected_last: outcome.projected_last.clone(),
            at_deadline: outcome.at_deadline,
            denoise_ms: outcome.times.denoise,
            guidance_ms: outcome.times.guidance,
            projection_ms: outcome.times.projection,
            compute_ms,
        }
    }

    /// The outcome of a share of `rows` candidates of sample length `d`
    /// for `problem`, validated: every list one entry per candidate, the
    /// values finite, each last projection of the problem's shape. Safety
    /// is the receiver's to check again (a remote verdict is not trusted).
    pub fn reverse_outcome(
        m: &pb::ReverseReply,
        problem: &PlanningProblem,
        rows: usize,
        d: usize,
    ) -> Result<ShardOutcome, MessageError> {
        if !m.error.is_empty() {
            return Err(MessageError::Invalid(format!("the replica refused: {}", m.error)));
        }
        for (field, got, expected) in [
            ("reply.x", m.x.len(), rows * d),
            ("reply.distance", m.distance.len(), rows),
            ("reply.safe", m.safe.len(), rows),
            ("reply.last", m.last.len(), rows),
            ("reply.projected_last", m.projected_last.len(), rows),
        ] {
            if got != expected {
                return Err(MessageError::Dimension {
                    field: field.into(),
                    expected,
                    got,
                });
            }
        }
        if !m.x.iter().all(|v| v.is_finite()) {
            return Err(MessageError::NonFinite {
                field: "reply.x".into(),
            });
        }
        finite("reply.distance", &m.distance)?;
        if m.distance.iter().any(|d| *d < 0.0) {
            return Err(MessageError::Invalid("reply.distance below zero".into()));
        }
        let last = m
            .last
            .iter()
            .map(|t| {
                if t.horizon == 0 {
                    return Ok(None);
                }
                let t = Trajectory::try_from(t)?;
                if t.dim != problem.dim || t.horizon != problem.horizon {
                    return Err(MessageError::Dimension {
                        field: "reply.last".into(),
                        expected: problem.horizon * problem.dim,
                        got: t.horizon * t.dim,
                    });
                }
                // The sampler's check integrates the trajectory's own step.
                if t.dt != problem.dt {
                    return Err(MessageError::Invalid(format!(
                        "reply.last with dt {} for a problem of dt {}",
                        t.dt, problem.dt
                    )));
                }
                Ok(Some(t))
            })
            .collect::<Result<Vec<_>, _>>()?;
        for (c, &p) in m.projected_last.iter().enumerate() {
            if p && last[c].is_none() {
                return Err(MessageError::Invalid(format!(
                    "candidate {c}: its last step projected, with no projection"
                )));
            }
        }
        let time = |v: f64| if v.is_finite() && v >= 0.0 { v } else { 0.0 };
        Ok(ShardOutcome {
            x: m.x.clone(),
            distance: m.distance.clone(),
            // A candidate with no projection is not safe.
            safe: m.safe.iter().zip(&last).map(|(&s, l)| s && l.is_some()).collect(),
            last,
            projected_last: m.projected_last.clone(),
            at_deadline: m.at_deadline,
            times: StageTimes {
                denoise: time(m.denoise_ms),
                guidance: time(m.guidance_ms),
                projection: time(m.projection_ms),
                selection: 0.0,
            },
        })
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use petrel_core::diffusion::presets::{preset, DIFFUSION_PLANNERS};
        use petrel_core::problem::Keepout;

        fn job(settings: DiffusionSettings) -> ReverseJob {
            let h = settings.horizon;
            let problem = PlanningProblem {
                dim: 2,
                horizon: h,
                dt: 0.1,
                u_max: 1.0,
                p0: vec![1.0, 5.0],
                goal: vec![9.0, 5.0],
                bounds_min: vec![0.0; 2],
                bounds_max: vec![10.0; 2],
                keepouts: vec![Keepout {
                    centers: (0..=h).flat_map(|_| [2.8, 5.05]).collect(),
                    required: vec![0.8; h + 1],
                }],
                cost_to_go: None,
                start: Default::default(),
            };
            let d = 2 * h + 2;
            ReverseJob {
                problem,
                position: vec![1.0, 5.0],
                target: vec![9.0, 5.0],
                dt: 0.1,
                first: 4,
                rows: 2,
                x: (0..2 * d).map(|k| k as f32 * 0.01).collect(),
                noise: (0..settings.steps * 2 * d).map(|k| (k % 7) as f32 * -0.1).collect(),
                noise_draw: None,
                deadline: None,
                model_sha256: "ab12".into(),
                guide: Some(GuideBuild {
                    bounds_min: vec![0.0; 2],
                    bounds_max: vec![10.0; 2],
                    obstacles: vec![(vec![2.8, 5.05], 0.5), (vec![6.0, 4.0], 1.25)],
                    inflation: 0.33,
                    goal: vec![9.0, 5.0],
                }),
                settings,
            }
        }

        #[test]
        fn a_reverse_share_crosses_the_wire_unchanged() {
            for (name, unset) in DIFFUSION_PLANNERS.iter().flat_map(|n| [(n, false), (n, true)]) {
                let mut settings = preset(name).unwrap();
                settings.lanes = 2;
                settings.intermediate_scp_iterations = Some(1);
                if unset {
                    // Unset: the projection's own; a TOML copy that left
                    // them out would read back as D-SafeMPC's default.
                    settings.intermediate_scp_iterations = None;
                    settings.intermediate_convergence_tolerance = None;
                }
                // Infinities (the deadline off) and the largest tolerance.
                settings.anytime.deadline_fraction = f64::INFINITY;
                let j = job(settings);
                let bytes = encode(&reverse_request(
                    crate::header("d1", 3, 0.0),
                    &j,
                    &settings_toml(&j.settings),
                ));
                let back = ReverseJob::try_from(&decode::<pb::ReverseRequest>(&bytes).unwrap()).unwrap();
                assert_eq!(back.settings, j.settings, "{name}");
                assert_eq!(back.problem.keepouts, j.problem.keepouts);
                assert_eq!((back.x, back.noise), (j.x.clone(), j.noise.clone()));
                assert_eq!((back.first, back.rows, back.dt), (4, 2, 0.1));
                assert_eq!(back.model_sha256, "ab12");
                assert_eq!(back.guide, j.guide);
                assert!(back.deadline.is_none());
            }
        }

        /// A share that carries its call's noise draw crosses without its
        /// noise values, and the replica's side draws them again.
        #[test]
        fn a_share_with_its_noise_draw_crosses_without_the_noise() {
            let s = preset("dsafempc").unwrap();
            let mut j = job(s.clone());
            let d = j.len();
            let draw = NoiseDraw {
                seed: [7; 32],
                stream: 3,
                word_pos: (1 << 65) + 17,
                batch: 8,
            };
            j.noise = draw.rows(&s, d, 4..6);
            j.noise_draw = Some(draw.clone());
            let toml = settings_toml(&j.settings);
            let with = reverse_request(crate::header("d1", 3, 0.0), &j, &toml);
            assert!(with.noise.is_empty());
            let back = ReverseJob::try_from(&with).unwrap();
            assert_eq!((&back.noise, back.noise_draw.as_ref()), (&j.noise, Some(&draw)));
            let values = reverse_request(
                crate::header("d1", 3, 0.0),
                &ReverseJob {
                    noise_draw: None,
                    ..j.clone()
                },
                &toml,
            );
            // A share's request made from the whole job is the share's own.
            for (job, rows) in [
                (&j, 1..2),
                (
                    &ReverseJob {
                        noise_draw: None,
                        ..j.clone()
                    },
                    0..1,
                ),
            ] {
                let h = crate::header("d1", 3, 0.0);
                assert_eq!(
                    reverse_request_of(h.clone(), job, rows.clone(), &toml),
                    reverse_request(h, &job.share(rows), &toml)
                );
            }
            let (a, b) = (encode(&with).len(), encode(&values).len());
            assert!(a * 3 < b, "{a} bytes with the draw, {b} with the values");
            // A draw beside values, a short seed, rows past the batch, too
            // much to draw: refused by name.
            type Edit = fn(&mut pb::ReverseRequest);
            let cases: [(Edit, &str); 4] = [
                (|m| m.noise = vec![0.0; 4], "one or the other"),
                (|m| m.noise_draw.as_mut().unwrap().seed.truncate(31), "31 bytes"),
                (|m| m.noise_draw.as_mut().unwrap().batch = 5, "rows 4..6 of a call of 5"),
                (|m| m.noise_draw.as_mut().unwrap().batch = u32::MAX, "more than"),
            ];
            for (edit, why) in cases {
                let mut m = with.clone();
                edit(&mut m);
                let e = ReverseJob::try_from(&m).err().unwrap().to_string();
                assert!(e.contains(why) && e.contains("noise draw"), "{e}");
            }
        }

        #[test]
        fn bad_reverse_shares_and_replies_are_refused_by_name() {
            let j = job(preset("dsafempc").unwrap());
            let mut m = reverse_request(crate::header("d1", 3, 0.0), &j, &settings_toml(&j.settings));
            m.settings_toml = "candidates = 8\nno_such_setting = 1\n".into();
            let e = ReverseJob::try_from(&m).err().unwrap().to_string();
            assert!(e.contains("no_such_setting"), "{e}");
            let mut m = reverse_request(crate::header("d1", 3, 0.0), &j, &settings_toml(&j.settings));
            m.target = vec![f64::NAN, 1.0];
            let e = ReverseJob::try_from(&m).err().unwrap().to_string();
            assert!(e.contains("target"), "{e}");
            // A reply one candidate short, and one whose projected candidate
            // has no projection.
            let d = j.len();
            let outcome = ShardOutcome {
                x: vec![0.0; 2 * d],
                distance: vec![0.0; 2],
                safe: vec![true; 2],
                last: vec![None, None],
                projected_last: vec![false; 2],
                ..Default::default()
            };
            let mut r = reverse_reply(None, &outcome, 1.0);
            r.distance.pop();
            let e = reverse_outcome(&r, &j.problem, 2, d).err().unwrap().to_string();
            assert!(e.contains("reply.distance"), "{e}");
            let mut r = reverse_reply(None, &outcome, 1.0);
            r.projected_last[1] = true;
            let e = reverse_outcome(&r, &j.problem, 2, d).err().unwrap().to_string();
            assert!(e.contains("candidate 1"), "{e}");
            // A last projection of another step (dt), a negative distance.
            let mut r = reverse_reply(None, &outcome, 1.0);
            let mut t = Trajectory::straight_line(&[1.0, 5.0], &[9.0, 5.0], j.problem.horizon, 0.2, 1.0);
            t.dt = 0.2;
            r.last[0] = (&t).into();
            let e = reverse_outcome(&r, &j.problem, 2, d).err().unwrap().to_string();
            assert!(e.contains("dt 0.2"), "{e}");
            let mut r = reverse_reply(None, &outcome, 1.0);
            r.distance[0] = -1.0;
            let e = reverse_outcome(&r, &j.problem, 2, d).err().unwrap().to_string();
            assert!(e.contains("below zero"), "{e}");
            // Without a projection a candidate is not safe, whatever it says.
            let r = reverse_reply(None, &outcome, 1.0);
            let o = reverse_outcome(&r, &j.problem, 2, d).unwrap();
            assert_eq!(o.safe, vec![false, false]);
        }
    }
}
#[cfg(feature = "reverse")]
pub use reverse::{
    reverse_job, reverse_job_drawing, reverse_outcome, reverse_reply, reverse_request, reverse_request_of,
    settings_from_toml, settings_toml,
};
