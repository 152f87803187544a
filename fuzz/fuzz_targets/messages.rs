//! Every wire message's decoder and validated conversion on arbitrary
//! bytes: the first byte picks the message, the second the mission's
//! dimension, the rest is the payload. No input may panic; a refusal is a
//! `MessageError`, and what is accepted holds what the conversion promises
//! (finite numbers of the mission's dimension).
#![no_main]

use libfuzzer_sys::fuzz_target;
use petrel_msgs::{pb, MessageError};

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn check<T>(r: Result<T, MessageError>, ok: impl FnOnce(&T) -> bool) {
    if let Ok(t) = r {
        assert!(ok(&t), "an accepted message broke its promise");
    }
}

#[path = "fixtures.rs"]
mod fixtures;
use fixtures::problem;

fuzz_target!(|data: &[u8]| {
    let [kind, dim, payload @ ..] = data else { return };
    let dim = 2 + (*dim as usize % 2);
    let d = "d1";
    match kind % 11 {
        0 => check(
            petrel_msgs::decode::<pb::DroneState>(payload).and_then(|m| petrel_msgs::raw_state(&m, d, dim)),
            |s| s.position.len() == dim && finite(&s.position) && finite(&s.velocity),
        ),
        1 => check(
            petrel_msgs::decode::<pb::StateEstimate>(payload).and_then(|m| petrel_msgs::state_estimate(&m, d, dim)),
            |s| s.position.len() == dim && finite(&s.position) && s.age_s.is_finite(),
        ),
        2 => check(
            petrel_msgs::decode::<pb::Detections>(payload).and_then(|m| petrel_msgs::detections(&m, d, dim)),
            |(_, ms)| {
                ms.iter()
                    .all(|m| m.position.len() == dim && finite(&m.position) && m.radius > 0.0)
            },
        ),
        3 => check(
            petrel_msgs::decode::<pb::ObstacleForecast>(payload).and_then(|m| petrel_msgs::forecast(&m, d, dim)),
            |(_, f)| {
                f.dim == dim
                    && f.obstacles
                        .iter()
                        .all(|o| o.centers.len() == (f.horizon + 1) * dim && finite(&o.centers) && finite(&o.sigma))
            },
        ),
        4 => check(
            petrel_msgs::decode::<pb::Goal>(payload).and_then(|m| petrel_msgs::goal(&m, d, dim)),
            |(_, g)| g.len() == dim && finite(g),
        ),
        5 => check(
            petrel_msgs::decode::<pb::Plan>(payload).and_then(|m| petrel_msgs::plan(&m, d, dim)),
            |(_, t, _)| t.dim == dim && finite(&t.positions) && finite(&t.controls),
        ),
        6 => check(
            petrel_msgs::decode::<pb::VelocityCommand>(payload).and_then(|m| petrel_msgs::velocity_command(&m, d, dim)),
            |(_, v)| v.len() == dim && finite(v),
        ),
        7 => check(
            petrel_msgs::decode::<pb::ProjectRequest>(payload).and_then(|m| petrel_msgs::ProjectJob::try_from(&m)),
            |j| {
                (j.warms.is_empty() || j.targets.len() == j.warms.len())
                    && j.targets
                        .iter()
                        .all(|t| t.dim == j.problem.dim && t.horizon == j.problem.horizon)
            },
        ),
        8 => {
            let p = problem(dim);
            let expected = payload.first().map_or(1, |b| *b as usize % 4);
            check(
                petrel_msgs::decode::<pb::ProjectReply>(payload)
                    .and_then(|m| petrel_msgs::project_reply(&m, &p, expected)),
                |rs| rs.len() == expected && rs.iter().all(|r| r.trajectory.dim == dim),
            )
        }
        9 => check(
            petrel_msgs::decode::<pb::PlanningProblem>(payload)
                .and_then(|m| petrel_core::problem::PlanningProblem::try_from(&m).map_err(Into::into)),
            |p| p.p0.len() == p.dim && finite(&p.p0) && finite(&p.goal),
        ),
        _ => check(
            petrel_msgs::decode::<pb::ProjectionSettings>(payload)
                .and_then(|m| petrel_core::projection::ProjectionSettings::try_from(&m).map_err(Into::into)),
            |_| true,
        ),
    }
});
