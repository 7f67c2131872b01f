//! The skew trolleys' servo drives: each a position servo with a bandwidth,
//! a speed limit and a travel limit.
//!
//! ```text
//! x' = clamp(omega_a (clamp(x_cmd, +-travel) - x), +-v_max)
//! ```
//!
//! An ideal servo (no bandwidth configured) is where it is told, as the
//! paper's u = x_s1 assumes; the plant edge's setpoint rate limit still
//! applies upstream of it.

use crate::config::ActuatorConfig;

/// The two trolleys' servo model (stateless: positions live in the
/// simulation state so that RK4 integrates them with the twist).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SkewServo {
    bandwidth_rad_s: Option<f64>,
    speed_limit_m_s: f64,
    travel_limit_m: f64,
}

impl SkewServo {
    /// The servo of `[plant.actuator]`.
    pub fn new(config: &ActuatorConfig) -> Self {
        SkewServo {
            bandwidth_rad_s: config.bandwidth_rad_s,
            speed_limit_m_s: config.speed_limit_m_s,
            travel_limit_m: config.travel_limit_m,
        }
    }

    /// Whether the servo is ideal (positions follow setpoints at once).
    pub fn is_ideal(&self) -> bool {
        self.bandwidth_rad_s.is_none()
    }

    /// A setpoint limited to the travel.
    pub fn limit_travel(&self, setpoint_m: f64) -> f64 {
        setpoint_m.clamp(-self.travel_limit_m, self.travel_limit_m)
    }

    /// Trolley speed for a position and a setpoint, m/s (zero when ideal).
    pub fn speed_m_s(&self, position_m: f64, setpoint_m: f64) -> f64 {
        match self.bandwidth_rad_s {
            None => 0.0,
            Some(w) => (w * (self.limit_travel(setpoint_m) - position_m))
                .clamp(-self.speed_limit_m_s, self.speed_limit_m_s),
        }
    }
}
