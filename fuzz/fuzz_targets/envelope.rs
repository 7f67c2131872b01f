//! The message envelope and every message body (what arrives on a crane's
//! Zenoh keys): never a panic; whatever decodes re-encodes to bytes that
//! decode to the same encoding (NaN-safe: compared as bytes).
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::Message;

fuzz_target!(|data: &[u8]| {
    let _ = protocol::wire::peek_kind(data);
    if let Ok(message) = Message::decode_any(data) {
        let bytes = message.encode();
        let again = Message::decode_any(&bytes).expect("an encoded message decodes");
        assert_eq!(again.encode(), bytes);
    }
});
