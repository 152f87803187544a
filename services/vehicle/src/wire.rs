//! A small MAVLink codec of its own (v2 frames written, v1 and v2 read), for
//! the five messages an offboard velocity mission uses. It is written from
//! the MAVLink specification and shares nothing with the `mavlink` crate the
//! edge uses, so a wrong frame, type mask or field order on either side
//! shows up as a refused or misread message, not as agreement.
//!
//! A v2 frame: `0xFD len incompat compat seq sysid compid msgid[3]`, the
//! payload with its trailing zero bytes cut, and the X.25 checksum over
//! everything after the magic byte plus the message's CRC_EXTRA. Fields sit
//! in the payload by size, largest first; extensions follow in order.

/// `HEARTBEAT`.
pub const HEARTBEAT: u32 = 0;
/// `LOCAL_POSITION_NED`.
pub const LOCAL_POSITION_NED: u32 = 32;
/// `COMMAND_LONG`.
pub const COMMAND_LONG: u32 = 76;
/// `COMMAND_ACK`.
pub const COMMAND_ACK: u32 = 77;
/// `SET_POSITION_TARGET_LOCAL_NED`.
pub const SET_POSITION_TARGET_LOCAL_NED: u32 = 84;

/// `(message id, CRC_EXTRA, payload length)` of the messages known here.
const KNOWN: &[(u32, u8, usize)] = &[
    (HEARTBEAT, 50, 9),
    (LOCAL_POSITION_NED, 185, 28),
    (COMMAND_LONG, 152, 33),
    (COMMAND_ACK, 143, 10),
    (SET_POSITION_TARGET_LOCAL_NED, 143, 53),
];

fn known(id: u32) -> Option<(u8, usize)> {
    KNOWN.iter().find(|k| k.0 == id).map(|k| (k.1, k.2))
}

/// The MAVLink (X.25, CRC-16/MCRF4XX) checksum, accumulated byte by byte.
pub fn crc_accumulate(crc: u16, byte: u8) -> u16 {
    let mut tmp = byte ^ (crc & 0xff) as u8;
    tmp ^= tmp << 4;
    let tmp = tmp as u16;
    (crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)
}

fn crc(bytes: &[u8], extra: u8) -> u16 {
    let c = bytes.iter().fold(0xffff, |c, b| crc_accumulate(c, *b));
    crc_accumulate(c, extra)
}

/// One decoded frame: who sent it, which message, its payload (zero-extended
/// to the message's full length).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub sysid: u8,
    pub compid: u8,
    pub msgid: u32,
    pub payload: Vec<u8>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WireError {
    #[error("datagram of {0} bytes holds no MAVLink frame")]
    NoFrame(usize),
    #[error("frame truncated: {have} of {need} bytes")]
    Truncated { have: usize, need: usize },
    #[error("message {0} is not one this vehicle handles")]
    Unknown(u32),
    #[error("signed frames are not supported")]
    Signed,
    #[error("checksum mismatch on message {msgid}: got {got:#06x}, expected {expected:#06x}")]
    Checksum { msgid: u32, got: u16, expected: u16 },
    #[error("payload of message {msgid} is {len} bytes, longer than its {max}")]
    TooLong { msgid: u32, len: usize, max: usize },
}

/// Decodes the frames of one datagram (a v1 or v2 frame each); the frames
/// that fail come back as errors in place, the rest still decode.
pub fn decode_all(mut buf: &[u8]) -> Vec<Result<Frame, WireError>> {
    let mut out = Vec::new();
    while !buf.is_empty() {
        let Some(start) = buf.iter().position(|b| *b == 0xFD || *b == 0xFE) else {
            if out.is_empty() {
                out.push(Err(WireError::NoFrame(buf.len())));
            }
            break;
        };
        buf = &buf[start..];
        match decode(buf) {
            Ok((f, used)) => {
                out.push(Ok(f));
                buf = &buf[used..];
            }
            Err((e, used)) => {
                out.push(Err(e));
                // A signed frame's signature may run past the datagram.
                buf = &buf[used.clamp(1, buf.len())..];
            }
        }
    }
    out
}

/// One frame from the start of `buf` and the bytes it used.
fn decode(buf: &[u8]) -> Result<(Frame, usize), (WireError, usize)> {
    let v2 = buf[0] == 0xFD;
    let header = if v2 { 10 } else { 6 };
    if buf.len() < header {
        return Err((
            WireError::Truncated {
                have: buf.len(),
                need: header,
            },
            buf.len(),
        ));
    }
    let len = buf[1] as usize;
    let need = header + len + 2;
    if buf.len() < need {
        return Err((WireError::Truncated { have: buf.len(), need }, buf.len()));
    }
    let (sysid, compid, msgid) = if v2 {
        if buf[2] & 0x01 != 0 {
            return Err((WireError::Signed, need + 13));
        }
        (buf[5], buf[6], u32::from_le_bytes([buf[7], buf[8], buf[9], 0]))
    } else {
        (buf[3], buf[4], buf[5] as u32)
    };
    let Some((extra, full)) = known(msgid) else {
        return Err((WireError::Unknown(msgid), need));
    };
    let got = u16::from_le_bytes([buf[header + len], buf[header + len + 1]]);
    let expected = crc(&buf[1..header + len], extra);
    if got != expected {
        return Err((WireError::Checksum { msgid, got, expected }, need));
    }
    if len > full {
        return Err((WireError::TooLong { msgid, len, max: full }, need));
    }
    let mut payload = buf[header..header + len].to_vec();
    payload.resize(full, 0);
    Ok((
        Frame {
            sysid,
            compid,
            msgid,
            payload,
        },
        need,
    ))
}

/// A v2 frame of message `msgid` with `payload` (its full length).
pub fn encode(seq: u8, sysid: u8, compid: u8, msgid: u32, payload: &[u8]) -> Vec<u8> {
    let (extra, full) = known(msgid).expect("a known message");
    assert_eq!(payload.len(), full, "message {msgid} payload length");
    // v2 cuts the trailing zeros (one byte stays).
    let len = payload.iter().rposition(|b| *b != 0).map_or(1, |i| i + 1);
    let id = msgid.to_le_bytes();
    let mut out = vec![0xFD, len as u8, 0, 0, seq, sysid, compid, id[0], id[1], id[2]];
    out.extend_from_slice(&payload[..len]);
    let c = crc(&out[1..], extra);
    out.extend_from_slice(&c.to_le_bytes());
    out
}

/// A little-endian payload reader at fixed offsets.
pub struct Fields<'a>(pub &'a [u8]);

impl Fields<'_> {
    pub fn u8(&self, at: usize) -> u8 {
        self.0[at]
    }
    pub fn u16(&self, at: usize) -> u16 {
        u16::from_le_bytes([self.0[at], self.0[at + 1]])
    }
    pub fn u32(&self, at: usize) -> u32 {
        u32::from_le_bytes(self.0[at..at + 4].try_into().expect("4 bytes"))
    }
    pub fn f32(&self, at: usize) -> f32 {
        f32::from_le_bytes(self.0[at..at + 4].try_into().expect("4 bytes"))
    }
}

/// A little-endian payload writer.
pub struct Writer(pub Vec<u8>);

impl Writer {
    pub fn new(len: usize) -> Self {
        Writer(vec![0; len])
    }
    pub fn u8(&mut self, at: usize, v: u8) -> &mut Self {
        self.0[at] = v;
        self
    }
    pub fn u16(&mut self, at: usize, v: u16) -> &mut Self {
        self.0[at..at + 2].copy_from_slice(&v.to_le_bytes());
        self
    }
    pub fn u32(&mut self, at: usize, v: u32) -> &mut Self {
        self.0[at..at + 4].copy_from_slice(&v.to_le_bytes());
        self
    }
    pub fn f32(&mut self, at: usize, v: f32) -> &mut Self {
        self.0[at..at + 4].copy_from_slice(&v.to_le_bytes());
        self
    }
}

/// `HEARTBEAT`: custom_mode, type, autopilot, base_mode, system_status.
pub fn heartbeat(custom_mode: u32, mav_type: u8, autopilot: u8, base_mode: u8, system_status: u8) -> Vec<u8> {
    let mut w = Writer::new(9);
    w.u32(0, custom_mode)
        .u8(4, mav_type)
        .u8(5, autopilot)
        .u8(6, base_mode)
        .u8(7, system_status)
        .u8(8, 3);
    w.0
}

/// `LOCAL_POSITION_NED`.
pub fn local_position_ned(time_boot_ms: u32, p: [f32; 3], v: [f32; 3]) -> Vec<u8> {
    let mut w = Writer::new(28);
    w.u32(0, time_boot_ms);
    for (i, x) in p.iter().chain(&v).enumerate() {
        w.f32(4 + 4 * i, *x);
    }
    w.0
}

/// `COMMAND_ACK`: command, result, for the sender of the command.
pub fn command_ack(command: u16, result: u8, target_system: u8, target_component: u8) -> Vec<u8> {
    let mut w = Writer::new(10);
    w.u16(0, command)
        .u8(2, result)
        .u8(8, target_system)
        .u8(9, target_component);
    w.0
}

/// A decoded `SET_POSITION_TARGET_LOCAL_NED`.
#[derive(Clone, Debug, PartialEq)]
pub struct SetpointLocal {
    pub velocity: [f32; 3],
    pub position: [f32; 3],
    pub type_mask: u16,
    pub target_system: u8,
    pub target_component: u8,
    pub coordinate_frame: u8,
}

pub fn set_position_target_local_ned(p: &[u8]) -> SetpointLocal {
    let f = Fields(p);
    SetpointLocal {
        position: [f.f32(4), f.f32(8), f.f32(12)],
        velocity: [f.f32(16), f.f32(20), f.f32(24)],
        type_mask: f.u16(48),
        target_system: f.u8(50),
        target_component: f.u8(51),
        coordinate_frame: f.u8(52),
    }
}

/// A decoded `COMMAND_LONG`.
#[derive(Clone, Debug, PartialEq)]
pub struct CommandLong {
    pub params: [f32; 7],
    pub command: u16,
    pub target_system: u8,
    pub target_component: u8,
}

pub fn command_long(p: &[u8]) -> CommandLong {
    let f = Fields(p);
    let mut params = [0.0; 7];
    for (i, x) in params.iter_mut().enumerate() {
        *x = f.f32(4 * i);
    }
    CommandLong {
        params,
        command: f.u16(28),
        target_system: f.u8(30),
        target_component: f.u8(31),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_checksum_is_x25() {
        // CRC-16/MCRF4XX of "123456789" is 0x6F91 (the catalogue's check value).
        let c = b"123456789".iter().fold(0xffff, |c, b| crc_accumulate(c, *b));
        assert_eq!(c, 0x6F91);
    }

    #[test]
    fn frames_round_trip_and_a_flipped_bit_is_refused() {
        let p = local_position_ned(1234, [1.0, -2.0, 0.0], [0.5, 0.0, 0.0]);
        let bytes = encode(7, 1, 1, LOCAL_POSITION_NED, &p);
        let frames = decode_all(&bytes);
        assert_eq!(
            frames,
            vec![Ok(Frame {
                sysid: 1,
                compid: 1,
                msgid: LOCAL_POSITION_NED,
                payload: p
            })]
        );
        let mut bad = bytes.clone();
        bad[12] ^= 0x10;
        assert!(matches!(decode_all(&bad)[0], Err(WireError::Checksum { .. })));
        assert!(matches!(decode_all(&bytes[..8])[0], Err(WireError::Truncated { .. })));
    }

    #[test]
    fn trailing_zeros_are_cut_and_restored() {
        // An ack with no extensions travels as 3 bytes, decodes to 10.
        let p = command_ack(176, 2, 0, 0);
        let bytes = encode(0, 1, 1, COMMAND_ACK, &p);
        assert_eq!(bytes[1], 3);
        let f = decode_all(&bytes).remove(0).unwrap();
        assert_eq!(f.payload, p);
    }

    #[test]
    fn a_signed_frame_cut_short_is_refused_not_a_panic() {
        // Seen while writing the fuzz target (fuzz/fuzz_targets/mavlink.rs):
        // the signature's 13 bytes ran past the end of the datagram.
        let mut bytes = encode(0, 1, 1, HEARTBEAT, &heartbeat(0, 2, 12, 0, 4));
        bytes[2] |= 0x01;
        assert_eq!(decode_all(&bytes), vec![Err(WireError::Signed)]);
    }
}
