//! The edge's link to an autopilot over MAVLink (`--vehicle mavlink:<address>`,
//! the `mavlink` crate's `common` dialect and its tokio connection).
//!
//! - The autopilot's `HEARTBEAT` (mode, armed) and `LOCAL_POSITION_NED`
//!   come in; the position goes out on the bus as the drone's raw state
//!   (`petrel/<d>/state/raw`), in Petrel's world frame ([`VehicleFrame`]),
//!   once per control period.
//! - The edge's commands go out as `SET_POSITION_TARGET_LOCAL_NED` velocity
//!   setpoints (`MAV_FRAME_LOCAL_NED`, type mask 0x0DC7: position,
//!   acceleration and yaw ignored) at the setpoint rate; a brake is a zero
//!   velocity. A 2D mission's vertical velocity holds its altitude.
//! - Offboard is entered as PX4 requires: setpoints stream for
//!   `offboard_after` (1 s) first, then `MAV_CMD_DO_SET_MODE` (custom main
//!   mode 6) and, with `arm`, `MAV_CMD_COMPONENT_ARM_DISARM`, each checked by
//!   its `COMMAND_ACK`: a refusal ends the link with an error naming it.
//! - The autopilot's heartbeat missing for more than `heartbeat_timeout`:
//!   no more setpoints, the status says so, and the link resumes only when
//!   an operator asks (`petrel-ctl resume`, the `petrel/<d>/edge/resume`
//!   query) with the heartbeat back.
//! - On stop (SIGTERM included) it asks for hold (AUTO/LOITER) and leaves.

use crate::frame::VehicleFrame;
use anyhow::{anyhow, bail, Context, Result};
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavState, MavType, PositionTargetTypemask,
    COMMAND_LONG_DATA, HEARTBEAT_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::{AsyncMavConnection, MavHeader};
use petrel_msgs::{keys, pb};
use petrel_service::{put, Shutdown, Stats};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};
use zenoh::Session;

/// PX4's custom main modes: AUTO (with sub mode LOITER: hold) and OFFBOARD.
pub const PX4_MAIN_AUTO: u8 = 4;
pub const PX4_SUB_LOITER: u8 = 3;
pub const PX4_MAIN_OFFBOARD: u8 = 6;
/// The velocity-only type mask: x, y, z, ax, ay, az, yaw and yaw rate ignored.
pub const VELOCITY_ONLY: u16 = 0x0DC7;
/// MAV_COMP_ID_ONBOARD_COMPUTER: the component id the edge speaks as.
const COMPANION_COMPONENT: u8 = 191;

#[derive(Clone, Debug)]
pub struct MavlinkConfig {
    /// As the `mavlink` crate writes them: `udpin:`, `udpout:`, `tcpout:`, `serial:<port>:<baud>`.
    pub address: String,
    pub frame: VehicleFrame,
    /// Arm after offboard is accepted.
    pub arm: bool,
    /// Setpoints per second (PX4 needs more than 2).
    pub setpoint_hz: f64,
    /// Raw states per second on the bus (the control rate).
    pub state_hz: f64,
    /// How long setpoints stream before offboard is asked for.
    pub offboard_after: Duration,
    /// The autopilot counts as lost after this long without a heartbeat.
    pub heartbeat_timeout: Duration,
    /// How long to wait for the first heartbeat.
    pub connect_timeout: Duration,
    /// How long to wait for each COMMAND_ACK, and how many tries.
    pub ack_timeout: Duration,
    pub attempts: usize,
    /// 2D: vertical speed per metre of altitude error (1/s), and its bound (m/s).
    pub altitude_gain: f64,
    pub max_climb: f64,
}

impl MavlinkConfig {
    pub fn new(address: &str) -> Self {
        MavlinkConfig {
            address: address.to_string(),
            frame: VehicleFrame::default(),
            arm: false,
            setpoint_hz: 20.0,
            state_hz: 10.0,
            // PX4 wants >= 1 s of setpoints; a margin for the two clocks.
            offboard_after: Duration::from_millis(1200),
            // "Lost" after more than 1 s: 1.5 s, as heartbeats come at 1 Hz and
            // a 1 s limit would trip on their jitter.
            heartbeat_timeout: Duration::from_millis(1500),
            connect_timeout: Duration::from_secs(30),
            ack_timeout: Duration::from_secs(1),
            attempts: 3,
            altitude_gain: 1.0,
            max_climb: 0.5,
        }
    }
}

/// The velocity the edge wants flown (world frame), or none yet.
pub type CommandSlot = watch::Receiver<Option<Vec<f64>>>;

/// The autopilot's last heartbeat.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutopilotState {
    pub main_mode: u8,
    pub sub_mode: u8,
    pub armed: bool,
}

impl AutopilotState {
    pub fn mode_name(&self) -> &'static str {
        match (self.main_mode, self.sub_mode) {
            (PX4_MAIN_OFFBOARD, _) => "offboard",
            (PX4_MAIN_AUTO, PX4_SUB_LOITER) => "hold",
            (PX4_MAIN_AUTO, _) => "auto",
            (1, _) => "manual",
            (2, _) => "altitude",
            (3, _) => "position",
            _ => "other",
        }
    }
}

/// `MAV_RESULT` as the specification names it.
fn result_name(r: MavResult) -> String {
    format!("{r:?}")
}

enum Incoming {
    Heartbeat(u8, u8, AutopilotState),
    Position([f64; 3], [f64; 3]),
    Ack(MavCmd, MavResult),
}

/// What the link is doing (the edge's status shows it as `vehicle`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkPhase {
    /// Streaming setpoints before asking for offboard.
    Streaming,
    /// Offboard (and armed, when asked) accepted: flying the edge's commands.
    Flying,
    /// The autopilot's heartbeat is missing: no setpoints until an operator resumes.
    Lost,
}

impl LinkPhase {
    pub fn name(self) -> &'static str {
        match self {
            LinkPhase::Streaming => "streaming",
            LinkPhase::Flying => "flying",
            LinkPhase::Lost => "autopilot_lost",
        }
    }
}

struct Link {
    conn: Arc<mavlink::AsyncConnection<MavMessage>>,
    header: MavHeader,
    target: (u8, u8),
}

impl Link {
    async fn send(&self, m: &MavMessage) -> Result<()> {
        self.conn
            .send(&self.header, m)
            .await
            .map(|_| ())
            .map_err(|e| anyhow!("sending {}: {e}", mavlink::Message::message_name(m)))
    }

    fn command(&self, command: MavCmd, params: [f32; 7]) -> MavMessage {
        let [param1, param2, param3, param4, param5, param6, param7] = params;
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1,
            param2,
            param3,
            param4,
            param5,
            param6,
            param7,
            command,
            target_system: self.target.0,
            target_component: self.target.1,
            confirmation: 0,
        })
    }

    fn set_mode(&self, main: u8, sub: u8) -> MavMessage {
        let custom = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
        self.command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [custom, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0],
        )
    }

    fn setpoint(&self, ned_velocity: [f64; 3], time_boot_ms: u32) -> MavMessage {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms,
            vx: ned_velocity[0] as f32,
            vy: ned_velocity[1] as f32,
            vz: ned_velocity[2] as f32,
            type_mask: PositionTargetTypemask::from_bits_truncate(VELOCITY_ONLY),
            target_system: self.target.0,
            target_component: self.target.1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        })
    }
}

/// A command refused with MAV_RESULT_TEMPORARILY_REJECTED (PX4 before
/// its setpoint stream counts, for instance): worth asking again.
#[derive(Debug, thiserror::Error)]
#[error("the autopilot refused {what} for now: MAV_RESULT_TEMPORARILY_REJECTED")]
struct TemporarilyRejected {
    what: String,
}

/// No COMMAND_ACK came for a command after every try.
#[derive(Debug, thiserror::Error)]
#[error("no COMMAND_ACK for {what} after {tries} tries of {secs:.1} s")]
struct NoAck {
    what: String,
    tries: usize,
    secs: f64,
}

/// Sends `command` until its ACK comes (up to `attempts` tries of
/// `ack_timeout`), handing what else arrives meanwhile to `stream`.
async fn acknowledged(
    link: &Link,
    config: &MavlinkConfig,
    incoming: &mut mpsc::Receiver<Incoming>,
    command: MavMessage,
    what: &str,
    stream: &mut (impl FnMut(Incoming) + Send),
) -> Result<()> {
    let MavMessage::COMMAND_LONG(ref c) = command else {
        unreachable!("a command")
    };
    let cmd = c.command;
    for _ in 0..config.attempts {
        link.send(&command).await?;
        let until = tokio::time::Instant::now() + config.ack_timeout;
        loop {
            let m = tokio::select! {
                _ = tokio::time::sleep_until(until) => break,
                m = incoming.recv() => m.ok_or_else(|| anyhow!("the MAVLink connection closed"))?,
            };
            match m {
                Incoming::Ack(c, r) if c == cmd => {
                    if r == MavResult::MAV_RESULT_ACCEPTED {
                        return Ok(());
                    }
                    if r == MavResult::MAV_RESULT_TEMPORARILY_REJECTED {
                        return Err(TemporarilyRejected { what: what.to_string() }.into());
                    }
                    bail!("the autopilot refused {what}: {}", result_name(r));
                }
                other => stream(other),
            }
        }
    }
    Err(NoAck {
        what: what.to_string(),
        tries: config.attempts,
        secs: config.ack_timeout.as_secs_f64(),
    }
    .into())
}

/// Reads the connection into a channel until it closes.
/// Datagram links (`udp*`) never close: their I/O errors (an ICMP
/// unreachable from a vehicle that went away) are waited out; a stream's end
/// (`tcp`, `serial`) closes the channel.
fn reader(conn: Arc<mavlink::AsyncConnection<MavMessage>>, tx: mpsc::Sender<Incoming>, stats: Stats, datagram: bool) {
    tokio::spawn(async move {
        loop {
            let (h, m) = match conn.recv().await {
                Ok(x) => x,
                Err(mavlink::error::MessageReadError::Io(e)) => {
                    tracing::warn!("MAVLink connection: {e}");
                    if !datagram
                        && matches!(
                            e.kind(),
                            std::io::ErrorKind::UnexpectedEof | std::io::ErrorKind::ConnectionReset
                        )
                    {
                        break;
                    }
                    stats.add("mavlink_io_errors", 1.0);
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
                Err(e) => {
                    stats.add("mavlink_bad_frames", 1.0);
                    tracing::debug!("MAVLink: {e}");
                    continue;
                }
            };
            let msg = match m {
                MavMessage::HEARTBEAT(hb) => {
                    // Only an autopilot's heartbeat counts (not a GCS's or another companion's).
                    if matches!(hb.mavtype, MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER)
                        || hb.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID
                    {
                        continue;
                    }
                    let state = AutopilotState {
                        main_mode: ((hb.custom_mode >> 16) & 0xff) as u8,
                        sub_mode: ((hb.custom_mode >> 24) & 0xff) as u8,
                        armed: hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                    };
                    Incoming::Heartbeat(h.system_id as u8, h.component_id, state)
                }
                MavMessage::LOCAL_POSITION_NED(p) => Incoming::Position(
                    [p.x as f64, p.y as f64, p.z as f64],
                    [p.vx as f64, p.vy as f64, p.vz as f64],
                ),
                MavMessage::COMMAND_ACK(a) => Incoming::Ack(a.command, a.result),
                _ => continue,
            };
            if tx.send(msg).await.is_err() {
                break;
            }
        }
    });
}

/// The edge's heartbeat: an onboard controller, not an autopilot.
fn own_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// The world velocity the edge commands, as a NED setpoint (2D: the
/// vertical holds the altitude at the NED position `at`).
pub fn setpoint_velocity(config: &MavlinkConfig, world: &[f64], at: Option<[f64; 3]>) -> [f64; 3] {
    let f = &config.frame;
    let up = if world.len() >= 3 {
        world[2]
    } else {
        at.map_or(0.0, |n| {
            (config.altitude_gain * (f.altitude - f.height_of(n))).clamp(-config.max_climb, config.max_climb)
        })
    };
    let w = [world[0], world[1], up];
    let v = f.vector_to_ned(w);
    if v.iter().all(|x| x.is_finite()) {
        v
    } else {
        [0.0; 3]
    }
}

/// Runs the link until `shutdown`, an operator-less loss, or a refusal.
/// `commands` holds the edge's latest velocity; `resume` wakes a lost link.
pub async fn run(
    session: Session,
    drone: String,
    dim: usize,
    config: MavlinkConfig,
    commands: CommandSlot,
    mut resume: mpsc::Receiver<tokio::sync::oneshot::Sender<Result<(), String>>>,
    phase_out: watch::Sender<LinkPhase>,
    stats: Stats,
    shutdown: Shutdown,
) -> Result<()> {
    let conn = mavlink::connect_async::<MavMessage>(&config.address)
        .await
        .with_context(|| format!("while opening the MAVLink connection `{}`", config.address))?;
    let conn = Arc::new(conn);
    let (tx, mut incoming) = mpsc::channel(256);
    reader(conn.clone(), tx, stats.clone(), config.address.starts_with("udp"));
    stats.set("vehicle_connected", 0.0);
    tracing::info!("MAVLink on {}: waiting for the autopilot's heartbeat", config.address);
    // The first autopilot heartbeat tells whom to command. Meanwhile the
    // edge's own heartbeat goes out once a second, so that an autopilot
    // that listens (the edge on `udpout:`) learns where the edge is.
    let hello = MavHeader {
        system_id: 255,
        component_id: COMPANION_COMPONENT,
        sequence: 0,
    };
    let first = tokio::time::timeout(config.connect_timeout, async {
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        loop {
            tokio::select! {
                _ = tick.tick() => {
                    let _ = conn.send(&hello, &own_heartbeat()).await;
                }
                m = incoming.recv() => match m {
                    Some(Incoming::Heartbeat(s, c, st)) => return Some((s, c, st)),
                    Some(_) => continue,
                    None => return None,
                },
            }
        }
    });
    let (sys, comp, mut autopilot) = tokio::select! {
        _ = shutdown.wait() => return Ok(()),
        r = first => match r {
            Ok(Some(x)) => x,
            Ok(None) => bail!("the MAVLink connection `{}` closed before any heartbeat", config.address),
            Err(_) => bail!(
                "no autopilot HEARTBEAT on `{}` within {:.0} s",
                config.address,
                config.connect_timeout.as_secs_f64()
            ),
        },
    };
    tracing::info!(
        "autopilot {sys}/{comp} in mode {}, armed {}",
        autopilot.mode_name(),
        autopilot.armed
    );
    let link = Link {
        conn,
        header: MavHeader {
            system_id: sys as u32,
            component_id: COMPANION_COMPONENT,
            sequence: 0,
        },
        target: (sys, comp),
    };
    let started = Instant::now();
    let raw_key = keys::state_raw(&drone);
    let mut last_heartbeat = Instant::now();
    let mut position: Option<([f64; 3], [f64; 3])> = None;
    let mut seq = 0u64;
    let mut phase = LinkPhase::Streaming;
    let mut streaming_since = Instant::now();
    let set_phase = |p: LinkPhase, stats: &Stats| {
        phase_out.send_replace(p);
        stats.set("vehicle_phase", p as u8 as f64);
    };
    set_phase(phase, &stats);
    let mut setpoint_tick = tokio::time::interval(Duration::from_secs_f64(1.0 / config.setpoint_hz));
    let mut state_tick = tokio::time::interval(Duration::from_secs_f64(1.0 / config.state_hz));
    let mut heartbeat_tick = tokio::time::interval(Duration::from_secs(1));
    let mut watchdog = tokio::time::interval(Duration::from_millis(50));
    for t in [&mut setpoint_tick, &mut state_tick, &mut heartbeat_tick, &mut watchdog] {
        t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    }
    let mut offboard_tries = 0;
    let result: Result<()> = loop {
        tokio::select! {
            _ = shutdown.wait() => break Ok(()),
            _ = heartbeat_tick.tick() => {
                let hb = own_heartbeat();
                let _ = link.send(&hb).await;
            }
            _ = setpoint_tick.tick() => {
                if phase == LinkPhase::Lost {
                    continue;
                }
                let world = commands.borrow().clone().unwrap_or_else(|| vec![0.0; dim]);
                let v = setpoint_velocity(&config, &world, position.map(|p| p.0));
                let ms = started.elapsed().as_millis() as u32;
                if let Err(e) = link.send(&link.setpoint(v, ms)).await {
                    tracing::warn!("{e}");
                }
                stats.add("setpoints", 1.0);
                if phase == LinkPhase::Streaming && streaming_since.elapsed() >= config.offboard_after {
                    // Keep streaming while the autopilot answers.
                    let (mut pos, mut hb) = (position, (last_heartbeat, autopilot));
                    let mut keep = |m: Incoming| match m {
                        Incoming::Position(p, v) => pos = Some((p, v)),
                        Incoming::Heartbeat(s, _, st) if s == sys => hb = (Instant::now(), st),
                        _ => {}
                    };
                    let mode = link.set_mode(PX4_MAIN_OFFBOARD, 0);
                    let r = acknowledged(&link, &config, &mut incoming, mode, "offboard mode (MAV_CMD_DO_SET_MODE, main mode 6)", &mut keep).await;
                    let r = match r {
                        Ok(()) if config.arm => {
                            let arm = link.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
                            acknowledged(&link, &config, &mut incoming, arm, "arming (MAV_CMD_COMPONENT_ARM_DISARM)", &mut keep).await
                        }
                        r => r,
                    };
                    position = pos;
                    (last_heartbeat, autopilot) = hb;
                    match r {
                        Ok(()) => {}
                        // Not yet: keep streaming and ask again in half a second.
                        Err(e) if e.is::<TemporarilyRejected>() && offboard_tries < config.attempts => {
                            offboard_tries += 1;
                            tracing::warn!("{e}: streaming on, asking again");
                            streaming_since = Instant::now() - config.offboard_after + Duration::from_millis(500);
                            continue;
                        }
                        // No answer because the autopilot is gone: the lost-link
                        // path (an operator resumes), not the end of the edge.
                        Err(e) if e.is::<NoAck>() && last_heartbeat.elapsed() > config.heartbeat_timeout => {
                            tracing::error!("{e}, and the autopilot's heartbeat is missing: no more setpoints until an operator resumes (petrel-ctl resume)");
                            stats.add("autopilot_lost", 1.0);
                            phase = LinkPhase::Lost;
                            set_phase(phase, &stats);
                            continue;
                        }
                        Err(e) => break Err(e),
                    }
                    tracing::info!("offboard{}: flying the edge's commands", if config.arm { ", armed" } else { "" });
                    phase = LinkPhase::Flying;
                    set_phase(phase, &stats);
                }
            }
            _ = state_tick.tick() => {
                let Some((p, v)) = position else { continue };
                if phase == LinkPhase::Lost {
                    continue;
                }
                seq += 1;
                let f = &config.frame;
                let m = pb::DroneState {
                    header: Some(petrel_msgs::header(&drone, seq, started.elapsed().as_secs_f64())),
                    position: f.point_from_ned(p, dim),
                    velocity: f.vector_from_ned(v)[..dim].to_vec(),
                };
                put(&session, &raw_key, &m).await;
            }
            _ = watchdog.tick() => {
                if phase != LinkPhase::Lost && last_heartbeat.elapsed() > config.heartbeat_timeout {
                    tracing::error!(
                        "the autopilot's heartbeat is missing for {:.1} s: no more setpoints until an operator resumes (petrel-ctl resume)",
                        last_heartbeat.elapsed().as_secs_f64()
                    );
                    stats.add("autopilot_lost", 1.0);
                    phase = LinkPhase::Lost;
                    set_phase(phase, &stats);
                }
            }
            r = resume.recv() => {
                let Some(reply) = r else { continue };
                let answer = if phase != LinkPhase::Lost {
                    Err(format!("nothing to resume: the link is {}", phase.name()))
                } else if last_heartbeat.elapsed() > config.heartbeat_timeout {
                    Err(format!(
                        "the autopilot's heartbeat is still missing ({:.1} s)",
                        last_heartbeat.elapsed().as_secs_f64()
                    ))
                } else {
                    tracing::info!("resuming on the operator's command: streaming, then offboard again");
                    phase = LinkPhase::Streaming;
                    offboard_tries = 0;
                    streaming_since = Instant::now();
                    set_phase(phase, &stats);
                    Ok(())
                };
                let _ = reply.send(answer);
            }
            m = incoming.recv() => {
                let Some(m) = m else { break Err(anyhow!("the MAVLink connection `{}` closed", config.address)) };
                match m {
                    Incoming::Heartbeat(s, _, st) if s == sys => {
                        last_heartbeat = Instant::now();
                        if st != autopilot {
                            tracing::info!("autopilot mode {}, armed {}", st.mode_name(), st.armed);
                            // Offboard left by the autopilot (failsafe, pilot): back to streaming.
                            if phase == LinkPhase::Flying && st.main_mode != PX4_MAIN_OFFBOARD {
                                tracing::warn!("the autopilot left offboard (now {}): the edge's commands are not flown", st.mode_name());
                                stats.add("offboard_left", 1.0);
                            }
                            autopilot = st;
                        }
                        stats.set("vehicle_armed", st.armed as u8 as f64);
                        stats.set("vehicle_main_mode", st.main_mode as f64);
                    }
                    Incoming::Position(p, v) => position = Some((p, v)),
                    _ => {}
                }
            }
        }
    };
    // Leave offboard: ask for hold (whatever ended the link).
    if phase != LinkPhase::Lost {
        let hold = link.set_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER);
        let once = MavlinkConfig {
            attempts: 1,
            ..config.clone()
        };
        match acknowledged(&link, &once, &mut incoming, hold, "hold mode", &mut |_| {}).await {
            Ok(()) => tracing::info!("left offboard: the autopilot holds"),
            Err(e) => tracing::warn!("{e}"),
        }
    }
    result
}
