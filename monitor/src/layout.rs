//! What a user opens in the Foxglove app or Lichtblick to see a crane's
//! loop live from `rtg-monitor foxglove`: a layout (the apps' JSON layout
//! format) with the paper's figures as plots (Figure 6's twist angle,
//! Figure 7's skew displacement), the law's feedback gain F and Lyapunov
//! matrix P (Figures 8 and 9), the loop's round trip and missed deadlines,
//! and the health events as a log (`/rtg/<crane>/log`, each event as a
//! `foxglove.Log`, which the apps' Log panel reads).
//!
//! The layout is made here, not written by hand, so that every topic and
//! field it names is checked against the schemas the server advertises
//! ([`check_layout`]); deploy/foxglove/ ships the one for crane 41, and
//! `rtg-monitor foxglove-layout --crane N` writes it for any crane.
//! Angles stay in radians, as in the messages (the apps' `.@degrees`
//! modifier is not in every client).

use protocol::wire::MessageKind;
use protocol::{CraneId, HealthEvent, NodeState};
use serde::Serialize;
use serde_json::{json, Value};

use crate::channel::ChannelId;

/// A health event as a `foxglove.Log` message: the shape the apps' Log
/// panel reads (its schema name is what the panel looks for).
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
pub struct LogLine {
    /// When the event was raised.
    pub timestamp: LogTime,
    /// foxglove.Log's level: 2 info, 3 warning, 4 error.
    pub level: u8,
    /// What happened, in words.
    pub message: String,
    /// Who said it: the crane's service, and its CANopen node.
    pub name: String,
    /// Not a source file: empty.
    pub file: String,
    /// Not a source line: 0.
    pub line: u32,
}

/// foxglove's time: seconds and nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, schemars::JsonSchema)]
pub struct LogTime {
    /// Seconds since the Unix epoch.
    pub sec: u32,
    /// Nanoseconds within the second.
    pub nsec: u32,
}

/// The schema name the apps' Log panel reads.
pub const LOG_SCHEMA_NAME: &str = "foxglove.Log";

/// The log channel's topic of a crane.
pub fn log_topic(crane: CraneId) -> String {
    format!("/rtg/{crane}/log")
}

/// The log channel's JSON schema.
pub fn log_schema() -> String {
    schemars::schema_for!(LogLine).as_value().to_string()
}

/// A health event as a log line: a latched or active fault is an error,
/// a safe stop a warning, the rest information.
pub fn log_line(event: &HealthEvent) -> LogLine {
    let level = match (&event.fault, event.state) {
        (Some(f), _) if f.latched || f.active => 4,
        (_, NodeState::SafeStop) => 3,
        _ => 2,
    };
    let node = match event.node.canopen_node_id {
        Some(id) => format!("{:?} (CANopen node {id})", event.node.role),
        None => format!("{:?}", event.node.role),
    };
    let fault = match &event.fault {
        Some(f) => format!(
            "; fault {:?}{}{}",
            f.code,
            if f.latched { ", latched" } else { "" },
            if f.active { ", active" } else { ", cleared" }
        ),
        None => String::new(),
    };
    LogLine {
        timestamp: LogTime {
            sec: (event.time_unix_ns / 1_000_000_000).min(u64::from(u32::MAX)) as u32,
            nsec: (event.time_unix_ns % 1_000_000_000) as u32,
        },
        level,
        message: format!("{node}: {:?}{fault}", event.state),
        name: format!("rtg/{}/{:?}", event.crane_id, event.node.role),
        file: String::new(),
        line: 0,
    }
}

fn topic(crane: CraneId, kind: MessageKind) -> String {
    ChannelId { crane, kind }.topic()
}

fn plot(title: &str, paths: &[String]) -> Value {
    json!({
        "title": title,
        "paths": paths.iter().map(|p| json!({
            "value": p,
            "enabled": true,
            "timestampMethod": "receiveTime",
        })).collect::<Vec<_>>(),
        "showXAxisLabels": true,
        "showYAxisLabels": true,
        "showLegend": true,
        "legendDisplay": "floating",
        "isSynced": true,
        "xAxisVal": "timestamp",
        "followingViewWidth": 30,
    })
}

/// The layout of one crane.
pub fn foxglove_layout(crane: CraneId) -> Value {
    let state = topic(crane, MessageKind::State);
    let cmd = topic(crane, MessageKind::Command);
    let telemetry = topic(crane, MessageKind::ControllerTelemetry);
    let looped = topic(crane, MessageKind::LoopTelemetry);
    let config = json!({
        "Plot!twist": plot(
            "Twist angle, rad (the paper's Figure 6)",
            &[format!("{state}.twist_angle_rad")],
        ),
        "Plot!skew": plot(
            "Skew displacement u, m (Figure 7): commanded and the trolleys'",
            &[
                format!("{cmd}.skew_displacement_m"),
                format!("{state}.skew_position_1_m"),
                format!("{state}.skew_position_2_m"),
            ],
        ),
        "Plot!gain": plot(
            "Feedback gain F (Figure 8)",
            &[
                format!("{telemetry}.feedback_gain_f[0]"),
                format!("{telemetry}.feedback_gain_f[1]"),
            ],
        ),
        "Plot!lyapunov": plot(
            "Lyapunov matrix P: p11, p12, p22 (Figure 9)",
            &[
                format!("{telemetry}.lyapunov_p[0]"),
                format!("{telemetry}.lyapunov_p[1]"),
                format!("{telemetry}.lyapunov_p[2]"),
            ],
        ),
        "Plot!loop": plot(
            "Loop: round trip p50 and p99, ns; missed deadlines per window",
            &[
                format!("{looped}.round_trip.p50_ns"),
                format!("{looped}.round_trip.p99_ns"),
                format!("{looped}.missed_deadlines"),
            ],
        ),
        "Log!health": {
            "topicToRender": log_topic(crane),
            "minLogLevel": 1,
            "searchTerms": [],
        },
    });
    json!({
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "linkedGlobalVariables": [],
        "playbackConfig": { "speed": 1 },
        "layout": {
            "direction": "row",
            "first": {
                "direction": "column",
                "first": "Plot!twist",
                "second": {
                    "direction": "column",
                    "first": "Plot!skew",
                    "second": "Plot!loop",
                },
                "splitPercentage": 40,
            },
            "second": {
                "direction": "column",
                "first": "Plot!gain",
                "second": {
                    "direction": "column",
                    "first": "Plot!lyapunov",
                    "second": "Log!health",
                },
                "splitPercentage": 33,
            },
            "splitPercentage": 60,
        },
    })
}

/// Every message path a layout names (a topic, then its field path).
pub fn layout_paths(layout: &Value) -> Vec<String> {
    let mut paths = Vec::new();
    if let Some(panels) = layout["configById"].as_object() {
        for panel in panels.values() {
            for p in panel["paths"].as_array().into_iter().flatten() {
                if let Some(v) = p["value"].as_str() {
                    paths.push(v.to_owned());
                }
            }
            if let Some(t) = panel["topicToRender"].as_str() {
                paths.push(t.to_owned());
            }
        }
    }
    paths
}

/// Checks that every path of `layout` names an advertised topic and a
/// field its schema has: `advertised(topic)` is that topic's JSON schema,
/// or none when the server did not advertise it. The errors name each
/// path that does not resolve, and why.
pub fn check_layout(layout: &Value, advertised: impl Fn(&str) -> Option<Value>) -> Vec<String> {
    let mut errors = Vec::new();
    for path in layout_paths(layout) {
        // Topics are /rtg/<crane>/<kind>: the field path starts at the
        // first '.' after the topic.
        let (topic, fields) = match path.find('.') {
            Some(i) => (&path[..i], &path[i + 1..]),
            None => (path.as_str(), ""),
        };
        let Some(schema) = advertised(topic) else {
            errors.push(format!("{path}: topic {topic} is not advertised"));
            continue;
        };
        if let Err(e) = resolve(&schema, fields) {
            errors.push(format!("{path}: {e}"));
        }
    }
    errors
}

/// Follows a field path (`round_trip.p50_ns`, `lyapunov_p[2]`) through a
/// JSON schema, to a number (or, for an empty path, the message).
fn resolve(schema: &Value, fields: &str) -> Result<(), String> {
    let mut at = schema.clone();
    for part in fields.split('.').filter(|p| !p.is_empty()) {
        let (name, index) = match part.split_once('[') {
            Some((n, i)) => (n, Some(i.trim_end_matches(']'))),
            None => (part, None),
        };
        at = deref(schema, &at);
        at = at["properties"]
            .get(name)
            .cloned()
            .ok_or_else(|| format!("no field {name:?}"))?;
        if let Some(index) = index {
            let i: usize = index
                .parse()
                .map_err(|_| format!("{name}[{index}]: not an index"))?;
            at = deref(schema, &at);
            let len = at["maxItems"].as_u64().unwrap_or(0) as usize;
            if i >= len {
                return Err(format!("{name}[{i}]: the array has {len} items"));
            }
            at = at["items"].clone();
        }
    }
    let at = deref(schema, &at);
    let ty = &at["type"];
    let is_number = |t: &Value| t == "number" || t == "integer";
    let numeric = is_number(ty) || ty.as_array().is_some_and(|a| a.iter().any(is_number));
    if !fields.is_empty() && !numeric {
        return Err(format!("{fields} is not a number ({at})"));
    }
    Ok(())
}

/// A schema node with its `$ref` (to `#/$defs/...`) followed.
fn deref(root: &Value, node: &Value) -> Value {
    match node["$ref"].as_str() {
        Some(r) => {
            let name = r.trim_start_matches("#/$defs/");
            root["$defs"][name].clone()
        }
        None => node.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::channel;

    fn schema_of(topic: &str) -> Option<Value> {
        let kind = match topic.rsplit('/').next()? {
            "log" => return serde_json::from_str(&log_schema()).ok(),
            "state" => MessageKind::State,
            "cmd" => MessageKind::Command,
            "telemetry" => MessageKind::ControllerTelemetry,
            "loop" => MessageKind::LoopTelemetry,
            _ => return None,
        };
        serde_json::from_str(&channel::schema(kind).1).ok()
    }

    #[test]
    fn the_layout_names_only_fields_the_schemas_have() {
        let layout = foxglove_layout(41);
        assert_eq!(layout_paths(&layout).len(), 13);
        assert_eq!(check_layout(&layout, schema_of), Vec::<String>::new());
    }

    #[test]
    fn a_wrong_field_an_index_past_the_array_and_an_unknown_topic_are_caught() {
        let mut layout = foxglove_layout(41);
        let paths = &mut layout["configById"]["Plot!gain"]["paths"];
        paths[0]["value"] = json!("/rtg/41/telemetry.feedback_gain_k[0]");
        paths[1]["value"] = json!("/rtg/41/telemetry.feedback_gain_f[2]");
        layout["configById"]["Log!health"]["topicToRender"] = json!("/rtg/41/logs");
        let errors = check_layout(&layout, schema_of);
        assert_eq!(errors.len(), 3, "{errors:?}");
        assert!(errors
            .iter()
            .any(|e| e.contains("no field \"feedback_gain_k\"")));
        assert!(errors.iter().any(|e| e.contains("has 2 items")));
        assert!(errors.iter().any(|e| e.contains("not advertised")));
    }

    #[test]
    fn the_shipped_layout_is_the_one_made_here() {
        let shipped = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../deploy/foxglove/rtg-crane-41.json"
        ))
        .expect("deploy/foxglove/rtg-crane-41.json is shipped");
        let shipped: Value = serde_json::from_str(&shipped).unwrap();
        assert_eq!(
            shipped,
            foxglove_layout(41),
            "regenerate it: rtg-monitor foxglove-layout --crane 41 > deploy/foxglove/rtg-crane-41.json"
        );
    }
}
