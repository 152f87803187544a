//! Every key expression of the bus (DESIGN §4), in one place, as zenoh's
//! typed key formats (`kedefine!`): one formatter and one `parse` per key, so
//! no service builds or splits a key by hand. `<d>` is the drone id; the
//! README's table lists them.

use zenoh::key_expr::format::{kedefine, keformat};
use zenoh::key_expr::{keyexpr, OwnedKeyExpr};

// The formats (the macro takes no doc comments):
kedefine!(
    // `petrel/<d>/state/raw`: edge or simulator -> relay (DroneState).
    pub state_raw_format: "petrel/${drone:*}/state/raw",
    // `petrel/<d>/state`: relay -> sampler, edge (StateEstimate).
    pub state_format: "petrel/${drone:*}/state",
    // `petrel/<d>/obstacles/detections`: sensors or simulator -> tracker (Detections).
    pub detections_format: "petrel/${drone:*}/obstacles/detections",
    // `petrel/<d>/obstacles`: tracker -> sampler, edge (ObstacleForecast).
    pub obstacles_format: "petrel/${drone:*}/obstacles",
    // `petrel/<d>/goal`: operator -> sampler (Goal).
    pub goal_format: "petrel/${drone:*}/goal",
    // `petrel/<d>/goal/set` queryable: an operator sets the goal (Goal) and
    // the sampler answers: accepted, or refused with the reason.
    pub goal_set_format: "petrel/${drone:*}/goal/set",
    // `petrel/<d>/goal/active`: sampler -> edge (Goal), the goal it plans to;
    // the edge keeps it and answers queries on it (a restarted sampler asks).
    pub goal_active_format: "petrel/${drone:*}/goal/active",
    // `petrel/<d>/plan`: sampler -> edge (Plan).
    pub plan_format: "petrel/${drone:*}/plan",
    // `petrel/<d>/cmd`: edge -> vehicle or simulator (VelocityCommand).
    pub cmd_format: "petrel/${drone:*}/cmd",
    // `petrel/<d>/edge/resume` queryable: an operator resumes a link that lost its autopilot.
    pub edge_resume_format: "petrel/${drone:*}/edge/resume",
    // `petrel/<d>/status/<service>` queryable (Status).
    pub status_format: "petrel/${drone:*}/status/${service:*}",
    // `petrel/svc/projector/<id>` queryable (ProjectRequest -> ProjectReply).
    pub projector_format: "petrel/svc/projector/${id:*}",
    // `petrel/svc/projector/<id>/reverse` queryable (ReverseRequest ->
    // ReverseReply): a share of a planning call's whole reverse process.
    pub reverse_format: "petrel/svc/projector/${id:*}/reverse",
    // `petrel/alive/<service>/<id>` liveliness token.
    pub alive_format: "petrel/alive/${service:*}/${id:*}",
);

/// A drone id is one key chunk: no `/`, `*`, `$`, `?` or `#`, not empty.
pub fn valid_drone_id(d: &str) -> bool {
    !d.is_empty() && !d.contains(['/', '*', '$', '?', '#'])
}

/// A formatted key. An id that is not one key chunk (every binary checks its
/// drone id at start, see [`valid_drone_id`]) cannot give a key: the formatter
/// refuses it, and this panics naming the id.
fn formatted(result: Result<OwnedKeyExpr, impl std::fmt::Display>, what: &str, id: &str) -> String {
    match result {
        Ok(k) => k.to_string(),
        Err(e) => panic!("id `{id}` cannot make the {what} key: {e}"),
    }
}

macro_rules! drone_key {
    ($(#[$doc:meta])* $name:ident, $format:ident) => {
        $(#[$doc])*
        pub fn $name(d: &str) -> String {
            formatted(keformat!($format::formatter(), drone = d), stringify!($name), d)
        }
    };
}

drone_key!(
    /// `petrel/<d>/state/raw`.
    state_raw,
    state_raw_format
);
drone_key!(
    /// `petrel/<d>/state`.
    state,
    state_format
);
drone_key!(
    /// `petrel/<d>/obstacles/detections`.
    detections,
    detections_format
);
drone_key!(
    /// `petrel/<d>/obstacles`.
    obstacles,
    obstacles_format
);
drone_key!(
    /// `petrel/<d>/goal`.
    goal,
    goal_format
);
drone_key!(
    /// `petrel/<d>/goal/set`.
    goal_set,
    goal_set_format
);
drone_key!(
    /// `petrel/<d>/goal/active`.
    goal_active,
    goal_active_format
);
drone_key!(
    /// `petrel/<d>/plan`.
    plan,
    plan_format
);
drone_key!(
    /// `petrel/<d>/cmd`.
    cmd,
    cmd_format
);

drone_key!(
    /// `petrel/<d>/edge/resume`.
    edge_resume,
    edge_resume_format
);

/// `petrel/<d>/status/<service>`; query `petrel/<d>/status/**` for all.
pub fn status(d: &str, service: &str) -> String {
    formatted(keformat!(status_format::formatter(), drone = d, service), "status", d)
}

/// `petrel/svc/projector/<id>`.
pub fn projector(id: &str) -> String {
    formatted(keformat!(projector_format::formatter(), id), "projector", id)
}

/// `petrel/svc/projector/<id>/reverse`.
pub fn reverse(id: &str) -> String {
    formatted(keformat!(reverse_format::formatter(), id), "reverse", id)
}

/// `petrel/alive/<service>/<id>`.
pub fn alive(service: &str, id: &str) -> String {
    formatted(keformat!(alive_format::formatter(), service, id), "alive", id)
}

/// Every drone's state estimate: `petrel/*/state` (a fleet's trackers
/// forecast the other drones from them).
pub const ALL_STATES: &str = "petrel/*/state";

/// Every live projector: `petrel/alive/projector/*`.
pub const ALIVE_PROJECTORS: &str = "petrel/alive/projector/*";

/// `(service, id)` of a liveliness key `petrel/alive/<service>/<id>`.
pub fn parse_alive(key: &str) -> Option<(String, String)> {
    let k = keyexpr::new(key).ok()?;
    let p = alive_format::parse(k).ok()?;
    Some((p.service().to_string(), p.id().to_string()))
}

/// What a key of a drone carries, by its format (DESIGN §4's table).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DroneKey {
    StateRaw,
    State,
    Detections,
    Obstacles,
    Goal,
    GoalSet,
    GoalActive,
    Plan,
    Cmd,
    EdgeResume,
    Status,
}

/// Which of a drone's keys `key` is, and the drone's id.
pub fn parse_drone_key(key: &str) -> Option<(DroneKey, String)> {
    let k = keyexpr::new(key).ok()?;
    macro_rules! try_format {
        ($($format:ident => $kind:expr),*) => {
            $(if let Ok(p) = $format::parse(k) {
                return Some(($kind, p.drone().to_string()));
            })*
        };
    }
    try_format!(
        state_raw_format => DroneKey::StateRaw,
        state_format => DroneKey::State,
        detections_format => DroneKey::Detections,
        obstacles_format => DroneKey::Obstacles,
        goal_format => DroneKey::Goal,
        goal_set_format => DroneKey::GoalSet,
        goal_active_format => DroneKey::GoalActive,
        plan_format => DroneKey::Plan,
        cmd_format => DroneKey::Cmd,
        edge_resume_format => DroneKey::EdgeResume,
        status_format => DroneKey::Status
    );
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_design_table() {
        assert_eq!(state_raw("d1"), "petrel/d1/state/raw");
        assert_eq!(state("d1"), "petrel/d1/state");
        assert_eq!(detections("d1"), "petrel/d1/obstacles/detections");
        assert_eq!(obstacles("d1"), "petrel/d1/obstacles");
        assert_eq!(goal("d1"), "petrel/d1/goal");
        assert_eq!(goal_set("d1"), "petrel/d1/goal/set");
        assert_eq!(goal_active("d1"), "petrel/d1/goal/active");
        assert_eq!(plan("d1"), "petrel/d1/plan");
        assert_eq!(cmd("d1"), "petrel/d1/cmd");
        assert_eq!(edge_resume("d1"), "petrel/d1/edge/resume");
        assert_eq!(status("d1", "edge"), "petrel/d1/status/edge");
        assert_eq!(projector("a"), "petrel/svc/projector/a");
        assert_eq!(reverse("a"), "petrel/svc/projector/a/reverse");
        assert_eq!(alive("projector", "a"), "petrel/alive/projector/a");
        assert!(valid_drone_id("drone-7") && !valid_drone_id("a/b") && !valid_drone_id(""));
    }

    #[test]
    fn keys_parse_back_to_what_made_them() {
        assert_eq!(
            parse_alive(&alive("projector", "r2")),
            Some(("projector".into(), "r2".into()))
        );
        assert_eq!(parse_alive("petrel/alive/projector"), None);
        assert_eq!(parse_alive("petrel/d1/plan"), None);
        for (key, kind) in [
            (state_raw("x"), DroneKey::StateRaw),
            (state("x"), DroneKey::State),
            (detections("x"), DroneKey::Detections),
            (obstacles("x"), DroneKey::Obstacles),
            (goal("x"), DroneKey::Goal),
            (goal_set("x"), DroneKey::GoalSet),
            (goal_active("x"), DroneKey::GoalActive),
            (plan("x"), DroneKey::Plan),
            (cmd("x"), DroneKey::Cmd),
            (edge_resume("x"), DroneKey::EdgeResume),
            (status("x", "sim"), DroneKey::Status),
        ] {
            assert_eq!(parse_drone_key(&key), Some((kind, "x".to_string())), "{key}");
        }
        assert_eq!(parse_drone_key("petrel/svc/projector/a"), None);
        assert_eq!(parse_drone_key("petrel/x/unknown"), None);
    }

    #[test]
    #[should_panic(expected = "cannot make the plan key")]
    fn a_drone_id_of_two_chunks_cannot_make_a_key() {
        plan("a/b");
    }
}
