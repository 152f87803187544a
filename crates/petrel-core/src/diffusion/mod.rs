//! The conditional diffusion model (DESIGN §1): a DDPM over normalised
//! trajectory windows in the canonical frame, conditioned on the goal, the
//! current position in-painted; its training; and the guided samplers.
//!
//! The planner's modules, in the order of the loop: `settings` and `presets`
//! (what each row of Table I sets), `planner` (the loop), `schedule` (the
//! reverse-step updates), `guidance`, `codec` (the frame edges), `select`.
//! Arrows run from `planner` to the others, never back.

pub mod codec;
pub mod fast;
pub mod frame;
pub mod guidance;
pub mod model;
pub mod planner;
pub mod presets;
pub mod schedule;
pub mod select;
pub mod settings;
pub mod shard;
pub mod train;

pub use frame::{Frame, Layout, Normalizer};
pub use model::{DenoiserConfig, DiffusionModel, ModelError, ModelManifest};
pub use schedule::{CosineSchedule, NoiseSchedule};
