//! The short version of the sweep over the open choices (the full one is
//! `rtg-sweep`, see docs/reproduction.md): it runs, and every grid point
//! produces both laws' results.

#[test]
fn short_sweep_runs_every_grid_point() {
    let source = lab::presets::Source::resolve(lab::presets::Kind::Scenario, "ci-short").unwrap();
    let factors = lab::sweep::factors(true);
    let points = lab::sweep::sweep(&source, &[], &factors, || {}).unwrap();
    assert_eq!(points.len(), 4);
    assert!(points
        .iter()
        .all(|p| p.adaptive_s.is_some() && p.irl_s.is_some()));
    let report = lab::sweep::report("ci-short", &factors, &points);
    assert!(report.contains("| all | all |"), "{report}");
}
