//! Petrel core: the D-SafeMPC algorithm with no networking.
//!
//! Scenarios and their seeded trials, the simulator, the safety functions of
//! DESIGN §1 (clearance, log-sum-exp `h`, discrete-time CBF/CLF conditions and
//! their analytic control gradients), obstacle prediction, the Clarabel MPC
//! projection (paper eq. 2), the global guide's cost-to-go, the planners and the
//! evaluation harness.

pub mod anytime;
pub mod collect;
#[cfg(feature = "diffusion")]
pub mod diffusion;
pub mod edge;
pub mod eval;
pub mod geometry;
pub mod global_guide;
pub mod guide;
pub mod joystick;
pub mod mpc_only;
pub mod mppi;
pub mod peers;
pub mod planner;
pub mod prediction;
pub mod problem;
pub mod projection;
pub mod qp;
pub mod registry;
pub mod relay;
pub mod rng;
pub mod safety;
pub mod scenario;
pub mod settings;
pub mod sim;
pub mod tracker;
pub mod trajectory;
pub mod vehicle_frame;

pub use planner::{Plan, Planner, PlannerError};
pub use prediction::{ObstacleForecast, ObstaclePredictor, PredictedObstacle};
pub use problem::{Keepout, PlanningProblem};
pub use projection::{ProjectionReport, ProjectionStatus, Projector};
pub use scenario::{Scenario, ScenarioError};
pub use settings::SettingsError;
pub use trajectory::Trajectory;
