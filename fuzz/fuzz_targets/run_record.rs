//! The run-record reader (files written by every recorder, read by the
//! monitor's export and the tests): never a panic, whatever the file.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::record::RecordReader;

fuzz_target!(|data: &[u8]| {
    if let Ok(reader) = RecordReader::new(data) {
        for entry in reader.take(10_000) {
            match entry {
                Ok(entry) => {
                    let _ = entry.message();
                }
                Err(_) => break,
            }
        }
    }
});
