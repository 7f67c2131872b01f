//! LQR on the nominal model (eq. 21): u = -K x with K = R^-1 B^T P and P the
//! stabilizing solution of the CARE A^T P + P A - P B R^-1 B^T P + Q = 0.
//!
//! With the optional gain schedule, K is recomputed at every sample from the
//! measured rope length (B depends on l through M g a / (2 l J_z)), using the
//! closed-form CARE solution of the companion-form 2x2 model below, which
//! costs a few square roots and allocates nothing. The general solver in
//! [`crate::linalg`] checks it in the tests.

use nalgebra::Matrix2;
use protocol::{IrlOutcome, LawKind};

use super::{saturate, upper, ControlLaw, LawInput, LawOutput, LawState};
use crate::design::{Design, TwistModel};

/// Closed-form CARE for A = [0, 1; a21, a22], B = [0; b], Q = diag(q1, q2),
/// scalar R = r. With alpha_i = -a2i, the three scalar equations give
///
/// ```text
/// p12 = (r/b^2) (-alpha1 + sqrt(alpha1^2 + q1 b^2 / r))
/// p22 = (r/b^2) (-alpha2 + sqrt(alpha2^2 + (b^2 / r)(2 p12 + q2)))
/// p11 = alpha1 p22 + alpha2 p12 + (b^2 / r) p12 p22
/// ```
///
/// (the positive roots give the stabilizing solution), and K = (b/r) [p12, p22].
pub fn care_2x2(model: &TwistModel, b: f64, q: [f64; 2], r: f64) -> ([f64; 2], Matrix2<f64>) {
    let (alpha1, alpha2) = (-model.a21, -model.a22);
    let s = b * b / r;
    let p12 = (-alpha1 + (alpha1 * alpha1 + q[0] * s).sqrt()) / s;
    let p22 = (-alpha2 + (alpha2 * alpha2 + s * (2.0 * p12 + q[1])).sqrt()) / s;
    let p11 = alpha1 * p22 + alpha2 * p12 + s * p12 * p22;
    ([b / r * p12, b / r * p22], Matrix2::new(p11, p12, p12, p22))
}

/// LQR, fixed at the nominal rope length or scheduled on the measured one.
#[derive(Debug, Clone)]
pub struct Lqr {
    model: TwistModel,
    q: [f64; 2],
    r: f64,
    limit_m: f64,
    schedule: bool,
    k: [f64; 2],
    p: Matrix2<f64>,
}

impl Lqr {
    /// The LQR of a design; `schedule` recomputes K from the measured l.
    pub fn new(design: &Design, schedule: bool) -> Self {
        let q = [design.q[(0, 0)], design.q[(1, 1)]];
        let (k, p) = care_2x2(
            &design.model,
            design.model.b(design.rope_length_m),
            q,
            design.r,
        );
        Lqr {
            model: design.model,
            q,
            r: design.r,
            limit_m: design.skew_limit_m,
            schedule,
            k,
            p,
        }
    }
}

impl Lqr {
    /// The LQR gain designed at rope length `l` (the fixed law's gain is
    /// the one at the nominal rope length).
    pub fn gain_at(&self, rope_length_m: f64) -> [f64; 2] {
        care_2x2(&self.model, self.model.b(rope_length_m), self.q, self.r).0
    }
}

impl ControlLaw for Lqr {
    fn update(&mut self, input: &LawInput) -> LawOutput {
        if self.schedule {
            let (k, p) = care_2x2(
                &self.model,
                self.model.b(input.rope_length_m),
                self.q,
                self.r,
            );
            self.k = k;
            self.p = p;
        }
        saturate(
            -(self.k[0] * input.twist_angle_rad + self.k[1] * input.twist_rate_rad_s),
            self.limit_m,
        )
    }

    fn state(&self) -> LawState {
        LawState {
            law: LawKind::Lqr,
            feedback_gain_f: self.k,
            feedforward_gain_g: 0.0,
            lyapunov_p: upper(&self.p),
            irl_updates_accepted: 0,
            irl_updates_rejected: 0,
            irl_last_outcome: IrlOutcome::NoAttempt,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::lqr_gain;
    use nalgebra::DMatrix;

    #[test]
    fn closed_form_matches_the_general_solver() {
        for (a21, a22, b) in [
            (-2e-8, -1.2e-7, 0.2355),
            (-3.0, -0.4, 62.9),
            (0.0, 0.0, 1.0),
        ] {
            let model = TwistModel {
                a21,
                a22,
                b_times_l: b,
            };
            let (q, r) = ([525.0, 240.0], 6.25);
            let (k, p) = care_2x2(&model, b, q, r);
            let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, a21, a22]);
            let bm = DMatrix::from_row_slice(2, 1, &[0.0, b]);
            let qm = DMatrix::from_row_slice(2, 2, &[q[0], 0.0, 0.0, q[1]]);
            let (k_ref, p_ref) = lqr_gain(&a, &bm, &qm, &DMatrix::from_element(1, 1, r)).unwrap();
            for (i, j) in [(0, 0), (0, 1), (1, 1)] {
                let rel = (p[(i, j)] - p_ref[(i, j)]).abs() / p_ref.norm();
                assert!(rel < 1e-9, "P{i}{j}: {} vs {}", p[(i, j)], p_ref[(i, j)]);
            }
            assert!((k[0] - k_ref[0]).abs() / k_ref.norm() < 1e-9);
            assert!((k[1] - k_ref[1]).abs() / k_ref.norm() < 1e-9);
        }
    }
}
