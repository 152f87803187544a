//! The vehicle stand-in's own MAVLink codec (`services/vehicle/src/wire.rs`,
//! compiled here alone) on arbitrary datagrams: no input may panic; a frame
//! it cannot take is a `WireError` in place; the messages it handles parse
//! from any accepted frame; and a frame it accepts re-encodes to a frame it
//! accepts again with the same contents.
#![no_main]

use libfuzzer_sys::fuzz_target;

#[allow(dead_code)]
#[path = "../../services/vehicle/src/wire.rs"]
mod wire;

fuzz_target!(|data: &[u8]| {
    for frame in wire::decode_all(data).into_iter().flatten() {
        match frame.msgid {
            84 => {
                let _ = wire::set_position_target_local_ned(&frame.payload);
            }
            76 => {
                let _ = wire::command_long(&frame.payload);
            }
            _ => {}
        }
        let again = wire::encode(0, frame.sysid, frame.compid, frame.msgid, &frame.payload);
        let back: Vec<_> = wire::decode_all(&again).into_iter().collect();
        assert_eq!(back.len(), 1, "a re-encoded frame decodes as one frame");
        let b = back[0].as_ref().expect("a re-encoded frame decodes");
        assert_eq!((b.sysid, b.compid, b.msgid), (frame.sysid, frame.compid, frame.msgid));
        assert_eq!(b.payload, frame.payload, "a re-encoded frame keeps its payload");
    }
});
