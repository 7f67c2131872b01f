//! Commissioning with known answers: tests run on plant-sim's cranes,
//! whose parameters only the test knows, through their encoder (steps and
//! noise) and servo (bandwidth and speed limit). The identification is told
//! the measured samples and nothing else.

use commission::identify::{identify, IdentifyError, Options, StiffnessModel, Trace};
use plant_sim::{PlantScenario, Simulation};
use rand::{Rng, SeedableRng};

const G: f64 = 9.81;

/// A crane: the scenario text and its true parameters.
struct Crane {
    name: &'static str,
    toml: String,
    rope_length_m: f64,
    mass_kg: f64,
    length_m: f64,
    width_m: f64,
    stiffness_nm_rad: f64,
    air_damping: f64,
    physical: bool,
    /// The PRBS amplitude, m (a fraction of the travel).
    amplitude_m: f64,
    /// The PRBS's shortest hold, samples.
    hold_samples: usize,
}

impl Crane {
    fn inertia(&self) -> f64 {
        self.mass_kg * (self.length_m.powi(2) + self.width_m.powi(2)) / 12.0
    }
    /// b(l) = 6 g a / (l (a^2 + b^2)).
    fn authority(&self) -> f64 {
        6.0 * G * self.length_m
            / (self.rope_length_m * (self.length_m.powi(2) + self.width_m.powi(2)))
    }
    fn stiffness(&self) -> f64 {
        let gravity = if self.physical {
            3.0 * G / self.rope_length_m
        } else {
            0.0
        };
        gravity + self.stiffness_nm_rad / self.inertia()
    }
    fn damping(&self) -> f64 {
        self.air_damping * self.length_m / 2.0 / self.inertia()
    }
}

#[allow(clippy::too_many_arguments)]
fn crane(
    name: &'static str,
    physical: bool,
    (mass_kg, length_m, width_m): (f64, f64, f64),
    rope_length_m: f64,
    air_damping: f64,
    actuator: &str,
    encoder: &str,
    (amplitude_m, hold_samples): (f64, usize),
    extra: &str,
) -> Crane {
    let model = if physical { "physical" } else { "paper" };
    let toml = format!(
        r#"
[plant]
model = "{model}"
mass_kg = {mass_kg}
gravity_m_s2 = {G}
container_length_m = {length_m}
container_width_m = {width_m}
twist_stiffness_nm_rad = 0.01
air_damping_coefficient = {air_damping}

[plant.actuator]
{actuator}

[plant.encoder]
{encoder}
rate = "true"

[profile]
kind = "constant"
rope_length_m = {rope_length_m}

[simulation]
physics_step_s = 0.001
sample_period_s = 0.01
duration_s = 1000.0
initial_twist_deg = 0.0
seed = 1
{extra}
"#
    );
    Crane {
        name,
        toml,
        rope_length_m,
        mass_kg,
        length_m,
        width_m,
        stiffness_nm_rad: 0.01,
        air_damping,
        physical,
        amplitude_m,
        hold_samples,
    }
}

fn lab_rig() -> Crane {
    crane(
        "lab rig",
        true,
        (5.0, 0.6, 0.122),
        1.5,
        0.30,
        "bandwidth_rad_s = 30.0\nspeed_limit_m_s = 0.25\ntravel_limit_m = 0.02",
        "resolution_bits = 13\nnoise_std_deg = 0.0",
        (0.004, 15),
        "",
    )
}

fn container(name: &'static str, length_m: f64, mass_kg: f64, rope_length_m: f64) -> Crane {
    crane(
        name,
        true,
        (mass_kg, length_m, 2.438),
        rope_length_m,
        500.0,
        "bandwidth_rad_s = 20.0\nspeed_limit_m_s = 0.5\ntravel_limit_m = 0.4",
        "resolution_bits = 16\nnoise_std_deg = 0.01",
        (0.01, 60),
        "",
    )
}

/// A test: a PRBS on the couple for `excite_s`, then the free decay, to
/// `duration_s`; every sample as the crane's sensors gave it.
fn test_run(crane: &Crane, seed: u64, excite_s: f64, duration_s: f64) -> Trace {
    let text = crane.toml.replace("seed = 1", &format!("seed = {seed}"));
    let scenario = PlantScenario::from_toml_str(&text).unwrap();
    let mut sim = Simulation::new(&scenario).expect("a native plant loads");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n = (duration_s / 0.01) as usize;
    let mut trace = Trace {
        sample_period_s: 0.01,
        twist_angle_rad: Vec::with_capacity(n),
        couple_m: Vec::with_capacity(n),
        commanded_m: Some(Vec::with_capacity(n)),
        rope_length_m: Vec::with_capacity(n),
    };
    let mut u = crane.amplitude_m;
    for k in 0..n {
        let s = *sim.sample();
        if (k as f64) * 0.01 >= excite_s {
            u = 0.0;
        } else if k % crane.hold_samples == 0 && rng.gen_bool(0.5) {
            u = -u;
        }
        trace.twist_angle_rad.push(s.twist_angle_rad);
        trace
            .couple_m
            .push(0.5 * (s.skew_positions_m[0] - s.skew_positions_m[1]));
        trace.commanded_m.as_mut().unwrap().push(u);
        trace.rope_length_m.push(s.rope_length_m);
        sim.advance_trolleys([u, -u]).unwrap();
    }
    trace
}

fn within(name: &str, what: &str, found: f64, truth: f64, percent: f64) {
    let err = (found - truth).abs() / truth.abs() * 100.0;
    assert!(
        err <= percent,
        "{name}: {what} {found:.5} against {truth:.5}: {err:.2} % (at most {percent} %)"
    );
}

#[test]
fn clean_tests_recover_every_crane_within_a_few_percent() {
    for (crane, excite_s, duration_s) in [
        (lab_rig(), 25.0, 30.0),
        (container("20 ft", 6.058, 24_000.0, 10.0), 50.0, 60.0),
        (container("40 ft", 12.192, 30_480.0, 20.0), 75.0, 90.0),
        (container("45 ft", 13.716, 30_480.0, 20.0), 75.0, 90.0),
    ] {
        let trace = test_run(&crane, 1, excite_s, duration_s);
        let found =
            identify(&trace, &Options::default()).unwrap_or_else(|e| panic!("{}: {e}", crane.name));
        eprintln!(
            "{}: stiffness {:.4} +- {:.4} (true {:.4}), damping {:.4} +- {:.4} (true {:.4}), b(l) {:.4} +- {:.4} (true {:.4}), period {:?} s (true {:.3}), validation fit {:.1} %, lag {:?}",
            crane.name,
            found.stiffness_s2.value,
            found.stiffness_s2.half_width_95,
            crane.stiffness(),
            found.damping_s1.value,
            found.damping_s1.half_width_95,
            crane.damping(),
            found.authority.value,
            found.authority.half_width_95,
            crane.authority(),
            found.twist_period_s,
            2.0 * std::f64::consts::PI * (crane.rope_length_m / (3.0 * G)).sqrt(),
            found.validation_fit_percent,
            found.actuator,
        );
        within(
            crane.name,
            "stiffness",
            found.stiffness_s2.value,
            crane.stiffness(),
            2.0,
        );
        within(
            crane.name,
            "b(l)",
            found.authority.value,
            crane.authority(),
            3.0,
        );
        // The twist period with ropes at the corners, 2 pi sqrt(l / 3g).
        let period = 2.0 * std::f64::consts::PI * (crane.rope_length_m / (3.0 * G)).sqrt();
        within(
            crane.name,
            "period",
            found.twist_period_s.unwrap(),
            period,
            1.0,
        );
        assert_eq!(
            found.stiffness_model,
            StiffnessModel::GravityAtCorners,
            "{}",
            crane.name
        );
        assert!(
            found.validation_fit_percent > 90.0,
            "{}: {found:?}",
            crane.name
        );
        let lag = found.actuator.unwrap();
        assert!(lag.fit_percent > 90.0, "{}: {lag:?}", crane.name);
    }
}

#[test]
fn the_papers_model_is_told_apart_from_the_gravity_one() {
    let crane = crane(
        "paper",
        false,
        (40_000.0, 12.0, 2.438),
        20.0,
        0.01,
        "speed_limit_m_s = 1.0\ntravel_limit_m = 0.4",
        "resolution_bits = 18\nnoise_std_deg = 0.0",
        (0.02, 100),
        "",
    );
    let trace = test_run(&crane, 3, 20.0, 60.0);
    let found = identify(&trace, &Options::default()).unwrap();
    eprintln!("paper: {found:?}");
    assert_eq!(found.stiffness_model, StiffnessModel::Paper);
    within(
        "paper",
        "b(l)",
        found.authority.value,
        crane.authority(),
        3.0,
    );
    assert!(found.authority.contains(crane.authority()), "{found:?}");
}

#[test]
fn a_test_too_small_for_the_encoder_is_refused_by_name() {
    let mut crane = lab_rig();
    crane.amplitude_m = 0.00002;
    let trace = test_run(&crane, 1, 10.0, 30.0);
    match identify(&trace, &Options::default()) {
        Err(IdentifyError::NotExcited(why)) => {
            assert!(why.contains("encoder steps"), "{why}")
        }
        other => panic!("a 20 um test on a 13-bit encoder: {other:?}"),
    }
}

#[test]
fn a_test_shorter_than_two_periods_is_refused() {
    let crane = container("40 ft", 12.192, 30_480.0, 20.0);
    let trace = test_run(&crane, 1, 4.0, 12.0);
    match identify(&trace, &Options::default()) {
        Err(IdentifyError::NotExcited(why)) => assert!(why.contains("two twist periods"), "{why}"),
        other => panic!("8 s of a 5.2 s period: {other:?}"),
    }
}

#[test]
fn a_rope_that_moves_during_the_test_is_refused() {
    let crane = lab_rig();
    let mut trace = test_run(&crane, 1, 10.0, 30.0);
    let n = trace.rope_length_m.len();
    trace.rope_length_m[n / 2..]
        .iter_mut()
        .for_each(|l| *l += 0.1);
    assert!(matches!(
        identify(&trace, &Options::default()),
        Err(IdentifyError::RopeNotSteady { .. })
    ));
    trace.twist_angle_rad[7] = f64::NAN;
    assert_eq!(
        identify(&trace, &Options::default()),
        Err(IdentifyError::NotFinite {
            column: "twist angle",
            index: 7
        })
    );
}

/// A gust during the free decay is a torque the model does not have: the
/// residuals are no longer white, and the test says so.
#[test]
fn a_gust_during_the_test_fails_the_residual_whiteness() {
    let mut crane = container("40 ft", 12.192, 30_480.0, 20.0);
    crane.toml += "\n[disturbance]\n[[disturbance.gusts]]\nstart_s = 30.0\nduration_s = 6.0\npeak_torque_nm = 500.0\n";
    let trace = test_run(&crane, 1, 75.0, 90.0);
    let gusty = identify(&trace, &Options::default()).unwrap();
    let calm = identify(
        &test_run(&container("40 ft", 12.192, 30_480.0, 20.0), 1, 75.0, 90.0),
        &Options::default(),
    )
    .unwrap();
    eprintln!("calm: {:?}\ngusty: {:?}", calm.whiteness, gusty.whiteness);
    assert!(calm.residuals_pass(), "{calm:?}");
    assert!(!gusty.whiteness.passed, "{gusty:?}");
}

/// The 95 % intervals over a seeded series of noisy tests: how often they
/// hold the truth (the Gauss approximation's coverage).
#[test]
fn the_intervals_cover_the_truth_about_as_often_as_they_say() {
    let crane = container("40 ft", 12.192, 30_480.0, 20.0);
    let seeds = 16;
    let (mut stiffness, mut authority) = (0, 0);
    for seed in 0..seeds {
        let found = identify(
            &test_run(&crane, 100 + seed, 75.0, 90.0),
            &Options::default(),
        )
        .unwrap();
        stiffness += usize::from(found.stiffness_s2.contains(crane.stiffness()));
        authority += usize::from(found.authority.contains(crane.authority()));
    }
    eprintln!("coverage over {seeds} seeds: stiffness {stiffness}, b(l) {authority}");
    // 95 % nominal: 16 draws give 13 or more with probability 0.993.
    assert!(
        stiffness >= 13 && authority >= 13,
        "stiffness {stiffness}, b(l) {authority} of {seeds}"
    );
}

/// The same test written as a run record (states and the commands that
/// answered them, as a gateway keeps them) and identified by the command
/// line tool: the record's trace is the one the test made.
#[test]
fn rtg_commission_identifies_a_run_record() {
    use protocol::record::{RecordClock, RecordWriter, RunHeader};
    let crane = lab_rig();
    let trace = test_run(&crane, 5, 25.0, 30.0);
    let dir = std::env::temp_dir().join(format!("rtg-commission-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("test.rtgrun");
    let header = RunHeader {
        writer: "the identification test".into(),
        scenario: crane.name.into(),
        started_unix_ns: 0,
        clock: RecordClock::Simulated,
        note: String::new(),
    };
    let mut w = RecordWriter::new(std::fs::File::create(&path).unwrap(), &header).unwrap();
    let commanded = trace.commanded_m.as_ref().unwrap();
    for (k, u) in commanded.iter().enumerate() {
        let time = k as u64 * 10_000_000;
        let state = protocol::StateSample {
            crane_id: 9,
            seq: k as u64,
            sample_time_ns: time,
            publish_unix_ns: 0,
            twist_angle_rad: trace.twist_angle_rad[k],
            twist_rate_rad_s: 0.0,
            rope_length_m: trace.rope_length_m[k],
            skew_position_1_m: trace.couple_m[k],
            skew_position_2_m: -trace.couple_m[k],
            status: protocol::StatusBits::default(),
        };
        w.append(time, &protocol::encode(&state)).unwrap();
        let command = protocol::ActuatorCommand {
            crane_id: 9,
            seq: k as u64,
            answers_state_seq: k as u64,
            state_receive_unix_ns: 0,
            publish_unix_ns: 0,
            skew_displacement_m: *u,
            mode: protocol::CommandMode::Track,
        };
        w.append(time, &protocol::encode(&command)).unwrap();
    }
    w.finish().unwrap();
    let read = commission::record::trace_from_record(&path, 0, None).unwrap();
    assert_eq!(read.twist_angle_rad, trace.twist_angle_rad);
    assert_eq!(read.commanded_m, trace.commanded_m);
    assert!((read.sample_period_s - 0.01).abs() < 1e-12);

    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rtg-commission"))
        .args(["identify", "--record"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let found: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let b = found["authority"]["value"].as_f64().unwrap();
    within("the record", "b(l)", b, crane.authority(), 1.0);
    assert_eq!(found["stiffness_model"], "GravityAtCorners");
    // Its identification designs the rig's controller from its deployed
    // [controller] (period, travel), written where asked, loadable.
    let identified = dir.join("at-1.5m.json");
    std::fs::write(&identified, &out.stdout).unwrap();
    let written = dir.join("controller.toml");
    let design = std::process::Command::new(env!("CARGO_BIN_EXE_rtg-commission"))
        .args(["design", "--preset", "conservative", "--identified"])
        .arg(&identified)
        .arg("--base")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../deploy/controller/lab-rig.toml"
        ))
        .arg("--out")
        .arg(&written)
        .output()
        .unwrap();
    assert!(
        design.status.success(),
        "{}",
        String::from_utf8_lossy(&design.stderr)
    );
    let predicted: serde_json::Value = serde_json::from_slice(&design.stdout).unwrap();
    assert_eq!(
        predicted["laws"].as_array().unwrap().len(),
        3,
        "{predicted}"
    );
    let table: toml::Table = toml::from_str(&std::fs::read_to_string(&written).unwrap()).unwrap();
    let config = controller::ControllerConfig::from_table(&table).unwrap();
    assert!(config.model.authority_times_rope_length.is_some());
    assert_eq!(config.margins.gain_margin, 3.0);
    // A record cut too short is refused by name, with a non-zero exit.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rtg-commission"))
        .args(["identify", "--to", "40", "--record"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("at least"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The crane's own [controller] (period, travel, design twist): the paper
/// crane's deployment, whose model the design replaces.
fn base() -> toml::Table {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper-physical.toml"
    ))
    .unwrap();
    toml::from_str(&text).unwrap()
}

/// The designed law in closed loop on the crane itself (plant-sim, the
/// truth the design never saw), from `twist_deg` at rest at the nominal
/// rope length: (settling time into the band, overshoot deg).
fn closed_loop(
    crane: &Crane,
    config: &controller::ControllerConfig,
    twist_deg: f64,
    band_deg: f64,
) -> (Option<f64>, f64) {
    let text = crane.toml.replace(
        "initial_twist_deg = 0.0",
        &format!("initial_twist_deg = {twist_deg}"),
    );
    let mut sim = Simulation::new(&PlantScenario::from_toml_str(&text).unwrap())
        .expect("a native plant loads");
    let mut law = controller::CraneController::new(1, config).unwrap();
    let (mut last_out, mut overshoot) = (None, 0.0f64);
    let n = 6000;
    for k in 0..=n {
        let s = *sim.sample();
        let t = k as f64 * 0.01;
        if s.true_twist_angle_rad.to_degrees().abs() > band_deg {
            last_out = Some(t);
        }
        overshoot = overshoot.max(-s.true_twist_angle_rad.to_degrees() * twist_deg.signum());
        if k == n {
            break;
        }
        let sample = protocol::StateSample {
            seq: k,
            ..s.state(1, protocol::StatusBits::TRUE_RATE)
        };
        let u = law
            .on_sample(&sample, 0)
            .unwrap()
            .command
            .skew_displacement_m;
        sim.advance_trolleys([u, -u]).unwrap();
    }
    (last_out.map(|t| t + 0.01), overshoot)
}

/// From nothing to a verified configuration on a crane only the test
/// knows: two tests (10 m and 20 m of rope) identified, the design from
/// them, and each law's closed loop on the crane itself against what the
/// design predicted: settling within 10 %, overshoot within 0.1 deg.
#[test]
fn a_design_from_two_tests_meets_its_prediction_on_the_crane() {
    use commission::design::{design, Preset};
    let at = |l: f64| container("40 ft", 12.192, 30_480.0, l);
    let found: Vec<_> = [10.0, 20.0]
        .iter()
        .map(|l| identify(&test_run(&at(*l), 7, 75.0, 90.0), &Options::default()).unwrap())
        .collect();
    let band = 0.5;
    let designed = design(&found, &base(), Preset::Standard, band, Some(0.5)).unwrap();
    eprintln!("{}", serde_json::to_string_pretty(&designed).unwrap());
    let mut table = toml::Table::new();
    table.insert("controller".into(), designed.controller.clone().into());
    let config = controller::ControllerConfig::from_table(&table).unwrap();
    let crane = at(20.0);
    within(
        "design",
        "b(l) l",
        designed.authority_times_rope_length.value,
        crane.authority() * 20.0,
        1.0,
    );
    for law in &designed.laws {
        let mut c = config.clone();
        c.law = controller::LawName::from_key(law.law).unwrap();
        let (settled, overshoot) = closed_loop(&crane, &c, 2.5, band);
        let predicted = law.nominal.settling_time_s.unwrap();
        let measured = settled.unwrap_or_else(|| panic!("{}: not settled", law.law));
        eprintln!(
            "{}: settles in {measured:.2} s (predicted {predicted:.2} s), overshoot {overshoot:.3} deg (predicted {:.3}), worst corner {:?} s",
            law.law, law.nominal.overshoot_deg, law.worst_corner_settling_time_s
        );
        within(law.law, "settling time", measured, predicted, 10.0);
        assert!(
            (overshoot - law.nominal.overshoot_deg).abs() <= 0.1,
            "{}: overshoot {overshoot:.3} deg against {:.3} predicted",
            law.law,
            law.nominal.overshoot_deg
        );
        assert_eq!(law.corners_unsettled, 0, "{law:?}");
    }
}

/// A couple wired the wrong way round turns the container the other way:
/// identified as a negative b(l), and refused before any closed loop.
#[test]
fn a_couple_wired_the_wrong_way_round_is_never_designed_for() {
    use commission::design::{design, DesignError, Preset};
    let crane = container("40 ft", 12.192, 30_480.0, 20.0);
    let mut trace = test_run(&crane, 1, 75.0, 90.0);
    // The drives' positions as a crane whose couple is wired reversed
    // reports them: the twist answers the opposite of what they say.
    for (x, u) in trace
        .couple_m
        .iter_mut()
        .zip(trace.commanded_m.as_mut().unwrap())
    {
        *x = -*x;
        *u = -*u;
    }
    let found = identify(&trace, &Options::default()).unwrap();
    assert!(found.authority.value < 0.0, "{found:?}");
    match design(&[found], &base(), Preset::Standard, 0.5, None) {
        Err(DesignError::WrongSign { .. }) => {}
        other => panic!("a reversed couple designed for: {other:?}"),
    }
}

/// The lab rig's gravity stiffness (19.7 s^-2) is above its reference
/// model's omega_m^2: no certified model-matching gain has it, so the
/// design takes eq. 21's form and says so, and its prediction, on the
/// identified rig, stiffness included, with its servo's speed limit,
/// still meets the rig's closed loop.
#[test]
fn the_rig_is_designed_without_its_stiffness_and_still_meets_its_prediction() {
    use commission::design::{design, Preset};
    let crane = lab_rig();
    let found = identify(&test_run(&crane, 2, 25.0, 30.0), &Options::default()).unwrap();
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/controller/lab-rig.toml"
    ))
    .unwrap();
    let band = 0.5;
    // The rig's servo speed limit, as its drive is set (no test identifies
    // it): without it the adaptive laws' overshoot was predicted 0.86 deg
    // and measured 1.53 (their moves reach the limit; LQR's do not).
    let designed = design(
        &[found],
        &toml::from_str(&text).unwrap(),
        Preset::Standard,
        band,
        Some(0.25),
    )
    .unwrap();
    assert_eq!(designed.model_stiffness_s2, 0.0);
    assert!(designed
        .note
        .as_deref()
        .unwrap()
        .contains("without the identified stiffness"));
    let mut table = toml::Table::new();
    table.insert("controller".into(), designed.controller.clone().into());
    let config = controller::ControllerConfig::from_table(&table).unwrap();
    for law in &designed.laws {
        let mut c = config.clone();
        c.law = controller::LawName::from_key(law.law).unwrap();
        let (settled, overshoot) = closed_loop(&crane, &c, config.design_twist_deg, band);
        eprintln!(
            "rig {}: settles in {settled:?} s (predicted {:?}), overshoot {overshoot:.3} deg (predicted {:.3})",
            law.law, law.nominal.settling_time_s, law.nominal.overshoot_deg
        );
        within(
            law.law,
            "settling time",
            settled.unwrap(),
            law.nominal.settling_time_s.unwrap(),
            10.0,
        );
        assert!(
            (overshoot - law.nominal.overshoot_deg).abs() <= 0.1,
            "{}: overshoot {overshoot:.3} against {:.3}",
            law.law,
            law.nominal.overshoot_deg
        );
    }
}
