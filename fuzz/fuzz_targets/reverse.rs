//! The reverse-process share's wire conversions on arbitrary bytes, as a
//! projection replica and the sampler meet them: the first byte picks the
//! message, the rest is the payload. A `ReverseRequest` is decoded, its
//! settings read from their TOML (validated), turned into a job and the
//! job's shape checked (`ReverseJob::check`, what the replica runs before
//! it asks its model); a `ReverseReply` is read back against a share of
//! the fixed problem below. No input may panic; what is accepted holds what
//! the conversions promise.
#![no_main]

use libfuzzer_sys::fuzz_target;
use petrel_msgs::pb;

#[path = "fixtures.rs"]
mod fixtures;
use fixtures::problem;

fuzz_target!(|data: &[u8]| {
    let [kind, payload @ ..] = data else { return };
    if kind % 2 == 0 {
        let Ok(req) = petrel_msgs::decode::<pb::ReverseRequest>(payload) else {
            return;
        };
        let Ok(settings) = petrel_msgs::settings_from_toml(&req.settings_toml) else {
            return;
        };
        assert!(settings.validate().is_ok(), "settings read back invalid");
        let Ok(job) = petrel_msgs::reverse_job(&req, settings) else {
            return;
        };
        assert!(
            job.position.len() == job.problem.dim && job.target.len() == job.problem.dim,
            "a job of another dimension than its problem"
        );
        if job.check(job.len(), job.problem.dim).is_ok() {
            assert!(
                job.x.len() == job.rows * job.len()
                    && job.noise.len() == job.settings.steps * job.x.len()
                    && job.x.iter().chain(&job.noise).all(|v| v.is_finite()),
                "a checked job broke its promise"
            );
        }
    } else {
        let Ok(m) = petrel_msgs::decode::<pb::ReverseReply>(payload) else {
            return;
        };
        let p = problem(2);
        let rows = payload.first().map_or(1, |b| 1 + *b as usize % 3);
        if let Ok(o) = petrel_msgs::reverse_outcome(&m, &p, rows, 4) {
            assert!(
                o.x.len() == rows * 4
                    && o.safe.len() == rows
                    && o.distance.iter().all(|d| d.is_finite() && *d >= 0.0)
                    && o.last.iter().flatten().all(|t| t.dim == 2 && t.horizon == 2),
                "an accepted reply broke its promise"
            );
        }
    }
});
