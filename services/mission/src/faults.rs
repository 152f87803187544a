//! Faults injected into the embedded mission (`petrel run --fault SPEC`):
//! what is done to the services at which time, and what the system did
//! about it (the edge braking, plans resuming).
//!
//! A spec is `KIND@T` or `KIND@T+D` (seconds since the simulator's first
//! step, wall time: use them with `--pace realtime`), or `loss=P`:
//! - `kill-projector@T`: projection replica 0 is killed (no clean undeclaration);
//! - `kill-sampler@T`, `restart-sampler@T`: the sampler is killed (and a new one started);
//! - `restart-router@T+D`: the in-process router is down for D seconds;
//! - `freeze-state@T+D`: the relay receives no raw state for D seconds;
//! - `drop-detections@T+D`: the tracker receives no detections for D seconds;
//! - `loss=P`: each message a service takes in is dropped with probability
//!   P (seeded by the trial), for the whole mission — but the edge's
//!   commands to the vehicle, which go over the drone's own link when
//!   deployed (the simulator takes them from the bus only because it is
//!   embedded).

use petrel_msgs::{keys, pb};
use serde::Serialize;
use std::fmt;
use std::str::FromStr;

/// What a fault does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    KillProjector,
    KillSampler,
    RestartSampler,
    RestartRouter,
    FreezeState,
    DropDetections,
}

impl FaultKind {
    const ALL: [(&'static str, FaultKind, bool); 6] = [
        ("kill-projector", FaultKind::KillProjector, false),
        ("kill-sampler", FaultKind::KillSampler, false),
        ("restart-sampler", FaultKind::RestartSampler, false),
        ("restart-router", FaultKind::RestartRouter, true),
        ("freeze-state", FaultKind::FreezeState, true),
        ("drop-detections", FaultKind::DropDetections, true),
    ];

    fn name(self) -> &'static str {
        Self::ALL.iter().find(|(_, k, _)| *k == self).map_or("?", |(n, _, _)| n)
    }
}

/// One timed fault.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Fault {
    pub kind: FaultKind,
    /// Seconds after the first step.
    pub at: f64,
    /// How long it lasts (the faults that end).
    pub duration: Option<f64>,
}

/// A parsed `--fault`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FaultSpec {
    Timed(Fault),
    Loss(f64),
}

/// What is wrong with a `--fault`.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("--fault `{spec}`: {why} (KIND@T, KIND@T+D or loss=P; kinds: kill-projector, kill-sampler, restart-sampler, restart-router@T+D, freeze-state@T+D, drop-detections@T+D)")]
pub struct FaultError {
    pub spec: String,
    pub why: String,
}

impl FromStr for FaultSpec {
    type Err = FaultError;
    fn from_str(spec: &str) -> Result<FaultSpec, FaultError> {
        let err = |why: &str| FaultError {
            spec: spec.to_string(),
            why: why.to_string(),
        };
        let seconds = |s: &str, what: &str| -> Result<f64, FaultError> {
            s.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .ok_or_else(|| err(&format!("{what} `{s}` is not a non-negative number of seconds")))
        };
        if let Some(p) = spec.strip_prefix("loss=") {
            let p: f64 = p.parse().map_err(|_| err("the loss is not a number"))?;
            if !(0.0..1.0).contains(&p) {
                return Err(err("the loss must be in [0, 1)"));
            }
            return Ok(FaultSpec::Loss(p));
        }
        let (name, when) = spec.split_once('@').ok_or_else(|| err("no @T"))?;
        let &(_, kind, lasts) = FaultKind::ALL
            .iter()
            .find(|(n, _, _)| *n == name)
            .ok_or_else(|| err(&format!("unknown fault `{name}`")))?;
        let (at, duration) = match when.split_once('+') {
            Some((t, d)) => (seconds(t, "the time")?, Some(seconds(d, "the duration")?)),
            None => (seconds(when, "the time")?, None),
        };
        match (lasts, duration) {
            (true, None) => Err(err(&format!("{name} lasts: give its duration, {name}@T+D"))),
            (false, Some(_)) => Err(err(&format!("{name} does not last: {name}@T"))),
            _ => Ok(FaultSpec::Timed(Fault { kind, at, duration })),
        }
    }
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.duration {
            Some(d) => write!(f, "{}@{}+{}", self.kind.name(), self.at, d),
            None => write!(f, "{}@{}", self.kind.name(), self.at),
        }
    }
}

/// Something that happened: a fault applied or ended, or what the system did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FaultEvent {
    /// Seconds after the first step.
    pub t: f64,
    pub what: String,
}

/// The keys a fault blocks at the services' intake.
pub(crate) fn blocked_key(kind: FaultKind, drone: &str) -> Option<String> {
    match kind {
        FaultKind::FreezeState => Some(keys::state_raw(drone)),
        FaultKind::DropDetections => Some(keys::detections(drone)),
        _ => None,
    }
}

/// Watches the edge's commands: a brake (hover) and its reason, and when
/// it flies again, as events.
#[derive(Default)]
pub(crate) struct BrakeWatch {
    hovering: bool,
}

impl BrakeWatch {
    pub(crate) fn command(&mut self, bytes: &[u8], t: f64) -> Option<FaultEvent> {
        let c: pb::VelocityCommand = petrel_msgs::decode(bytes).ok()?;
        if c.hover == self.hovering {
            return None;
        }
        self.hovering = c.hover;
        Some(FaultEvent {
            t,
            what: if c.hover {
                format!("edge braked: {}", c.reason)
            } else {
                "edge flying the plan again".to_string()
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_name_what_is_wrong() {
        assert_eq!(
            "restart-router@4+2".parse::<FaultSpec>(),
            Ok(FaultSpec::Timed(Fault {
                kind: FaultKind::RestartRouter,
                at: 4.0,
                duration: Some(2.0)
            }))
        );
        assert_eq!("loss=0.2".parse::<FaultSpec>(), Ok(FaultSpec::Loss(0.2)));
        assert_eq!(
            "kill-projector@3".parse::<FaultSpec>().map(|f| match f {
                FaultSpec::Timed(f) => f.to_string(),
                FaultSpec::Loss(_) => String::new(),
            }),
            Ok("kill-projector@3".to_string())
        );
        for (bad, says) in [
            ("freeze-state@3", "give its duration"),
            ("kill-sampler@3+1", "does not last"),
            ("melt@3", "unknown fault `melt`"),
            ("kill-sampler", "no @T"),
            ("kill-sampler@-1", "not a non-negative"),
            ("loss=1.5", "[0, 1)"),
            ("freeze-state@2+nan", "the duration"),
        ] {
            let e = bad.parse::<FaultSpec>().unwrap_err().to_string();
            assert!(e.contains(says) && e.contains(bad), "{bad}: {e}");
        }
    }

    #[test]
    fn brakes_are_reported_once_each() {
        let cmd = |hover: bool| {
            petrel_msgs::encode(&pb::VelocityCommand {
                header: None,
                velocity: vec![0.0, 0.0],
                hover,
                reason: if hover { "stale plan".into() } else { String::new() },
            })
        };
        let mut w = BrakeWatch::default();
        assert!(w.command(&cmd(false), 0.0).is_none());
        assert_eq!(w.command(&cmd(true), 1.0).unwrap().what, "edge braked: stale plan");
        assert!(w.command(&cmd(true), 1.1).is_none());
        assert!(w.command(&cmd(false), 2.0).unwrap().what.contains("again"));
    }
}
