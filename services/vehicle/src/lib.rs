//! `petrel-vehicle-sim`: a MAVLink autopilot stand-in for testing the edge
//! without a drone. It behaves as PX4 does where the edge depends on it:
//!
//! - a `HEARTBEAT` at 1 Hz with PX4's mode in `custom_mode` (main mode in
//!   bits 16-23, sub mode in bits 24-31) and the armed flag in `base_mode`;
//! - `LOCAL_POSITION_NED` at 50 Hz;
//! - offboard (`MAV_CMD_DO_SET_MODE`, custom main mode 6) is refused unless
//!   velocity setpoints have streamed for at least 1 s; hold is AUTO/LOITER
//!   (main 4, sub 3), the mode it starts in and falls back to;
//! - `MAV_CMD_COMPONENT_ARM_DISARM` arms and disarms; every command is
//!   answered with a `COMMAND_ACK`;
//! - armed in offboard it flies the latest `SET_POSITION_TARGET_LOCAL_NED`
//!   velocity with a first-order response (time constant `tau`), elsewhere
//!   it brakes to a hover the same way;
//! - setpoints stopping for `COM_OF_LOSS_T` (default 1 s) in offboard is the
//!   failsafe: it switches to hold.
//!
//! It is stricter than PX4 in one place: it flies only velocity setpoints in
//! `MAV_FRAME_LOCAL_NED` with the type mask 0x0DC7 (position, acceleration
//! and yaw ignored), what Petrel's edge must send; anything else is refused
//! and counted. Its MAVLink codec is its own ([`wire`]).
//!
//! Like PX4 SITL it sends to the companion's port (`--connect`, default
//! 127.0.0.1:14540) and answers whoever writes to its own socket.

pub mod wire;

use anyhow::{Context, Result};
use petrel_service::Shutdown;
use serde::Serialize;
use std::net::SocketAddr;
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;
use tokio::sync::watch;
use wire::{CommandLong, Frame};

/// PX4's custom main modes used here.
pub const PX4_MAIN_AUTO: u8 = 4;
pub const PX4_SUB_LOITER: u8 = 3;
pub const PX4_MAIN_OFFBOARD: u8 = 6;
/// `MAV_CMD_DO_SET_MODE`, `MAV_CMD_COMPONENT_ARM_DISARM`.
pub const CMD_DO_SET_MODE: u16 = 176;
pub const CMD_ARM_DISARM: u16 = 400;
/// `MAV_RESULT`.
pub const RESULT_ACCEPTED: u8 = 0;
pub const RESULT_TEMPORARILY_REJECTED: u8 = 1;
pub const RESULT_DENIED: u8 = 2;
pub const RESULT_UNSUPPORTED: u8 = 3;
/// `MAV_FRAME_LOCAL_NED` and the velocity-only type mask.
pub const FRAME_LOCAL_NED: u8 = 1;
pub const VELOCITY_ONLY_MASK: u16 = 0x0DC7;
/// `MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`, `MAV_MODE_FLAG_SAFETY_ARMED`.
pub const MODE_FLAG_CUSTOM: u8 = 1;
pub const MODE_FLAG_ARMED: u8 = 128;

#[derive(Clone, Debug)]
pub struct VehicleConfig {
    /// Where the companion (the edge) listens.
    pub connect: SocketAddr,
    /// This vehicle's own socket.
    pub bind: SocketAddr,
    pub start_ned: [f64; 3],
    /// First-order velocity response time constant (s).
    pub tau: f64,
    /// `COM_OF_LOSS_T`: setpoints missing this long (s) in offboard -> hold.
    pub offboard_loss: f64,
    /// Refuse every offboard request (a vehicle whose mode switch is locked).
    pub refuse_offboard: bool,
    pub sysid: u8,
    pub position_hz: f64,
}

impl Default for VehicleConfig {
    fn default() -> Self {
        VehicleConfig {
            connect: "127.0.0.1:14540".parse().expect("static address"),
            bind: "127.0.0.1:0".parse().expect("static address"),
            start_ned: [0.0; 3],
            tau: 0.15,
            offboard_loss: 1.0,
            refuse_offboard: false,
            sysid: 1,
            position_hz: 50.0,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FlightMode {
    Hold,
    Offboard,
}

/// What the vehicle is doing, for tests and the event log.
#[derive(Clone, Debug, Serialize)]
pub struct VehicleStatus {
    pub mode: FlightMode,
    pub armed: bool,
    pub position_ned: [f64; 3],
    pub velocity_ned: [f64; 3],
    pub setpoints_accepted: u64,
    pub setpoints_refused: u64,
    /// Why the last setpoint was refused.
    pub last_refusal: Option<String>,
    pub offboard_refusals: u64,
    pub failsafes: u64,
    /// The address of the companion that last wrote to the vehicle.
    pub companion: Option<String>,
}

struct Vehicle {
    c: VehicleConfig,
    s: VehicleStatus,
    started: Instant,
    setpoint: [f64; 3],
    last_setpoint: Option<Instant>,
    stream_since: Option<Instant>,
    seq: u8,
}

/// A gap longer than this breaks the setpoint stream (PX4 needs > 2 Hz).
const STREAM_GAP: Duration = Duration::from_millis(500);
/// Offboard needs the stream to have lasted this long.
const STREAM_BEFORE_OFFBOARD: Duration = Duration::from_secs(1);

fn event(what: &str, status: &VehicleStatus, t: f64) {
    let line = serde_json::json!({ "t": t, "event": what, "mode": status.mode, "armed": status.armed });
    tracing::info!(target: "petrel_vehicle", "{line}");
}

impl Vehicle {
    fn t(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    fn frame(&mut self, msgid: u32, payload: &[u8]) -> Vec<u8> {
        self.seq = self.seq.wrapping_add(1);
        wire::encode(self.seq, self.c.sysid, 1, msgid, payload)
    }

    fn heartbeat(&mut self) -> Vec<u8> {
        let (main, sub) = match self.s.mode {
            FlightMode::Hold => (PX4_MAIN_AUTO, PX4_SUB_LOITER),
            FlightMode::Offboard => (PX4_MAIN_OFFBOARD, 0),
        };
        let custom = ((main as u32) << 16) | ((sub as u32) << 24);
        let base = MODE_FLAG_CUSTOM | if self.s.armed { MODE_FLAG_ARMED } else { 0 };
        // MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, MAV_STATE_ACTIVE / STANDBY.
        let state = if self.s.armed { 4 } else { 3 };
        let p = wire::heartbeat(custom, 2, 12, base, state);
        self.frame(wire::HEARTBEAT, &p)
    }

    fn position(&mut self) -> Vec<u8> {
        let f = |v: [f64; 3]| v.map(|x| x as f32);
        let p = wire::local_position_ned((self.t() * 1e3) as u32, f(self.s.position_ned), f(self.s.velocity_ned));
        self.frame(wire::LOCAL_POSITION_NED, &p)
    }

    fn set_mode(&mut self, mode: FlightMode, why: &str) {
        if self.s.mode != mode {
            self.s.mode = mode;
            event(why, &self.s, self.t());
        }
    }

    /// Integrates over `h` seconds and applies the failsafe.
    fn advance(&mut self, h: f64, now: Instant) {
        if self.s.mode == FlightMode::Offboard {
            let lost = self
                .last_setpoint
                .is_none_or(|t| now.duration_since(t).as_secs_f64() > self.c.offboard_loss);
            if lost {
                self.s.failsafes += 1;
                self.set_mode(FlightMode::Hold, "failsafe: offboard setpoints lost, holding");
            }
        }
        let target = if self.s.mode == FlightMode::Offboard && self.s.armed {
            self.setpoint
        } else {
            [0.0; 3]
        };
        let a = 1.0 - (-h / self.c.tau).exp();
        for i in 0..3 {
            let v0 = self.s.velocity_ned[i];
            let v1 = v0 + a * (target[i] - v0);
            self.s.position_ned[i] += 0.5 * (v0 + v1) * h;
            self.s.velocity_ned[i] = v1;
        }
    }

    fn on_setpoint(&mut self, payload: &[u8], now: Instant) {
        let sp = wire::set_position_target_local_ned(payload);
        let refusal = if sp.target_system != self.c.sysid && sp.target_system != 0 {
            Some(format!(
                "target_system {} is not this vehicle ({})",
                sp.target_system, self.c.sysid
            ))
        } else if sp.coordinate_frame != FRAME_LOCAL_NED {
            Some(format!(
                "coordinate_frame {} (expected MAV_FRAME_LOCAL_NED = 1)",
                sp.coordinate_frame
            ))
        } else if sp.type_mask != VELOCITY_ONLY_MASK {
            Some(format!(
                "type_mask {:#06x} (expected {VELOCITY_ONLY_MASK:#06x}: velocity only)",
                sp.type_mask
            ))
        } else if sp.velocity.iter().any(|v| !v.is_finite()) {
            Some("a velocity that is not a finite number".to_string())
        } else {
            None
        };
        if let Some(r) = refusal {
            if self.s.last_refusal.as_deref() != Some(r.as_str()) {
                tracing::warn!("refusing a setpoint: {r}");
            }
            self.s.setpoints_refused += 1;
            self.s.last_refusal = Some(r);
            return;
        }
        if self.last_setpoint.is_none_or(|t| now.duration_since(t) > STREAM_GAP) {
            self.stream_since = Some(now);
        }
        self.last_setpoint = Some(now);
        self.setpoint = sp.velocity.map(|v| v as f64);
        self.s.setpoints_accepted += 1;
    }

    /// The `MAV_RESULT` of a command.
    fn on_command(&mut self, c: &CommandLong, now: Instant) -> u8 {
        match c.command {
            CMD_DO_SET_MODE => {
                let main = c.params[1].round() as i64;
                let custom = (c.params[0] as i64) & MODE_FLAG_CUSTOM as i64 != 0;
                if !custom {
                    return RESULT_UNSUPPORTED;
                }
                match main {
                    m if m == PX4_MAIN_OFFBOARD as i64 => {
                        let streaming = self.last_setpoint.is_some_and(|t| now.duration_since(t) <= STREAM_GAP)
                            && self
                                .stream_since
                                .is_some_and(|t| now.duration_since(t) >= STREAM_BEFORE_OFFBOARD);
                        if self.c.refuse_offboard {
                            self.s.offboard_refusals += 1;
                            RESULT_DENIED
                        } else if !streaming {
                            self.s.offboard_refusals += 1;
                            tracing::warn!("offboard refused: setpoints have not streamed for 1 s");
                            RESULT_TEMPORARILY_REJECTED
                        } else {
                            self.set_mode(FlightMode::Offboard, "mode: offboard");
                            RESULT_ACCEPTED
                        }
                    }
                    m if m == PX4_MAIN_AUTO as i64 => {
                        self.set_mode(FlightMode::Hold, "mode: hold");
                        RESULT_ACCEPTED
                    }
                    _ => RESULT_UNSUPPORTED,
                }
            }
            CMD_ARM_DISARM => {
                let arm = c.params[0] >= 0.5;
                if self.s.armed != arm {
                    self.s.armed = arm;
                    event(if arm { "armed" } else { "disarmed" }, &self.s, self.t());
                }
                RESULT_ACCEPTED
            }
            _ => RESULT_UNSUPPORTED,
        }
    }
}

/// Runs the vehicle until `shutdown`; `status` carries what it does.
pub async fn run(config: VehicleConfig, shutdown: Shutdown, status: watch::Sender<VehicleStatus>) -> Result<()> {
    let socket = UdpSocket::bind(config.bind)
        .await
        .with_context(|| format!("while binding {}", config.bind))?;
    tracing::info!(
        "vehicle {} on {}, sending to {}",
        config.sysid,
        socket.local_addr()?,
        config.connect
    );
    let mut v = Vehicle {
        s: VehicleStatus::at(config.start_ned),
        c: config,
        started: Instant::now(),
        setpoint: [0.0; 3],
        last_setpoint: None,
        stream_since: None,
        seq: 0,
    };
    let mut peer = v.c.connect;
    let mut position_tick = tokio::time::interval(Duration::from_secs_f64(1.0 / v.c.position_hz));
    let mut heartbeat_tick = tokio::time::interval(Duration::from_secs(1));
    let mut last = Instant::now();
    let mut buf = vec![0u8; 2048];
    loop {
        tokio::select! {
            _ = shutdown.wait() => break,
            _ = heartbeat_tick.tick() => {
                let f = v.heartbeat();
                // A companion not yet listening is not an error.
                let _ = socket.send_to(&f, peer).await;
            }
            _ = position_tick.tick() => {
                let now = Instant::now();
                v.advance(now.duration_since(last).as_secs_f64(), now);
                last = now;
                let f = v.position();
                let _ = socket.send_to(&f, peer).await;
                status.send_replace(v.s.clone());
            }
            r = socket.recv_from(&mut buf) => {
                let Ok((n, from)) = r else { continue };
                peer = from;
                v.s.companion = Some(from.to_string());
                let now = Instant::now();
                for f in wire::decode_all(&buf[..n]) {
                    match f {
                        Ok(Frame { msgid: wire::SET_POSITION_TARGET_LOCAL_NED, payload, .. }) => v.on_setpoint(&payload, now),
                        Ok(Frame { msgid: wire::COMMAND_LONG, payload, sysid, compid }) => {
                            let c = wire::command_long(&payload);
                            if c.target_system != v.c.sysid && c.target_system != 0 {
                                continue;
                            }
                            let result = v.on_command(&c, now);
                            let ack = wire::command_ack(c.command, result, sysid, compid);
                            let f = v.frame(wire::COMMAND_ACK, &ack);
                            let _ = socket.send_to(&f, peer).await;
                        }
                        Ok(_) => {}
                        Err(e) => tracing::debug!("ignoring a frame: {e}"),
                    }
                }
                status.send_replace(v.s.clone());
            }
        }
    }
    Ok(())
}

impl VehicleStatus {
    /// On the ground at `start_ned`: hold, disarmed, nothing received.
    pub fn at(start_ned: [f64; 3]) -> Self {
        VehicleStatus {
            mode: FlightMode::Hold,
            armed: false,
            position_ned: start_ned,
            velocity_ned: [0.0; 3],
            setpoints_accepted: 0,
            setpoints_refused: 0,
            last_refusal: None,
            offboard_refusals: 0,
            failsafes: 0,
            companion: None,
        }
    }
}

/// A new status channel for [`run`].
pub fn status_channel(start_ned: [f64; 3]) -> (watch::Sender<VehicleStatus>, watch::Receiver<VehicleStatus>) {
    watch::channel(VehicleStatus::at(start_ned))
}
