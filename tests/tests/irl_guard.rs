//! The paper's IRL variant has a known weakness: once the twist has decayed,
//! the regression of eq. 45 carries no information, and an unguarded
//! least-squares P is fitted to rounding noise. This test runs the whole
//! 45 s paper scenario and shows that the guards (excitation threshold and
//! condition number, see controller::laws::policy_evaluation) keep P
//! bounded, and that without them P drifts by orders of magnitude (so the
//! guard is what holds it, and this test can fail).

use controller::LawName;
use lab::experiment::{run, Run};
use lab::scenario::Scenario;

fn paper_digital(overrides: &[&str]) -> Scenario {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper-digital.toml"
    );
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scenario::load(std::path::Path::new(path), &overrides).unwrap()
}

/// The largest ratio between any entry of P along the run and the same
/// entry of the initial (Lyapunov) P, in either direction.
fn worst_drift(r: &Run) -> f64 {
    let p0 = r.points[0].law.lyapunov_p;
    r.points
        .iter()
        .flat_map(|p| {
            p.law
                .lyapunov_p
                .iter()
                .zip(p0)
                .map(|(v, v0)| (v / v0).abs())
        })
        .map(|ratio| if ratio < 1.0 { 1.0 / ratio } else { ratio })
        .fold(1.0, f64::max)
}

#[test]
fn guarded_p_stays_bounded_over_the_whole_paper_scenario() {
    let guarded = run::<std::io::Sink>(&paper_digital(&[]), LawName::Irl, || {}, None).unwrap();
    let last = guarded.points.last().unwrap().law;
    assert!(last.irl_updates_accepted >= 1, "IRL never updated P");
    assert!(last.irl_updates_rejected > 10, "the guards refused nothing");
    let drift = worst_drift(&guarded);
    assert!(drift < 3.0, "guarded P drifted by a factor {drift}");
    assert!(guarded
        .points
        .iter()
        .all(|p| p.law.lyapunov_p.iter().all(|v| v.is_finite())));

    let unguarded = run::<std::io::Sink>(
        &paper_digital(&[
            "controller.irl.min_excitation=0",
            "controller.irl.max_condition=inf",
        ]),
        LawName::Irl,
        || {},
        None,
    )
    .unwrap();
    let drift_unguarded = worst_drift(&unguarded);
    // Measured: a factor 31 in p22 (2026-12-13), while the guarded P moves
    // by less than 1.2.
    assert!(
        drift_unguarded > 10.0,
        "without guards P drifted only by {drift_unguarded}: the test no longer shows the weakness"
    );
}
