//! The figures of merit of a run, as in the paper's Table 1 plus overshoot
//! and IAE, computed on the true twist angle.

use serde::Serialize;

/// The metrics of one controller on one scenario (the JSON schema of
/// `rtg-experiment --json`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// max |phi|, degrees.
    pub max_abs_phi_deg: f64,
    /// Largest |phi| after the first zero crossing, degrees (0 without one).
    pub overshoot_deg: f64,
    /// Time after which |phi| stays inside the band to the end, s; `None`
    /// if it is outside at the end.
    pub settling_time_s: Option<f64>,
    /// The band, degrees.
    pub settle_band_deg: f64,
    /// max |u| commanded, m.
    pub max_abs_u_m: f64,
    /// Integral of |phi| dt, degree-seconds (trapezoidal).
    pub iae_deg_s: f64,
    /// Median time of one controller step (sample check, law, command), ns.
    pub step_time_ns_median: u64,
}

/// Computes the metrics from sample times (s), true angles (deg), commanded
/// u (m) and step times (ns).
pub fn compute(
    time_s: &[f64],
    phi_deg: &[f64],
    u_m: &[f64],
    step_times_ns: &[u64],
    settle_band_deg: f64,
) -> Metrics {
    let max_abs_phi_deg = phi_deg.iter().fold(0.0f64, |m, p| m.max(p.abs()));
    let initial_sign = phi_deg
        .iter()
        .find(|p| **p != 0.0)
        .map_or(0.0, |p| p.signum());
    let overshoot_deg = phi_deg
        .iter()
        .position(|p| p.signum() == -initial_sign && *p != 0.0)
        .map_or(0.0, |i| {
            phi_deg[i..].iter().fold(0.0f64, |m, p| m.max(p.abs()))
        });
    let settling_time_s = match phi_deg.iter().rposition(|p| p.abs() > settle_band_deg) {
        None => Some(0.0),
        Some(i) if i + 1 < phi_deg.len() => Some(time_s[i + 1]),
        Some(_) => None,
    };
    let iae_deg_s = time_s
        .windows(2)
        .zip(phi_deg.windows(2))
        .map(|(t, p)| 0.5 * (t[1] - t[0]) * (p[0].abs() + p[1].abs()))
        .sum();
    let mut sorted = step_times_ns.to_vec();
    sorted.sort_unstable();
    Metrics {
        max_abs_phi_deg,
        overshoot_deg,
        settling_time_s,
        settle_band_deg,
        max_abs_u_m: u_m.iter().fold(0.0f64, |m, u| m.max(u.abs())),
        iae_deg_s,
        step_time_ns_median: sorted.get(sorted.len() / 2).copied().unwrap_or(0),
    }
}

/// The least time in which any control with |u| <= u_max brings the double
/// integrator phi'' = b u from rest at phi_0 to rest at 0: bang-bang with one
/// switch at the midpoint, T = 2 sqrt(|phi_0| / (b u_max)). The paper's model
/// is this double integrator up to k_l and k_c, which are negligible
/// (k_l / J_z = 2e-8 s^-2).
pub fn time_optimal_bound_s(phi0_rad: f64, b: f64, u_max_m: f64) -> f64 {
    2.0 * (phi0_rad.abs() / (b * u_max_m)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_of_a_known_trace() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0];
        let phi = [2.0, 0.5, -1.5, 0.2, 0.1];
        let m = compute(&t, &phi, &[0.1, -0.3, 0.2, 0.0, 0.0], &[30, 10, 20], 1.0);
        assert_eq!(m.max_abs_phi_deg, 2.0);
        assert_eq!(m.overshoot_deg, 1.5);
        assert_eq!(m.settling_time_s, Some(3.0));
        assert_eq!(m.max_abs_u_m, 0.3);
        assert!((m.iae_deg_s - (1.25 + 1.0 + 0.85 + 0.15)).abs() < 1e-12);
        assert_eq!(m.step_time_ns_median, 20);
        let never = compute(&t, &[2.0; 5], &[0.0; 5], &[], 1.0);
        assert_eq!(never.settling_time_s, None);
        assert_eq!(never.overshoot_deg, 0.0);
    }

    #[test]
    fn time_optimal_bounds_match_the_issue() {
        // b at l = 20 m for the paper's crane.
        let j = 40_000.0 * (144.0 + 2.438f64.powi(2)) / 12.0;
        let b = 40_000.0 * 9.81 * 12.0 / (2.0 * 20.0 * j);
        let t25 = time_optimal_bound_s(2.5f64.to_radians(), b, 0.4);
        let t10 = time_optimal_bound_s(10f64.to_radians(), b, 0.4);
        assert!((t25 - 1.36).abs() < 0.01, "{t25}");
        assert!((t10 - 2.72).abs() < 0.01, "{t10}");
    }
}
