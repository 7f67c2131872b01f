//! Golden byte vectors: the wire, frozen. A failing vector here means the
//! encoding of a message changed, which is a protocol change: bump
//! `WIRE_VERSION` and write new vectors deliberately, never just update them.
//! (Version 2: `LoopTelemetry.controller_residence` added; version 3:
//! `OperatorCommand.signature` added; every vector's first byte changed
//! with each version; version 4: `OperatorAction::ConfirmSensor` and
//! `BringInsideTravel`, `FaultCode::OutsideTravel`, `PositionLost` and
//! `SensorJump`, appended, so only the version byte of the old vectors
//! changed; version 5: `OperatorAction::StartTest`, `FaultCode::TestAborted`
//! and `StatusBits::TWIST_TEST` appended, the old vectors' version byte
//! alone changed again.)

mod examples;

use protocol::wire::{DecodeError, WIRE_VERSION};
use protocol::*;

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

const STATE: &str = "05010c94238084d6d1a701959ad7bfc08fabf6188744e74a1857a63f9a999999999989bf0000000000003440000000000000c03f000000000000c0bf8201";
const COMMAND: &str = "05020c93239423e0ebd9bfc08fabf6188088dbbfc08fabf618000000000000d0bf00";
const CONTROLLER_TELEMETRY: &str = "05030c2d94238084d6d1a701808497e4c08fabf618030000000000000c400000000000001140000000000000f03f0000000000000040000000000000e03f000000000000f83f07020300b40188a401";
const LOOP_TELEMETRY: &str = "05040c038094d3e1c38fabf618ac0264d8ad03a09304c0a90780b518a0ac4fa846e05db0ea0180f104f09309010002";
const HEALTH: &str =
    "05050c0980a8bebec78fabf618030102020104904603010105302e312e30ef9bafcdf8acd19101";
const OPERATOR: &str = "05060c0180bca99bcb8fabf618036f70310000";
const CONFIRM_SENSOR: &str = "05060c0280bca99bcb8fabf618036f7031030501402307e8c37c0f71a274b7bf71816ddcd1a756886074d12c51b4a6a0f433f7a1554921fad78a3840750ed20da9b3b94e9fca0b7ed1c7fd101b596d9cbe3ddf9a06";
const POSITION_LOST: &str =
    "05050c0980a8bebec78fabf61803010202010ea08d0600010105302e312e30ef9bafcdf8acd19101";
const SIGNED_OPERATOR: &str = "05060c0180bca99bcb8fabf618036f70310001407b317e01b8d409196706176568d9ec3a9c7b7861c867924794bbc3b21b8c9a7dc4c006b106cf889a9b5d6fabe94428a237c4695409383d8065287e788c8b6401";

const START_TEST: &str = "05060c0380bca99bcb8fabf618036f70310503d804e1d9020a32d08603904ed00f000140ba7eba0f07ae869b93efc9bf8948d0317e3f58a0c0ac85e630d27d4f73610e3b2c625f618e3db84257a440037c5af0359307f887d279e6b93d073bbc1b81f604";
const TEST_ABORTED: &str =
    "05050c0980a8bebec78fabf618030102020110010105302e312e30ef9bafcdf8acd19101";

fn check<T: WireMessage + PartialEq + std::fmt::Debug>(msg: &T, golden: &str) {
    let bytes = encode(msg);
    assert_eq!(
        hex(&bytes),
        golden,
        "encoding changed: this is a protocol change"
    );
    assert_eq!(&decode::<T>(&unhex(golden)).unwrap(), msg);
}

#[test]
fn state_sample() {
    check(&examples::state(), STATE);
}

#[test]
fn actuator_command() {
    check(&examples::command(), COMMAND);
}

#[test]
fn controller_telemetry() {
    check(&examples::controller_telemetry(), CONTROLLER_TELEMETRY);
}

#[test]
fn loop_telemetry() {
    check(&examples::loop_telemetry(), LOOP_TELEMETRY);
}

#[test]
fn health_event() {
    check(&examples::health(), HEALTH);
}

#[test]
fn operator_command() {
    check(&examples::operator(), OPERATOR);
}

#[test]
fn signed_operator_command() {
    check(&examples::signed_operator(), SIGNED_OPERATOR);
}

#[test]
fn confirm_sensor() {
    check(&examples::confirm_sensor(), CONFIRM_SENSOR);
}

#[test]
fn position_lost() {
    check(&examples::position_lost(), POSITION_LOST);
}

#[test]
fn start_test() {
    check(&examples::start_test(), START_TEST);
}

#[test]
fn test_aborted() {
    check(&examples::test_aborted(), TEST_ABORTED);
}

#[test]
fn encoded_sizes() {
    assert_eq!(encode(&examples::state()).len(), 62);
    assert_eq!(encode(&examples::command()).len(), 34);
    assert_eq!(encode(&examples::controller_telemetry()).len(), 79);
    assert_eq!(encode(&examples::loop_telemetry()).len(), 47);
    assert_eq!(encode(&examples::health()).len(), 39);
    assert_eq!(encode(&examples::operator()).len(), 19);
    assert_eq!(encode(&examples::signed_operator()).len(), 84);
}

/// The worst state sample in service: the largest crane id, a year of running
/// at 1 kHz (seq < 2^35, sample time < 2^55 ns), a wall clock before 2262 and
/// every status bit set. The struct docs account for each field's bytes.
#[test]
fn a_state_sample_stays_under_80_bytes() {
    let worst = StateSample {
        crane_id: u32::MAX,
        seq: (1 << 35) - 1,
        sample_time_ns: (1 << 55) - 1,
        publish_unix_ns: i64::MAX as u64,
        status: StatusBits(u16::MAX),
        ..examples::state()
    };
    let len = encode(&worst).len();
    assert_eq!(len, 2 + 5 + 5 + 8 + 9 + 5 * 8 + 3);
    assert!(len < 80, "{len} bytes");
}

#[test]
fn decode_any_dispatches_on_the_kind_tag() {
    for (name, bytes) in examples::all_encoded() {
        let msg = Message::decode_any(&bytes).unwrap();
        assert_eq!(msg.crane_id(), 12, "{name}");
        assert_eq!(msg.encode(), bytes, "{name} re-encodes to its bytes");
    }
}

#[test]
fn other_versions_are_refused_with_a_clear_error() {
    let mut bytes = unhex(STATE);
    bytes[0] = WIRE_VERSION + 1;
    let err = decode::<StateSample>(&bytes).unwrap_err();
    assert_eq!(
        err,
        DecodeError::Version {
            found: WIRE_VERSION + 1,
            expected: WIRE_VERSION
        }
    );
    assert!(err.to_string().contains("upgrade"));
}

#[test]
fn the_wrong_message_type_is_refused() {
    let err = decode::<ActuatorCommand>(&unhex(STATE)).unwrap_err();
    assert_eq!(
        err,
        DecodeError::WrongKind {
            expected: "cmd",
            found: "state"
        }
    );
}

#[test]
fn trailing_bytes_are_refused() {
    let mut bytes = unhex(COMMAND);
    bytes.push(0);
    assert_eq!(
        decode::<ActuatorCommand>(&bytes).unwrap_err(),
        DecodeError::TrailingBytes {
            kind: "cmd",
            count: 1
        }
    );
}

#[test]
fn every_truncation_is_refused() {
    for (name, bytes) in examples::all_encoded() {
        for len in 0..bytes.len() {
            assert!(
                Message::decode_any(&bytes[..len]).is_err(),
                "{name} truncated to {len} bytes decoded"
            );
        }
    }
}
