//! The nominal design: the model of eq. 21 as the controller believes it,
//! and every open choice of the paper fixed by the rules stated in
//! [`crate::config`].

use nalgebra::{DMatrix, Matrix2, Vector2};

use crate::certified::{Certification, GainBox};
use crate::config::{ControllerConfig, InitialGain, ModelForm, NominalModel};
use crate::linalg::{lyapunov, SolveError};

/// Why a law cannot be built from its configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    /// A design equation has no solution.
    #[error(transparent)]
    Solve(#[from] SolveError),
    /// The law would not be certified stabilising ([`crate::certified`]).
    #[error("{key}: {reason}")]
    Uncertified {
        /// The configuration key to change.
        key: &'static str,
        /// What is not certified, and why.
        reason: String,
    },
}

/// The linear twist model of eq. 21, parameterized by the rope length:
/// x' = A x + B(l) u with x = [phi, phi'] (radians) and u = x_s1 (metres),
///
/// ```text
/// A = [0, 1; -k_l/J_z, -k_c a/(2 J_z)],   B(l) = [0; M g a / (2 l J_z)].
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistModel {
    /// -k_l / J_z, 1/s^2.
    pub a21: f64,
    /// -k_c a / (2 J_z), 1/s.
    pub a22: f64,
    /// M g a / (2 J_z): B's second entry times l, m/s^2 per m of skew times m.
    pub b_times_l: f64,
}

impl TwistModel {
    /// The model of a validated `[controller.model]`, of either form.
    pub fn new(m: &NominalModel) -> Self {
        match m.form() {
            Ok(ModelForm::Physical {
                mass_kg,
                gravity_m_s2,
                container_length_m: a,
                container_width_m: b,
                twist_stiffness_nm_rad,
                air_damping_coefficient,
            }) => {
                let j = mass_kg * (a * a + b * b) / 12.0;
                TwistModel {
                    a21: -twist_stiffness_nm_rad / j,
                    a22: -air_damping_coefficient * a / (2.0 * j),
                    b_times_l: mass_kg * gravity_m_s2 * a / (2.0 * j),
                }
            }
            Ok(ModelForm::Identified {
                stiffness_s2,
                damping_s1,
                authority_times_rope_length,
            }) => TwistModel {
                a21: -stiffness_s2,
                a22: -damping_s1,
                b_times_l: authority_times_rope_length,
            },
            // Validation refuses such a table before any design.
            Err(_) => TwistModel {
                a21: f64::NAN,
                a22: f64::NAN,
                b_times_l: f64::NAN,
            },
        }
    }

    /// A.
    pub fn a(&self) -> Matrix2<f64> {
        Matrix2::new(0.0, 1.0, self.a21, self.a22)
    }

    /// B's second entry at rope length `l`, rad/s^2 per metre of skew.
    pub fn b(&self, rope_length_m: f64) -> f64 {
        self.b_times_l / rope_length_m
    }

    /// B(l).
    pub fn b_vec(&self, rope_length_m: f64) -> Vector2<f64> {
        Vector2::new(0.0, self.b(rope_length_m))
    }
}

/// Everything a law needs that is computed once, at build time.
#[derive(Debug, Clone, PartialEq)]
pub struct Design {
    /// The nominal model.
    pub model: TwistModel,
    /// The nominal rope length l_0, m.
    pub rope_length_m: f64,
    /// |u| limit, m.
    pub skew_limit_m: f64,
    /// Design twist phi_d, rad.
    pub design_twist_rad: f64,
    /// Reference model bandwidth omega_m, rad/s.
    pub reference_bandwidth_rad_s: f64,
    /// Reference model damping ratio zeta_m.
    pub reference_damping_ratio: f64,
    /// A_m = [0, 1; -omega_m^2, -2 zeta_m omega_m] (eq. 22).
    pub a_m: Matrix2<f64>,
    /// F_m, the model-matching gain: A_m = A - B(l_0) F_m (eq. 27).
    pub f_m: [f64; 2],
    /// The adaptive laws' F(0).
    pub f_0: [f64; 2],
    /// Q.
    pub q: Matrix2<f64>,
    /// R.
    pub r: f64,
    /// P solving A_m^T P + P A_m = -Q (eq. 29, with the reference model's
    /// A_m: the plant's A is only marginally stable, so A^T P + P A = -Q,
    /// as printed, has no positive definite solution).
    pub lyapunov_p: Matrix2<f64>,
    /// IRL interval T in control periods.
    pub irl_interval_samples: u32,
    /// The control period, s.
    pub period_s: f64,
    /// State scaling for the IRL regression: x_scaled = x / scale.
    pub state_scale: [f64; 2],
    /// What a gain is certified against.
    pub certification: Certification,
}

impl Design {
    /// Applies the stated rules to a validated `[controller]`.
    pub fn new(c: &ControllerConfig) -> Result<Self, SolveError> {
        let model = TwistModel::new(&c.model);
        let l0 = c.model.rope_length_m;
        let b0 = model.b(l0);
        let phi_d = c.design_twist_deg.to_radians();
        let w = c
            .reference_bandwidth_rad_s
            .unwrap_or_else(|| (b0 * c.skew_limit_m / phi_d).sqrt());
        let z = c.reference_damping_ratio;
        let a_m = Matrix2::new(0.0, 1.0, -w * w, -2.0 * z * w);
        let f_m = [(w * w + model.a21) / b0, (2.0 * z * w + model.a22) / b0];
        let q_diag = c.q_diag.unwrap_or([phi_d.powi(-2), (w * phi_d).powi(-2)]);
        let q = Matrix2::new(q_diag[0], 0.0, 0.0, q_diag[1]);
        let r = c.r.unwrap_or(c.skew_limit_m.powi(-2));
        let to_d = |m: &Matrix2<f64>| DMatrix::from_column_slice(2, 2, m.as_slice());
        let p = lyapunov(&to_d(&a_m), &to_d(&q))?;
        let lyapunov_p = Matrix2::new(p[(0, 0)], p[(0, 1)], p[(1, 0)], p[(1, 1)]);
        let interval_s = c
            .irl
            .interval_s
            .unwrap_or(2.0 * std::f64::consts::PI / w / 20.0);
        let irl_interval_samples = ((interval_s / c.nominal_period_s).round() as u32).max(1);
        Ok(Design {
            model,
            rope_length_m: l0,
            skew_limit_m: c.skew_limit_m,
            design_twist_rad: phi_d,
            reference_bandwidth_rad_s: w,
            reference_damping_ratio: z,
            a_m,
            f_m,
            f_0: match c.initial_gain {
                InitialGain::ModelMatching => f_m,
                InitialGain::Zero => [0.0, 0.0],
            },
            q,
            r,
            lyapunov_p,
            irl_interval_samples,
            period_s: c.nominal_period_s,
            state_scale: [phi_d, w * phi_d],
            certification: Certification::of(c),
        })
    }

    /// The certified gain set of the adaptive laws, around F_m; refused
    /// when F_m itself is not certified.
    pub fn gain_box(&self) -> Result<GainBox, DesignError> {
        self.certification
            .box_around(self.f_m)
            .map_err(|e| DesignError::Uncertified {
                key: "controller.margins",
                reason: format!(
                    "no certified gain set for the adaptive law: the model-matching gain of the reference model (omega_m = {:.3} rad/s, zeta_m = {:.3}) is not certified over the rope lengths {:.2}-{:.2} m with a loop delay of {:.1} ms: {e}",
                    self.reference_bandwidth_rad_s,
                    self.reference_damping_ratio,
                    self.certification.rope_lengths_m()[0],
                    self.certification.rope_lengths_m().last().copied().unwrap_or(self.rope_length_m),
                    self.certification.delay_s * 1e3,
                ),
            })
    }
}
