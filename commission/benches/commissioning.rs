//! A whole commissioning of a simulated crane, in the crane's time and in
//! wall time: the wiring checked from a 5 mm couple test, the plan's three
//! rope lengths excited and identified, the design from them, and a
//! release verified against its prediction. Issue 31's target: under ten
//! minutes of crane time. The 40 ft container of the identify bench, its
//! parameters known only to the scenario; in-process (plant-sim's physics,
//! the tests' signals as the gateway makes them, the designed law), so the
//! crane's time is what the tests themselves last.
//!
//! `cargo bench -p rtg-commission --bench commissioning`

use std::time::Instant;

use commission::check::{check, plan, Measured};
use commission::design::{design, Preset};
use commission::identify::{identify, Options, Trace};
use plant_sim::{PlantScenario, Simulation};
use protocol::twist_test::{AfterExcitation, TestSignal, TwistTest};
use protocol::{StateSample, StatusBits};

#[path = "common/crane.rs"]
mod crane;
use crane::SCENARIO;

const PERIOD_S: f64 = 0.01;

/// A sample as a plant edge publishes it, numbered `seq`.
fn state(s: &plant_sim::PlantSample, seq: u64) -> StateSample {
    StateSample {
        seq,
        ..s.state(1, StatusBits::TRUE_RATE)
    }
}

/// `test` on the crane at rope `l` after a second at rest, `law` taking
/// the couple after the excitation of a release: the test's trace, the
/// sample before it, and the crane's time it took, s.
fn run(
    l: f64,
    test: &TwistTest,
    mut law: Option<&mut controller::CraneController>,
) -> (Trace, StateSample, f64) {
    let scenario = PlantScenario::from_toml_str(&SCENARIO.replace("ROPE", &l.to_string()))
        .expect("the bench's scenario");
    let mut sim = Simulation::new(&scenario).expect("a native plant loads");
    let mut at_rest = state(sim.sample(), 0);
    for k in 0..100 {
        at_rest = state(sim.sample(), k);
        sim.advance_trolleys([0.0, 0.0]).expect("at rest");
    }
    let n = (test.duration_s() / PERIOD_S).round() as u64;
    let mut trace = Trace {
        sample_period_s: PERIOD_S,
        twist_angle_rad: Vec::new(),
        couple_m: Vec::new(),
        commanded_m: Some(Vec::new()),
        rope_length_m: Vec::new(),
    };
    for k in 0..=n {
        let s = *sim.sample();
        let t = k as f64 * PERIOD_S;
        let u = match law.as_mut() {
            Some(law) if test.after == AfterExcitation::ClosedLoop && t >= test.excite_s() => {
                law.on_sample(&state(&s, 100 + k), 0)
                    .expect("the designed law")
                    .command
                    .skew_displacement_m
            }
            _ => test.couple_m(t),
        };
        trace.twist_angle_rad.push(s.twist_angle_rad);
        trace
            .couple_m
            .push(0.5 * (s.skew_positions_m[0] - s.skew_positions_m[1]));
        trace.commanded_m.as_mut().unwrap().push(u);
        trace.rope_length_m.push(s.rope_length_m);
        sim.advance_trolleys([u, -u]).expect("inside the travel");
    }
    (trace, at_rest, 1.0 + n as f64 * PERIOD_S)
}

fn main() {
    let wall = Instant::now();
    let mut crane_s = 0.0;
    let mut stage = |what: &str, seconds: f64, since: Instant| {
        crane_s += seconds;
        println!(
            "{what:<44} {seconds:>6.1} s of the crane's time, {:>6.0} ms of wall time",
            since.elapsed().as_secs_f64() * 1e3
        );
        crane_s
    };

    // 1. The wiring, from a 5 mm PRBS at the longest rope.
    let t0 = Instant::now();
    let small = TwistTest {
        signal: TestSignal::Prbs {
            hold_ms: 300,
            seed: 1,
        },
        amplitude_mm: 5,
        rate_mm_s: 100,
        excite_ms: 20_000,
        observe_ms: 5_000,
        twist_bound_mdeg: 3_000,
        after: AfterExcitation::FreeDecay,
    };
    let (trace, at_rest, seconds) = run(20.0, &small, None);
    let can = protocol::can::crane::CraneBus::from_crane_file(include_str!(
        "../../deploy/can/full-size.toml"
    ))
    .expect("the full-size crane's file");
    let checked = check(
        (&trace, small.amplitude_m(), &at_rest),
        &can,
        &Measured {
            container_length_m: 12.192,
            container_width_m: 2.438,
            moved_mm: Some(5.0),
            from_centre_mm: Some([0.0, 0.0]),
            twist_at_rest_deg: Some(0.0),
        },
    )
    .expect("the check");
    assert!(checked.ok(), "{checked:?}");
    stage("check (5 mm PRBS at 20 m)", seconds, t0);

    // 2. The plan's tests, each identified.
    let mut found = Vec::new();
    for planned in plan([10.0, 20.0], 10) {
        let t0 = Instant::now();
        let period = planned.corner_period_s;
        let test = TwistTest {
            signal: TestSignal::Prbs {
                hold_ms: ((period / 6.0 * 1e3 / 50.0).round() * 50.0).max(100.0) as u32,
                seed: 2,
            },
            amplitude_mm: 10,
            rate_mm_s: 100,
            excite_ms: ((20.0 * period).ceil() * 1e3) as u32,
            observe_ms: ((5.0 * period).ceil() * 1e3) as u32,
            twist_bound_mdeg: 3_000,
            after: AfterExcitation::FreeDecay,
        };
        let (trace, _, seconds) = run(planned.rope_length_m, &test, None);
        found.push(identify(&trace, &Options::default()).expect("the plan's test identifies"));
        stage(
            &format!("excite and identify at {:.1} m", planned.rope_length_m),
            seconds,
            t0,
        );
    }

    // 3. The design, from the crane's own [controller].
    let t0 = Instant::now();
    let base: toml::Table =
        toml::from_str(include_str!("../../scenarios/paper-physical.toml")).expect("the base");
    let designed = design(&found, &base, Preset::Standard, 0.5, Some(0.5)).expect("the design");
    stage("design (standard preset)", 0.0, t0);

    // 4. A release at 20 m with the designed LQR, verified.
    let t0 = Instant::now();
    let mut table = toml::Table::new();
    table.insert("controller".into(), designed.controller.clone().into());
    let mut config = controller::ControllerConfig::from_table(&table).expect("the design loads");
    config.law = controller::LawName::Lqr;
    let mut law = controller::CraneController::new(1, &config).expect("the designed LQR");
    let release = TwistTest {
        signal: TestSignal::Step,
        amplitude_mm: 100,
        rate_mm_s: 100,
        excite_ms: 4_000,
        observe_ms: 20_000,
        twist_bound_mdeg: 4_000,
        after: AfterExcitation::ClosedLoop,
    };
    let (trace, _, seconds) = run(20.0, &release, Some(&mut law));
    let at_20 = found
        .iter()
        .find(|f| (f.rope_length_m - 20.0).abs() < 0.1)
        .expect("a test at 20 m");
    let verified =
        commission::verify::verify(&trace, &release, at_20, &config, 0.5, (Some(0.5), None))
            .expect("the verification");
    let crane_s = stage("release and verify at 20 m", seconds, t0);
    println!("verify: {}", verified.verdict);
    println!(
        "whole commissioning: {crane_s:.0} s of the crane's time (target: under 600 s), {:.1} s of wall time",
        wall.elapsed().as_secs_f64()
    );
    assert!(verified.accepted, "{}", verified.verdict);
}
