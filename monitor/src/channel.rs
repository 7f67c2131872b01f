//! What a recording is made of: one channel per crane and message kind
//! (`/rtg/41/state`, `/rtg/41/cmd`, ...), each message as JSON with a JSON
//! schema per channel (so Foxglove plots its fields by name), and the flat
//! row of the same message for CSV.

use protocol::wire::MessageKind;
use protocol::{CraneId, Message};
use serde_json::Value;

/// A channel: one crane's messages of one kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ChannelId {
    /// The crane.
    pub crane: CraneId,
    /// The kind.
    pub kind: MessageKind,
}

impl ChannelId {
    /// The message's channel.
    pub fn of(message: &Message) -> Self {
        ChannelId {
            crane: message.crane_id(),
            kind: message.kind(),
        }
    }

    /// The MCAP topic, `/rtg/<crane>/<kind>`, as the Zenoh key reads.
    pub fn topic(self) -> String {
        format!("/rtg/{}/{}", self.crane, self.kind.name())
    }

    /// A file-name stem, `crane41-state`.
    pub fn stem(self) -> String {
        format!("crane{}-{}", self.crane, self.kind.name())
    }
}

/// The schema's name and its JSON schema text, per kind.
pub fn schema(kind: MessageKind) -> (&'static str, String) {
    use protocol::*;
    let (name, schema) = match kind {
        MessageKind::State => ("rtg.StateSample", schemars::schema_for!(StateSample)),
        MessageKind::Command => (
            "rtg.ActuatorCommand",
            schemars::schema_for!(ActuatorCommand),
        ),
        MessageKind::ControllerTelemetry => (
            "rtg.ControllerTelemetry",
            schemars::schema_for!(ControllerTelemetry),
        ),
        MessageKind::LoopTelemetry => ("rtg.LoopTelemetry", schemars::schema_for!(LoopTelemetry)),
        MessageKind::Health => ("rtg.HealthEvent", schemars::schema_for!(HealthEvent)),
        MessageKind::Operator => (
            "rtg.OperatorCommand",
            schemars::schema_for!(OperatorCommand),
        ),
        MessageKind::Status => ("rtg.GatewayStatus", schemars::schema_for!(GatewayStatus)),
        MessageKind::SiteLink => (
            "rtg.SiteLinkTelemetry",
            schemars::schema_for!(SiteLinkTelemetry),
        ),
    };
    (name, schema.as_value().to_string())
}

/// The message as JSON: its fields by name, SI units as in the message
/// (angles in radians, Foxglove's `.@degrees` shows degrees).
pub fn to_json(message: &Message) -> Value {
    let value = match message {
        Message::State(m) => serde_json::to_value(m),
        Message::Command(m) => serde_json::to_value(m),
        Message::ControllerTelemetry(m) => serde_json::to_value(m),
        Message::LoopTelemetry(m) => serde_json::to_value(m),
        Message::Health(m) => serde_json::to_value(m),
        Message::Operator(m) => serde_json::to_value(m),
        Message::Status(m) => serde_json::to_value(m),
        Message::SiteLink(m) => serde_json::to_value(m),
    };
    // Every message is plain data: serialization cannot fail.
    value.unwrap_or(Value::Null)
}

/// The sequence number a message carries in a contiguous stream, where
/// there is one: a gap in it is a message missed. Health events and
/// operator commands are events (several services share the key), not a
/// stream.
pub fn stream_seq(message: &Message) -> Option<u64> {
    match message {
        Message::State(m) => Some(m.seq),
        Message::Command(m) => Some(m.seq),
        Message::ControllerTelemetry(m) => Some(m.seq),
        Message::LoopTelemetry(m) => Some(m.seq),
        Message::SiteLink(m) => Some(m.seq),
        Message::Health(_) | Message::Operator(_) | Message::Status(_) => None,
    }
}

/// The columns of a CSV channel, fixed by its first message: numbers,
/// booleans and strings are cells; objects and arrays are flattened
/// (`round_trip.p99_ns`, `feedback_gain_f.0`); anything else (a null
/// option, a list) is one cell of JSON text, so no field is ever lost.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Columns(pub Vec<String>);

impl Columns {
    /// The columns of `first`.
    pub fn of(first: &Value) -> Self {
        let mut out = Vec::new();
        flatten_names(first, String::new(), &mut out);
        Columns(out)
    }

    /// A message's cells under these columns (a field absent from it is
    /// an empty cell; a field that is an object where the first message
    /// had none is its JSON text).
    pub fn row(&self, value: &Value) -> Vec<String> {
        self.0.iter().map(|c| cell(lookup(value, c))).collect()
    }
}

fn flatten_names(value: &Value, prefix: String, out: &mut Vec<String>) {
    let join = |k: &str| {
        if prefix.is_empty() {
            k.to_owned()
        } else {
            format!("{prefix}.{k}")
        }
    };
    match value {
        Value::Object(map) if !map.is_empty() => {
            for (k, v) in map {
                flatten_names(v, join(k), out);
            }
        }
        Value::Array(items) if !items.is_empty() && items.iter().all(is_flat) => {
            for (i, v) in items.iter().enumerate() {
                flatten_names(v, join(&i.to_string()), out);
            }
        }
        _ => out.push(prefix),
    }
}

/// Numbers, and arrays of numbers (a gain vector, P's entries), become
/// columns; lists of records do not.
fn is_flat(v: &Value) -> bool {
    match v {
        Value::Number(_) | Value::Bool(_) => true,
        Value::Array(items) => items.iter().all(is_flat),
        _ => false,
    }
}

fn lookup<'a>(value: &'a Value, path: &str) -> Option<&'a Value> {
    path.split('.').try_fold(value, |v, part| match v {
        Value::Object(map) => map.get(part),
        Value::Array(items) => part.parse::<usize>().ok().and_then(|i| items.get(i)),
        _ => None,
    })
}

fn cell(value: Option<&Value>) -> String {
    let text = match value {
        None | Some(Value::Null) => String::new(),
        Some(Value::String(s)) => s.clone(),
        Some(Value::Number(n)) => n.to_string(),
        Some(Value::Bool(b)) => b.to_string(),
        Some(other) => other.to_string(),
    };
    // RFC 4180: a cell with a comma, a quote or a line break is quoted.
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn nested_objects_and_number_arrays_become_columns_and_the_rest_json_cells() {
        let first = json!({
            "seq": 1, "law": "Irl", "gain": [1.5, -2.0],
            "round_trip": {"p50_ns": 10, "p99_ns": 20},
            "fault": null, "nodes": [{"id": 2}]
        });
        let columns = Columns::of(&first);
        assert_eq!(
            columns.0,
            [
                "seq",
                "law",
                "gain.0",
                "gain.1",
                "round_trip.p50_ns",
                "round_trip.p99_ns",
                "fault",
                "nodes"
            ]
        );
        let later = json!({
            "seq": 2, "law": "Irl", "gain": [3.0, 4.0],
            "round_trip": {"p50_ns": 11, "p99_ns": 21},
            "fault": {"code": "DriveFault", "latched": true}, "nodes": []
        });
        assert_eq!(
            columns.row(&later),
            [
                "2",
                "Irl",
                "3.0",
                "4.0",
                "11",
                "21",
                "\"{\"\"code\"\":\"\"DriveFault\"\",\"\"latched\"\":true}\"",
                "[]"
            ]
        );
    }

    #[test]
    fn every_kind_has_a_schema_that_names_its_fields() {
        for kind in MessageKind::ALL {
            let (name, text) = schema(kind);
            let v: Value = serde_json::from_str(&text).unwrap();
            assert!(name.starts_with("rtg."), "{name}");
            assert!(v["properties"].is_object(), "{name}: {text}");
        }
        let (_, state) = schema(MessageKind::State);
        assert!(state.contains("twist_angle_rad"));
    }
}
