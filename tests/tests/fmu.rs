//! A crane model the project did not write as plant-sim's plant: the twist
//! of tests/fmu/twist_paper.c (the paper's eq. 17 in C against the FMI 2.0
//! headers, its own RK4), compiled by the test and loaded through rtg-fmi
//! as `[plant] model = "fmu"`, against the native plant, with every law;
//! and each way a broken FMU must be refused by name, never run.

use std::path::{Path, PathBuf};

use controller::LawName;
use lab::experiment;
use lab::scenario::Scenario;
use rtg_tests::fmu;

fn repository() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn work_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rtg-fmu-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn paper_digital() -> String {
    std::fs::read_to_string(repository().join("scenarios/paper-digital.toml")).unwrap()
}

/// paper-digital with the C twist as its plant, the FMU written in `dir`.
fn fmu_scenario_text(dir: &Path) -> String {
    let fmu = fmu::twist_paper_fmu(&dir.join("twist_paper.fmu"));
    fmu::with_fmu_plant(&paper_digital(), &fmu::twist_paper_plant(&fmu))
}

fn scenario(name: &str, text: &str) -> Scenario {
    Scenario::from_str(name, text, &[]).unwrap_or_else(|e| panic!("{e}"))
}

fn run(scenario: &Scenario, law: LawName) -> experiment::Run {
    experiment::run::<std::io::Sink>(scenario, law, || {}, None).unwrap_or_else(|e| panic!("{e:#}"))
}

/// The largest difference of the true twist angle between two runs, deg.
fn max_twist_difference_deg(a: &experiment::Run, b: &experiment::Run) -> f64 {
    assert_eq!(a.points.len(), b.points.len());
    a.points
        .iter()
        .zip(&b.points)
        .map(|(p, q)| (p.twist_angle_deg - q.twist_angle_deg).abs())
        .fold(0.0, f64::max)
}

#[test]
#[ignore = "needs cc and FMPy's FMI headers (PyPI): ./test.sh sets them up"]
fn the_c_twist_fmu_as_the_plant_matches_the_native_plant_with_each_law() {
    let dir = work_dir("laws");
    let native = scenario("paper-digital", &paper_digital());
    let on_fmu = scenario("paper-digital-on-fmu", &fmu_scenario_text(&dir));
    for law in [LawName::Lqr, LawName::Adaptive, LawName::Irl] {
        let (a, b) = (run(&native, law), run(&on_fmu, law));
        assert_eq!(b.aborted, None, "{}", law.key());
        let diff = max_twist_difference_deg(&a, &b);
        let (ta, tb) = (a.metrics.settling_time_s, b.metrics.settling_time_s);
        println!(
            "{}: settling native {ta:?} s, on the C FMU {tb:?} s; max |phi difference| {diff:.3e} deg",
            law.key()
        );
        assert!(diff < 1e-4, "{}: {diff} deg", law.key());
        let (ta, tb) = (ta.unwrap(), tb.unwrap());
        assert!(
            (ta - tb).abs() <= 0.01 + 1e-9,
            "{}: {ta} vs {tb}",
            law.key()
        );
    }
}

#[test]
#[ignore = "needs cc and FMPy's FMI headers (PyPI): ./test.sh sets them up"]
fn with_a_constant_rope_the_fmu_plant_is_the_native_plant_to_rounding() {
    // What is left of the difference above is the rope length: the native
    // plant evaluates l(t) inside each RK4 step, an FMU input holds it over
    // the communication step. On a constant rope the two integrate the same
    // equation with the same step.
    let dir = work_dir("constant-rope");
    let constant = |text: &str| {
        text.replace(
            "kind = \"paper-hoist-hold-lower\"",
            "kind = \"constant\"\nrope_length_m = 20.0",
        )
    };
    let native = scenario("native", &constant(&paper_digital()));
    let on_fmu = scenario("on-fmu", &constant(&fmu_scenario_text(&dir)));
    let (a, b) = (run(&native, LawName::Lqr), run(&on_fmu, LawName::Lqr));
    let diff = max_twist_difference_deg(&a, &b);
    println!("constant rope, LQR: max |phi difference| {diff:.3e} deg");
    assert!(diff < 1e-9, "{diff} deg");
}

/// The error of building paper-digital's plant on an FMU packaged from
/// `model_description` and `library` (its bytes) under `platform/name`,
/// with `edit` applied to the scenario's text.
fn load_error(
    name: &str,
    model_description: &str,
    (platform, library_name, library): (&str, &str, &[u8]),
    edit: impl Fn(String) -> String,
) -> String {
    let dir = work_dir(name);
    let path = dir.join(format!("{name}.fmu"));
    fmu::package_bytes(&path, model_description, platform, library_name, library);
    let text = edit(fmu::with_fmu_plant(
        &paper_digital(),
        &fmu::twist_paper_plant(&path),
    ));
    let s = scenario(name, &text);
    match plant_sim::DirectEdge::new(&s.plant, 1) {
        Ok(_) => panic!("{name}: the broken FMU was accepted"),
        Err(e) => {
            let text = format!("{e}");
            println!("{name}: {text}");
            text
        }
    }
}

#[test]
#[ignore = "needs cc and FMPy's FMI headers (PyPI): ./test.sh sets them up"]
fn a_broken_fmu_is_refused_by_name_before_it_runs() {
    let library = std::fs::read(fmu::twist_paper_library()).unwrap();
    let linux = (fmi::PLATFORM, "twist_paper.so", library.as_slice());
    let md = fmu::TWIST_PAPER_MD;
    let same = |t: String| t;

    let e = load_error("missing-output", md, linux, |t| {
        t.replace("twist_angle = \"phi\"", "twist_angle = \"psi\"")
    });
    assert!(
        e.ends_with("the FMU has no variable \"psi\" ([plant.fmu.outputs] twist_angle)"),
        "{e}"
    );
    let e = load_error("wrong-causality", md, linux, |t| {
        t.replace("skew_displacement = \"u\"", "skew_displacement = \"phi\"")
    });
    assert!(
        e.ends_with(
            "variable \"phi\" ([plant.fmu.inputs] skew_displacement) has causality output, needs input"
        ),
        "{e}"
    );
    let integer_u = md.replace(
        r#"causality="input" variability="continuous"><Real start="0" unit="m"/>"#,
        r#"causality="input" variability="discrete"><Integer start="0"/>"#,
    );
    let e = load_error("wrong-type", &integer_u, linux, same);
    assert!(
        e.contains(
            "variable \"u\" ([plant.fmu.inputs] skew_displacement) is of type Integer, needs Real"
        ),
        "{e}"
    );
    let e = load_error("unknown-parameter", md, linux, |t| {
        t.replace(
            "[profile]",
            "[plant.fmu.parameters]\nmass = 40000.0\n\n[profile]",
        )
    });
    assert!(
        e.ends_with("the FMU has no variable \"mass\" ([plant.fmu.parameters] mass)"),
        "{e}"
    );
    let e = load_error("parameter-type", md, linux, |t| {
        t.replace("[profile]", "[plant.fmu.parameters]\nM = true\n\n[profile]")
    });
    assert!(
        e.contains("variable \"M\" ([plant.fmu.parameters] M) is of type Real"),
        "{e}"
    );

    let model_exchange = md.replace(
        r#"<CoSimulation modelIdentifier="twist_paper" canHandleVariableCommunicationStepSize="true"
      canBeInstantiatedOnlyOncePerProcess="false"/>"#,
        r#"<ModelExchange modelIdentifier="twist_paper"/>"#,
    );
    let e = load_error("model-exchange", &model_exchange, linux, same);
    assert!(
        e.contains("the FMU \"twist_paper\" is model exchange only"),
        "{e}"
    );
    let e = load_error(
        "fmi3",
        &md.replace("fmiVersion=\"2.0\"", "fmiVersion=\"3.0\""),
        linux,
        same,
    );
    assert!(
        e.contains("fmiVersion is \"3.0\": this build imports FMI 2.0 co-simulation FMUs only"),
        "{e}"
    );
    let e = load_error(
        "windows-only",
        md,
        ("win64", "twist_paper.dll", library.as_slice()),
        same,
    );
    assert!(
        e.contains(
            "the FMU has no binary for linux64 (binaries/linux64/twist_paper.so); it has: win64"
        ),
        "{e}"
    );
    let e = load_error(
        "not-a-library",
        md,
        (
            fmi::PLATFORM,
            "twist_paper.so",
            b"MZ this is not an ELF shared object".as_slice(),
        ),
        same,
    );
    assert!(
        e.contains("loading ") && e.contains("twist_paper.so"),
        "{e}"
    );
    // A shared library that is not an FMU: the C library's own.
    let libm = std::fs::read(libm_path()).unwrap();
    let e = load_error(
        "not-an-fmu-library",
        md,
        (fmi::PLATFORM, "twist_paper.so", libm.as_slice()),
        same,
    );
    assert!(
        e.contains("the FMU's library has no function fmi2Instantiate"),
        "{e}"
    );
    let e = load_error(
        "wrong-guid",
        &md.replace("{7c3e0f2a-twist-paper}", "{other}"),
        linux,
        same,
    );
    assert!(
        e.contains("fmi2Instantiate of \"twist_paper\" returned no instance"),
        "{e}"
    );
}

/// The system's libm, a shared library without any fmi2 function.
fn libm_path() -> PathBuf {
    [
        "/lib/x86_64-linux-gnu/libm.so.6",
        "/usr/lib/x86_64-linux-gnu/libm.so.6",
        "/lib64/libm.so.6",
    ]
    .iter()
    .map(PathBuf::from)
    .find(|p| p.exists())
    .expect("libm.so.6")
}

#[test]
#[ignore = "needs cc and FMPy's FMI headers (PyPI): ./test.sh sets them up"]
fn an_fmu_that_fails_a_step_or_returns_nan_stops_the_run_before_any_command_uses_it() {
    let dir = work_dir("misbehaving");
    for (name, parameter, expected) in [
        (
            "refuses",
            "fail_after_s",
            "fmi2DoStep at t = 1 s returned fmi2Error",
        ),
        (
            "nan",
            "nan_after_s",
            "variable \"phi\" is NaN at t = 1.001 s: the FMU's output is not finite",
        ),
    ] {
        let text = fmu_scenario_text(&dir).replace(
            "[profile]",
            &format!("[plant.fmu.parameters]\n{parameter} = 1.0\n\n[profile]"),
        );
        let s = scenario(name, &text);
        let run = run(&s, LawName::Lqr);
        let reason = run
            .aborted
            .clone()
            .unwrap_or_else(|| panic!("{name}: the run went on"));
        println!("{name}: {reason}");
        assert!(reason.contains(expected), "{name}: {reason}");
        // Nothing after the failure was published or answered: the last
        // sample is the one before the failing step, every one finite.
        let last = run.samples.last().unwrap();
        assert_eq!(last.sample_time_ns, 1_000_000_000, "{name}");
        assert!(run
            .samples
            .iter()
            .all(|s| s.twist_angle_rad.is_finite() && s.twist_rate_rad_s.is_finite()));
        assert!(
            run.commands.iter().all(|c| c.answers_state_seq <= last.seq),
            "{name}"
        );
    }
}

#[test]
#[ignore = "needs cc and FMPy's FMI headers (PyPI): ./test.sh sets them up"]
fn an_fmu_that_allows_one_instance_per_process_gets_one_crane() {
    let dir = work_dir("singleton");
    let path = dir.join("singleton.fmu");
    fmu::package(
        &path,
        &fmu::TWIST_PAPER_MD.replace(
            "canBeInstantiatedOnlyOncePerProcess=\"false\"",
            "canBeInstantiatedOnlyOncePerProcess=\"true\"",
        ),
        fmi::PLATFORM,
        "twist_paper.so",
    );
    let s = scenario(
        "singleton",
        &fmu::with_fmu_plant(&paper_digital(), &fmu::twist_paper_plant(&path)),
    );
    let first = plant_sim::DirectEdge::new(&s.plant, 1).unwrap();
    let e = plant_sim::DirectEdge::new(&s.plant, 2)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("can be instantiated only once per process"),
        "{e}"
    );
    drop(first);
    plant_sim::DirectEdge::new(&s.plant, 2).expect("the one instance is free again");
}

#[test]
fn a_scenario_that_an_fmu_plant_cannot_honour_is_refused_by_key() {
    let plant = fmu::twist_paper_plant(Path::new("/nonexistent.fmu"));
    let text = fmu::with_fmu_plant(&paper_digital(), &plant);
    let err = |text: &str| match Scenario::from_str("x", text, &[]) {
        Ok(_) => panic!("accepted"),
        Err(e) => e.to_string(),
    };
    let no_wind_input = text.replace("disturbance_torque = \"tau_w\"\n", "")
        + "\n[disturbance]\nsteady_torque_nm = 10.0\n";
    let e = err(&no_wind_input);
    assert!(
        e.starts_with("disturbance: the FMU plant has no disturbance torque input"),
        "{e}"
    );
    let e = err(&text.replace(
        "twist_rate = \"phi_dot\"\n[plant.fmu.initial]",
        "[plant.fmu.initial]",
    ));
    assert!(
        e.starts_with("plant.encoder.rate: \"true\" needs the FMU's rate"),
        "{e}"
    );
    let e = err(&text.replace("twist_angle = \"phi0\"\n", ""));
    assert!(
        e.starts_with("simulation.initial_twist_deg: the FMU starts from its own state"),
        "{e}"
    );
    let e = err(&text.replace("skew_displacement = \"u\"", "skew_position_1 = \"u\""));
    assert!(
        e.starts_with("plant.fmu.inputs: map either skew_displacement"),
        "{e}"
    );
    let e = err(&text.replace("[plant.fmu.inputs]", "step_s = 0.0015\n[plant.fmu.inputs]"));
    assert!(
        e.starts_with("plant.fmu.step_s: 0.0015 s must be a whole number of physics steps"),
        "{e}"
    );
    let e = err(&text.replace("model = \"fmu\"", "model = \"paper\""));
    assert!(
        e.starts_with("plant.fmu: is only read with model = \"fmu\""),
        "{e}"
    );
    // The FMU file itself is read when the plant is built, not here.
    Scenario::from_str("x", &text, &[]).expect("valid without opening the file");
}

/// ci-short (6 s of the paper's hoist) with the C twist as its plant, as a
/// file in `dir` for the services to read.
fn ci_short_on_fmu(dir: &Path) -> PathBuf {
    let fmu = fmu::twist_paper_fmu(&dir.join("twist_paper.fmu"));
    let text = std::fs::read_to_string(repository().join("scenarios/ci-short.toml")).unwrap();
    let path = dir.join("ci-short-on-fmu.toml");
    std::fs::write(
        &path,
        fmu::with_fmu_plant(&text, &fmu::twist_paper_plant(&fmu)),
    )
    .unwrap();
    path
}

/// What the physics and the commands decide in a sample.
fn physics(s: &protocol::StateSample) -> (u64, u64, u64, u64, u64, u64) {
    (
        s.seq,
        s.twist_angle_rad.to_bits(),
        s.twist_rate_rad_s.to_bits(),
        s.rope_length_m.to_bits(),
        s.skew_position_1_m.to_bits(),
        s.skew_position_2_m.to_bits(),
    )
}

#[test]
#[ignore = "needs cc and FMPy's FMI headers (PyPI): ./test.sh sets them up"]
fn the_fmu_plant_serves_each_law_in_lockstep_over_zenoh_as_in_process() {
    use lab::distributed::{self, Launcher, LoopSpec};
    let dir = work_dir("lockstep");
    let scenario_file = ci_short_on_fmu(&dir);
    let on_fmu = Scenario::load(&scenario_file, &[]).unwrap();
    let native = Scenario::load(&repository().join("scenarios/ci-short.toml"), &[]).unwrap();
    let demo = PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed"));
    let launcher = Launcher {
        plant: (demo.clone(), vec!["plant-sim".into(), "serve".into()]),
        controller: (demo, vec!["controller".into()]),
    };
    for (i, law) in [LawName::Lqr, LawName::Adaptive, LawName::Irl]
        .into_iter()
        .enumerate()
    {
        let crane = (std::process::id() % 100_000) * 100 + 10 + i as u32;
        let law_dir = dir.join(law.key());
        std::fs::create_dir_all(&law_dir).unwrap();
        let spec = LoopSpec::lockstep(scenario_file.clone(), law, vec![crane], law_dir);
        let outcome =
            distributed::run_lockstep(&launcher, &spec, std::time::Duration::from_secs(120))
                .unwrap_or_else(|e| panic!("{}: {e:#}", law.key()));
        let plant = &outcome.plants[0];
        let (states, _) = distributed::read_record(&spec.record(crane)).unwrap();
        let in_process = run(&on_fmu, law);
        let reference = run(&native, law);
        assert_eq!(states.len(), in_process.samples.len(), "{}", law.key());
        let same = states
            .iter()
            .zip(&in_process.samples)
            .all(|(a, b)| physics(a) == physics(b));
        let diff = states
            .iter()
            .zip(&reference.samples)
            .map(|(a, b)| (a.twist_angle_rad - b.twist_angle_rad).abs().to_degrees())
            .fold(0.0, f64::max);
        let step = plant.fmu_step.expect("an FMU plant reports its step times");
        println!(
            "{}: {} samples over Zenoh, the in-process FMU run's bits: {same}; max |phi - native| \
             {diff:.3e} deg; fmi2DoStep p50 {} ns, p99 {} ns, max {} ns; {} commands accepted",
            law.key(),
            states.len(),
            step.p50_ns,
            step.p99_ns,
            step.max_ns,
            plant.commands_accepted
        );
        assert!(
            same,
            "{}: the lockstep run differs from the in-process run",
            law.key()
        );
        assert!(
            diff < 1e-4,
            "{}: {diff} deg from the native plant",
            law.key()
        );
        assert_eq!(plant.commands_rejected, 0, "{plant:?}");
    }
}

#[test]
#[ignore = "needs cc and FMPy's FMI headers (PyPI): ./test.sh sets them up"]
fn the_fmu_plant_drives_the_hil_chain_as_the_native_plant_does_with_each_law() {
    use lab::hil::{run_hil, HilLauncher, HilSpec};
    let dir = work_dir("hil");
    let scenario_file = ci_short_on_fmu(&dir);
    let periods = Scenario::load(&scenario_file, &[])
        .unwrap()
        .plant
        .sample_count();
    let spec = |name: String, scenario: PathBuf, law: LawName| {
        HilSpec::lockstep(
            scenario,
            repository().join("deploy/can/full-size.toml"),
            law,
            periods,
            dir.join(name),
        )
    };
    let launcher = HilLauncher::demo(Path::new(env!("CARGO_BIN_EXE_rtg-testbed")));
    let timeout = std::time::Duration::from_secs(180);
    for law in [LawName::Lqr, LawName::Adaptive, LawName::Irl] {
        let (native, on_fmu) = (
            spec(
                format!("native-{}", law.key()),
                repository().join("scenarios/ci-short.toml"),
                law,
            ),
            spec(format!("fmu-{}", law.key()), scenario_file.clone(), law),
        );
        run_hil(&launcher, &native, timeout).unwrap_or_else(|e| panic!("{e:#}"));
        let outcome = run_hil(&launcher, &on_fmu, timeout).unwrap_or_else(|e| panic!("{e:#}"));
        let g = outcome.gateway.as_ref().expect("the gateway's summary");
        assert_eq!(g.edge.commands_accepted, periods + 1, "{g:?}");
        assert!(g.edge.deterministic && g.faults.is_empty(), "{g:?}");
        let read = |s: &HilSpec| distributed_states(&s.gateway_record());
        let (a, b) = (read(&native), read(&on_fmu));
        assert_eq!(a.len(), b.len());
        let differing = a
            .iter()
            .zip(&b)
            .filter(|(x, y)| x.twist_angle_rad != y.twist_angle_rad)
            .count();
        let diff = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x.twist_angle_rad - y.twist_angle_rad).abs().to_degrees())
            .fold(0.0, f64::max);
        println!(
            "ci-short {} through the gateway and the emulated CAN crane: {} samples; the \
             gateway's angle on the FMU plant differs from the native plant's in {differing}, \
             by at most {diff:.3e} deg (one count of the full-size encoder, 65536 per turn: \
             {:.3e} deg)",
            law.key(),
            a.len(),
            COUNT_DEG
        );
        // The gateway publishes the rate estimator's angle (a second-order
        // tracker, which overshoots a step of one count), and the loop
        // feeds a count that flipped back through the law: two counts.
        assert!(diff <= 2.0 * COUNT_DEG, "{}: {diff} deg", law.key());
    }
}

/// One count of deploy/can/full-size.toml's twist encoder, degrees.
const COUNT_DEG: f64 = 360.0 / 65536.0;

fn distributed_states(record: &Path) -> Vec<protocol::StateSample> {
    lab::distributed::read_record(record).unwrap().0
}

/// A command of the testbed binary (the same code as `rtg-plant-sim`),
/// which must succeed.
fn plant_sim_command(args: &[&str]) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rtg-testbed"))
        .arg("plant-sim")
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "rtg-plant-sim {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The columns of a CSV file with a header, by name.
fn csv_columns(path: &Path) -> std::collections::HashMap<String, Vec<f64>> {
    let mut reader = csv::Reader::from_path(path).unwrap();
    let names: Vec<String> = reader
        .headers()
        .unwrap()
        .iter()
        .map(str::to_owned)
        .collect();
    let mut columns: std::collections::HashMap<String, Vec<f64>> =
        names.iter().map(|n| (n.clone(), Vec::new())).collect();
    for record in reader.records() {
        for (name, value) in names.iter().zip(record.unwrap().iter()) {
            columns.get_mut(name).unwrap().push(value.parse().unwrap());
        }
    }
    columns
}

/// The exported crane FMU of `scenario_text`, run open loop by FMPy with a
/// closed-loop LQR run's commands as u(t), against `rtg-plant-sim simulate
/// --input` of the same u(t): the largest difference of the twist angle,
/// deg, and whether every sample's angle and rate are the same bits.
fn fmpy_against_simulate(name: &str, scenario_text: &str) -> (f64, bool) {
    let python = rtg_tests::external::python(&["fmpy", "numpy"]);
    let dir = work_dir(name);
    let scenario_file = dir.join(format!("{name}.toml"));
    std::fs::write(&scenario_file, scenario_text).unwrap();
    let (fmu_file, u_file, native_file, fmpy_file) = (
        dir.join("crane.fmu"),
        dir.join("u.csv"),
        dir.join("native.csv"),
        dir.join("fmpy.csv"),
    );
    let path = |p: &Path| p.display().to_string();
    plant_sim_command(&[
        "export-fmu",
        "--scenario",
        &path(&scenario_file),
        "--out",
        &path(&fmu_file),
    ]);

    // The recorded u(t): a closed-loop LQR run's commands, one per sample.
    let closed_loop = run(&scenario(name, scenario_text), LawName::Lqr);
    let mut u = String::from("time_s,skew_displacement_m\n");
    for c in &closed_loop.commands {
        let t = closed_loop.samples[c.answers_state_seq as usize].sample_time_ns as f64 * 1e-9;
        u.push_str(&format!("{t:?},{:?}\n", c.skew_displacement_m));
    }
    std::fs::write(&u_file, u).unwrap();
    plant_sim_command(&[
        "simulate",
        "--scenario",
        &path(&scenario_file),
        "--input",
        &path(&u_file),
        "--csv",
        &path(&native_file),
    ]);
    let native = csv_columns(&native_file);
    // Open loop on the recorded u(t) is the closed-loop run, to the bit.
    assert!(
        native["twist_angle_deg"]
            .iter()
            .zip(&closed_loop.points)
            .all(|(a, p)| a.to_bits() == p.twist_angle_deg.to_bits()),
        "{name}: simulate --input does not replay the closed-loop run"
    );

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("fmu/fmpy_crane.py");
    let out = std::process::Command::new(python)
        .arg(&script)
        .args([&fmu_file, &native_file, &fmpy_file])
        .output()
        .unwrap();
    let printed = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{name}: {printed}");
    assert!(out.status.success(), "{name}: FMPy failed:\n{printed}");
    assert!(printed.contains("validate_fmu: no problems"), "{printed}");
    let fmpy = csv_columns(&fmpy_file);
    let (angle, rate) = (&fmpy["twist_angle_rad"], &fmpy["twist_rate_rad_s"]);
    assert_eq!(angle.len(), native["twist_angle_deg"].len(), "{name}");
    let mut same = true;
    let mut largest = 0.0f64;
    for (k, (a, r)) in angle.iter().zip(rate).enumerate() {
        let (na, nr) = (native["twist_angle_deg"][k], native["twist_rate_deg_s"][k]);
        same &=
            a.to_degrees().to_bits() == na.to_bits() && r.to_degrees().to_bits() == nr.to_bits();
        largest = largest.max((a.to_degrees() - na).abs());
    }
    (largest, same)
}

#[test]
#[ignore = "needs FMPy and numpy (PyPI): ./test.sh sets them up"]
fn fmpy_validates_the_exported_crane_and_runs_it_as_plant_sim_does() {
    let text = std::fs::read_to_string(repository().join("scenarios/ci-short.toml")).unwrap();
    // The same integrator, step and inputs: the same bits.
    let constant = text.replace(
        "kind = \"paper-hoist-hold-lower\"",
        "kind = \"constant\"\nrope_length_m = 20.0",
    );
    let (diff, same) = fmpy_against_simulate("fmpy-constant-rope", &constant);
    println!("ci-short on a 20 m rope, LQR's u(t): FMPy's trajectory of the FMU is plant-sim's bit for bit: {same} (largest difference {diff:.3e} deg)");
    assert!(same, "{diff} deg");
    // The physical four-rope model, the FMU's parameter model = 1.
    let physical = std::fs::read_to_string(repository().join("scenarios/paper-physical.toml"))
        .unwrap()
        .replace(
            "kind = \"paper-hoist-hold-lower\"",
            "kind = \"constant\"\nrope_length_m = 20.0",
        )
        .replace("duration_s = 45.0", "duration_s = 6.0");
    let (diff, same) = fmpy_against_simulate("fmpy-physical", &physical);
    println!("paper-physical for 6 s on a 20 m rope, LQR's u(t): the same bits: {same} (largest difference {diff:.3e} deg)");
    assert!(same, "{diff} deg");
    // The hoist moving: the FMU holds l over each sample period, the native
    // plant evaluates l(t) within its RK4 steps.
    let (diff, same) = fmpy_against_simulate("fmpy-hoist", &text);
    println!("ci-short with the paper's hoist, LQR's u(t): largest difference {diff:.3e} deg (bits the same: {same})");
    assert!(diff < 1e-3, "{diff} deg");
}

#[test]
#[ignore = "needs FMPy (PyPI): ./test.sh sets them up"]
fn fmpys_validator_refuses_a_broken_description_so_its_yes_means_something() {
    let python = rtg_tests::external::python(&["fmpy"]);
    let dir = work_dir("fmpy-broken");
    let scenario_file = repository().join("scenarios/ci-short.toml");
    let fmu_file = dir.join("crane.fmu");
    plant_sim_command(&[
        "export-fmu",
        "--scenario",
        &scenario_file.display().to_string(),
        "--out",
        &fmu_file.display().to_string(),
    ]);
    // The same FMU with an input that lost its start value.
    let unpacked = dir.join("unpacked");
    let mut archive = zip_archive(&fmu_file);
    archive.extract(&unpacked).unwrap();
    let md = unpacked.join("modelDescription.xml");
    let text = std::fs::read_to_string(&md).unwrap();
    std::fs::write(
        &md,
        text.replacen("<Real unit=\"m\" start=\"0.0\"/>", "<Real unit=\"m\"/>", 1),
    )
    .unwrap();
    let broken = dir.join("broken.fmu");
    fmi::package::zip_dir(&unpacked, &broken).unwrap();
    let check = "import sys; from fmpy.validation import validate_fmu; p = validate_fmu(sys.argv[1]); print(p); sys.exit(1 if p else 0)";
    let status = |fmu: &Path| {
        std::process::Command::new(&python)
            .args(["-c", check])
            .arg(fmu)
            .status()
            .unwrap()
            .success()
    };
    assert!(status(&fmu_file), "the exported FMU");
    assert!(
        !status(&broken),
        "FMPy accepted an input without a start value"
    );
}

fn zip_archive(path: &Path) -> zip::ZipArchive<std::fs::File> {
    zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap()
}

#[test]
#[ignore = "needs cc and FMPy's FMI headers (PyPI): ./test.sh sets them up"]
fn the_robustness_matrix_runs_on_an_fmu_plant_and_refuses_the_rows_it_cannot_reach() {
    use lab::robustness::{run_cell, Perturbation};
    let dir = work_dir("robustness");
    let on_fmu = scenario(
        "ci-short-on-fmu",
        &std::fs::read_to_string(ci_short_on_fmu(&dir)).unwrap(),
    );
    let native = Scenario::load(&repository().join("scenarios/ci-short.toml"), &[]).unwrap();
    let cell = |s: &Scenario, p: Perturbation| run_cell(s, LawName::Lqr, &p);
    // The rope reaches the FMU as its input, the wind as its torque input.
    for p in [
        Perturbation::Parameter {
            name: "l",
            factor: 1.25,
        },
        Perturbation::Gust(1.0),
        Perturbation::Noise(0.05),
    ] {
        let (a, b) = (cell(&native, p.clone()), cell(&on_fmu, p.clone()));
        println!(
            "{p:?}: settling native {:?} s, on the FMU {:?} s",
            a.settling_time_s, b.settling_time_s
        );
        assert_eq!(b.error, None, "{p:?}");
        assert_eq!(a.settling_time_s, b.settling_time_s, "{p:?}");
    }
    // The gust does reach the FMU: the twist after it is the native plant's,
    // and not the calm run's.
    let after_gust = |s: &Scenario, p: Perturbation| {
        let run = run(&lab::robustness::perturbed(s, &p).unwrap(), LawName::Lqr);
        run.points
            .iter()
            .filter(|q| q.time_s >= 3.0)
            .map(|q| q.twist_angle_deg.abs())
            .fold(0.0, f64::max)
    };
    let (gust_native, gust_fmu, calm_fmu) = (
        after_gust(&native, Perturbation::Gust(2.0)),
        after_gust(&on_fmu, Perturbation::Gust(2.0)),
        after_gust(&on_fmu, Perturbation::None),
    );
    println!("largest |phi| after 3 s: a gust of 2 units on the native plant {gust_native:.4} deg, on the FMU {gust_fmu:.4} deg; calm on the FMU {calm_fmu:.4} deg");
    assert!(
        (gust_native - gust_fmu).abs() < 1e-4,
        "{gust_native} vs {gust_fmu}"
    );
    assert!(gust_fmu > 2.0 * calm_fmu, "{gust_fmu} vs calm {calm_fmu}");
    let e = cell(
        &on_fmu,
        Perturbation::Parameter {
            name: "M",
            factor: 1.25,
        },
    )
    .error
    .unwrap();
    assert!(
        e.contains("M scales plant.mass_kg, which an FMU plant does not read"),
        "{e}"
    );
    let windless = Scenario::from_str(
        "no-wind-input",
        &std::fs::read_to_string(ci_short_on_fmu(&dir))
            .unwrap()
            .replace("disturbance_torque = \"tau_w\"\n", ""),
        &[],
    )
    .unwrap();
    let e = cell(&windless, Perturbation::Gust(1.0)).error.unwrap();
    println!("a gust on an FMU without a torque input: {e}");
    assert!(
        e.contains("disturbance: the FMU plant has no disturbance torque input"),
        "{e}"
    );
}

#[test]
fn the_exported_crane_as_plant_sims_plant_is_the_native_plant() {
    // Export and import both ours: not the independent check (FMPy and the
    // C twist are), but the round trip a user makes, and it must not move a
    // bit where the integrator, the step and the inputs are the same.
    let dir = work_dir("round-trip");
    let text = std::fs::read_to_string(repository().join("scenarios/ci-short.toml")).unwrap();
    let constant = text.replace(
        "kind = \"paper-hoist-hold-lower\"",
        "kind = \"constant\"\nrope_length_m = 20.0",
    );
    for (name, text) in [("hoist", text), ("constant-rope", constant)] {
        let on_fmu = fmu::on_exported_crane(&dir, &text).unwrap();
        let (a, b) = (
            run(&scenario(name, &text), LawName::Irl),
            run(&scenario(name, &on_fmu), LawName::Irl),
        );
        let diff = max_twist_difference_deg(&a, &b);
        println!(
            "{name}: IRL on the exported crane FMU as the plant, max |phi - native| {diff:.3e} deg"
        );
        match name {
            "constant-rope" => assert_eq!(diff, 0.0),
            _ => assert!(diff < 1e-4, "{diff} deg"),
        }
    }
}

#[test]
#[ignore = "needs cc and FMPy's FMI headers (PyPI): ./test.sh sets them up"]
fn an_fmu_that_crashes_takes_plant_sim_down_and_the_controller_sees_the_plant_gone() {
    use lab::distributed::{self, Children, Launcher, LoopSpec};
    let dir = work_dir("crash");
    let scenario_file = ci_short_on_fmu(&dir);
    let text = std::fs::read_to_string(&scenario_file).unwrap().replace(
        "[profile]",
        "[plant.fmu.parameters]\ncrash_after_s = 1.0\n\n[profile]",
    );
    std::fs::write(&scenario_file, text).unwrap();
    let demo = PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed"));
    let launcher = Launcher {
        plant: (demo.clone(), vec!["plant-sim".into(), "serve".into()]),
        controller: (demo, vec!["controller".into()]),
    };
    let crane = (std::process::id() % 100_000) * 100 + 20;
    let spec = LoopSpec::lockstep(scenario_file, LawName::Lqr, vec![crane], dir.join("run"));
    let mut children = Children::default();
    let plants = distributed::start_plants(&launcher, &spec, &mut children).unwrap();
    let controller = children.push(
        "controller",
        distributed::start_controller(&launcher, &spec).unwrap(),
    );
    let plant = children.wait_output(plants[0], std::time::Duration::from_secs(60));
    let plant = plant.expect_err("plant-sim survived its FMU's segfault");
    println!("the plant: {plant:#}");
    // The controller, left without samples and the plant's liveliness
    // token, ends on its own with its account.
    let summary = children
        .wait_output(controller, std::time::Duration::from_secs(30))
        .unwrap_or_else(|e| panic!("the controller did not end: {e:#}"));
    let summary: serde_json::Value = serde_json::from_str(summary.lines().next().unwrap()).unwrap();
    println!("the controller: {summary}");
    let used = summary["samples_used"].as_u64().unwrap();
    assert!((95..=101).contains(&used), "{summary}");
}
