//! From quantized encoder angles to a filtered angle and angular rate.
//!
//! A real encoder chain delivers the twist angle in counts; differencing it
//! gives a rate that jumps by q/dt whenever the angle crosses a count (q the
//! count size): at a 16-bit encoder and 100 Hz that is 0.55 deg/s per count,
//! a spike that a controller with a rate gain would pass straight to the
//! skew trolley. Both plant edges (plant-sim's direct mode and the gateway)
//! therefore publish the output of this filter.
//!
//! The filter is a steady-state alpha-beta tracker (a constant-velocity
//! observer), per sample k with period dt:
//!
//! ```text
//! predict:  phi_p = phi_k-1 + dt * w_k-1
//! residual: r     = wrap(z_k - phi_p)
//! correct:  phi_k = phi_p + alpha * r
//!           w_k   = w_k-1 + (beta / dt) * r
//! ```
//!
//! Its error dynamics have the characteristic polynomial
//! z^2 - (2 - alpha - beta) z + (1 - alpha). Placing both roots at
//! p = exp(-omega dt) (critically damped, bandwidth omega) gives
//! alpha = 1 - p^2 and beta = (1 - p)^2. The one tuning knob is therefore the
//! bandwidth omega in rad/s: higher tracks faster and passes more
//! quantization noise (the rate noise grows like omega^2 dt q for a count
//! size q). The tracking lag of a constant-rate ramp is zero (type-2 loop);
//! a sinusoid well below omega is tracked with a phase lag of about
//! 2 w / omega radians.

use std::f64::consts::PI;

/// Steady-state alpha-beta angle and rate tracker. Pure and allocation-free.
#[derive(Debug, Clone, PartialEq)]
pub struct RateEstimator {
    alpha: f64,
    beta_over_dt: f64,
    dt_s: f64,
    angle_rad: f64,
    rate_rad_s: f64,
    primed: bool,
}

impl RateEstimator {
    /// A tracker with bandwidth `bandwidth_rad_s` at sample period `dt_s`.
    /// Both must be positive and finite (callers validate configuration).
    pub fn new(bandwidth_rad_s: f64, dt_s: f64) -> Self {
        let p = (-bandwidth_rad_s * dt_s).exp();
        RateEstimator {
            alpha: 1.0 - p * p,
            beta_over_dt: (1.0 - p) * (1.0 - p) / dt_s,
            dt_s,
            angle_rad: 0.0,
            rate_rad_s: 0.0,
            primed: false,
        }
    }

    /// Starts the tracker at a known angle and rate (e.g. at rest).
    pub fn reset(&mut self, angle_rad: f64, rate_rad_s: f64) {
        self.angle_rad = angle_rad;
        self.rate_rad_s = rate_rad_s;
        self.primed = true;
    }

    /// Feeds one measured angle; returns the filtered (angle, rate). The
    /// first sample of an unprimed tracker sets the angle, with zero rate.
    pub fn update(&mut self, measured_angle_rad: f64) -> (f64, f64) {
        if !self.primed {
            self.reset(measured_angle_rad, 0.0);
            return (self.angle_rad, self.rate_rad_s);
        }
        let predicted = self.angle_rad + self.dt_s * self.rate_rad_s;
        let residual = wrap_pi(measured_angle_rad - predicted);
        self.angle_rad = predicted + self.alpha * residual;
        self.rate_rad_s += self.beta_over_dt * residual;
        (self.angle_rad, self.rate_rad_s)
    }

    /// The current estimate (angle, rate).
    pub fn estimate(&self) -> (f64, f64) {
        (self.angle_rad, self.rate_rad_s)
    }
}

/// Wraps an angle difference to [-pi, pi), so that an absolute encoder's
/// wrap from 2 pi to 0 does not reach the filter as a jump.
fn wrap_pi(angle_rad: f64) -> f64 {
    (angle_rad + PI).rem_euclid(2.0 * PI) - PI
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quantize(angle: f64, bits: u32) -> f64 {
        let q = 2.0 * PI / f64::from(1u32 << bits);
        (angle / q).round() * q
    }

    #[test]
    fn tracks_a_ramp_without_lag() {
        let dt = 0.01;
        let mut f = RateEstimator::new(30.0, dt);
        let rate = 0.2;
        let mut last = (0.0, 0.0);
        for k in 0..500 {
            last = f.update(rate * dt * k as f64);
        }
        assert!((last.1 - rate).abs() < 1e-9, "rate {}", last.1);
        assert!((last.0 - rate * dt * 499.0).abs() < 1e-9);
    }

    #[test]
    fn quantization_does_not_reach_the_rate_as_spikes() {
        // A slow sinusoidal twist, as at l = 20 m (omega about 1.2 rad/s), seen
        // through a 16-bit encoder at 100 Hz.
        let dt = 0.01;
        let bits = 16;
        let q = 2.0 * PI / f64::from(1u32 << bits);
        let mut f = RateEstimator::new(20.0, dt);
        let (amp, w) = (0.5f64.to_radians(), 1.2);
        let mut worst_filtered: f64 = 0.0;
        let mut worst_difference: f64 = 0.0;
        let mut previous = quantize(amp, bits);
        f.reset(previous, 0.0);
        for k in 1..2000 {
            let t = k as f64 * dt;
            let z = quantize(amp * (w * t).cos(), bits);
            let (_, rate) = f.update(z);
            let truth = -amp * w * (w * t).sin();
            if k > 200 {
                worst_filtered = worst_filtered.max((rate - truth).abs());
                worst_difference = worst_difference.max(((z - previous) / dt - truth).abs());
            }
            previous = z;
        }
        // Plain differencing jumps by a count per period; the filter stays
        // well inside it (the residual bound includes the phase lag).
        assert!(worst_difference > 0.9 * q / dt);
        assert!(
            worst_filtered < 0.35 * worst_difference,
            "{worst_filtered} vs {worst_difference}"
        );
    }

    #[test]
    fn encoder_wrap_is_not_a_jump() {
        let dt = 0.01;
        let mut f = RateEstimator::new(30.0, dt);
        f.reset(2.0 * PI - 0.001, 0.0);
        let (_, rate) = f.update(0.0005); // wrapped past 2 pi by 0.0015 rad
        assert!(rate.abs() < 1.0, "rate {rate}");
    }
}
