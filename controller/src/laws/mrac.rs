//! The classical Lyapunov model-reference adaptive controller of section 3.1.
//!
//! ```text
//! reference model (eq. 22):  x_m' = A_m x_m + B_m r,   r = 0
//! control (eq. 23):          u = G r - F x
//! error (eq. 25):            e = x_m - x
//! adaptive laws (eq. 33):    F' = -P_F B^T P e x^T,   G' = P_G B^T P e r^T
//! ```
//!
//! P solves A_m^T P + P A_m = -Q. Eq. 29 prints the plant's A, but the
//! plant's A is only marginally stable (k_l = 0.01 on J_z = 5e5 kg m^2), so
//! its Lyapunov equation has no positive definite solution: the proof of
//! eq. 30 needs the error dynamics' matrix, which is A_m (eq. 28).
//!
//! B in the laws is the nominal B at the measured rope length (the paper's
//! B is time-varying through l). The laws are integrated by forward Euler at
//! the sample period, after u has been computed from the current F, and are
//! frozen while u is saturated. With r = 0, G' = 0: G keeps G(0) and never
//! acts. The reference model starts at rest (the paper's section 3.3, so
//! e = -x) or at the plant's first state, as configured.
//!
//! Robust modification (not in the paper): F is kept inside the certified
//! gain set of [`crate::certified`] by parameter projection (Ioannou and
//! Sun 1996, section 8.5.5): after each Euler step of eq. 33, F is
//! projected onto the set (a box: each component clamped), and F(0) is
//! projected too (F(0) = 0 starts at the set's least gains). Adaptation is
//! also frozen while the plant edge overrides the command (its setpoint
//! rate limit, travel clamp or safe stop, reported in the sample's status
//! bits), as it is while u saturates: the error then says nothing about
//! the gain. Without either, settings the configuration accepts drove
//! F_phi negative (positive feedback on the twist; docs/reproduction.md).
//!
//! [`Mrac`] is also the core of the IRL-based controller, which replaces the
//! fixed P by the online estimate P_i (eq. 37).

use nalgebra::{Matrix2, Vector2};
use protocol::{IrlOutcome, LawKind};

use super::{saturate, upper, ControlLaw, LawInput, LawOutput, LawState};
use crate::certified::GainBox;
use crate::config::ReferenceStart;
use crate::design::{Design, TwistModel};

/// The MRAC state: gains, reference model, the P in use.
#[derive(Debug, Clone)]
pub struct Mrac {
    model: TwistModel,
    a_m: Matrix2<f64>,
    limit_m: f64,
    adaptation_gain_f: f64,
    adaptation_gain_g: f64,
    reference_start: ReferenceStart,
    f: Vector2<f64>,
    g: f64,
    p: Matrix2<f64>,
    x_m: Option<Vector2<f64>>,
    gain_box: GainBox,
}

impl Mrac {
    /// The controller of a design with P_F and P_G.
    pub fn new(
        design: &Design,
        gain_box: GainBox,
        adaptation_gain_f: f64,
        adaptation_gain_g: f64,
        reference_start: ReferenceStart,
    ) -> Self {
        Mrac {
            model: design.model,
            a_m: design.a_m,
            limit_m: design.skew_limit_m,
            adaptation_gain_f,
            adaptation_gain_g,
            reference_start,
            f: Vector2::from(gain_box.project(design.f_0)),
            g: 1.0,
            p: design.lyapunov_p,
            x_m: None,
            gain_box,
        }
    }

    /// The P the adaptive law uses.
    pub fn p(&self) -> &Matrix2<f64> {
        &self.p
    }

    /// The reference model's A_m.
    pub fn a_m(&self) -> &Matrix2<f64> {
        &self.a_m
    }

    /// Replaces P (the IRL update of step v).
    pub fn set_p(&mut self, p: Matrix2<f64>) {
        self.p = p;
    }

    /// The feedback gain F.
    pub fn f(&self) -> [f64; 2] {
        [self.f[0], self.f[1]]
    }

    /// One sample: u from the current F, then the adaptive laws.
    pub fn step(&mut self, input: &LawInput) -> LawOutput {
        let x = Vector2::new(input.twist_angle_rad, input.twist_rate_rad_s);
        let x_m = *self.x_m.get_or_insert(match self.reference_start {
            ReferenceStart::Rest => Vector2::zeros(),
            ReferenceStart::Plant => x,
        });
        let r = 0.0;
        let out = saturate(self.g * r - self.f.dot(&x), self.limit_m);
        if !out.saturated && !input.command_overridden {
            let e = x_m - x;
            let b = self.model.b_vec(input.rope_length_m);
            let bpe = b.dot(&(self.p * e));
            let f = self.f - input.dt_s * self.adaptation_gain_f * bpe * x;
            self.f = Vector2::from(self.gain_box.project([f[0], f[1]]));
            self.g += input.dt_s * self.adaptation_gain_g * bpe * r;
        }
        // Reference model, one RK4 step of x_m' = A_m x_m (r = 0).
        let h = input.dt_s;
        let k1 = self.a_m * x_m;
        let k2 = self.a_m * (x_m + 0.5 * h * k1);
        let k3 = self.a_m * (x_m + 0.5 * h * k2);
        let k4 = self.a_m * (x_m + h * k3);
        self.x_m = Some(x_m + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4));
        out
    }

    /// The state, labelled as `law`, with the IRL counters given.
    pub fn state_as(
        &self,
        law: LawKind,
        accepted: u32,
        rejected: u32,
        last: IrlOutcome,
    ) -> LawState {
        LawState {
            law,
            feedback_gain_f: self.f(),
            feedforward_gain_g: self.g,
            lyapunov_p: upper(&self.p),
            irl_updates_accepted: accepted,
            irl_updates_rejected: rejected,
            irl_last_outcome: last,
        }
    }
}

impl ControlLaw for Mrac {
    fn update(&mut self, input: &LawInput) -> LawOutput {
        self.step(input)
    }

    fn state(&self) -> LawState {
        self.state_as(LawKind::Adaptive, 0, 0, IrlOutcome::NoAttempt)
    }
}
