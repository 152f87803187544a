//! Petrel's services on a Zenoh bus (DESIGN §4), each a library
//! `run(session, config, shutdown)` wrapped by a thin binary: the
//! state-estimation relay, the obstacle tracker, the projection replicas, the
//! edge controller, the simulator and the operator tools. The planning code is
//! the core's; nothing here forks it. This crate links neither the diffusion
//! model nor candle (the sampler lives in `petrel-sampler`), so the edge
//! binary can run on the drone.

pub mod common;
pub mod ctl;
pub mod edge;
pub mod projector;
pub mod relay;
pub mod sim;
pub mod tracker;

pub use common::{open, Shutdown, ShutdownTrigger, Stats, ZenohArgs};
