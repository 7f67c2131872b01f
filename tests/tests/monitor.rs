//! The monitor's recordings, read back by an independent reader (the
//! `mcap` package from PyPI, tests/python/read_mcap.py) and as CSV: every
//! message of a run is there, with its values, whether recorded live from
//! Zenoh or exported from a service's run record; a recording cut off by a
//! killed recorder is readable up to its last complete chunk.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use lab::distributed::{read_record, Children};
use monitor::recording::RecordingSummary;
use rtg_tests::site::TestSite;

fn demo() -> &'static str {
    env!("CARGO_BIN_EXE_rtg-testbed")
}

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// What read_mcap.py says of a file.
fn read_mcap(file: &Path, fields: &[&str]) -> serde_json::Value {
    let out = Command::new(rtg_tests::external::python(&["mcap"]))
        .arg(root().join("tests/python/read_mcap.py"))
        .arg(file)
        .args(fields)
        .output()
        .expect("the test bench's python runs");
    assert!(
        out.status.success(),
        "read_mcap.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// A lockstep run of ci-short through the site's router, recorded live by
/// the monitor with the monitor's credentials, then stopped with SIGTERM
/// as systemd would: the MCAP file holds every state and command of the
/// plant's own record, value for value, as read by the PyPI reader; the
/// CSV has a row per sample; the summary counts no gap.
#[test]
#[ignore = "needs the mcap reader (PyPI): ./test.sh sets it up"]
fn a_live_recording_holds_every_message_of_the_run() {
    let site = TestSite::new("monitor").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let scenario = root().join("scenarios/ci-short.toml");
    let record = dir.path().join("plant.rtgrun");
    let out = dir.path().join("rec");
    let mut children = Children::default();
    site.start_router(&mut children, Path::new(demo())).unwrap();
    let recorder = site
        .start_recorder(&mut children, Path::new(demo()), &["--crane", "51"], &out)
        .unwrap();
    let path = |p: &Path| p.to_str().unwrap().to_owned();
    let (scenario_arg, record_arg) = (path(&scenario), path(&record));
    let controller_dir = path(&dir.path().join("controller"));
    let plant = site
        .start_service(
            &mut children,
            Path::new(demo()),
            "gateway",
            &[
                "plant-sim",
                "serve",
                "--crane",
                "51",
                "--scenario",
                &scenario_arg,
                "--record",
                &record_arg,
            ],
        )
        .unwrap();
    let controller = site
        .start_service(
            &mut children,
            Path::new(demo()),
            "controller",
            &[
                "controller",
                "--crane",
                "51",
                "--law",
                "irl",
                "--until-plants-leave",
                "--telemetry-every",
                "1",
                "--record-dir",
                &controller_dir,
                "--config",
                &scenario_arg,
            ],
        )
        .unwrap();
    children
        .wait_output(plant, Duration::from_secs(120))
        .unwrap();
    children
        .wait_output(controller, Duration::from_secs(30))
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let printed = site.stop_recorder(&mut children, recorder).unwrap();
    let summary = &printed.recording;
    assert_eq!(printed.dropped, 0);

    // The plant's record: every sample published. The controller's: every
    // command published (the plant's holds the ones it accepted, all but
    // the answer to the last sample, which comes after its end).
    let (states, _) = read_record(&record).unwrap();
    let (_, commands) = read_record(&dir.path().join("controller/crane-51.rtgrun")).unwrap();
    let channel = |topic: &str| {
        summary
            .channels
            .iter()
            .find(|c| c.topic == topic)
            .unwrap_or_else(|| panic!("no {topic} in {summary:?}"))
            .clone()
    };
    let state = channel("/rtg/51/state");
    assert_eq!(state.messages, states.len() as u64, "{summary:?}");
    assert_eq!((state.missing, state.out_of_order), (0, 0));
    assert_eq!(channel("/rtg/51/cmd").messages, commands.len() as u64);
    assert_eq!(
        channel("/rtg/51/telemetry").messages,
        commands.len() as u64,
        "telemetry with every command"
    );

    let mcap = out.join("rtg-000.mcap");
    let read = read_mcap(
        &mcap,
        &[
            "/rtg/51/state:twist_angle_rad",
            "/rtg/51/state:seq",
            "/rtg/51/cmd:skew_displacement_m",
        ],
    );
    assert!(read["error"].is_null(), "{read}");
    assert_eq!(read["counts"]["/rtg/51/state"], states.len());
    let total: u64 = summary.channels.iter().map(|c| c.messages).sum();
    assert_eq!(read["summary_message_count"], total);
    let angles: Vec<f64> =
        serde_json::from_value(read["fields"]["/rtg/51/state:twist_angle_rad"].clone()).unwrap();
    assert_eq!(
        angles,
        states.iter().map(|s| s.twist_angle_rad).collect::<Vec<_>>(),
        "the angles, value for value"
    );
    let skews: Vec<f64> =
        serde_json::from_value(read["fields"]["/rtg/51/cmd:skew_displacement_m"].clone()).unwrap();
    assert_eq!(
        skews,
        commands
            .iter()
            .map(|c| c.skew_displacement_m)
            .collect::<Vec<_>>()
    );
    let state_channel = read["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["topic"] == "/rtg/51/state")
        .unwrap();
    assert_eq!(state_channel["message_encoding"], "json");
    assert_eq!(state_channel["schema_encoding"], "jsonschema");
    assert_eq!(state_channel["schema"], "rtg.StateSample");

    let csv = std::fs::read_to_string(out.join("rtg-000-crane51-state.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "twist_angle_rad").unwrap();
    let csv_angles: Vec<f64> = lines
        .map(|l| l.split(',').nth(col).unwrap().parse().unwrap())
        .collect();
    assert_eq!(csv_angles, angles, "the CSV's angles");

    // Cut off in the middle, as a killed recorder leaves it: the complete
    // chunks before the cut are read, nothing after.
    let bytes = std::fs::read(&mcap).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let partial = read_mcap(&cut, &["/rtg/51/state:seq"]);
    assert!(!partial["error"].is_null(), "the cut was noticed");
    let seqs: Vec<u64> =
        serde_json::from_value(partial["fields"]["/rtg/51/state:seq"].clone()).unwrap();
    assert!(
        !seqs.is_empty() && (seqs.len() as u64) < state.messages,
        "{} of {} samples before the cut",
        seqs.len(),
        state.messages
    );
    assert!(
        seqs.iter().enumerate().all(|(i, s)| *s == i as u64),
        "the samples before the cut are the run's first ones, in order"
    );
}

/// `export` turns a service's run record into the same files, rotated by
/// size: every segment is a complete MCAP file, and together they hold
/// the record's every message.
#[test]
#[ignore = "needs the mcap reader (PyPI): ./test.sh sets it up"]
fn an_export_of_a_run_record_rotates_and_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let records = dir.path().join("runs");
    // The run record rtg-experiment --record writes, written the same way.
    std::fs::create_dir_all(&records).unwrap();
    let (scenario, _) = lab::scenario::Scenario::resolve("ci-short", &[]).unwrap();
    lab::experiment::run_recorded(
        &scenario,
        controller::LawName::Irl,
        || {},
        &records,
        "monitor test",
    )
    .unwrap();
    let record = records.join("ci-short-irl.rtgrun");
    let entries = {
        let f = std::fs::File::open(&record).unwrap();
        protocol::record::RecordReader::new(std::io::BufReader::new(f))
            .unwrap()
            .count()
    };
    let out = dir.path().join("export");
    let printed = Command::new(demo())
        .args(["monitor", "export", "--rotate-mib", "0.1"])
        .arg("--record")
        .arg(&record)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        printed.status.success(),
        "{}",
        String::from_utf8_lossy(&printed.stderr)
    );
    let summary: RecordingSummary = serde_json::from_slice(&printed.stdout).unwrap();
    let total: u64 = summary.channels.iter().map(|c| c.messages).sum();
    assert_eq!(total, entries as u64);
    let segments: Vec<_> = summary
        .files
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "mcap"))
        .collect();
    assert!(segments.len() > 1, "rotated: {segments:?}");
    let mut read_total = 0;
    for segment in segments {
        let read = read_mcap(segment, &[]);
        assert!(read["error"].is_null(), "{}: {read}", segment.display());
        let n: u64 = read["counts"]
            .as_object()
            .unwrap()
            .values()
            .map(|v| v.as_u64().unwrap())
            .sum();
        assert_eq!(read["summary_message_count"], n);
        read_total += n;
    }
    assert_eq!(read_total, total);
}
