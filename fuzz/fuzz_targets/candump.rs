//! The candump -l log line codec (recordings read back by `rtg-gateway
//! replay`): never a panic; a line that parses prints back to a line that
//! parses to the same frame.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::can::candump::{parse_frame, LogLine};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = parse_frame(text);
    if let Ok(line) = LogLine::parse(text) {
        let printed = line.format();
        let again = LogLine::parse(&printed).expect("a printed line parses");
        assert_eq!(again.frame, line.frame);
    }
    let _ = LogLine::parse_with_direction(text);
});
