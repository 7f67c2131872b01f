//! A law written in Python in the loop (python/: the `rtg` package, built
//! with maturin over the protocol crate, and its `rtg.loop` service on
//! PyPI's eclipse-zenoh), against its Rust twin: the same closed-form LQR
//! in lockstep against `rtg-plant-sim serve` must command the same bits,
//! so the plant's record of the run is the same, sample for sample.
//! ./test.sh builds the package into the venv (maturin develop).

use std::path::{Path, PathBuf};
use std::process::Command;

use controller::LawName;
use lab::distributed::{self, Launcher, LoopSpec};
use protocol::CraneId;
use rtg_tests::external;

fn repository() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// The venv's interpreter, with the `rtg` package and eclipse-zenoh.
fn python() -> PathBuf {
    external::python(&["rtg", "rtg.loop", "zenoh"])
}

fn launcher(controller: (PathBuf, Vec<String>)) -> Launcher {
    let demo = PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed"));
    Launcher {
        plant: (demo, vec!["plant-sim".into(), "serve".into()]),
        controller,
    }
}

fn spec(name: &str, crane: CraneId) -> LoopSpec {
    let dir = std::env::temp_dir().join(format!("rtg-python-law-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    LoopSpec::lockstep(
        repository().join("scenarios/paper-digital.toml"),
        LawName::Lqr,
        vec![crane],
        dir,
    )
}

/// A Python command's success and what it printed, stdout then stderr.
fn python_output(command: &mut Command) -> (bool, String) {
    let out = command.output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{text}");
    (out.status.success(), text)
}

fn crane(test: u32) -> CraneId {
    (std::process::id() % 100_000) * 100 + test
}

fn run(launcher: &Launcher, spec: &LoopSpec) -> distributed::LoopOutcome {
    distributed::run_lockstep(launcher, spec, std::time::Duration::from_secs(180))
        .unwrap_or_else(|e| panic!("{e:#}"))
}

fn states(record: &Path) -> Vec<protocol::StateSample> {
    distributed::read_record(record).unwrap().0
}

#[test]
#[ignore = "needs the rtg Python package (maturin) and eclipse-zenoh (PyPI): ./test.sh sets them up"]
fn the_python_lqr_commands_the_rust_lqrs_bits_in_lockstep() {
    let python = python();
    let rust = spec("rust", crane(1));
    let rust_run = run(
        &launcher((
            PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed")),
            vec!["controller".into()],
        )),
        &rust,
    );
    let py = spec("python", crane(1));
    let example = repository().join("python/examples/lqr.py");
    let py_run = run(
        &launcher((python, vec![example.display().to_string()])),
        &py,
    );

    let (a, b) = (&rust_run.controller[0], &py_run.controller[0]);
    assert!(a.samples_used >= 4500, "{a:?}");
    assert_eq!(
        (
            b.samples_used,
            b.commands_sent,
            b.samples_rejected,
            b.samples_malformed
        ),
        (a.samples_used, a.commands_sent, 0, 0),
        "the Python controller's account: {b:?}"
    );
    let (rust_states, py_states) = (
        states(&rust.record(rust.cranes[0])),
        states(&py.record(py.cranes[0])),
    );
    assert_eq!(rust_states.len(), py_states.len());
    for (r, p) in rust_states.iter().zip(&py_states) {
        // Everything the physics and the commands decide; the wall-clock
        // stamps differ between any two runs.
        let physics = |s: &protocol::StateSample| {
            (
                s.seq,
                s.sample_time_ns,
                s.twist_angle_rad.to_bits(),
                s.twist_rate_rad_s.to_bits(),
                s.rope_length_m.to_bits(),
                s.skew_position_1_m.to_bits(),
                s.skew_position_2_m.to_bits(),
                s.status,
            )
        };
        assert_eq!(physics(r), physics(p), "sample {} differs", r.seq);
    }
    let (ra, pa) = (&rust_run.plants[0], &py_run.plants[0]);
    println!(
        "paper-digital LQR in lockstep, {} samples: Rust and Python the same bits; \
         the plant's summaries: Rust {ra:?}\nPython {pa:?}",
        rust_states.len()
    );
    // The commands too, bit for bit, from the plant's record.
    let commands = |p: &Path| distributed::read_record(p).unwrap().1;
    let (rc, pc) = (
        commands(&rust.record(rust.cranes[0])),
        commands(&py.record(py.cranes[0])),
    );
    assert_eq!(rc.len(), pc.len());
    assert!(rc
        .iter()
        .zip(&pc)
        .all(
            |(r, p)| r.skew_displacement_m.to_bits() == p.skew_displacement_m.to_bits()
                && r.answers_state_seq == p.answers_state_seq
        ));
}

/// The settling time of a lockstep run from its plant's record, by the
/// lab's metrics (the scenario's band: 1 deg on paper-digital).
fn settling_time_s(spec: &LoopSpec, law: LawName) -> f64 {
    let controller_record = spec
        .controller_records()
        .join(format!("crane-{}.rtgrun", spec.cranes[0]));
    let run =
        distributed::run_from_records(law, &spec.record(spec.cranes[0]), &controller_record, 1.0)
            .unwrap_or_else(|e| panic!("{e:#}"));
    run.metrics
        .settling_time_s
        .unwrap_or_else(|| panic!("{} never settled: {:?}", law.key(), run.metrics))
}

#[test]
#[ignore = "needs the rtg Python package (maturin) and eclipse-zenoh (PyPI): ./test.sh sets them up"]
fn the_python_mrac_settles_as_the_rust_mrac_does() {
    let python = python();
    let mut rust = spec("mrac-rust", crane(2));
    rust.law = LawName::Adaptive;
    run(
        &launcher((
            PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed")),
            vec!["controller".into()],
        )),
        &rust,
    );
    let mut py = spec("mrac-python", crane(2));
    py.law = LawName::Adaptive;
    let example = repository().join("python/examples/mrac.py");
    let py_run = run(
        &launcher((python, vec![example.display().to_string()])),
        &py,
    );
    assert_eq!(
        py_run.plants[0].commands_rejected, 0,
        "{:?}",
        py_run.plants[0]
    );
    let (t_rust, t_python) = (
        settling_time_s(&rust, LawName::Adaptive),
        settling_time_s(&py, LawName::Adaptive),
    );
    let difference = (t_python - t_rust).abs() / t_rust;
    println!(
        "paper-digital MRAC in lockstep: settled (within 1 deg) after {t_rust:.3} s in Rust, \
         {t_python:.3} s in Python ({:.2} %)",
        100.0 * difference
    );
    assert!(
        difference <= 0.02,
        "Rust {t_rust} s against Python {t_python} s"
    );
}

#[test]
#[ignore = "needs the rtg Python package (maturin), numpy, pandas and pytest (PyPI): ./test.sh sets them up"]
fn the_python_packages_own_tests_pass() {
    let python = external::python(&["rtg", "pytest", "pandas"]);
    let (passed, text) = python_output(
        Command::new(python)
            .args(["-m", "pytest", "-q", "python/tests"])
            .current_dir(repository()),
    );
    assert!(passed, "pytest python/tests failed:\n{text}");
}

/// What a failing Python law left behind: the plant's account and states,
/// and the controller's exit (its stderr when it failed).
struct BadRun {
    /// The plant's summary, or why it stopped: a lockstep plant gives up
    /// after 10 s without an accepted command.
    plant: Result<plant_sim::service::ServeSummary, String>,
    states: Vec<protocol::StateSample>,
    controller: Result<String, String>,
}

fn run_bad_law(python: &Path, how: &str, test: u32) -> BadRun {
    let mut spec = spec(&format!("bad-{}", how.replace(':', "-")), crane(test));
    spec.scenario = repository().join("scenarios/ci-short.toml");
    // A lockstep plant that waits 30 ms for each command: the watchdog's
    // k = 3 periods then act on a silent controller within 0.1 s.
    spec.deadline_ms = 30;
    let script = repository().join("python/tests/bad_law.py");
    let l = launcher((
        PathBuf::from("/usr/bin/env"),
        vec![
            format!("RTG_BAD_LAW={how}"),
            python.display().to_string(),
            script.display().to_string(),
        ],
    ));
    let mut children = distributed::Children::default();
    let plants = distributed::start_plants(&l, &spec, &mut children).unwrap();
    let controller = children.push(
        "python controller",
        distributed::start_controller(&l, &spec).unwrap(),
    );
    let plant = children
        .wait_output(plants[0], std::time::Duration::from_secs(120))
        .map(|out| serde_json::from_str(out.trim()).unwrap())
        .map_err(|e| format!("{e:#}"));
    let controller = children
        .wait_output(controller, std::time::Duration::from_secs(30))
        .map_err(|e| format!("{e:#}"));
    BadRun {
        plant,
        states: states(&spec.record(spec.cranes[0])),
        controller,
    }
}

#[test]
#[ignore = "needs the rtg Python package (maturin) and eclipse-zenoh (PyPI): ./test.sh sets them up"]
fn a_python_law_that_raises_stalls_or_commands_garbage_moves_nothing_past_a_limit() {
    let python = python();
    let cases = ["raises:150", "stalls:150", "nan:150", "garbage:150"];
    let runs: Vec<BadRun> = std::thread::scope(|s| {
        let handles: Vec<_> = cases
            .iter()
            .zip(10..)
            .map(|(how, test)| {
                let python = &python;
                s.spawn(move || run_bad_law(python, how, test))
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (how, run) in cases.iter().zip(&runs) {
        let applied: Vec<f64> = run
            .states
            .iter()
            .map(|s| 0.5 * (s.skew_position_1_m - s.skew_position_2_m))
            .collect();
        // ci-short: |u| <= 0.4 m, 1 m/s at 10 ms.
        let widest = applied.iter().fold(0.0f64, |m, u| m.max(u.abs()));
        let fastest = applied
            .windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .fold(0.0, f64::max);
        let safe_stops = run
            .states
            .iter()
            .filter(|s| s.status.contains(protocol::StatusBits::SAFE_STOP))
            .count();
        println!(
            "{how}: the plant: {}; {} of {} samples in safe stop, widest skew {widest:.4} m, \
             fastest step {fastest:.4} m per period; the controller: {}",
            match &run.plant {
                Ok(p) => format!(
                    "ran to its end, {} watchdog trips, {} commands clamped to the travel, {} refused",
                    p.watchdog_trips, p.commands_clamped, p.commands_rejected
                ),
                Err(e) => e
                    .lines()
                    .find(|l| l.contains("no accepted command"))
                    .unwrap_or("failed")
                    .trim()
                    .to_owned(),
            },
            safe_stops,
            run.states.len(),
            match &run.controller {
                Ok(_) => "exited 0".to_owned(),
                Err(e) => e.lines().find(|l| l.contains("the law failed")).unwrap_or("failed").to_owned(),
            }
        );
        assert!(widest <= 0.4 + 1e-12, "{how}: {widest} m");
        assert!(fastest <= 0.01 + 1e-12, "{how}: {fastest} m in one period");
        match *how {
            "garbage:150" => {
                let plant = run.plant.as_ref().unwrap_or_else(|e| panic!("{how}: {e}"));
                assert!(
                    plant.commands_clamped
                        + plant.setpoints_outside_travel
                        + plant.commands_rejected
                        > 0,
                    "{how}: {plant:?}"
                );
                assert!(run.controller.is_ok(), "{how}: {:?}", run.controller);
            }
            _ => {
                // A silent controller: the watchdog stopped the trolleys,
                // they stayed stopped, and the lockstep plant gave up.
                let e = run.plant.as_ref().expect_err(how);
                assert!(e.contains("no accepted command"), "{how}: {e}");
                assert!(safe_stops > 0, "{how}: never in safe stop");
                let last = run.states.last().unwrap();
                assert!(
                    last.status.contains(protocol::StatusBits::SAFE_STOP),
                    "{how}: {last:?}"
                );
                assert_eq!(applied.last().copied(), Some(0.0), "{how}");
            }
        }
        match *how {
            "raises:150" | "nan:150" | "stalls:150" => {
                let e = run.controller.as_ref().expect_err(how);
                assert!(e.contains("the law failed"), "{how}: {e}");
            }
            _ => {}
        }
    }
}

#[test]
#[ignore = "needs the rtg Python package (maturin) and eclipse-zenoh (PyPI): ./test.sh sets them up"]
fn the_same_python_law_drives_the_hil_chain_as_its_rust_twin_does() {
    use lab::hil::{run_hil, HilLauncher, HilSpec};
    let python = python();
    let scenario = repository().join("scenarios/paper-digital.toml");
    let periods = lab::scenario::Scenario::load(&scenario, &[])
        .unwrap()
        .plant
        .sample_count();
    let spec = |name: &str| {
        HilSpec::lockstep(
            scenario.clone(),
            repository().join("deploy/can/full-size.toml"),
            LawName::Lqr,
            periods,
            std::env::temp_dir().join(format!("rtg-python-hil-{}-{name}", std::process::id())),
        )
    };
    let rust_launcher = HilLauncher::demo(Path::new(env!("CARGO_BIN_EXE_rtg-testbed")));
    let python_launcher = HilLauncher {
        controller: (
            python,
            vec![repository()
                .join("python/examples/lqr.py")
                .display()
                .to_string()],
        ),
        ..rust_launcher.clone()
    };
    let timeout = std::time::Duration::from_secs(300);
    let (rust, py) = (spec("rust"), spec("python"));
    let rust_outcome = run_hil(&rust_launcher, &rust, timeout).unwrap_or_else(|e| panic!("{e:#}"));
    let py_outcome = run_hil(&python_launcher, &py, timeout).unwrap_or_else(|e| panic!("{e:#}"));
    let g = py_outcome.gateway.as_ref().expect("the gateway's summary");
    assert_eq!(g.edge.commands_accepted, periods + 1, "{g:?}");
    assert!(g.edge.deterministic && g.faults.is_empty(), "{g:?}");
    let (a, b) = (states(&rust.gateway_record()), states(&py.gateway_record()));
    assert_eq!(a.len(), b.len());
    let same = a.iter().zip(&b).all(|(r, p)| {
        (
            r.seq,
            r.twist_angle_rad.to_bits(),
            r.skew_position_1_m.to_bits(),
            r.status,
        ) == (
            p.seq,
            p.twist_angle_rad.to_bits(),
            p.skew_position_1_m.to_bits(),
            p.status,
        )
    });
    println!(
        "paper-digital LQR through the gateway and the emulated CAN crane: {} samples, the Python \
         law's run the same bits as the Rust law's: {same}; Rust {:?}, Python {:?}",
        a.len(),
        rust_outcome
            .gateway
            .as_ref()
            .map(|g| g.edge.commands_accepted),
        g.edge.commands_accepted
    );
    assert!(
        same,
        "the HIL chain's samples differ between the Rust and the Python LQR"
    );
    for dir in [&rust.work_dir, &py.work_dir] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
#[ignore = "needs the rtg Python package (maturin) and eclipse-zenoh (PyPI): ./test.sh sets them up"]
fn the_python_law_joins_a_site_through_its_router_with_make_sites_client_config() {
    let python = python();
    let c = crane(40);
    let site = rtg_tests::site::TestSite::for_cranes("python-law", &[c]).unwrap();
    let demo = PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed"));
    let mut children = distributed::Children::default();
    site.start_router(&mut children, &demo).unwrap();
    let mut spec = spec("site", c);
    spec.scenario = repository().join("scenarios/ci-short.toml");
    spec.deadline_ms = 2000;
    spec.via_router = Some(distributed::RouterClients {
        plant: site.site.crane_client_config("gateway", c),
        controller: site.site.crane_client_config("controller", c),
        plants_in_one_process: false,
    });
    // A Python monitor from elsewhere: the site's monitor user, over TLS.
    let monitor_config = site.client("monitor");
    let script = r#"
import sys, time, zenoh, rtg
session = zenoh.open(zenoh.Config.from_file(sys.argv[1]))
seen = []
sub = session.declare_subscriber(rtg.key(int(sys.argv[2]), "state"),
                                 lambda s: seen.append(rtg.decode(bytes(s.payload))[1]["seq"]))
print("ready", flush=True)
deadline = time.monotonic() + 60
while time.monotonic() < deadline and not (seen and seen[-1] >= 600):
    time.sleep(0.05)
print(len(seen), seen[-1] if seen else -1, flush=True)
sub.undeclare()
session.close()
"#;
    let mut monitor = Command::new(&python)
        .args(["-c", script])
        .arg(&monitor_config)
        .arg(c.to_string())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines =
        std::io::BufRead::lines(std::io::BufReader::new(monitor.stdout.take().unwrap()));
    assert_eq!(lines.next().unwrap().unwrap(), "ready");
    // Its subscription reaches the router before the plant starts.
    std::thread::sleep(std::time::Duration::from_millis(500));
    let outcome = run(
        &launcher((
            python,
            vec![repository()
                .join("python/examples/lqr.py")
                .display()
                .to_string()],
        )),
        &spec,
    );
    let plant = &outcome.plants[0];
    println!(
        "ci-short LQR, the Python law through the site's router ({}): {plant:?}",
        site.site.crane_client_config("controller", c).display()
    );
    assert_eq!(plant.samples, 601, "{plant:?}");
    assert_eq!(plant.commands_rejected, 0, "{plant:?}");
    assert_eq!(
        plant.commands_accepted + plant.missed_deadlines,
        600,
        "{plant:?}"
    );
    assert!(plant.commands_accepted >= 590, "{plant:?}");
    let seen = lines.next().unwrap().unwrap();
    // What it saw is said; its exit is not what is tested.
    let _ = monitor.kill();
    let _ = monitor.wait();
    println!(
        "the Python monitor over TLS ({}): {seen} (samples received, the last seq)",
        monitor_config.display()
    );
    let (count, last): (usize, i64) = match seen.split_whitespace().collect::<Vec<_>>()[..] {
        [a, b] => (a.parse().unwrap(), b.parse().unwrap()),
        _ => panic!("the monitor said {seen:?}"),
    };
    assert_eq!(last, 600, "{seen}");
    assert!(count >= 590, "{seen}");
}

#[test]
#[ignore = "needs the rtg Python package (maturin) and eclipse-zenoh (PyPI): ./test.sh sets them up"]
fn the_python_law_in_real_time_at_100_hz_settles_as_the_rust_law_in_lockstep() {
    let python = python();
    let mut reference = spec("realtime-reference", crane(50));
    reference.scenario = repository().join("scenarios/ci-short.toml");
    run(
        &launcher((
            PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed")),
            vec!["controller".into()],
        )),
        &reference,
    );
    let mut live = spec("realtime", crane(51));
    live.scenario = reference.scenario.clone();
    live.realtime = true;
    live.deadline_ms = 1000;
    let outcome = run(
        &launcher((
            python,
            vec![repository()
                .join("python/examples/lqr.py")
                .display()
                .to_string()],
        )),
        &live,
    );
    let plant = &outcome.plants[0];
    let (expected, settled) = (
        settling_time_s(&reference, LawName::Lqr),
        settling_time_s(&live, LawName::Lqr),
    );
    println!(
        "ci-short LQR, the Python law in real time at 100 Hz: {} of {} deadlines missed, round trip \
         p50 {} us p99 {} us; settled after {settled:.3} s against {expected:.3} s for the Rust law in lockstep",
        plant.missed_deadlines,
        plant.samples - 1,
        plant.round_trip.p50_ns / 1000,
        plant.round_trip.p99_ns / 1000
    );
    // As loop_lockstep's real-time test holds rtg-controller: a missed
    // period holds the last command, so real time may settle a little later.
    assert!(
        settled <= expected + 0.5,
        "{settled} s against {expected} s"
    );
    assert_eq!(plant.commands_rejected, 0, "{plant:?}");
}

#[test]
#[ignore = "needs the rtg Python package (maturin), pandas and mcap (PyPI): ./test.sh sets them up"]
fn a_run_record_and_rtg_monitors_mcap_export_of_it_load_into_the_same_frames() {
    let python = external::python(&["rtg", "pandas", "mcap"]);
    let dir = tempfile::tempdir().unwrap();
    let records = dir.path().join("runs");
    std::fs::create_dir_all(&records).unwrap();
    let (scenario, _) = lab::scenario::Scenario::resolve("ci-short", &[]).unwrap();
    lab::experiment::run_recorded(&scenario, LawName::Lqr, || {}, &records, "python test").unwrap();
    let record = records.join("ci-short-lqr.rtgrun");
    let out = dir.path().join("export");
    let exported = Command::new(env!("CARGO_BIN_EXE_rtg-testbed"))
        .args(["monitor", "export", "--mcap-only", "--record"])
        .arg(&record)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        exported.status.success(),
        "{}",
        String::from_utf8_lossy(&exported.stderr)
    );
    let mcap = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .expect("an MCAP file");
    // Both loaders, one call each; the state frames compared column by column.
    let script = r#"
import sys
from rtg.frames import mcap_frames, record_frames
record = record_frames(sys.argv[1])
mcap = mcap_frames(sys.argv[2])
topic = next(t for t in mcap if t.endswith("/state"))
a, b = record["state"], mcap[topic]
assert len(a) == len(b) == 601, (len(a), len(b))
for column in ("seq", "sample_time_ns", "twist_angle_rad", "twist_rate_rad_s", "rope_length_m", "skew_position_1_m"):
    assert (a[column].to_numpy() == b[column].to_numpy()).all(), column
print(f"{len(a)} states, {sorted(record)} in the record, {sorted(mcap)} in the MCAP export")
"#;
    let (read, text) = python_output(
        Command::new(python)
            .args(["-c", script])
            .arg(&record)
            .arg(&mcap),
    );
    assert!(read, "{text}");
}
