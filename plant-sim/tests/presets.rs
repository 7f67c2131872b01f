//! Every preset under scenarios/ loads, and behaves as its comments say.

use plant_sim::simulate::{simulate, SkewInput};
use plant_sim::PlantScenario;

fn preset(name: &str) -> PlantScenario {
    let path = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap();
    PlantScenario::from_toml_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

#[test]
fn all_presets_load() {
    for name in [
        "paper-digital",
        "paper-digital-10deg",
        "paper-physical",
        "ci-short",
        "lab-rig",
    ] {
        preset(name);
    }
    assert_eq!(preset("paper-digital").sample_count(), 4500);
    assert_eq!(preset("ci-short").sample_count(), 600);
}

/// On the paper's model the uncontrolled twist barely moves (k_l = 0.01 on
/// J_z = 5e5 kg m^2): eq. 21 is a near double integrator.
#[test]
fn paper_model_uncontrolled_is_a_near_double_integrator() {
    let mut last = 0.0;
    simulate(&preset("paper-digital"), &SkewInput::Hold(0.0), |r| {
        last = r.twist_angle_deg
    })
    .unwrap();
    assert!((last - 2.5).abs() < 1e-3, "{last}");
}

/// The physical model oscillates at omega = sqrt(3 g / l) with the gravity
/// restoring torque: at l = 1.5 m a period of 1.42 s, decaying with the
/// identified air damping into +-0.5 degrees in about 6 cycles.
#[test]
fn lab_rig_uncontrolled_oscillates_at_the_pendulum_frequency_and_decays() {
    let mut rows = Vec::new();
    simulate(&preset("lab-rig"), &SkewInput::Hold(0.0), |r| rows.push(*r)).unwrap();
    let crossings: Vec<f64> = rows
        .windows(2)
        .filter(|w| w[0].twist_angle_deg > 0.0 && w[1].twist_angle_deg <= 0.0)
        .map(|w| w[1].time_s)
        .collect();
    let period = (crossings[crossings.len() - 1] - crossings[0]) / (crossings.len() - 1) as f64;
    let expected = 2.0 * std::f64::consts::PI / (3.0 * 9.81 / 1.5f64).sqrt();
    assert!(
        (period - expected).abs() < 0.02 * expected,
        "period {period} vs {expected}"
    );
    let settle = rows
        .iter()
        .rposition(|r| r.twist_angle_deg.abs() > 0.5)
        .map(|i| rows[i].time_s)
        .unwrap();
    let cycles = settle / expected;
    assert!(
        (4.5..7.5).contains(&cycles),
        "settles after {cycles} cycles"
    );
}
