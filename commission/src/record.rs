//! A test's [`Trace`] from a run record (`.rtgrun`): a gateway's or a
//! simulated plant's, whose state samples carry the measured twist, the
//! drives' positions and the rope length, and whose commands (when it kept
//! them) the couple commanded for each sample; or the samples of a twist
//! test the gateway ran (`rtg-ctl test`), flagged in their status, with
//! the couple that test commanded.

use std::path::Path;

use protocol::record::RecordReader;
use protocol::twist_test::{AfterExcitation, TwistTest};
use protocol::{Message, OperatorAction, StatusBits};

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

/// What a record holds for a trace: its states, its commands by the
/// sample they answer, and its operators' twist tests, in order.
struct Read {
    states: Vec<protocol::StateSample>,
    commands: std::collections::BTreeMap<u64, f64>,
    tests: Vec<TwistTest>,
}

fn read(path: &Path) -> Result<Read, RecordTraceError> {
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
    let mut read = Read {
        states: Vec::new(),
        commands: std::collections::BTreeMap::new(),
        tests: Vec::new(),
    };
    for entry in reader {
        let reason = |reason: String| RecordTraceError::Record {
            path: name.clone(),
            reason,
        };
        let entry = entry.map_err(|e| reason(e.to_string()))?;
        match entry.message().map_err(|e| reason(e.to_string()))? {
            Message::State(s) => read.states.push(s),
            Message::Command(c) => {
                read.commands
                    .insert(c.answers_state_seq, c.skew_displacement_m);
            }
            Message::Operator(o) => {
                if let OperatorAction::StartTest { test } = o.action {
                    read.tests.push(test);
                }
            }
            _ => {}
        }
    }
    Ok(read)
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
    let mut read = read(path)?;
    read.states
        .retain(|s| s.seq >= from && to.is_none_or(|t| s.seq < t));
    let commands = std::mem::take(&mut read.commands);
    trace(
        path,
        read.states,
        |seq| commands.get(&seq).copied(),
        !commands.is_empty(),
    )
}

/// The last twist test of a gateway's record (`rtg-ctl test`): its
/// samples (those its status flags) as a trace, the couple commanded
/// recomputed from the test as the gateway computed it (the controller's
/// commands, refused meanwhile, are not the couple's), and after the
/// excitation of a closed-loop release the controller's. `None`: the
/// record holds no test.
pub fn trace_of_test(path: &Path) -> Result<Option<(Trace, TwistTest)>, RecordTraceError> {
    Ok(test_of_record(path)?.map(|t| (t.trace, t.test)))
}

/// A record's last twist test: its trace, the test, and the sample just
/// before it (the crane at rest, as the file read it).
#[derive(Debug, Clone)]
pub struct RecordedTest {
    /// The test's samples.
    pub trace: Trace,
    /// The test.
    pub test: TwistTest,
    /// The sample before its first.
    pub at_rest: protocol::StateSample,
}

/// [`trace_of_test`] with the sample before the test.
pub fn test_of_record(path: &Path) -> Result<Option<RecordedTest>, RecordTraceError> {
    let read = read(path)?;
    let Some(test) = read.tests.last().copied() else {
        return Ok(None);
    };
    let flagged = |s: &protocol::StateSample| s.status.contains(StatusBits::TWIST_TEST);
    // The last run of flagged samples: the last test's (an earlier test
    // refused or aborted left its own, or none).
    let Some(end) = read.states.iter().rposition(flagged) else {
        return Err(RecordTraceError::Samples {
            path: path.display().to_string(),
            reason: "the record holds a twist test but no sample of one: refused, or the record ends before it began".into(),
        });
    };
    let begin = read.states[..=end]
        .iter()
        .rposition(|s| !flagged(s))
        .map_or(0, |i| i + 1);
    let states = read.states[begin..=end].to_vec();
    let first_seq = states[0].seq;
    // The test's time is its samples' count from its first: that first
    // sample must be the test's own, not one after an incomplete SYNC.
    if begin == 0 || read.states[begin - 1].seq + 1 != first_seq {
        return Err(RecordTraceError::Samples {
            path: path.display().to_string(),
            reason: format!("the sample before the test's first flagged one (seq {first_seq}) is missing: its start is not known"),
        });
    }
    let period_s = sample_period_s(&states);
    let commands = read.commands;
    let commanded = move |seq: u64| {
        let t_s = (seq - first_seq) as f64 * period_s;
        if test.after == AfterExcitation::ClosedLoop && t_s >= test.excite_s() {
            commands.get(&seq).copied()
        } else {
            Some(test.couple_m(t_s))
        }
    };
    Ok(Some(RecordedTest {
        trace: trace(path, states, commanded, true)?,
        test,
        at_rest: read.states[begin - 1],
    }))
}

/// The sample period of contiguous samples, s (their sample times').
fn sample_period_s(states: &[protocol::StateSample]) -> f64 {
    let span_ns = states.last().map_or(0, |s| s.sample_time_ns) - states[0].sample_time_ns;
    span_ns as f64 * 1e-9 / (states.len().max(2) - 1) as f64
}

/// A trace of contiguous `states`, the couple commanded for sample seq by
/// `commanded` (a sample without one holds the one before).
fn trace(
    path: &Path,
    states: Vec<protocol::StateSample>,
    commanded: impl Fn(u64) -> Option<f64>,
    has_commands: bool,
) -> Result<Trace, RecordTraceError> {
    let name = path.display().to_string();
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
    let sample_period_s = sample_period_s(&states);
    let commanded_m = has_commands.then(|| {
        let mut held = 0.0;
        states
            .iter()
            .map(|s| {
                if let Some(u) = commanded(s.seq) {
                    held = u;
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
