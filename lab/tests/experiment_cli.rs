//! `rtg-experiment` and `rtg-demo` end to end as a new user gets them: the
//! table, the JSON and the figure, presets by name from any directory, a
//! run that aborts, and clear errors for bad input.

use std::process::Command;

fn experiment() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rtg-experiment"));
    c.env("RUST_BACKTRACE", "0");
    c
}

fn scenario(name: &str) -> String {
    format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"))
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("rtg-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn table_json_figure_and_records_on_ci_short() {
    let dir = temp_dir("experiment");
    let (json, svg, records) = (dir.join("m.json"), dir.join("f.svg"), dir.join("rec"));
    let out = experiment()
        .args(["--scenario", &scenario("ci-short")])
        .arg("--json")
        .arg(&json)
        .arg("--plot")
        .arg(&svg)
        .arg("--record")
        .arg(&records)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8(out.stdout).unwrap();
    for key in ["none", "lqr", "adaptive", "irl", "irl_pi"] {
        assert!(
            table.lines().any(|l| l.starts_with(key)),
            "{key} missing from\n{table}"
        );
    }

    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(doc["scenario"], "ci-short");
    assert_eq!(doc["initial_twist_deg"], 2.5);
    let bound = doc["time_optimal_bound_s"].as_f64().unwrap();
    assert!((bound - 1.36).abs() < 0.01, "{bound}");
    for key in ["none", "lqr", "adaptive", "irl", "irl_pi"] {
        let m = &doc["controllers"][key];
        for field in [
            "max_abs_phi_deg",
            "overshoot_deg",
            "settle_band_deg",
            "max_abs_u_m",
            "iae_deg_s",
            "step_time_ns_median",
        ] {
            assert!(m[field].is_number(), "{key}.{field} in {m}");
        }
        assert!(
            m["max_abs_u_m"].as_f64().unwrap() <= 0.4 + 1e-12,
            "{key} exceeded the limit"
        );
        if key == "none" {
            assert!(m["settling_time_s"].is_null(), "uncontrolled settled?");
        } else {
            let t = m["settling_time_s"].as_f64().unwrap();
            assert!(t < 2.0, "{key} settled only at {t} s");
        }
    }

    let figure = std::fs::read_to_string(&svg).unwrap();
    assert!(
        figure.starts_with("<svg") && figure.contains("Figure 6"),
        "not the figure"
    );

    // The run records hold every state, command and telemetry message.
    let file = std::fs::File::open(records.join("ci-short-irl.rtgrun")).unwrap();
    let reader = protocol::record::RecordReader::new(std::io::BufReader::new(file)).unwrap();
    let mut counts = [0u32; 3];
    let mut gaps = protocol::record::GapCounter::default();
    for entry in reader {
        match entry.unwrap().message().unwrap() {
            protocol::Message::State(s) => {
                counts[0] += 1;
                gaps.observe(s.seq);
            }
            protocol::Message::Command(_) => counts[1] += 1,
            protocol::Message::ControllerTelemetry(_) => counts[2] += 1,
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(counts, [601, 600, 600]);
    assert_eq!(gaps.missing, 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_input_is_refused_with_a_clear_message() {
    for (args, expected) in [
        (
            vec!["--controller", "pid"],
            "--controller pid: unknown; choose one of none, lqr",
        ),
        (
            vec!["--set", "plant.mass_kg=-1"],
            "plant.mass_kg: must be a positive number",
        ),
        (
            vec!["--set", "simulation.physics_step_s=0.003"],
            "does not divide the sample period",
        ),
        (
            vec!["--set", "controller.law=pid"],
            "controller.law: unknown variant `pid`",
        ),
        (
            vec!["--plot", "/tmp/figure.gif"],
            "must end in .png or .svg",
        ),
    ] {
        let out = experiment()
            .args(["--scenario", &scenario("ci-short")])
            .args(&args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    }
}

/// `--report` writes a PNG a person can look at: the figure's rows (the
/// angle and the couple each whole and over the transient, the gains, P,
/// the rope length) and the step-time histogram, 1400 x 2100 pixels.
#[test]
fn a_report_is_a_png_with_the_latency_panel() {
    let dir = temp_dir("report");
    let png = dir.join("report.png");
    let out = experiment()
        .args(["--scenario", &scenario("ci-short"), "--controller", "irl"])
        .arg("--report")
        .arg(&png)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "a PNG");
    let width = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let height = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    assert_eq!((width, height), (1400, 2100), "six rows");
    let _ = std::fs::remove_dir_all(&dir);
}

/// From a directory that is not the repository, the presets are chosen by
/// name and `--help` lists them; a name that is neither a file nor a
/// preset is refused naming the presets.
#[test]
fn presets_by_name_from_any_directory() {
    let elsewhere = tempfile::tempdir().unwrap();
    let help = experiment()
        .arg("--help")
        .current_dir(elsewhere.path())
        .output()
        .unwrap();
    let help = String::from_utf8(help.stdout).unwrap();
    for preset in lab::presets::SCENARIOS {
        assert!(help.contains(preset.name), "{} not in\n{help}", preset.name);
    }
    let out = experiment()
        .args(["--scenario", "ci-short", "--controller", "lqr"])
        .current_dir(elsewhere.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8(out.stdout)
        .unwrap()
        .starts_with("ci-short: "));
    let out = experiment()
        .args(["--scenario", "scenarios/ci-short.toml"])
        .current_dir(elsewhere.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("is neither a scenario file nor a preset (the presets: paper-digital,"),
        "{stderr}"
    );
}

/// A gust beyond the skew couple's authority twists every crane past a
/// quarter turn, where the controller refuses the samples: every law's
/// row is still printed, marked with where and why it stopped, and the
/// JSON says so too.
#[test]
fn a_run_that_aborts_keeps_every_row() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("m.json");
    let out = experiment()
        .args([
            "--scenario",
            "ci-short",
            "--set",
            "disturbance.gusts=[{start_s=1.0,duration_s=2.0,peak_torque_nm=2e6}]",
            "--json",
        ])
        .arg(&json)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8(out.stdout).unwrap();
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for law in ["none", "lqr", "adaptive", "irl", "irl_pi"] {
        let row = table
            .lines()
            .find(|l| l.starts_with(law))
            .unwrap_or_else(|| panic!("no {law} row in\n{table}"));
        assert!(
            row.contains("aborted") && row.contains("refused by the controller"),
            "{row}"
        );
        let reason = doc["controllers"][law]["aborted"].as_str().unwrap();
        assert!(reason.contains("twist_angle_rad"), "{reason}");
    }
}

/// `rtg-demo` as an installed user runs it: from a directory with no
/// scenarios or CAN files, the distributed loop and the HIL chain on
/// presets by name, and `--help` listing both kinds of preset.
#[test]
fn the_demo_runs_presets_from_any_directory() {
    let elsewhere = tempfile::tempdir().unwrap();
    let demo = || {
        let mut c = Command::new(env!("CARGO_BIN_EXE_rtg-demo"));
        c.env("RUST_BACKTRACE", "0").current_dir(elsewhere.path());
        c
    };
    let help = String::from_utf8(demo().arg("--help").output().unwrap().stdout).unwrap();
    for preset in lab::presets::SCENARIOS
        .iter()
        .chain(lab::presets::CAN_FILES)
    {
        assert!(help.contains(preset.name), "{} not in\n{help}", preset.name);
    }
    for args in [
        &["--scenario", "ci-short", "--controller", "lqr"][..],
        &[
            "--scenario",
            "lab-rig",
            "--hil",
            "lab-rig",
            "--controller",
            "lqr",
        ][..],
    ] {
        let out = demo().args(args).output().unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{args:?}: {stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            stdout.lines().any(|l| l.starts_with("lqr ")),
            "{args:?}: {stdout}"
        );
    }
}
