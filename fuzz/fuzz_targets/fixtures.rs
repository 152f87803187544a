//! What the fuzz targets share (included by path, not a target itself).

use petrel_msgs::pb;

/// A valid planning problem of `dim` dimensions, horizon 2, no keep-outs,
/// for the replies read back against one.
pub fn problem(dim: usize) -> petrel_core::problem::PlanningProblem {
    let m = pb::PlanningProblem {
        dim: dim as u32,
        horizon: 2,
        dt: 0.1,
        u_max: 1.0,
        p0: vec![0.0; dim],
        goal: vec![1.0; dim],
        bounds_min: vec![-5.0; dim],
        bounds_max: vec![5.0; dim],
        keepouts: Vec::new(),
    };
    (&m).try_into().expect("a valid problem")
}
