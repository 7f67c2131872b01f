//! The RTG anti-twist wire protocol: what crosses a process boundary.
//!
//! Every process of the loop (plant-sim, controller, gateway, monitor) speaks
//! through this crate and nothing else, so that a controller cannot tell the
//! simulated crane from the real one.
//!
//! - [`messages`]: the typed messages (state samples, commands, telemetry,
//!   health and operator commands).
//! - [`wire`]: the one strict `encode`/`decode` pair. The body is postcard,
//!   which is **positional**: the order of fields and enum variants is part of
//!   the wire. Reordering a field is a protocol change; the golden vectors in
//!   `tests/golden.rs` fail when that happens, and a failing golden vector
//!   means "bump [`wire::WIRE_VERSION`]", never "update the vector".
//! - [`keys`]: the Zenoh key expressions, in one place.
//! - [`can`]: CAN and CANopen as pure codecs: the frame and its text forms
//!   (candump, socketcand), CiA 301 services, CiA 402 drives and CiA 406
//!   encoders, and the crane's bus layout, for the gateway and the
//!   emulated devices alike.
//! - [`record`]: the run-record file format written by every recorder.
//! - [`sections`]: the top-level section names of a scenario file.
//! - [`operator_auth`]: operator commands signed by the operator's own key
//!   (ed25519), and the gateway's check of them against the site's roster.
//! - [`twist_test`]: a commissioning test of the twist (the excitation the
//!   gateway generates and what follows it), a pure function of time.
//!
//! Units are SI throughout (radians, metres, seconds); a field whose unit is
//! not obvious carries it in its name (`_rad`, `_m`, `_ns`).
//!
//! What the two plant edges must apply alike (the acceptance gate, the
//! impairment model, the rate estimator) is not here but in the
//! `plant-edge` crate: the controller speaks this protocol and never judges
//! its own commands.
//!
//! This crate depends on serde, postcard, thiserror, crc32fast, toml, and
//! ed25519-dalek and base64 for the operators' signatures: no async
//! runtime, no Zenoh, so that any process (or firmware) can use it.

pub mod can;
pub mod keys;
pub mod messages;
pub mod operator_auth;
pub mod record;
pub mod sections;
pub mod twist_test;
pub mod wire;

pub use messages::*;
pub use wire::{decode, encode, DecodeError, WireMessage};

/// A stable 64-bit hash of a service's effective configuration (FNV-1a over
/// its bytes), reported in health events so that a monitor can tell two
/// differently configured services apart. Stable across builds and
/// platforms, unlike std's `DefaultHasher`.
pub fn config_hash(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Wall-clock time, nanoseconds since the Unix epoch (0 if the clock is
/// before 1970). For timestamps on messages only: no law or model reads it.
pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

#[cfg(test)]
mod tests {
    #[test]
    fn config_hash_is_fnv1a() {
        // FNV-1a 64 test vectors (Fowler, Noll, Vo).
        assert_eq!(super::config_hash(b""), 0xcbf29ce484222325);
        assert_eq!(super::config_hash(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(super::config_hash(b"foobar"), 0x85944171f73967e8);
    }
}
