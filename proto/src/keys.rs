//! Every key expression of the bus (DESIGN §4), in one place; `<d>` is the
//! drone id. The README's table lists them.

/// `petrel/<d>/state/raw`: edge or simulator -> relay (DroneState).
pub fn state_raw(d: &str) -> String {
    format!("petrel/{d}/state/raw")
}
/// `petrel/<d>/state`: relay -> sampler, edge (StateEstimate).
pub fn state(d: &str) -> String {
    format!("petrel/{d}/state")
}
/// `petrel/<d>/obstacles/detections`: sensors or simulator -> tracker (Detections).
pub fn detections(d: &str) -> String {
    format!("petrel/{d}/obstacles/detections")
}
/// `petrel/<d>/obstacles`: tracker -> sampler, edge (ObstacleForecast).
pub fn obstacles(d: &str) -> String {
    format!("petrel/{d}/obstacles")
}
/// `petrel/<d>/goal`: operator -> sampler (Goal).
pub fn goal(d: &str) -> String {
    format!("petrel/{d}/goal")
}
/// `petrel/<d>/plan`: sampler -> edge (Plan).
pub fn plan(d: &str) -> String {
    format!("petrel/{d}/plan")
}
/// `petrel/<d>/cmd`: edge -> vehicle or simulator (VelocityCommand).
pub fn cmd(d: &str) -> String {
    format!("petrel/{d}/cmd")
}
/// `petrel/<d>/status/<service>` queryable (Status); query `petrel/<d>/status/**`.
pub fn status(d: &str, service: &str) -> String {
    format!("petrel/{d}/status/{service}")
}
/// `petrel/svc/projector/<id>` queryable (ProjectRequest -> ProjectReply).
pub fn projector(id: &str) -> String {
    format!("petrel/svc/projector/{id}")
}
/// `petrel/alive/<service>/<id>` liveliness token.
pub fn alive(service: &str, id: &str) -> String {
    format!("petrel/alive/{service}/{id}")
}
/// Every live projector: `petrel/alive/projector/*`.
pub const ALIVE_PROJECTORS: &str = "petrel/alive/projector/*";

/// A drone id is one key chunk: no `/`, `*`, `$`, `?` or `#`, not empty.
pub fn valid_drone_id(d: &str) -> bool {
    !d.is_empty() && !d.contains(['/', '*', '$', '?', '#'])
}

#[cfg(test)]
mod tests {
    #[test]
    fn keys_follow_the_design_table() {
        assert_eq!(super::state_raw("d1"), "petrel/d1/state/raw");
        assert_eq!(super::projector("a"), "petrel/svc/projector/a");
        assert_eq!(super::alive("projector", "a"), "petrel/alive/projector/a");
        assert!(super::valid_drone_id("drone-7") && !super::valid_drone_id("a/b") && !super::valid_drone_id(""));
    }
}
