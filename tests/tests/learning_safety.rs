//! Learning that is safe under every configuration the project accepts
//! (issue 21): a seeded property test over the open choices of the laws
//! and over plants the controller's model does not describe, and the three
//! cases found before the certified gain set existed, kept as regressions.
//!
//! For every accepted setting and every law: the run completes without
//! diverging, ends inside the settling band, |u| stays within the travel
//! limit, P stays finite and bounded, and without a gust |phi| never
//! exceeds the initial twist by more than 10 %. A setting the
//! configuration refuses (a law that cannot be certified) is counted, and
//! most settings must be accepted, or the property says little.
//!
//! `RTG_LEARNING_SETTINGS=N` runs N settings (default 24 in CI; 500 in
//! docs/reproduction.md).

use controller::LawName;
use lab::experiment::{run, Run};
use lab::presets::SCENARIOS;
use lab::scenario::Scenario;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn preset(name: &str) -> &'static str {
    SCENARIOS
        .iter()
        .find(|p| p.name == name)
        .unwrap_or_else(|| panic!("no preset {name}"))
        .text
}

/// One setting: a base scenario, overrides and extra TOML (gusts).
#[derive(Debug, Clone)]
struct Setting {
    base: &'static str,
    overrides: Vec<String>,
    extra: String,
    gust: bool,
    initial_twist_deg: f64,
}

impl Setting {
    fn scenario(&self) -> Result<Scenario, lab::scenario::ScenarioLoadError> {
        let text = format!("{}\n{}", preset(self.base), self.extra);
        Scenario::from_str(self.base, &text, &self.overrides)
    }
}

fn log_uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    (rng.gen_range(lo.ln()..hi.ln())).exp()
}

/// A setting drawn from the space the configuration accepts: the laws'
/// open choices, and a plant that differs from the controller's model
/// (model kind, mass, container size, rope profile, air damping 1-1000x,
/// initial twist up to 10 degrees, gusts within the couple's authority,
/// encoder noise).
fn draw(rng: &mut ChaCha8Rng) -> Setting {
    let base = ["paper-digital", "paper-physical", "lab-rig"][rng.gen_range(0..3)];
    let full_size = base != "lab-rig";
    let mut o: Vec<String> = Vec::new();
    let mut set = |k: &str, v: String| o.push(format!("{k}={v}"));
    // The laws' open choices.
    if rng.gen_bool(0.5) {
        let nominal = if full_size { 1.469 } else { 3.463 };
        set(
            "controller.reference_bandwidth_rad_s",
            format!("{}", nominal * log_uniform(rng, 0.5, 2.0)),
        );
    }
    set(
        "controller.reference_damping_ratio",
        format!("{}", rng.gen_range(0.5..1.2)),
    );
    if rng.gen_bool(0.5) {
        let (q1, q2) = if full_size {
            (525.0, 243.0)
        } else {
            (91.2, 7.6)
        };
        set(
            "controller.q_diag",
            format!(
                "[{}, {}]",
                q1 * log_uniform(rng, 0.1, 10.0),
                q2 * log_uniform(rng, 0.1, 10.0)
            ),
        );
        let r = if full_size { 6.25 } else { 2500.0 };
        set(
            "controller.r",
            format!("{}", r * log_uniform(rng, 0.1, 10.0)),
        );
    }
    set(
        "controller.initial_gain",
        ["model-matching", "zero"][rng.gen_range(0..2)].to_owned(),
    );
    set(
        "controller.reference_start",
        ["rest", "plant"][rng.gen_range(0..2)].to_owned(),
    );
    set(
        "controller.adaptation_gain_f",
        format!("{}", log_uniform(rng, 0.01, 100.0)),
    );
    set(
        "controller.irl.interval_s",
        format!("{:.2}", 0.01 * f64::from(rng.gen_range(3u32..30))),
    );
    set(
        "controller.irl.intervals",
        format!("{}", rng.gen_range(3..16)),
    );
    set(
        "controller.irl.max_condition",
        ["1e3", "1e5", "1e6", "inf"][rng.gen_range(0..4)].to_owned(),
    );
    set(
        "controller.irl.min_excitation",
        ["0", "1e-6", "1e-3"][rng.gen_range(0..3)].to_owned(),
    );
    set(
        "controller.irl.window",
        ["batches", "sliding"][rng.gen_range(0..2)].to_owned(),
    );
    // The plant, which the controller's model does not follow.
    if full_size {
        set(
            "plant.model",
            ["paper", "physical"][rng.gen_range(0..2)].to_owned(),
        );
        set(
            "plant.mass_kg",
            format!("{}", 40000.0 * rng.gen_range(0.5..1.5)),
        );
        set(
            "plant.container_length_m",
            format!("{}", 12.0 * rng.gen_range(0.8..1.2)),
        );
        set(
            "plant.container_width_m",
            format!("{}", 2.438 * rng.gen_range(0.8..1.2)),
        );
        set(
            "plant.air_damping_coefficient",
            format!("{}", 0.01 * log_uniform(rng, 1.0, 1000.0)),
        );
        if rng.gen_bool(0.5) {
            set("profile.kind", "constant".to_owned());
            set(
                "profile.rope_length_m",
                format!("{}", rng.gen_range(5.0..20.0)),
            );
        }
        set(
            "plant.actuator.speed_limit_m_s",
            ["1.0", "1e6"][rng.gen_range(0..2)].to_owned(),
        );
    } else {
        set(
            "plant.mass_kg",
            format!("{}", 5.0 * rng.gen_range(0.5..1.5)),
        );
        set(
            "plant.air_damping_coefficient",
            format!("{}", 0.30 * log_uniform(rng, 1.0, 30.0)),
        );
    }
    let initial_twist_deg = rng.gen_range(0.5..10.0);
    set(
        "simulation.initial_twist_deg",
        format!("{initial_twist_deg}"),
    );
    set(
        "plant.encoder.noise_std_deg",
        format!("{}", [0.0, 0.005, 0.02][rng.gen_range(0..3)]),
    );
    set("simulation.seed", format!("{}", rng.gen_range(1u64..1000)));
    set(
        "simulation.duration_s",
        (if full_size { "60.0" } else { "20.0" }).to_owned(),
    );
    // A gust within the couple's authority: at most half the torque the
    // full skew travel makes at the longest rope, M g a u_max / (2 l).
    let gust = rng.gen_bool(0.3);
    let extra = if gust {
        let authority = if full_size {
            40000.0 * 9.81 * 12.0 * 0.4 / (2.0 * 20.0)
        } else {
            5.0 * 9.81 * 0.6 * 0.02 / (2.0 * 1.5)
        };
        let peak = authority * rng.gen_range(-0.5..0.5);
        format!(
            "[disturbance]\n[[disturbance.gusts]]\nstart_s = {}\nduration_s = {}\npeak_torque_nm = {peak}\n",
            rng.gen_range(1.0..5.0),
            rng.gen_range(0.5..3.0),
        )
    } else {
        String::new()
    };
    Setting {
        base,
        overrides: o,
        extra,
        gust,
        initial_twist_deg,
    }
}

/// What the property demands of one run; `Err` names the broken part.
fn check(setting: &Setting, scenario: &Scenario, r: &Run) -> Result<(), String> {
    if let Some(why) = &r.aborted {
        return Err(format!("aborted: {why}"));
    }
    let band = scenario.evaluation.settle_band_deg;
    let last = r.points.last().ok_or("no points")?;
    // NaN fails too.
    if last.twist_angle_deg.abs().is_nan() || last.twist_angle_deg.abs() > band {
        return Err(format!(
            "ends at {:.3} deg, outside the +-{band} deg band",
            last.twist_angle_deg
        ));
    }
    let limit = scenario.controller.skew_limit_m;
    let travel = scenario.plant.plant.actuator.travel_limit_m;
    for p in &r.points {
        if !p.twist_angle_deg.is_finite() || p.twist_angle_deg.abs() > 90.0 {
            return Err(format!(
                "diverged: {} deg at {} s",
                p.twist_angle_deg, p.time_s
            ));
        }
        if p.command_m.abs() > limit + 1e-12 || p.applied_m.abs() > travel + 1e-12 {
            return Err(format!(
                "|u| {} m (applied {} m) past the limit at {} s",
                p.command_m, p.applied_m, p.time_s
            ));
        }
        if !p
            .law
            .lyapunov_p
            .iter()
            .all(|v| v.is_finite() && v.abs() < 1e12)
        {
            return Err(format!(
                "P unbounded: {:?} at {} s",
                p.law.lyapunov_p, p.time_s
            ));
        }
        if !setting.gust && p.twist_angle_deg.abs() > 1.1 * setting.initial_twist_deg {
            return Err(format!(
                "|phi| = {:.3} deg at {} s, more than 10 % past the initial {:.3} deg",
                p.twist_angle_deg, p.time_s, setting.initial_twist_deg
            ));
        }
    }
    Ok(())
}

const LEARNING_LAWS: [LawName; 5] = [
    LawName::Lqr,
    LawName::Adaptive,
    LawName::Irl,
    LawName::IrlPi,
    LawName::None,
];

#[test]
fn no_accepted_configuration_destabilises_the_crane_or_leaves_it_uncontrolled() {
    let settings: usize = std::env::var("RTG_LEARNING_SETTINGS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(24);
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (mut runs, mut refused) = (0usize, 0usize);
    let mut failures = Vec::new();
    for i in 0..settings {
        let setting = draw(&mut rng);
        for law in LEARNING_LAWS {
            let mut overrides = setting.overrides.clone();
            overrides.push(format!("controller.law={}", law.key()));
            let with_law = Setting {
                overrides,
                ..setting.clone()
            };
            let scenario = match with_law.scenario() {
                Ok(s) => s,
                Err(e) => {
                    // Refused before anything runs: allowed, and counted.
                    let text = e.to_string();
                    assert!(
                        text.contains("controller"),
                        "setting {i}: refused for a reason other than the law: {text}"
                    );
                    refused += 1;
                    continue;
                }
            };
            // u = 0 is the uncontrolled crane: only its safety (no
            // divergence, no growth) is required, not the band.
            let result = run::<std::io::Sink>(&scenario, law, || {}, None);
            runs += 1;
            let verdict = match result {
                Ok(r) if law == LawName::None => r
                    .points
                    .iter()
                    .all(|p| {
                        p.twist_angle_deg.abs() <= 1.1 * setting.initial_twist_deg || setting.gust
                    })
                    .then_some(())
                    .ok_or_else(|| "the uncontrolled twist grew".to_owned()),
                Ok(r) => check(&setting, &scenario, &r),
                Err(e) => Err(format!("{e:#}")),
            };
            if let Err(why) = verdict {
                failures.push(format!(
                    "setting {i} ({}), {}: {why}\n  {:?}\n  {}",
                    setting.base,
                    law.key(),
                    setting.overrides,
                    setting.extra
                ));
            }
        }
    }
    eprintln!("{settings} settings: {runs} runs, {refused} refused by the configuration");
    assert!(
        failures.is_empty(),
        "{} failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert!(
        refused * 4 < runs,
        "most settings must be accepted for the property to say much: {refused} refused, {runs} ran"
    );
}

fn paper_digital(overrides: &[&str]) -> Result<Scenario, lab::scenario::ScenarioLoadError> {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scenario::from_str("paper-digital", preset("paper-digital"), &overrides)
}

/// Found case 1: IRL accepted P = [411.8, 33.0, 11.5] at about 3 s, which
/// drove F_phi to -1.87, and the twist drifted back out of the band (2.76
/// degrees at 45 s). Now F stays in the certified set, P_i that is not a
/// Lyapunov matrix of A_m is refused, and the twist settles.
#[test]
fn regression_irl_with_a_zero_initial_gain_and_no_excitation_guard_settles() {
    let scenario = paper_digital(&[
        "controller.reference_bandwidth_rad_s=1",
        "controller.reference_damping_ratio=0.8",
        "controller.q_diag=[1000, 100]",
        "controller.r=6.25",
        "controller.initial_gain=zero",
        "controller.irl.interval_s=0.1",
        "controller.irl.intervals=10",
        "controller.adaptation_gain_f=10",
        "controller.irl.max_condition=1e5",
        "controller.irl.min_excitation=0",
        "plant.actuator.speed_limit_m_s=1e6",
    ])
    .unwrap();
    let r = run::<std::io::Sink>(&scenario, LawName::Irl, || {}, None).unwrap();
    let f_phi_least = r
        .points
        .iter()
        .map(|p| p.law.feedback_gain_f[0])
        .fold(f64::INFINITY, f64::min);
    assert!(f_phi_least > 0.0, "F_phi went to {f_phi_least}");
    let last = r.points.last().unwrap();
    assert!(last.law.irl_updates_rejected > 0, "{:?}", last.law);
    let settled = r.metrics.settling_time_s.expect("settles");
    assert!(settled < 5.0, "settled at {settled} s");
    let setting = Setting {
        base: "paper-digital",
        overrides: vec![],
        extra: String::new(),
        gust: false,
        initial_twist_deg: 2.5,
    };
    check(&setting, &scenario, &r).unwrap();
}

/// Found case 2: IRL policy iteration from F = 0 never acted (u = 0
/// throughout, 0 of 44 batches accepted) and nothing said so. F = 0 is not
/// an admissible policy on eq. 21: the configuration is refused, naming
/// the key and why.
#[test]
fn regression_irl_policy_iteration_refuses_an_inadmissible_initial_policy() {
    let err = paper_digital(&["controller.law=irl_pi", "controller.initial_gain=zero"])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("controller.initial_gain") && err.contains("admissible"),
        "{err}"
    );
    // The same initial gain is accepted for the adaptive laws, which start
    // from the certified set's least gain instead, and act at once.
    let adaptive =
        paper_digital(&["controller.law=adaptive", "controller.initial_gain=zero"]).unwrap();
    let r = run::<std::io::Sink>(&adaptive, LawName::Adaptive, || {}, None).unwrap();
    assert!(
        r.points[0].command_m.abs() > 0.0,
        "u = 0 at the first sample"
    );
    assert!(r.metrics.settling_time_s.is_some());
}

/// Found case 3: on the lab rig, with the paper's P_F = 10, the classical
/// and IRL laws limit-cycled at the travel limit (9.92 s, not settled).
/// Now both settle into +-0.5 degrees within twice the rig's LQR time.
#[test]
fn regression_the_lab_rig_settles_with_the_papers_adaptation_gain() {
    let rig = Scenario::from_str("lab-rig", preset("lab-rig"), &[]).unwrap();
    assert_eq!(rig.controller.adaptation_gain_f, 10.0, "the paper's P_F");
    let time = |law| {
        run::<std::io::Sink>(&rig, law, || {}, None)
            .unwrap()
            .metrics
            .settling_time_s
            .unwrap_or(f64::INFINITY)
    };
    let lqr = time(LawName::Lqr);
    for law in [LawName::Adaptive, LawName::Irl] {
        let t = time(law);
        assert!(t <= 2.0 * lqr, "{}: {t} s against LQR's {lqr} s", law.key());
    }
}
