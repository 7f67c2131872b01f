//! `rtg-monitor export`: a run record of the services (.rtgrun) to MCAP
//! and CSV, channel for channel as a live recording writes them.

use std::path::Path;

use anyhow::Context;
use protocol::record::{RecordClock, RecordReader};

use crate::recording::{Recording, RecordingOptions, RecordingSummary};

/// Converts `record` with `options`. A record cut off by a killed process
/// is exported up to its last complete frame, and the error after it is
/// returned with what was written.
pub fn export(record: &Path, options: RecordingOptions) -> anyhow::Result<RecordingSummary> {
    let file =
        std::fs::File::open(record).with_context(|| format!("opening {}", record.display()))?;
    let reader = RecordReader::new(std::io::BufReader::new(file))
        .with_context(|| format!("reading {}", record.display()))?;
    // In-process records count simulated time from the start: placed at
    // the run's wall-clock start, a viewer's time axis is the run's.
    let offset = match reader.header().clock {
        RecordClock::UnixWall => 0,
        RecordClock::Simulated => reader.header().started_unix_ns,
    };
    let mut recording = Recording::create(options)?;
    let mut failure = None;
    for entry in reader {
        match entry {
            Ok(entry) => recording.record(entry.receive_time_ns + offset, &entry.payload)?,
            Err(e) => {
                failure = Some(e);
                break;
            }
        }
    }
    let summary = recording.finish()?;
    match failure {
        None => Ok(summary),
        Some(e) => Err(anyhow::Error::new(e).context(format!(
            "{}: exported up to the error ({} files)",
            record.display(),
            summary.files.len()
        ))),
    }
}
