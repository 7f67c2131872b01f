//! A law written in Python against rtg-controller, in one run: the
//! lockstep loop of `rtg-plant-sim serve` on paper-digital (4501 samples)
//! with the Rust LQR and with python/examples/lqr.py (the same bits),
//! steps per second and their ratio; then the Python readers' throughput
//! (rows per second) on an hour of a crane's record at 100 Hz (360 000
//! states and 360 000 commands, written here by protocol's RecordWriter),
//! into pandas by `rtg.frames.record_frames`.
//!
//! Needs the rtg package in `$RTG_PYTHON`'s venv; ./test.sh builds it in
//! the dev profile, a release build measures the Rust half as deployed:
//!
//! ```sh
//! (cd python && VIRTUAL_ENV=$PWD/../.venv ../.venv/bin/maturin develop --release)
//! RTG_PYTHON=$PWD/.venv/bin/python cargo bench -p rtg-tests --bench python_law
//! ```

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use controller::LawName;
use lab::distributed::{self, Launcher, LoopSpec};
use protocol::record::{RecordClock, RecordWriter, RunHeader};

fn main() -> anyhow::Result<()> {
    let python = PathBuf::from(std::env::var_os("RTG_PYTHON").unwrap_or_else(|| "python3".into()));
    let repository = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let demo = PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed"));
    let profile = Command::new(&python)
        .args(["-c", "import rtg; print(rtg.BUILD_PROFILE)"])
        .output()?;
    anyhow::ensure!(
        profile.status.success(),
        "{} cannot import rtg: run ./test.sh (or maturin develop in python/) first",
        python.display()
    );
    let profile = String::from_utf8_lossy(&profile.stdout).trim().to_owned();
    let dir = std::env::temp_dir().join(format!("rtg-bench-python-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;

    let controllers = [
        (
            "rtg-controller",
            (demo.clone(), vec!["controller".to_owned()]),
        ),
        (
            "python lqr.py",
            (
                python.clone(),
                vec![repository
                    .join("python/examples/lqr.py")
                    .display()
                    .to_string()],
            ),
        ),
    ];
    let mut rates = [Vec::new(), Vec::new()];
    // Three rounds, alternating, so that a busy moment costs both alike.
    for round in 0..3 {
        for (i, (name, controller)) in controllers.iter().enumerate() {
            let launcher = Launcher {
                plant: (demo.clone(), vec!["plant-sim".into(), "serve".into()]),
                controller: controller.clone(),
            };
            let spec = LoopSpec::lockstep(
                repository.join("scenarios/paper-digital.toml"),
                LawName::Lqr,
                vec![std::process::id() % 100_000 * 10 + i as u32],
                dir.join(format!("{round}-{i}")),
            );
            let outcome = distributed::run_lockstep(&launcher, &spec, Duration::from_secs(300))?;
            let plant = &outcome.plants[0];
            anyhow::ensure!(plant.deterministic, "{name} missed deadlines: {plant:?}");
            rates[i].push((plant.samples - 1) as f64 / plant.loop_wall_s);
        }
    }
    let median = |v: &[f64]| {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        s[s.len() / 2]
    };
    let (rust, py) = (median(&rates[0]), median(&rates[1]));
    println!(
        "lockstep, paper-digital LQR: rtg-controller {rust:.0} steps/s {:?}, the Python law {py:.0} steps/s {:?} \
         (rtg package built {profile}): ratio {:.3}",
        rates[0].iter().map(|r| r.round()).collect::<Vec<_>>(),
        rates[1].iter().map(|r| r.round()).collect::<Vec<_>>(),
        py / rust
    );

    // An hour at 100 Hz: a state and its command per period.
    let record = dir.join("hour.rtgrun");
    let header = RunHeader {
        writer: "bench".into(),
        scenario: "an hour".into(),
        started_unix_ns: 0,
        clock: RecordClock::Simulated,
        note: String::new(),
    };
    let mut w = RecordWriter::new(
        std::io::BufWriter::new(std::fs::File::create(&record)?),
        &header,
    )?;
    for k in 0..360_000u64 {
        let t = k * 10_000_000;
        let phi = 0.04 * (-(k as f64) * 1e-4).exp() * (k as f64 * 0.01).sin();
        let state = protocol::StateSample {
            crane_id: 1,
            seq: k,
            sample_time_ns: t,
            publish_unix_ns: t,
            twist_angle_rad: phi,
            twist_rate_rad_s: 0.01 * phi,
            rope_length_m: 20.0,
            skew_position_1_m: 0.1 * phi,
            skew_position_2_m: -0.1 * phi,
            status: protocol::StatusBits::default(),
        };
        w.append(t, &protocol::encode(&state))?;
        let command = protocol::ActuatorCommand {
            crane_id: 1,
            seq: k,
            answers_state_seq: k,
            state_receive_unix_ns: t,
            publish_unix_ns: t,
            skew_displacement_m: 0.1 * phi,
            mode: protocol::CommandMode::Track,
        };
        w.append(t + 1, &protocol::encode(&command))?;
    }
    w.finish()?;
    let script = "import sys, time\n\
                  from rtg.frames import record_frames\n\
                  t = time.perf_counter(); f = record_frames(sys.argv[1]); t = time.perf_counter() - t\n\
                  n = sum(len(x) for x in f.values())\n\
                  print(f'{n} {t}')";
    let out = Command::new(&python)
        .args(["-c", script])
        .arg(&record)
        .output()?;
    anyhow::ensure!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let mut fields = text.split_whitespace();
    let rows: f64 = fields.next().unwrap_or("0").parse()?;
    let seconds: f64 = fields.next().unwrap_or("0").parse()?;
    println!(
        "rtg.frames.record_frames on an hour at 100 Hz ({} MB): {rows:.0} rows in {seconds:.2} s, {:.0} rows/s",
        std::fs::metadata(&record)?.len() / 1_000_000,
        rows / seconds
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
