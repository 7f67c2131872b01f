//! The control laws, behind one trait.
//!
//! Every law is pure: `update` takes one sample (the state in **radians** and
//! rad/s, the measured rope length, the sample's dt) and returns the skew
//! displacement u in metres, saturated to the configured limit. No I/O, no
//! clock, no allocation after construction. The units matter beyond
//! bookkeeping: the adaptive laws' rate (eq. 33, 37) scales with the state's
//! units squared, so the same P_F in degrees would adapt 3283 times faster.
//!
//! While u is saturated, every law stops adapting (no gain wind-up) and the
//! IRL laws drop the interval from their regression (u was not -F x). The
//! IRL laws also drop an interval in which the plant edge did not apply the
//! command as sent (its rate limit, travel clamp or safe stop, reported in
//! the state's status bits): the policy evaluated must be the policy
//! applied, or Lemma 1 does not hold. A servo's own lag is not an override:
//! it is part of the closed loop whose value IRL measures.

pub mod irl;
pub mod irl_pi;
pub mod lqr;
pub mod mrac;
pub mod policy_evaluation;

use protocol::{IrlOutcome, LawKind};

use crate::design::{Design, DesignError};

/// One sample, as a law sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawInput {
    /// Time since the previous sample, s.
    pub dt_s: f64,
    /// Twist angle phi, rad.
    pub twist_angle_rad: f64,
    /// Twist rate phi', rad/s.
    pub twist_rate_rad_s: f64,
    /// Measured rope length l, m.
    pub rope_length_m: f64,
    /// The plant edge did not apply the previous command as sent (it was
    /// rate limited, clamped to the travel, or overridden by a safe stop):
    /// the sample's status bits say so.
    pub command_overridden: bool,
}

/// A law's answer to one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOutput {
    /// Skew displacement u = x_s1, m, within the limit.
    pub skew_displacement_m: f64,
    /// The unsaturated u exceeded the limit.
    pub saturated: bool,
}

/// A law's internals, for telemetry and for restoring after a restart.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawState {
    /// Which law.
    pub law: LawKind,
    /// Feedback gain F (or K) = [F_phi, F_rate].
    pub feedback_gain_f: [f64; 2],
    /// Feedforward gain G.
    pub feedforward_gain_g: f64,
    /// P in use, [p11, p12, p22] (zeros for laws without one).
    pub lyapunov_p: [f64; 3],
    /// IRL updates accepted.
    pub irl_updates_accepted: u32,
    /// IRL updates refused.
    pub irl_updates_rejected: u32,
    /// Last IRL outcome.
    pub irl_last_outcome: IrlOutcome,
}

/// A control law: pure, allocation-free, one call per sample.
pub trait ControlLaw {
    /// Computes u for this sample and advances the law's internal state.
    fn update(&mut self, input: &LawInput) -> LawOutput;
    /// The law's internals.
    fn state(&self) -> LawState;
}

/// u = clamp(u_raw, +-limit), and whether it clipped.
pub fn saturate(u_raw_m: f64, limit_m: f64) -> LawOutput {
    let u = u_raw_m.clamp(-limit_m, limit_m);
    LawOutput {
        skew_displacement_m: u,
        saturated: u != u_raw_m,
    }
}

/// Whether the step that ends at `input` followed the policy: the previous
/// command did not saturate and the plant edge applied it as sent.
pub(crate) fn followed_policy(previous: Option<LawOutput>, input: &LawInput) -> bool {
    !input.command_overridden && previous.is_none_or(|o| !o.saturated)
}

/// No control: u = 0.
#[derive(Debug, Clone, Default)]
pub struct NoControl;

impl ControlLaw for NoControl {
    fn update(&mut self, _input: &LawInput) -> LawOutput {
        LawOutput {
            skew_displacement_m: 0.0,
            saturated: false,
        }
    }

    fn state(&self) -> LawState {
        LawState {
            law: LawKind::None,
            feedback_gain_f: [0.0; 2],
            feedforward_gain_g: 0.0,
            lyapunov_p: [0.0; 3],
            irl_updates_accepted: 0,
            irl_updates_rejected: 0,
            irl_last_outcome: IrlOutcome::NoAttempt,
        }
    }
}

/// Upper triangle of a symmetric 2x2 matrix.
pub(crate) fn upper(p: &nalgebra::Matrix2<f64>) -> [f64; 3] {
    [p[(0, 0)], p[(0, 1)], p[(1, 1)]]
}

/// Any of the laws, chosen by `[controller] law` (an enum rather than a
/// trait object, so that dispatch is static and nothing is boxed).
#[derive(Debug, Clone)]
pub enum Law {
    /// u = 0.
    None(NoControl),
    /// LQR.
    Lqr(lqr::Lqr),
    /// Classical MRAC.
    Adaptive(mrac::Mrac),
    /// IRL-based adaptive control.
    Irl(irl::IrlAdaptive),
    /// IRL policy iteration.
    IrlPi(irl_pi::IrlPolicyIteration),
}

impl Law {
    /// Builds the configured law from its design, certified
    /// ([`crate::certified`]): LQR's gain, at every rope length it is used
    /// at; the adaptive laws' gain set; IRL policy iteration's initial
    /// policy. A law that cannot be certified is refused, naming why.
    pub fn build(config: &crate::config::ControllerConfig) -> Result<Law, DesignError> {
        use crate::config::LawName;
        let design = Design::new(config)?;
        let cert = &design.certification;
        Ok(match config.law {
            LawName::None => Law::None(NoControl),
            LawName::Lqr => {
                let lqr = lqr::Lqr::new(&design, config.lqr_schedule_on_rope_length);
                let uncertified = |e| DesignError::Uncertified {
                    key: "controller.q_diag",
                    reason: format!("the LQR gain is not certified (Q and R set it): {e}"),
                };
                if config.lqr_schedule_on_rope_length {
                    for &l in cert.rope_lengths_m() {
                        cert.check_at(lqr.gain_at(l), l).map_err(uncertified)?;
                    }
                } else {
                    cert.check(lqr.gain_at(design.rope_length_m))
                        .map_err(uncertified)?;
                }
                Law::Lqr(lqr)
            }
            LawName::Adaptive => Law::Adaptive(mrac::Mrac::new(
                &design,
                design.gain_box()?,
                config.adaptation_gain_f,
                config.adaptation_gain_g,
                config.reference_start,
            )),
            LawName::Irl => Law::Irl(irl::IrlAdaptive::new(&design, design.gain_box()?, config)),
            LawName::IrlPi => {
                // Policy iteration converges from an admissible (stabilising)
                // policy only (Vrabie et al. 2009, Theorem 2): F = 0 on a
                // double integrator is not one, and the law would never act.
                cert.check(design.f_0).map_err(|e| DesignError::Uncertified {
                    key: "controller.initial_gain",
                    reason: format!(
                        "IRL policy iteration needs an admissible (stabilising) initial policy at every rope length, and its initial gain is not one: {e}"
                    ),
                })?;
                Law::IrlPi(irl_pi::IrlPolicyIteration::new(
                    &design,
                    design.gain_box()?,
                    config,
                ))
            }
        })
    }
}

impl ControlLaw for Law {
    fn update(&mut self, input: &LawInput) -> LawOutput {
        match self {
            Law::None(l) => l.update(input),
            Law::Lqr(l) => l.update(input),
            Law::Adaptive(l) => l.update(input),
            Law::Irl(l) => l.update(input),
            Law::IrlPi(l) => l.update(input),
        }
    }

    fn state(&self) -> LawState {
        match self {
            Law::None(l) => l.state(),
            Law::Lqr(l) => l.state(),
            Law::Adaptive(l) => l.state(),
            Law::Irl(l) => l.state(),
            Law::IrlPi(l) => l.state(),
        }
    }
}
