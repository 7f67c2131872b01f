//! `rtg._rtg`: the Rust half of the project's Python package. Python gets
//! the wire codec, the key expressions, the run records and the
//! controller's design from the crates the services are built from, so
//! that a law written in Python speaks exactly the services' bytes and
//! starts from exactly their design; nothing here is re-implemented.
//!
//! Messages cross into Python as dicts (pythonize over the messages' own
//! serde derives): a field is the Rust field's name, an enum a string (a
//! unit variant) or a one-key dict (a variant with data).

use std::fs::File;
use std::io::{BufReader, BufWriter};

use protocol::record::{RecordClock, RecordReader, RecordWriter, RunHeader};
use protocol::{
    encode as wire_encode, keys, ActuatorCommand, ControllerTelemetry, GatewayStatus, HealthEvent,
    LoopTelemetry, Message, OperatorCommand, SiteLinkTelemetry, StateSample,
};
use pyo3::exceptions::{PyIOError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use pythonize::{depythonize, pythonize};

/// The message kinds by the names the wire's envelope gives them.
const KINDS: [&str; 8] = [
    "state",
    "cmd",
    "telemetry",
    "loop",
    "health",
    "operator",
    "status",
    "site_link",
];

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// The kind and the fields of one message.
fn message_to_python<'py>(
    py: Python<'py>,
    message: &Message,
) -> PyResult<(String, Bound<'py, PyAny>)> {
    let (kind, fields) = match message {
        Message::State(m) => ("state", pythonize(py, m)),
        Message::Command(m) => ("cmd", pythonize(py, m)),
        Message::ControllerTelemetry(m) => ("telemetry", pythonize(py, m)),
        Message::LoopTelemetry(m) => ("loop", pythonize(py, m)),
        Message::Health(m) => ("health", pythonize(py, m)),
        Message::Operator(m) => ("operator", pythonize(py, m)),
        Message::Status(m) => ("status", pythonize(py, m)),
        Message::SiteLink(m) => ("site_link", pythonize(py, m)),
    };
    Ok((kind.to_owned(), fields.map_err(value_error)?))
}

/// Decodes one payload as the services do (envelope, version, kind,
/// body, no trailing byte): `(kind, fields)`. A payload that is not a
/// message raises ValueError naming why.
#[pyfunction]
fn decode<'py>(py: Python<'py>, payload: &[u8]) -> PyResult<(String, Bound<'py, PyAny>)> {
    let message = Message::decode_any(payload).map_err(value_error)?;
    message_to_python(py, &message)
}

/// Encodes a message of `kind` (one of KINDS) from its fields. A missing,
/// extra-typed or unknown field raises ValueError naming it.
#[pyfunction]
fn encode<'py>(
    py: Python<'py>,
    kind: &str,
    fields: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyBytes>> {
    fn from<T: serde::de::DeserializeOwned>(kind: &str, fields: &Bound<'_, PyAny>) -> PyResult<T> {
        depythonize(fields).map_err(|e| PyValueError::new_err(format!("a {kind} message: {e}")))
    }
    let message = match kind {
        "state" => Message::State(from::<StateSample>(kind, fields)?),
        "cmd" => Message::Command(from::<ActuatorCommand>(kind, fields)?),
        "telemetry" => Message::ControllerTelemetry(from::<ControllerTelemetry>(kind, fields)?),
        "loop" => Message::LoopTelemetry(from::<LoopTelemetry>(kind, fields)?),
        "health" => Message::Health(from::<HealthEvent>(kind, fields)?),
        "operator" => Message::Operator(from::<OperatorCommand>(kind, fields)?),
        "status" => Message::Status(from::<GatewayStatus>(kind, fields)?),
        "site_link" => Message::SiteLink(from::<SiteLinkTelemetry>(kind, fields)?),
        other => {
            return Err(PyValueError::new_err(format!(
                "unknown message kind {other:?}: one of {}",
                KINDS.join(", ")
            )))
        }
    };
    Ok(PyBytes::new(py, &message.encode()))
}

/// A command's payload from its fields, the loop's hot path: no dict.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn encode_command<'py>(
    py: Python<'py>,
    crane_id: u32,
    seq: u64,
    answers_state_seq: u64,
    state_receive_unix_ns: u64,
    publish_unix_ns: u64,
    skew_displacement_m: f64,
) -> Bound<'py, PyBytes> {
    let command = ActuatorCommand {
        crane_id,
        seq,
        answers_state_seq,
        state_receive_unix_ns,
        publish_unix_ns,
        skew_displacement_m,
        mode: protocol::CommandMode::Track,
    };
    PyBytes::new(py, &wire_encode(&command))
}

/// A state sample's fields as a tuple, the loop's hot path: (crane_id,
/// seq, sample_time_ns, twist_angle_rad, twist_rate_rad_s, rope_length_m,
/// skew_position_1_m, skew_position_2_m, status). Anything but a state
/// sample raises ValueError.
#[pyfunction]
#[allow(clippy::type_complexity)]
fn decode_state(payload: &[u8]) -> PyResult<(u32, u64, u64, f64, f64, f64, f64, f64, u16)> {
    let s: StateSample = protocol::decode(payload).map_err(value_error)?;
    Ok((
        s.crane_id,
        s.seq,
        s.sample_time_ns,
        s.twist_angle_rad,
        s.twist_rate_rad_s,
        s.rope_length_m,
        s.skew_position_1_m,
        s.skew_position_2_m,
        s.status.0,
    ))
}

/// Key expressions, as protocol::keys writes them.
#[pyfunction]
fn key(crane: u32, topic: &str) -> PyResult<String> {
    Ok(match topic {
        "state" => keys::state(crane),
        "cmd" => keys::command(crane),
        "telemetry" => keys::telemetry(crane),
        "loop" => keys::loop_telemetry(crane),
        "health" => keys::health(crane),
        "operator" => keys::operator(crane),
        "status" => keys::status(crane),
        "site_link" => keys::site_link(crane),
        other => {
            return Err(PyValueError::new_err(format!(
                "unknown topic {other:?}: one of {}",
                KINDS.join(", ")
            )))
        }
    })
}

/// `rtg/<crane>/alive/<role>`, a service's liveliness token.
#[pyfunction]
fn alive_key(crane: u32, role: &str) -> String {
    keys::alive(crane, role)
}

/// The law's design from a file's `[controller]` section, as
/// rtg-controller makes it (the same rules: reference model, Bryson's Q
/// and R, F(0)): the nominal model, the weights and the limits, and, when
/// the law is LQR, the certification of its gain, which a Python law
/// computing the same gain inherits.
#[pyfunction]
#[pyo3(signature = (path, law=None))]
fn controller_design<'py>(
    py: Python<'py>,
    path: &str,
    law: Option<&str>,
) -> PyResult<Bound<'py, PyDict>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| PyIOError::new_err(format!("reading {path}: {e}")))?;
    let table: toml::Table = text
        .parse()
        .map_err(|e| PyValueError::new_err(format!("{path}: not valid TOML: {e}")))?;
    let mut config = controller::ControllerConfig::from_table(&table)
        .map_err(|e| PyValueError::new_err(format!("in {path}: {e}")))?;
    if let Some(key) = law {
        config.law = controller::LawName::from_key(key).ok_or_else(|| {
            PyValueError::new_err(format!(
                "law {key}: unknown; choose one of {}",
                controller::LawName::ALL.map(|l| l.key()).join(", ")
            ))
        })?;
    }
    // Law::build refuses what rtg-controller refuses (an uncertified gain).
    controller::Law::build(&config)
        .map_err(|e| PyValueError::new_err(format!("in {path}: {e}")))?;
    let design = controller::design::Design::new(&config)
        .map_err(|e| PyValueError::new_err(format!("in {path}: {e}")))?;
    let d = PyDict::new(py);
    d.set_item("law", config.law.key())?;
    d.set_item("a21", design.model.a21)?;
    d.set_item("a22", design.model.a22)?;
    d.set_item("b_times_l", design.model.b_times_l)?;
    d.set_item("rope_length_m", design.rope_length_m)?;
    d.set_item("skew_limit_m", design.skew_limit_m)?;
    d.set_item("q", [design.q[(0, 0)], design.q[(1, 1)]])?;
    d.set_item("r", design.r)?;
    d.set_item("a_m", [design.a_m[(1, 0)], design.a_m[(1, 1)]])?;
    d.set_item("f_m", design.f_m)?;
    d.set_item("f_0", design.f_0)?;
    d.set_item(
        "lyapunov_p",
        [
            design.lyapunov_p[(0, 0)],
            design.lyapunov_p[(0, 1)],
            design.lyapunov_p[(1, 1)],
        ],
    )?;
    d.set_item("period_s", design.period_s)?;
    d.set_item("nominal_period_s", config.nominal_period_s)?;
    d.set_item(
        "lqr_schedule_on_rope_length",
        config.lqr_schedule_on_rope_length,
    )?;
    d.set_item("prediction_delay_s", config.prediction_delay_s)?;
    d.set_item("cranes", config.cranes.clone())?;
    d.set_item("adaptation_gain_f", config.adaptation_gain_f)?;
    d.set_item("adaptation_gain_g", config.adaptation_gain_g)?;
    d.set_item(
        "reference_start",
        match config.reference_start {
            controller::config::ReferenceStart::Rest => "rest",
            controller::config::ReferenceStart::Plant => "plant",
        },
    )?;
    // The adaptive laws' certified gain set (their projection's box).
    if let Ok(gain_box) = design.gain_box() {
        let b = PyDict::new(py);
        b.set_item("lo", gain_box.lo)?;
        b.set_item("hi", gain_box.hi)?;
        d.set_item("gain_box", b)?;
    }
    Ok(d)
}

/// A record's header and its entries, `(receive_time_ns, kind, fields)`.
type Record<'py> = (Bound<'py, PyAny>, Vec<(u64, String, Bound<'py, PyAny>)>);

/// Every entry of a run record: the header, then `(receive_time_ns, kind,
/// fields)` per message. A record cut short (a process killed while
/// writing) yields what it holds and raises nothing; a corrupt frame
/// raises ValueError naming it.
#[pyfunction]
fn read_record<'py>(py: Python<'py>, path: &str) -> PyResult<Record<'py>> {
    let file = File::open(path).map_err(|e| PyIOError::new_err(format!("opening {path}: {e}")))?;
    let reader = RecordReader::new(BufReader::new(file))
        .map_err(|e| PyValueError::new_err(format!("{path}: {e}")))?;
    let header = pythonize(py, reader.header()).map_err(value_error)?;
    let mut entries = Vec::new();
    for entry in reader {
        let entry = entry.map_err(|e| PyValueError::new_err(format!("{path}: {e}")))?;
        let message = entry
            .message()
            .map_err(|e| PyValueError::new_err(format!("{path}: entry {}: {e}", entries.len())))?;
        let (kind, fields) = message_to_python(py, &message)?;
        entries.push((entry.receive_time_ns, kind, fields));
    }
    Ok((header, entries))
}

/// A run record being written (the format every service writes, which
/// rtg-monitor and the commissioning tools read).
#[pyclass]
struct RecordFile {
    writer: Option<RecordWriter<BufWriter<File>>>,
    path: String,
}

#[pymethods]
impl RecordFile {
    /// Creates `path` with a header naming `writer` and `note`, on the
    /// wall clock.
    #[new]
    fn new(path: &str, writer: &str, note: &str) -> PyResult<Self> {
        let file =
            File::create(path).map_err(|e| PyIOError::new_err(format!("creating {path}: {e}")))?;
        let header = RunHeader {
            writer: writer.to_owned(),
            scenario: String::new(),
            started_unix_ns: protocol::unix_now_ns(),
            clock: RecordClock::UnixWall,
            note: note.to_owned(),
        };
        let writer = RecordWriter::new(BufWriter::new(file), &header)
            .map_err(|e| PyIOError::new_err(format!("writing {path}: {e}")))?;
        Ok(RecordFile {
            writer: Some(writer),
            path: path.to_owned(),
        })
    }

    /// Appends one payload as received (or sent) at `time_ns`.
    fn append(&mut self, time_ns: u64, payload: &[u8]) -> PyResult<()> {
        let writer = self
            .writer
            .as_mut()
            .ok_or_else(|| PyIOError::new_err(format!("{}: already finished", self.path)))?;
        writer
            .append(time_ns, payload)
            .map_err(|e| PyIOError::new_err(format!("writing {}: {e}", self.path)))
    }

    /// Writes the end of the record; the file is whole after this.
    fn finish(&mut self) -> PyResult<()> {
        if let Some(writer) = self.writer.take() {
            writer
                .finish()
                .map_err(|e| PyIOError::new_err(format!("finishing {}: {e}", self.path)))?;
        }
        Ok(())
    }
}

/// One candump line's fields: time, interface, identifier, flags, data.
type CandumpRow = (u64, String, u32, bool, bool, bool, Vec<u8>);

/// Every frame of a candump log (`candump -l`, or `-L` lines), parsed by
/// the project's own reader (protocol::can::candump), the one its replay
/// uses: `(time_ns, interface, id, extended, remote, error, data)` per
/// line. A line that is not a candump line raises ValueError naming it.
#[pyfunction]
fn read_candump(path: &str) -> PyResult<Vec<CandumpRow>> {
    use protocol::can::candump::LogLine;
    let text = std::fs::read_to_string(path)
        .map_err(|e| PyIOError::new_err(format!("reading {path}: {e}")))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let l = LogLine::parse(line)
            .map_err(|e| PyValueError::new_err(format!("{path}:{}: {e}", i + 1)))?;
        rows.push((
            l.time_ns(),
            l.interface.clone(),
            l.frame.id(),
            l.frame.is_extended(),
            l.frame.is_remote(),
            l.frame.is_error(),
            l.frame.data().to_vec(),
        ));
    }
    Ok(rows)
}

/// Wall clock, ns since the Unix epoch, as the services stamp messages.
#[pyfunction]
fn unix_now_ns() -> u64 {
    protocol::unix_now_ns()
}

#[pymodule]
fn _rtg(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("WIRE_VERSION", protocol::wire::WIRE_VERSION)?;
    m.add("KINDS", KINDS.to_vec())?;
    // Benchmarks say which build they measured (maturin develop: "dev").
    m.add(
        "BUILD_PROFILE",
        if cfg!(debug_assertions) {
            "dev"
        } else {
            "release"
        },
    )?;
    m.add_function(wrap_pyfunction!(decode, m)?)?;
    m.add_function(wrap_pyfunction!(encode, m)?)?;
    m.add_function(wrap_pyfunction!(encode_command, m)?)?;
    m.add_function(wrap_pyfunction!(decode_state, m)?)?;
    m.add_function(wrap_pyfunction!(key, m)?)?;
    m.add_function(wrap_pyfunction!(alive_key, m)?)?;
    m.add_function(wrap_pyfunction!(controller_design, m)?)?;
    m.add_function(wrap_pyfunction!(read_record, m)?)?;
    m.add_function(wrap_pyfunction!(read_candump, m)?)?;
    m.add_function(wrap_pyfunction!(unix_now_ns, m)?)?;
    m.add_class::<RecordFile>()?;
    Ok(())
}
