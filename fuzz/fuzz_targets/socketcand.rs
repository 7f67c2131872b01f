//! The socketcand line decoder on any byte stream, cut into TCP reads at
//! the fuzzer's choice (what a socketcand server or client sends): never
//! a panic, the buffer bounded.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::can::socketcand::{parse_element, Decoder};

fuzz_target!(|data: &[u8]| {
    let Some((&cut, stream)) = data.split_first() else {
        return;
    };
    let mut decoder = Decoder::new();
    let cut = (cut as usize % 17) + 1;
    for chunk in stream.chunks(cut) {
        decoder.feed(chunk);
        while let Some(element) = decoder.next_element() {
            let _ = element;
        }
    }
    if let Ok(text) = std::str::from_utf8(stream) {
        let _ = parse_element(text);
    }
});
