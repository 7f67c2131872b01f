//! Vrabie's IRL policy iteration (Vrabie, Pastravanu, Abu-Khalaf, Lewis,
//! Automatica 2009), the method the paper's ref. [41] uses for P, as a law of
//! its own:
//!
//! ```text
//! policy evaluation:  x^T(t) P_i x(t) = int_t^{t+T} (x^T Q x + u^T R u) dt + x^T(t+T) P_i x(t+T)
//! policy update:      K_{i+1} = R^-1 B^T P_i
//! ```
//!
//! from a stabilizing K_0 (here F_m, the model-matching gain of the nominal
//! design). It needs B (the nominal B at the measured rope length) but not A:
//! the drift dynamics enter only through the measured trajectory. The cost
//! includes u^T R u, as the policy update requires (unlike eq. 34 of the
//! paper's variant, which integrates x^T Q x only). Converged, K is the LQR
//! gain of the true plant.
//!
//! Certification (not in Vrabie et al.): K_0 must be certified at every
//! rope length ([`crate::certified`]; `Law::build` refuses the
//! configuration otherwise), and a P_i is accepted only if the gain it
//! leads to, K_{i+1} at the measured rope length, lies in the certified
//! gain set; otherwise the law keeps K_i and counts the batch refused
//! (`Uncertified`).

use nalgebra::Matrix2;
use protocol::LawKind;

use super::irl::state_cost;
use super::policy_evaluation::{Evaluation, PolicyEvaluator};
use super::{followed_policy, saturate, upper, ControlLaw, LawInput, LawOutput, LawState};
use crate::certified::GainBox;
use crate::config::ControllerConfig;
use crate::design::{Design, TwistModel};

/// IRL policy iteration.
#[derive(Debug, Clone)]
pub struct IrlPolicyIteration {
    model: TwistModel,
    q: Matrix2<f64>,
    r: f64,
    limit_m: f64,
    k: [f64; 2],
    p: Matrix2<f64>,
    evaluator: PolicyEvaluator<2, 3>,
    last: Option<(f64, f64)>,
    last_output: Option<LawOutput>,
    gain_box: GainBox,
}

impl IrlPolicyIteration {
    /// The law of a design, starting from K_0 = F(0).
    pub fn new(design: &Design, gain_box: GainBox, config: &ControllerConfig) -> Self {
        IrlPolicyIteration {
            model: design.model,
            q: design.q,
            r: design.r,
            limit_m: design.skew_limit_m,
            k: design.f_0,
            p: design.lyapunov_p,
            evaluator: PolicyEvaluator::for_twist(design, config),
            last: None,
            last_output: None,
            gain_box,
        }
    }
}

impl ControlLaw for IrlPolicyIteration {
    fn update(&mut self, input: &LawInput) -> LawOutput {
        let x = [input.twist_angle_rad, input.twist_rate_rad_s];
        let state_cost_now = state_cost(&self.q, x);
        // The step that ends here: trapezoid for x^T Q x, and R u^2 exactly
        // for the command held over it (zero-order hold).
        if let Some((prev_state_cost, prev_u)) = self.last {
            let increment = 0.5 * input.dt_s * (prev_state_cost + state_cost_now)
                + input.dt_s * self.r * prev_u * prev_u;
            let valid = followed_policy(self.last_output, input);
            let b = self.model.b(input.rope_length_m);
            let r = self.r;
            let gain_of = |p: &Matrix2<f64>| [b / r * p[(0, 1)], b / r * p[(1, 1)]];
            let gain_box = self.gain_box;
            if let Evaluation::Accepted(p) =
                self.evaluator
                    .observe_certified(&x, increment, valid, |p| gain_box.contains(gain_of(p)))
            {
                self.k = gain_of(&p);
                self.p = p;
            }
        } else {
            self.evaluator.observe(&x, 0.0, true);
        }
        let out = saturate(-(self.k[0] * x[0] + self.k[1] * x[1]), self.limit_m);
        self.last = Some((state_cost_now, out.skew_displacement_m));
        self.last_output = Some(out);
        out
    }

    fn state(&self) -> LawState {
        LawState {
            law: LawKind::IrlPi,
            feedback_gain_f: self.k,
            feedforward_gain_g: 0.0,
            lyapunov_p: upper(&self.p),
            irl_updates_accepted: self.evaluator.accepted(),
            irl_updates_rejected: self.evaluator.rejected(),
            irl_last_outcome: self.evaluator.last_outcome(),
        }
    }
}
