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
    LoopSpec {
        scenario: repository().join("scenarios/paper-digital.toml"),
        law: LawName::Lqr,
        cranes: vec![crane],
        deadline_ms: 5000,
        work_dir: dir,
        realtime: false,
        spin_us: 0,
        realtime_priority: None,
        loop_cpus: None,
        controller_connect: vec![],
        via_router: None,
    }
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

#[test]
#[ignore = "needs the rtg Python package (maturin), numpy, pandas and pytest (PyPI): ./test.sh sets them up"]
fn the_python_packages_own_tests_pass() {
    let python = external::python(&["rtg", "pytest", "pandas"]);
    let out = Command::new(python)
        .args(["-m", "pytest", "-q", "python/tests"])
        .current_dir(repository())
        .env("RTG_SCENARIOS", repository().join("scenarios"))
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{text}");
    assert!(out.status.success(), "pytest python/tests failed:\n{text}");
}
