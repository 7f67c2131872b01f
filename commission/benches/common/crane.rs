//! The benches' crane: a 40 ft container (30.48 t, 12.192 m x 2.438 m)
//! on plant-sim's physical model, its servo at 20 rad/s and 0.5 m/s, a
//! 16-bit encoder with 0.01 deg of noise; ROPE is the rope length, m.

pub const SCENARIO: &str = r#"
[plant]
model = "physical"
mass_kg = 30480.0
gravity_m_s2 = 9.81
container_length_m = 12.192
container_width_m = 2.438
twist_stiffness_nm_rad = 0.01
air_damping_coefficient = 500.0

[plant.actuator]
bandwidth_rad_s = 20.0
speed_limit_m_s = 0.5
travel_limit_m = 0.4

[plant.encoder]
resolution_bits = 16
noise_std_deg = 0.01
rate = "true"

[profile]
kind = "constant"
rope_length_m = ROPE

[simulation]
physics_step_s = 0.001
sample_period_s = 0.01
duration_s = 1000.0
initial_twist_deg = 0.0
seed = 1
"#;
