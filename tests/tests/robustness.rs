//! The robustness matrix's machinery on a short scenario (the full matrix
//! is `rtg-robustness`, docs/robustness.md): a perfect network changes
//! nothing, a link slower than the acceptance rules allow makes the
//! plant's safety act, the target cell holds on the paper's crane,
//! and no cell applies a setpoint past the travel limit.

use std::path::Path;

use controller::LawName;
use lab::robustness::{self, Perturbation};
use lab::scenario::Scenario;
use plant_edge::impairment::LinkImpairment;

fn ci_short() -> Scenario {
    Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/ci-short.toml"),
        &[],
    )
    .unwrap()
}

#[test]
fn a_perfect_network_changes_nothing_and_a_slow_one_makes_the_safety_act() {
    let base = ci_short();
    let nominal = robustness::run_cell(&base, LawName::Irl, &Perturbation::None);
    let perfect = robustness::run_cell(
        &base,
        LawName::Irl,
        &Perturbation::Network {
            link: LinkImpairment::default(),
            wide_age: false,
            predict: false,
        },
    );
    assert_eq!(perfect, nominal);
    assert!(!nominal.safety_acted());

    // 50 ms each way: every answer is older than the acceptance age of 1
    // sample. The gate refuses them, the watchdog brings the trolleys to
    // rest, the twist is not damped.
    let slow = robustness::run_cell(
        &base,
        LawName::Irl,
        &Perturbation::Network {
            link: LinkImpairment {
                delay_ms: 50.0,
                ..LinkImpairment::default()
            },
            wide_age: false,
            predict: false,
        },
    );
    assert!(
        slow.commands_refused > 500 && slow.watchdog_trips >= 1,
        "{slow:?}"
    );
    assert_eq!(slow.settling_time_s, None);
    assert_eq!(
        slow.max_abs_applied_m, 0.0,
        "no stale command moved the trolleys"
    );
}

#[test]
fn the_target_cell_holds_on_the_paper_crane() {
    let base = ci_short();
    let target = robustness::families()
        .into_iter()
        .flat_map(|f| f.levels)
        .find(|(label, _)| label == robustness::TARGET_LEVEL)
        .unwrap()
        .1;
    let nominal = robustness::run_cell(&base, LawName::Irl, &Perturbation::None)
        .settling_time_s
        .unwrap();
    let cell = robustness::run_cell(&base, LawName::Irl, &target);
    let settled = cell
        .settling_time_s
        .expect("settles under 10 % loss and 20 ms jitter");
    assert!(
        settled <= 1.5 * nominal,
        "{settled} s against {nominal} s nominal"
    );
    assert!(cell.safety_acted(), "the link loses commands: {cell:?}");
}

/// The lab rig, whose closed loop is some 3x faster than the paper's
/// crane, misses the target cell by its phase lag: widened, IRL settles
/// past 1.5x its nominal time; with the controller predicting the link's
/// mean round trip (20 ms here) it settles within it.
#[test]
fn delay_compensation_brings_the_rigs_target_cell_within_the_target() {
    let base = Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/lab-rig.toml"),
        &["controller.adaptation_gain_f=0.1".to_owned()],
    )
    .unwrap();
    let link = robustness::families()
        .into_iter()
        .flat_map(|f| f.levels)
        .find_map(|(label, p)| match p {
            Perturbation::Network { link, .. } if label == robustness::TARGET_LEVEL => Some(link),
            _ => None,
        })
        .unwrap();
    assert!((robustness::mean_round_trip_s(&link) - 0.02).abs() < 1e-12);
    let nominal = robustness::run_cell(&base, LawName::Irl, &Perturbation::None)
        .settling_time_s
        .unwrap();
    let settle = |predict| {
        let p = Perturbation::Network {
            link: link.clone(),
            wide_age: true,
            predict,
        };
        robustness::run_cell(&base, LawName::Irl, &p)
            .settling_time_s
            .unwrap()
    };
    let (plain, predicted) = (settle(false), settle(true));
    eprintln!(
        "rig, IRL, 10 % + 20 ms jitter: {:.2}x nominal, {:.2}x predicting",
        plain / nominal,
        predicted / nominal
    );
    assert!(plain > 1.5 * nominal, "{plain} s against {nominal} s");
    assert!(
        predicted <= 1.5 * nominal,
        "{predicted} s against {nominal} s"
    );
}

#[test]
fn no_cell_applies_a_setpoint_past_the_travel_limit() {
    let base = ci_short();
    let families = robustness::families();
    let matrix = robustness::run_matrix(&base, &families, 2, &|| {});
    let mut cells = 0;
    for family in &matrix.families {
        for (law, row) in &family.laws {
            assert_eq!(row.len(), family.levels.len());
            for (level, cell) in family.levels.iter().zip(row) {
                let title = &family.title;
                assert!(cell.error.is_none(), "{law} {title} {level}: {cell:?}");
                // The gate's output, before the servo's own clamp, and the
                // steps the servo had to clamp: both can fail.
                assert!(
                    cell.max_abs_applied_m <= cell.travel_limit_m
                        && cell.setpoints_outside_travel == 0,
                    "{law} {title} {level}: {cell:?}"
                );
                cells += 1;
            }
        }
    }
    assert_eq!(
        cells,
        4 * families.iter().map(|f| f.levels.len()).sum::<usize>()
    );
    let report = robustness::report(&matrix);
    assert!(report.contains("### encoder noise"), "{report}");
}

/// The HIL chain's cells: the same link at the gateway's Zenoh edge. A
/// perfect one leaves the gateway's safety idle; one slower than the
/// gateway's acceptance age (2 samples on the rig) makes its gate refuse
/// every command; widened, the loop settles again.
#[test]
fn the_hil_cells_mark_the_gateways_safety() {
    use lab::presets::{Kind, Source};
    let base = robustness::HilBase::load(
        &Source::resolve(Kind::Scenario, "lab-rig").unwrap(),
        &["simulation.duration_s=4".to_owned()],
        &Source::resolve(Kind::CanFile, "lab-rig").unwrap(),
    )
    .unwrap();
    let launcher = lab::hil::HilLauncher::demo(Path::new(env!("CARGO_BIN_EXE_rtg-testbed")));
    let dir = |name: &str| {
        std::env::temp_dir().join(format!("rtg-hil-cell-{}-{name}", std::process::id()))
    };
    let cell = |name: &str, p: &Perturbation| {
        let c = robustness::run_hil_cell(&launcher, &base, LawName::Lqr, p, &dir(name));
        eprintln!("{name}: {c:?}");
        assert_eq!(c.error, None);
        // The largest target the gateway sent a drive, before the drive's
        // clamp (not where the clamped trolley went).
        assert!(
            c.max_abs_applied_m <= c.travel_limit_m + 1e-6 && c.setpoints_outside_travel == 0,
            "{c:?}"
        );
        c
    };
    let nominal = cell("nominal", &Perturbation::None);
    assert!(
        !nominal.safety_acted() && nominal.settling_time_s.is_some(),
        "{nominal:?}"
    );
    let slow = LinkImpairment {
        delay_ms: 20.0,
        ..LinkImpairment::default()
    };
    let refused = cell(
        "slow",
        &Perturbation::Network {
            link: slow.clone(),
            wide_age: false,
            predict: false,
        },
    );
    // Every answer is stale: the gate refuses them all, and the trolleys
    // never move (the watchdog has nothing to stop).
    assert!(refused.commands_refused > 0, "{refused:?}");
    assert!(
        refused.max_abs_command_m > 0.0 && refused.max_abs_applied_m == 0.0,
        "{refused:?}"
    );
    let widened = cell(
        "widened",
        &Perturbation::Network {
            link: slow,
            wide_age: true,
            predict: false,
        },
    );
    assert_eq!(widened.commands_refused, 0, "{widened:?}");
    assert!(widened.settling_time_s.is_some(), "{widened:?}");
}
