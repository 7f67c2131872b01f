//! Wind torque about the vertical axis: a steady part plus discrete gusts.
//!
//! Each gust has the "1-cos" shape of the discrete-gust load cases (as in
//! CS-25.341 for aircraft), here applied directly as a torque:
//!
//! ```text
//! tau_g(t) = (T_peak / 2) (1 - cos(2 pi (t - t0) / D))   for t0 <= t <= t0 + D, else 0
//! ```
//!
//! which rises smoothly from zero to T_peak at mid-gust and back, so it has no
//! step that would excite the integrator rather than the crane.

use std::f64::consts::PI;

use crate::config::{DisturbanceConfig, GustConfig};

/// The wind torque of `[disturbance]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Wind {
    steady_torque_nm: f64,
    gusts: Vec<GustConfig>,
}

impl Wind {
    /// The wind of the scenario.
    pub fn new(config: &DisturbanceConfig) -> Self {
        Wind {
            steady_torque_nm: config.steady_torque_nm,
            gusts: config.gusts.clone(),
        }
    }

    /// Torque at `time_s`, N m.
    pub fn torque_nm(&self, time_s: f64) -> f64 {
        let gusts: f64 = self
            .gusts
            .iter()
            .filter(|g| time_s >= g.start_s && time_s <= g.start_s + g.duration_s)
            .map(|g| {
                0.5 * g.peak_torque_nm
                    * (1.0 - (2.0 * PI * (time_s - g.start_s) / g.duration_s).cos())
            })
            .sum();
        self.steady_torque_nm + gusts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gust_is_one_minus_cosine() {
        let w = Wind::new(&DisturbanceConfig {
            steady_torque_nm: 10.0,
            gusts: vec![GustConfig {
                start_s: 2.0,
                duration_s: 4.0,
                peak_torque_nm: 100.0,
            }],
        });
        assert_eq!(w.torque_nm(1.0), 10.0);
        assert!((w.torque_nm(2.0) - 10.0).abs() < 1e-12);
        assert!((w.torque_nm(3.0) - 60.0).abs() < 1e-9);
        assert!((w.torque_nm(4.0) - 110.0).abs() < 1e-12);
        assert!((w.torque_nm(6.0) - 10.0).abs() < 1e-12);
        assert_eq!(w.torque_nm(6.5), 10.0);
    }
}
