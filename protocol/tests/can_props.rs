//! The CAN codecs never panic, whatever they are fed. Failing seeds are kept
//! in `tests/can_props.proptest-regressions` (committed).

use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence};
use protocol::can::{candump, canopen, sdo, socketcand, CanFrame};

fn config() -> Config {
    Config {
        cases: 2048,
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct(
            "tests/can_props.proptest-regressions",
        ))),
        ..Config::default()
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn candump_lines_never_panic(line in "\\PC{0,60}", frame in "[0-9A-Fa-f#R.]{0,30}") {
        let _ = candump::LogLine::parse(&line);
        let _ = candump::LogLine::parse(&format!("(1.000001) can0 {frame}"));
    }

    #[test]
    fn socketcand_streams_never_panic(chunks in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..40), 0..8)) {
        let mut d = socketcand::Decoder::new();
        for c in chunks {
            d.feed(&c);
            while d.next_element().is_some() {}
        }
    }

    #[test]
    fn sdo_and_canopen_decoders_never_panic(id in 0u32..0x800, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
        let _ = sdo::Request::decode(&data);
        let _ = sdo::Response::decode(&data);
        if let Ok(f) = CanFrame::new(id, &data) {
            let _ = canopen::Message::decode(&f);
            // Every frame candump can print, it can read back.
            prop_assert_eq!(candump::parse_frame(&candump::format_frame(&f)).unwrap(), f);
        }
    }
}
