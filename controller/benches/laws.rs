//! Per-step cost of each control law (the paper's Table 1 reports 0.06, 0.35
//! and 3.54 ms per step for LQR, adaptive and IRL), and the IRL least-squares
//! step on its own.
//!
//! `cargo bench -p rtg-controller --bench laws`

use std::hint::black_box;

use controller::laws::policy_evaluation::{Guards, PolicyEvaluator};
use controller::{ControlLaw, ControllerConfig, Law, LawInput, LawName};
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};

fn config(law: LawName, schedule: bool) -> ControllerConfig {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper-digital.toml"
    ))
    .expect("paper-digital.toml");
    let table: toml::Table = text.parse().expect("valid TOML");
    let mut c = ControllerConfig::from_table(&table).expect("valid [controller]");
    c.law = law;
    c.lqr_schedule_on_rope_length = schedule;
    c
}

/// A decaying twist, so that the laws see realistic, changing inputs.
fn inputs() -> Vec<LawInput> {
    (0..1000)
        .map(|k| {
            let t = k as f64 * 0.01;
            LawInput {
                dt_s: 0.01,
                twist_angle_rad: 0.0436 * (-t).exp() * (1.5 * t).cos(),
                twist_rate_rad_s: -0.0436 * (-t).exp() * (1.5 * t).sin(),
                rope_length_m: 20.0 - t,
                command_overridden: false,
            }
        })
        .collect()
}

fn per_step(c: &mut Criterion) {
    let inputs = inputs();
    let mut group = c.benchmark_group("law_step");
    for (name, law, schedule) in [
        ("lqr", LawName::Lqr, false),
        ("lqr_scheduled", LawName::Lqr, true),
        ("adaptive", LawName::Adaptive, false),
        ("irl", LawName::Irl, false),
        ("irl_pi", LawName::IrlPi, false),
    ] {
        let mut l = Law::build(&config(law, schedule)).expect("design");
        let mut k = 0;
        group.bench_function(name, |b| {
            b.iter(|| {
                k = (k + 1) % inputs.len();
                black_box(l.update(black_box(&inputs[k])))
            })
        });
    }
    group.finish();
}

/// The observation that completes a batch of N = 6 intervals: the Givens
/// row update, the guards' 3x3 eigenvalues, the back-substitution and the PD
/// check.
fn least_squares(c: &mut Criterion) {
    let guards = Guards {
        min_excitation: 1e-12,
        max_condition: 1e9,
    };
    let states = inputs();
    let mut primed = PolicyEvaluator::<2, 3>::new([0.0436, 0.064], 1, 6, guards);
    for s in &states[..6] {
        primed.observe(&[s.twist_angle_rad, s.twist_rate_rad_s], 1e-3, true);
    }
    let last = [states[6].twist_angle_rad, states[6].twist_rate_rad_s];
    c.bench_function("irl_batch_solve", |b| {
        b.iter_batched_ref(
            || primed.clone(),
            |e| black_box(e.observe(black_box(&last), 1e-3, true)),
            BatchSize::SmallInput,
        )
    });
    let mut mid = PolicyEvaluator::<2, 3>::new([0.0436, 0.064], 1, 6, guards);
    mid.observe(&last, 0.0, true);
    c.bench_function("irl_row_update", |b| {
        b.iter_batched_ref(
            || mid.clone(),
            |e| black_box(e.observe(black_box(&last), 1e-3, true)),
            BatchSize::SmallInput,
        )
    });
}

/// Building a law from its configuration, certification included (the
/// certified gain set's box search for the adaptive laws): once per crane
/// at start-up, and again only after a diverged law is reset.
fn design(c: &mut Criterion) {
    let mut group = c.benchmark_group("law_build");
    for (name, law) in [("lqr", LawName::Lqr), ("irl", LawName::Irl)] {
        let config = config(law, false);
        group.bench_function(name, |b| {
            b.iter(|| black_box(Law::build(black_box(&config))))
        });
    }
    group.finish();
}

criterion_group!(benches, per_step, least_squares, design);
criterion_main!(benches);
