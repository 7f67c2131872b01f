//! The monitor's live Foxglove server, checked by an independent client of
//! the Foxglove WebSocket protocol (tests/python/foxglove_client.py,
//! written from the protocol's specification on the PyPI `websockets`
//! package, not the Foxglove SDK that serves it): while a simulated crane
//! runs in real time through the site's router, the client is offered the
//! crane's channels with their JSON schemas, subscribes, and decodes the
//! state samples and commands; the server offers no capability, so a
//! client can only watch.
//!
//! Needs the `websockets` package (./test.sh installs it): plain
//! `cargo test` lists it as ignored; run without it, it fails saying so.

use std::path::{Path, PathBuf};
use std::process::Command;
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

    let out = Command::new(rtg_tests::external::python(&["websockets"]))
        .arg(root().join("tests/python/foxglove_client.py"))
        .arg(&url)
        .args(["/rtg/62/state", "/rtg/62/cmd", "--messages", "20"])
        .args(["--timeout", "30"])
        .output()
        .expect("the test bench's python runs");
    assert!(
        out.status.success(),
        "foxglove_client.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(seen["subprotocol"], "foxglove.sdk.v1", "{seen}");
    let capabilities = seen["server_info"]["capabilities"].as_array().unwrap();
    assert!(
        capabilities.is_empty(),
        "a read-only server offers nothing: {capabilities:?}"
    );
    // The client's attempt to publish a command was refused by the server.
    let statuses = seen["statuses"].as_array().unwrap();
    assert!(
        statuses.iter().any(|s| s
            .as_str()
            .unwrap()
            .contains("does not support clientPublish")),
        "{statuses:?}"
    );
    for (topic, schema) in [
        ("/rtg/62/state", "rtg.StateSample"),
        ("/rtg/62/cmd", "rtg.ActuatorCommand"),
    ] {
        let advertised = &seen["advertised"][topic];
        assert_eq!(advertised["encoding"], "json", "{topic}: {advertised}");
        assert_eq!(advertised["schemaName"], schema, "{topic}");
        assert_eq!(advertised["schemaEncoding"], "jsonschema", "{topic}");
        let received = seen["received"][topic].as_array().unwrap();
        assert_eq!(received.len(), 20, "{topic}: {received:?}");
        for m in received {
            assert_eq!(m["message"]["crane_id"], 62, "{topic}: {m}");
            assert!(m["log_time_ns"].as_u64().unwrap() > 0);
        }
    }
    assert_eq!(
        seen["advertised"]["/rtg/62/state"]["schema_has_twist"],
        true
    );
    let states = seen["received"]["/rtg/62/state"].as_array().unwrap();
    let seqs: Vec<u64> = states
        .iter()
        .map(|m| m["message"]["seq"].as_u64().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "in order: {seqs:?}");
    for m in states {
        let twist = m["message"]["twist_angle_rad"].as_f64().unwrap();
        assert!(twist.is_finite() && twist.abs() < 0.5, "{m}");
    }
    let commands = seen["received"]["/rtg/62/cmd"].as_array().unwrap();
    for m in commands {
        assert!(m["message"]["skew_displacement_m"]
            .as_f64()
            .unwrap()
            .is_finite());
    }
}
