//! A test's [`Trace`] from a run record (`.rtgrun`): a gateway's or a
//! simulated plant's, whose state samples carry the measured twist, the
//! drives' positions and the rope length, and whose commands (when it kept
//! them) the couple commanded for each sample.

use std::path::Path;

use protocol::record::RecordReader;
use protocol::Message;

use crate::identify::Trace;

/// Why a record gives no trace.
#[derive(Debug, thiserror::Error)]
pub enum RecordTraceError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a whole run record.
    #[error("{path}: {reason}")]
    Record {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// Samples are missing (their seq numbers jump) or too few.
    #[error("{path}: {reason}")]
    Samples {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
}

/// The states (and commands) of `path` from sample `from` to `to`
/// (exclusive; None: the end) as a trace. The sample period is the
/// samples' own (their sample times); a sample without a command holds the
/// one before, as a drive does.
pub fn trace_from_record(
    path: &Path,
    from: u64,
    to: Option<u64>,
) -> Result<Trace, RecordTraceError> {
    let name = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|source| RecordTraceError::Io {
        path: name.clone(),
        source,
    })?;
    let reader =
        RecordReader::new(std::io::BufReader::new(file)).map_err(|e| RecordTraceError::Record {
            path: name.clone(),
            reason: e.to_string(),
        })?;
    let (mut states, mut commands) = (Vec::new(), std::collections::BTreeMap::new());
    for entry in reader {
        let reason = |reason: String| RecordTraceError::Record {
            path: name.clone(),
            reason,
        };
        let entry = entry.map_err(|e| reason(e.to_string()))?;
        let message = entry.message().map_err(|e| reason(e.to_string()))?;
        match message {
            Message::State(s) if s.seq >= from && to.is_none_or(|t| s.seq < t) => states.push(s),
            Message::Command(c) => {
                commands.insert(c.answers_state_seq, c.skew_displacement_m);
            }
            _ => {}
        }
    }
    let samples = |reason: String| RecordTraceError::Samples {
        path: name.clone(),
        reason,
    };
    if states.len() < 3 {
        return Err(samples(format!(
            "{} state samples in the range: a test needs hundreds",
            states.len()
        )));
    }
    if let Some(w) = states.windows(2).find(|w| w[1].seq != w[0].seq + 1) {
        return Err(samples(format!(
            "samples {} to {} are missing: the identification needs every sample of the test",
            w[0].seq + 1,
            w[1].seq - 1
        )));
    }
    let span_ns = states.last().unwrap().sample_time_ns - states[0].sample_time_ns;
    let sample_period_s = span_ns as f64 * 1e-9 / (states.len() - 1) as f64;
    let commanded_m = (!commands.is_empty()).then(|| {
        let mut held = 0.0;
        states
            .iter()
            .map(|s| {
                if let Some(u) = commands.get(&s.seq) {
                    held = *u;
                }
                held
            })
            .collect()
    });
    Ok(Trace {
        sample_period_s,
        twist_angle_rad: states.iter().map(|s| s.twist_angle_rad).collect(),
        couple_m: states
            .iter()
            .map(|s| 0.5 * (s.skew_position_1_m - s.skew_position_2_m))
            .collect(),
        commanded_m,
        rope_length_m: states.iter().map(|s| s.rope_length_m).collect(),
    })
}
