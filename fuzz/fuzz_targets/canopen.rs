//! The CANopen codecs on any frame (what arrives from the bus): the
//! predefined connection set, SDO requests and responses, PDO mappings
//! unpacking a payload, CiA 402 status and control words, CiA 406
//! position values. Never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::can::canopen::{MappedObject, Message, PdoMapping};
use protocol::can::{cia402, cia406, sdo, CanFrame};

fuzz_target!(|data: &[u8]| {
    if data.len() < 3 {
        return;
    }
    let id = u32::from(u16::from_le_bytes([data[0], data[1]]));
    let flags = data[2];
    let payload = &data[3..data.len().min(11)];
    let frame = if flags & 1 == 1 {
        CanFrame::new_extended(id << 13 | u32::from(flags), payload)
    } else {
        CanFrame::new(id & 0x7ff, payload)
    };
    if let Ok(frame) = frame {
        let _ = Message::decode(&frame);
    }
    let _ = sdo::Request::decode(payload);
    let _ = sdo::Response::decode(payload);
    // A mapping made of the fuzzer's own entries, unpacking its payload.
    let entries: Vec<MappedObject> = data[3..]
        .chunks_exact(4)
        .take(8)
        .map(|c| MappedObject::from_entry(u32::from_le_bytes([c[0], c[1], c[2], c[3]])))
        .collect();
    if let Ok(mapping) = PdoMapping::new(entries) {
        let _ = mapping.unpack(payload);
    }
    let word = u16::from_le_bytes([data[0], data[1]]);
    let _ = cia402::State::from_statusword(word);
    let _ = cia402::Command::from_controlword(word);
    let _ = cia406::position_from_payload(payload);
});
