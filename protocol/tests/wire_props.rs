//! Property tests: decoding any byte string returns an error or a message and
//! never panics; every message round-trips. Failing seeds are kept in
//! `tests/wire_props.proptest-regressions` (committed) and replayed first.

mod examples;

use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence};
use protocol::*;

/// Every example, encoded once: two of them are signed (ed25519), which an
/// unoptimised build takes milliseconds for, and making them per case took
/// this file 97 s in CI.
fn encoded_examples() -> &'static [(&'static str, Vec<u8>)] {
    static ENCODED: std::sync::OnceLock<Vec<(&'static str, Vec<u8>)>> = std::sync::OnceLock::new();
    ENCODED.get_or_init(examples::all_encoded)
}

fn config() -> Config {
    Config {
        cases: 2048,
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct(
            "tests/wire_props.proptest-regressions",
        ))),
        ..Config::default()
    }
}

fn any_state() -> impl Strategy<Value = StateSample> {
    (
        any::<u32>(),
        any::<u64>(),
        any::<u64>(),
        any::<u64>(),
        any::<[f64; 5]>(),
        any::<u16>(),
    )
        .prop_map(|(crane_id, seq, t, wall, v, status)| StateSample {
            crane_id,
            seq,
            sample_time_ns: t,
            publish_unix_ns: wall,
            twist_angle_rad: v[0],
            twist_rate_rad_s: v[1],
            rope_length_m: v[2],
            skew_position_1_m: v[3],
            skew_position_2_m: v[4],
            status: StatusBits(status),
        })
}

fn any_command() -> impl Strategy<Value = ActuatorCommand> {
    (
        any::<(u32, u64, u64, u64, u64)>(),
        any::<f64>(),
        any::<bool>(),
    )
        .prop_map(
            |((crane_id, seq, answers, rx, tx), u, neutral)| ActuatorCommand {
                crane_id,
                seq,
                answers_state_seq: answers,
                state_receive_unix_ns: rx,
                publish_unix_ns: tx,
                skew_displacement_m: u,
                mode: if neutral {
                    CommandMode::Neutral
                } else {
                    CommandMode::Track
                },
            },
        )
}

/// Equality that treats NaN payloads as equal bit for bit.
fn same_bits(a: &StateSample, b: &StateSample) -> bool {
    encode(a) == encode(b)
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..160)) {
        let _ = Message::decode_any(&bytes);
        let _ = decode::<StateSample>(&bytes);
        let _ = decode::<ActuatorCommand>(&bytes);
    }

    #[test]
    fn random_bodies_behind_a_valid_header_never_panic(
        kind in 1u8..=6,
        body in proptest::collection::vec(any::<u8>(), 0..160),
    ) {
        let mut bytes = vec![protocol::wire::WIRE_VERSION, kind];
        bytes.extend_from_slice(&body);
        if let Ok(msg) = Message::decode_any(&bytes) {
            // Whatever decodes re-encodes canonically: the re-encoding is a
            // fixed point (postcard accepts some non-canonical varints, so it
            // may differ from the input bytes, but never in meaning).
            let again = msg.encode();
            let back = Message::decode_any(&again).unwrap();
            prop_assert_eq!(back.encode(), again);
        }
    }

    #[test]
    fn mutated_examples_never_panic(
        which in any::<prop::sample::Index>(),
        index in any::<prop::sample::Index>(),
        byte in any::<u8>(),
        cut in any::<prop::sample::Index>(),
    ) {
        let all = encoded_examples();
        let mut bytes = all[which.index(all.len())].1.clone();
        let i = index.index(bytes.len());
        bytes[i] = byte;
        let len = cut.index(bytes.len() + 1);
        let _ = Message::decode_any(&bytes[..len]);
    }

    #[test]
    fn states_round_trip(s in any_state()) {
        let back = decode::<StateSample>(&encode(&s)).unwrap();
        prop_assert!(same_bits(&s, &back));
    }

    #[test]
    fn commands_round_trip(c in any_command()) {
        let bytes = encode(&c);
        let back = decode::<ActuatorCommand>(&bytes).unwrap();
        prop_assert_eq!(encode(&back), bytes);
    }
}
