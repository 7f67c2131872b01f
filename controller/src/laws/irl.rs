//! The IRL-based adaptive controller of section 3.2: the MRAC of section 3.1
//! whose P is re-estimated online by IRL policy evaluation.
//!
//! ```text
//! V1' = x^T Q x                                   (eq. 44)
//! p_bar_i from N intervals of length T            (eq. 42-45, see policy_evaluation)
//! P_i accepted only if it passes the guards      (step iii)
//! F_i' = -P_F B^T P_i E,  E = e x^T               (eq. 37)
//! ```
//!
//! Certification (not in the paper): a P_i that passes the guards is
//! accepted only if it is a Lyapunov matrix of the reference model,
//! A_m^T P_i + P_i A_m negative definite. Eq. 30-33 derive the adaptive
//! law from V = e^T P e with exactly that property; a P_i without it (the
//! regression fits a slowly changing policy, and noise) turns eq. 37 into
//! an update with no stability argument, which drove F_phi negative under
//! accepted settings. F itself stays in the certified gain set by the
//! projection of [`Mrac`].
//!
//! V1 is integrated by the trapezoidal rule over the samples. Until the first
//! P_i is accepted the law uses the fixed P of eq. 29 (with A_m), so it starts
//! exactly as the classical controller. Note that F moves during each
//! interval, so P_i evaluates a slowly changing policy; the paper does the
//! same.

use nalgebra::Matrix2;
use protocol::LawKind;

use super::mrac::Mrac;
use super::policy_evaluation::{Evaluation, PolicyEvaluator};
use super::{followed_policy, ControlLaw, LawInput, LawOutput, LawState};
use crate::certified::GainBox;
use crate::config::ControllerConfig;
use crate::design::Design;

/// IRL-based adaptive control.
#[derive(Debug, Clone)]
pub struct IrlAdaptive {
    mrac: Mrac,
    evaluator: PolicyEvaluator<2, 3>,
    q: Matrix2<f64>,
    last_cost: Option<f64>,
    last_output: Option<LawOutput>,
}

impl IrlAdaptive {
    /// The controller of a design and its `[controller]` parameters.
    pub fn new(design: &Design, gain_box: GainBox, config: &ControllerConfig) -> Self {
        IrlAdaptive {
            mrac: Mrac::new(
                design,
                gain_box,
                config.adaptation_gain_f,
                config.adaptation_gain_g,
                config.reference_start,
            ),
            evaluator: PolicyEvaluator::for_twist(design, config),
            q: design.q,
            last_cost: None,
            last_output: None,
        }
    }
}

/// Whether A^T P + P A is negative definite (2x2: its first entry
/// negative, its determinant positive).
pub(crate) fn is_lyapunov_matrix(a: &Matrix2<f64>, p: &Matrix2<f64>) -> bool {
    let m = a.transpose() * p + p * a;
    m[(0, 0)] < 0.0 && m.determinant() > 0.0
}

/// x^T Q x.
pub(crate) fn state_cost(q: &Matrix2<f64>, x: [f64; 2]) -> f64 {
    let x = nalgebra::Vector2::from(x);
    x.dot(&(q * x))
}

impl ControlLaw for IrlAdaptive {
    fn update(&mut self, input: &LawInput) -> LawOutput {
        let x = [input.twist_angle_rad, input.twist_rate_rad_s];
        let cost = state_cost(&self.q, x);
        // The step that ends at this sample was driven by the previous
        // command: it belongs to the evaluated policy unless that saturated.
        if let Some(prev) = self.last_cost {
            let increment = 0.5 * input.dt_s * (prev + cost);
            let a_m = *self.mrac.a_m();
            if let Evaluation::Accepted(p) = self.evaluator.observe_certified(
                &x,
                increment,
                followed_policy(self.last_output, input),
                |p| is_lyapunov_matrix(&a_m, p),
            ) {
                self.mrac.set_p(p);
            }
        } else {
            self.evaluator.observe(&x, 0.0, true);
        }
        self.last_cost = Some(cost);
        let out = self.mrac.step(input);
        self.last_output = Some(out);
        out
    }

    fn state(&self) -> LawState {
        self.mrac.state_as(
            LawKind::Irl,
            self.evaluator.accepted(),
            self.evaluator.rejected(),
            self.evaluator.last_outcome(),
        )
    }
}
