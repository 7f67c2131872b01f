//! The determinism contract: the same scenario and seed give the same
//! trajectory bit for bit; another seed gives another one (so this test can
//! fail).

use plant_sim::simulate::{simulate, TrajectoryRow};
use plant_sim::PlantScenario;

fn lab_rig_with_noise(seed: u64) -> PlantScenario {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/lab-rig.toml"
    ))
    .unwrap()
    .replace("noise_std_deg = 0.0", "noise_std_deg = 0.05")
    .replace("seed = 1", &format!("seed = {seed}"));
    PlantScenario::from_toml_str(&text).unwrap()
}

fn run(scenario: &PlantScenario, skew_m: f64) -> Vec<TrajectoryRow> {
    let mut rows = Vec::new();
    simulate(
        scenario,
        &plant_sim::simulate::SkewInput::Hold(skew_m),
        |r| rows.push(*r),
    )
    .unwrap();
    rows
}

fn bits(rows: &[TrajectoryRow]) -> Vec<[u64; 9]> {
    rows.iter()
        .map(|r| {
            [
                r.time_s,
                r.twist_angle_deg,
                r.twist_rate_deg_s,
                r.measured_angle_deg,
                r.measured_rate_deg_s,
                r.rope_length_m,
                r.setpoint_m,
                r.skew_position_1_m,
                r.skew_position_2_m,
            ]
            .map(f64::to_bits)
        })
        .collect()
}

#[test]
fn same_scenario_and_seed_give_the_same_trajectory_bit_for_bit() {
    let s = lab_rig_with_noise(7);
    let a = run(&s, 0.01);
    let b = run(&s, 0.01);
    assert_eq!(a.len(), 1001);
    assert_eq!(bits(&a), bits(&b));
}

#[test]
fn another_seed_gives_other_measurements_but_the_same_physics() {
    let a = run(&lab_rig_with_noise(7), 0.0);
    let b = run(&lab_rig_with_noise(8), 0.0);
    assert!(a
        .iter()
        .zip(&b)
        .any(|(x, y)| x.measured_angle_deg != y.measured_angle_deg));
    // Noise is in the measurement only: the true trajectory is unchanged.
    assert!(a
        .iter()
        .zip(&b)
        .all(|(x, y)| x.twist_angle_deg == y.twist_angle_deg));
}

/// The servo's clamp is counted where it acts, so that a test reading the
/// trolleys' positions (which cannot pass the travel) can still fail on a
/// setpoint that did: one inside counts nothing, one past counts every
/// physics step it was held.
#[test]
fn setpoints_outside_the_travel_are_counted_before_the_servo_clamps_them() {
    let scenario = lab_rig_with_noise(1);
    let travel = scenario.plant.actuator.travel_limit_m;
    let mut sim = plant_sim::Simulation::new(&scenario).expect("a native plant loads");
    sim.advance_trolleys([0.9 * travel, -0.9 * travel]).unwrap();
    assert_eq!(sim.setpoints_outside_travel(), 0);
    let steps = (scenario.simulation.sample_period_s / scenario.simulation.physics_step_s).round();
    sim.advance_trolleys([1.5 * travel, -0.9 * travel]).unwrap();
    assert_eq!(sim.setpoints_outside_travel() as f64, steps);
    let s = sim.sample();
    assert!(s.skew_positions_m[0] <= travel, "{s:?}");
}
