//! The conditional diffusion model (DESIGN §1): a DDPM over normalised
//! trajectory windows in the canonical frame, conditioned on the goal, the
//! current position in-painted; its training; and the guided samplers.

pub mod fast;
pub mod frame;
pub mod model;
pub mod planner;
pub mod schedule;
pub mod train;

pub use frame::{Frame, Layout, Normalizer};
pub use model::{DenoiserConfig, DiffusionModel, ModelError, ModelManifest};
pub use schedule::{CosineSchedule, NoiseSchedule};
