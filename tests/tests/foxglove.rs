//! The monitor's live Foxglove server, checked by clients of the Foxglove
//! WebSocket protocol that this project did not write: the protocol's
//! reference client (npm's @foxglove/ws-protocol FoxgloveClient, which
//! Lichtblick embeds, tests/node/foxglove_reference_client.mjs) with its
//! default subprotocol `foxglove.websocket.v1` and with the SDK's
//! `foxglove.sdk.v1`, and a client written from the protocol's
//! specification on PyPI's `websockets` (tests/python/foxglove_client.py).
//! While a simulated crane runs in real time through the site's router,
//! all three at once are offered the crane's channels with their JSON
//! schemas, subscribe, and decode the state samples and commands (the
//! reference client checks each against its advertised schema with ajv);
//! the server offers no capability, so a client's publish is refused. The
//! shipped layout's topics and fields are checked against what the server
//! advertised.
//!
//! Needs the `websockets` package and tests/node's packages (./test.sh
//! installs both): plain `cargo test` lists it as ignored; run without
//! them, it fails saying so.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use lab::distributed::Children;
use rtg_tests::site::TestSite;
use serde_json::Value;

fn demo() -> &'static str {
    env!("CARGO_BIN_EXE_rtg-testbed")
}

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

#[test]
#[ignore = "needs the websockets package (PyPI): ./test.sh sets it up"]
fn an_independent_client_watches_a_running_crane_live_and_cannot_command_it() {
    let site = TestSite::new("foxglove").unwrap();
    let mut children = Children::default();
    let program = Path::new(demo());
    site.start_router(&mut children, program).unwrap();
    let monitor = site
        .start_service(
            &mut children,
            program,
            "monitor",
            &[
                "monitor",
                "foxglove",
                "--crane",
                "62",
                "--bind",
                "127.0.0.1:0",
                "--duration-s",
                "60",
            ],
        )
        .unwrap();
    let url = children
        .wait_for_stderr_line(monitor, "Foxglove server at ", Duration::from_secs(20))
        .unwrap();

    site.start_realtime_crane(
        &mut children,
        program,
        62,
        &root().join("scenarios/ci-short.toml"),
    )
    .unwrap();

    // The three clients at once, while the crane runs.
    let node = |subprotocol: Option<&str>| {
        let mut c = rtg_tests::external::node_script("foxglove_reference_client.mjs");
        c.arg(&url)
            .args(["/rtg/62/state", "/rtg/62/cmd", "--messages", "20"])
            .args(["--timeout", "30"]);
        for topic in layout_topics(62) {
            c.args(["--advertised", &topic]);
        }
        if let Some(s) = subprotocol {
            c.args(["--subprotocol", s]);
        }
        c.stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let reference = node(None);
    let reference_sdk = node(Some("foxglove.sdk.v1"));
    let out = Command::new(rtg_tests::external::python(&["websockets"]))
        .arg(root().join("tests/python/foxglove_client.py"))
        .arg(&url)
        .args(["/rtg/62/state", "/rtg/62/cmd", "--messages", "20"])
        .args(["--timeout", "30"])
        .output()
        .expect("the test bench's python runs");
    check_reference_client(reference, "foxglove.websocket.v1");
    check_reference_client(reference_sdk, "foxglove.sdk.v1");
    assert!(
        out.status.success(),
        "foxglove_client.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: Value = serde_json::from_slice(&out.stdout).unwrap();
    check_watched(&seen, "foxglove_client.py", "foxglove.sdk.v1");
    assert_eq!(
        seen["advertised"]["/rtg/62/state"]["schema_has_twist"],
        true
    );
    for m in seen["received"]["/rtg/62/state"].as_array().unwrap() {
        assert!(m["log_time_ns"].as_u64().unwrap() > 0);
    }
}

/// What every client saw: it negotiated `subprotocol`; a read-only server
/// offered it no capability and refused its publish; it was advertised the
/// crane's state and commands as JSON with their schemas, and decoded 20
/// of each, in order, finite.
fn check_watched(seen: &Value, who: &str, subprotocol: &str) {
    assert_eq!(seen["subprotocol"], subprotocol, "{who}: {seen}");
    let capabilities = seen["server_info"]["capabilities"].as_array().unwrap();
    assert!(
        capabilities.is_empty(),
        "{who}: a read-only server offers nothing: {capabilities:?}"
    );
    let statuses = seen["statuses"].as_array().unwrap();
    assert!(
        statuses.iter().any(|s| s
            .as_str()
            .unwrap()
            .contains("does not support clientPublish")),
        "{who}: {statuses:?}"
    );
    for (topic, schema) in [
        ("/rtg/62/state", "rtg.StateSample"),
        ("/rtg/62/cmd", "rtg.ActuatorCommand"),
    ] {
        let advertised = &seen["advertised"][topic];
        assert_eq!(
            advertised["encoding"], "json",
            "{who} {topic}: {advertised}"
        );
        assert_eq!(advertised["schemaName"], schema, "{who} {topic}");
        assert_eq!(advertised["schemaEncoding"], "jsonschema", "{who} {topic}");
        let received = seen["received"][topic].as_array().unwrap();
        assert_eq!(received.len(), 20, "{who} {topic}: {received:?}");
        for m in received {
            assert_eq!(m["message"]["crane_id"], 62, "{who} {topic}: {m}");
        }
    }
    let states = seen["received"]["/rtg/62/state"].as_array().unwrap();
    let seqs: Vec<u64> = states
        .iter()
        .map(|m| m["message"]["seq"].as_u64().unwrap())
        .collect();
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "{who}: in order: {seqs:?}"
    );
    for m in states {
        let twist = m["message"]["twist_angle_rad"].as_f64().unwrap();
        assert!(twist.is_finite() && twist.abs() < 0.5, "{who}: {m}");
    }
    for m in seen["received"]["/rtg/62/cmd"].as_array().unwrap() {
        let u = m["message"]["skew_displacement_m"].as_f64().unwrap();
        assert!(u.is_finite(), "{who}: {m}");
    }
}

/// The topics the shipped layout names, for crane `crane`.
fn layout_topics(crane: u32) -> Vec<String> {
    let mut topics: Vec<String> =
        monitor::layout::layout_paths(&monitor::layout::foxglove_layout(crane))
            .iter()
            .map(|p| p.split('.').next().unwrap().to_owned())
            .collect();
    topics.sort();
    topics.dedup();
    topics
}

/// The reference client's report: what every client saw
/// ([`check_watched`]), each message meeting its advertised schema, the
/// crane's log channel; and every topic and field of the layout resolving
/// in what the server advertised.
fn check_reference_client(child: Child, subprotocol: &str) {
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "the reference client with {subprotocol}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: Value = serde_json::from_slice(&out.stdout).unwrap();
    check_watched(&seen, "the reference client", subprotocol);
    assert_eq!(
        seen["schema_errors"],
        serde_json::json!([]),
        "{subprotocol}"
    );
    assert_eq!(
        seen["channels"]["/rtg/62/log"]["schemaName"],
        "foxglove.Log"
    );
    let errors = monitor::layout::check_layout(&monitor::layout::foxglove_layout(62), |topic| {
        seen["channels"].get(topic).map(|c| c["schema"].clone())
    });
    assert!(
        errors.is_empty(),
        "{subprotocol}: the layout against the advertisements: {errors:?}"
    );
}
