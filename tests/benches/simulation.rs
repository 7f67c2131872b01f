//! In-process simulation speed: the whole 45 s paper-digital scenario (4500
//! control periods of 10 RK4 steps each) with each law, plant behind its
//! acceptance gate, as `rtg-experiment` runs it.
//!
//! `cargo bench -p rtg-tests --bench simulation`

use controller::LawName;
use criterion::{criterion_group, criterion_main, Criterion};
use lab::experiment::run;
use lab::scenario::Scenario;

fn whole_scenario(c: &mut Criterion) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper-digital.toml"
    );
    let scenario = Scenario::load(std::path::Path::new(path), &[]).expect("paper-digital");
    let mut group = c.benchmark_group("paper_digital_45s");
    group.sample_size(20);
    for law in LawName::ALL {
        group.bench_function(law.key(), |b| {
            b.iter(|| run::<std::io::Sink>(&scenario, law, || {}, None).expect("run"))
        });
    }
    group.finish();
}

criterion_group!(benches, whole_scenario);
criterion_main!(benches);
