//! The `[controller]` section: the law, its parameters and
//! `[controller.model]`, the nominal model the controller assumes (which may
//! differ from the true crane in `[plant]`).
//!
//! The paper leaves Q, R, the reference model, F(0), G(0), T, N and the
//! sample period open. Each has a stated rule here, applied in code when the
//! file does not override it (see [`crate::design`]), so that the numbers are
//! fixed before any result is seen:
//!
//! - design twist phi_d (default the paper's requirement, 2.5 degrees) and the
//!   skew limit u_max (0.4 m);
//! - reference model: damping ratio zeta_m (default 1/sqrt 2) and bandwidth
//!   omega_m = sqrt(b(l_0) u_max / phi_d), the bandwidth at which the
//!   model-matching gain uses exactly the full skew travel at the design twist
//!   (b(l_0) the nominal input gain at the nominal rope length);
//! - Q, R by Bryson's rule: Q = diag(1/phi_d^2, 1/(omega_m phi_d)^2),
//!   R = 1/u_max^2;
//! - F(0) = F_m, the model-matching gain of eq. 27 on the nominal model;
//!   G(0) = 1 (G multiplies r = 0, so it never acts);
//! - IRL: T = one twentieth of the reference model's period 2 pi/omega_m
//!   (rounded to whole samples), N = 2 n(n+1)/2 = 6, twice the minimum of
//!   eq. 45, so the regression is overdetermined.

use protocol::sections::{parse_section, require_positive, ConfigError};
use serde::Deserialize;

/// Which control law runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LawName {
    /// u = 0.
    None,
    /// LQR on the nominal model.
    Lqr,
    /// Classical Lyapunov MRAC, paper section 3.1.
    Adaptive,
    /// IRL-based adaptive control, paper section 3.2.
    Irl,
    /// Vrabie's IRL policy iteration.
    IrlPi,
}

impl LawName {
    /// Every law, in the order of the paper's comparison.
    pub const ALL: [LawName; 5] = [
        LawName::None,
        LawName::Lqr,
        LawName::Adaptive,
        LawName::Irl,
        LawName::IrlPi,
    ];

    /// The key used in files, JSON and the command line.
    pub fn key(self) -> &'static str {
        match self {
            LawName::None => "none",
            LawName::Lqr => "lqr",
            LawName::Adaptive => "adaptive",
            LawName::Irl => "irl",
            LawName::IrlPi => "irl_pi",
        }
    }

    /// The law for a key.
    pub fn from_key(key: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|l| l.key() == key)
    }

    /// The laws a `--controller KEY` flag selects: the one named, or all of
    /// them without the flag; an unknown key is an error naming the choices.
    pub fn selection(key: Option<&str>) -> Result<Vec<LawName>, String> {
        match key {
            None => Ok(Self::ALL.to_vec()),
            Some(key) => Self::from_key(key).map(|l| vec![l]).ok_or_else(|| {
                format!(
                    "--controller {key}: unknown; choose one of {}",
                    Self::ALL.map(|l| l.key()).join(", ")
                )
            }),
        }
    }
}

/// Where the reference model starts (r = 0 throughout).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReferenceStart {
    /// x_m = 0 for all time, as in the paper's section 3.3: e = -x, and the
    /// adaptive law raises the gain while the twist persists.
    Rest,
    /// x_m(0) = x(0): the plant is made to follow the reference model's decay
    /// (classical model following).
    Plant,
}

/// Where the adaptive feedback gain starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InitialGain {
    /// F(0) = F_m, the model-matching gain on the nominal model (eq. 27).
    ModelMatching,
    /// F(0) = 0: no prior gain.
    Zero,
}

/// `[controller]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// The law.
    pub law: LawName,
    /// The period the controller is designed for, s. Each sample's dt comes
    /// from the sample times and is checked against it.
    pub nominal_period_s: f64,
    /// |u| limit, m (the skew travel the law may use).
    pub skew_limit_m: f64,
    /// Design twist phi_d, degrees.
    #[serde(default = "default_design_twist")]
    pub design_twist_deg: f64,
    /// Reference model damping ratio zeta_m.
    #[serde(default = "default_damping")]
    pub reference_damping_ratio: f64,
    /// Reference model bandwidth omega_m, rad/s; absent: the rule above.
    pub reference_bandwidth_rad_s: Option<f64>,
    /// Q = diag(q), state in radians and rad/s; absent: Bryson's rule.
    pub q_diag: Option<[f64; 2]>,
    /// R; absent: Bryson's rule.
    pub r: Option<f64>,
    /// LQR: recompute the gain from the measured rope length at every sample.
    #[serde(default)]
    pub lqr_schedule_on_rope_length: bool,
    /// Adaptation gain P_F of eq. 33 (the paper: 10).
    #[serde(default = "default_pf")]
    pub adaptation_gain_f: f64,
    /// Adaptation gain P_G of eq. 33 (the paper: 1).
    #[serde(default = "default_pg")]
    pub adaptation_gain_g: f64,
    /// Where F starts.
    #[serde(default = "default_initial_gain")]
    pub initial_gain: InitialGain,
    /// Where the reference model starts.
    #[serde(default = "default_reference_start")]
    pub reference_start: ReferenceStart,
    /// `[controller.irl]`.
    #[serde(default)]
    pub irl: IrlConfig,
    /// `[controller.margins]`: what the certified gain set must meet
    /// ([`crate::certified`]).
    #[serde(default)]
    pub margins: MarginConfig,
    /// The loop delay to compensate, s: the law sees the state this far
    /// ahead of each sample ([`crate::predictor`]); 0 (the default): none,
    /// as in the paper.
    #[serde(default)]
    pub prediction_delay_s: f64,
    /// `[controller.model]`.
    pub model: NominalModel,
    /// The cranes a deployed controller serves (its deployment config
    /// names them; a scenario need not: the command line's `--crane` then
    /// does). Both given, they must agree.
    #[serde(default)]
    pub cranes: Vec<protocol::CraneId>,
}

/// `[controller.irl]`: the policy evaluation of eq. 42-45 (IRL and IRL-PI).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IrlConfig {
    /// Interval length T, s; absent: the rule above. Whole samples.
    pub interval_s: Option<f64>,
    /// Intervals per least-squares batch, N >= 3.
    #[serde(default = "default_intervals")]
    pub intervals: usize,
    /// Largest condition number of the (scaled) regression accepted; `inf`
    /// disables the guard.
    #[serde(default = "default_max_condition")]
    pub max_condition: f64,
    /// Smallest excitation accepted: the least eigenvalue of the scaled
    /// regression's normal matrix, divided by N; 0 disables the guard.
    #[serde(default = "default_min_excitation")]
    pub min_excitation: f64,
    /// Which intervals each least-squares solve uses.
    #[serde(default = "default_window")]
    pub window: IrlWindow,
}

/// The data window of the IRL policy evaluation (the paper does not say
/// which it means; docs/reproduction.md compares both).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IrlWindow {
    /// Separate batches of N intervals: one solve per N T.
    Batches,
    /// The last N intervals, solved again at the end of every interval
    /// once N are in: one solve per T, each sharing N - 1 intervals with
    /// the one before.
    Sliding,
}

/// `[controller.margins]`: the stability margins the certified gain set
/// must meet at every rope length of `[controller.model]`'s range.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarginConfig {
    /// Least gain margin (a factor, >= 1).
    #[serde(default = "default_gain_margin")]
    pub gain_margin: f64,
    /// Least phase margin, degrees.
    #[serde(default = "default_phase_margin")]
    pub phase_margin_deg: f64,
    /// Loop delay beyond the command's hold and the model's lags (a
    /// network's round trip, say), s.
    #[serde(default)]
    pub extra_delay_s: f64,
}

impl Default for MarginConfig {
    fn default() -> Self {
        MarginConfig {
            gain_margin: default_gain_margin(),
            phase_margin_deg: default_phase_margin(),
            extra_delay_s: 0.0,
        }
    }
}

impl Default for IrlConfig {
    fn default() -> Self {
        IrlConfig {
            interval_s: None,
            intervals: default_intervals(),
            max_condition: default_max_condition(),
            min_excitation: default_min_excitation(),
            window: default_window(),
        }
    }
}

/// `[controller.model]`: the crane as the controller believes it to be
/// (eq. 21), in one of two forms. The physical one names the crane (mass,
/// container, k_l, k_c); the identified one names what a commissioning test
/// measures (`rtg-commission design` writes it): the twist's stiffness and
/// damping per unit inertia and the couple's authority times the rope
/// length, b(l) l = M g a / (2 J_z). The mass cancels from b(l) l, so the
/// identified values do not map back to one physical crane: the laws need
/// only these three, and take them as they are.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NominalModel {
    /// M, kg (physical form).
    #[serde(default)]
    pub mass_kg: Option<f64>,
    /// g, m/s^2 (physical form).
    #[serde(default)]
    pub gravity_m_s2: Option<f64>,
    /// a, m (physical form).
    #[serde(default)]
    pub container_length_m: Option<f64>,
    /// b, m (physical form).
    #[serde(default)]
    pub container_width_m: Option<f64>,
    /// k_l, N m/rad (physical form).
    #[serde(default)]
    pub twist_stiffness_nm_rad: Option<f64>,
    /// k_c, N m s/(rad m) (physical form).
    #[serde(default)]
    pub air_damping_coefficient: Option<f64>,
    /// k / J_z, s^-2 (identified form): -A's (2, 1) entry.
    #[serde(default)]
    pub stiffness_s2: Option<f64>,
    /// (k_c a / 2) / J_z, s^-1 (identified form): -A's (2, 2) entry.
    #[serde(default)]
    pub damping_s1: Option<f64>,
    /// b(l) l, rad s^-2 per metre of couple, times the rope length in
    /// metres (identified form): B's second entry at rope length l is this
    /// over l. Its sign is the couple's: a couple wired the wrong way round
    /// makes it negative, which validation refuses.
    #[serde(default)]
    pub authority_times_rope_length: Option<f64>,
    /// The rope length the fixed designs use, m (gain scheduling and the IRL
    /// policy update use the measured one).
    pub rope_length_m: f64,
    /// The rope lengths the crane hoists between, [shortest, longest], m:
    /// the certified gain set holds over this range. Absent: the one
    /// rope length above.
    #[serde(default)]
    pub rope_length_range_m: Option<[f64; 2]>,
    /// The servo's position-loop bandwidth as the controller believes it,
    /// rad/s (a first-order lag); absent: an ideal servo (eq. 21's
    /// u = x_s1).
    #[serde(default)]
    pub actuator_bandwidth_rad_s: Option<f64>,
    /// The bandwidth of the filter that measures the twist rate, rad/s;
    /// absent: the rate is measured without lag.
    #[serde(default)]
    pub rate_filter_bandwidth_rad_s: Option<f64>,
}

/// The twist model's form, resolved (see [`NominalModel`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ModelForm {
    /// The crane's physical parameters.
    Physical {
        /// M, kg.
        mass_kg: f64,
        /// g, m/s^2.
        gravity_m_s2: f64,
        /// a, m.
        container_length_m: f64,
        /// b, m.
        container_width_m: f64,
        /// k_l, N m/rad.
        twist_stiffness_nm_rad: f64,
        /// k_c.
        air_damping_coefficient: f64,
    },
    /// What a commissioning test measured.
    Identified {
        /// k / J_z, s^-2.
        stiffness_s2: f64,
        /// (k_c a / 2) / J_z, s^-1.
        damping_s1: f64,
        /// b(l) l.
        authority_times_rope_length: f64,
    },
}

impl NominalModel {
    /// The form this table gives, checked: all of one form's keys and none
    /// of the other's, each in range.
    pub fn form(&self) -> Result<ModelForm, ConfigError> {
        let physical = [
            ("mass_kg", self.mass_kg),
            ("gravity_m_s2", self.gravity_m_s2),
            ("container_length_m", self.container_length_m),
            ("container_width_m", self.container_width_m),
            ("twist_stiffness_nm_rad", self.twist_stiffness_nm_rad),
            ("air_damping_coefficient", self.air_damping_coefficient),
        ];
        let identified = [
            ("stiffness_s2", self.stiffness_s2),
            ("damping_s1", self.damping_s1),
            (
                "authority_times_rope_length",
                self.authority_times_rope_length,
            ),
        ];
        let given = |keys: &[(&'static str, Option<f64>)]| keys.iter().any(|(_, v)| v.is_some());
        let key = |k: &str| format!("controller.model.{k}");
        let missing = |keys: &[(&'static str, Option<f64>)], form: &str| {
            keys.iter().find(|(_, v)| v.is_none()).map(|(k, _)| {
                ConfigError::new(
                    key(k),
                    format!("missing: the {form} form of the model needs it"),
                )
            })
        };
        match (given(&physical), given(&identified)) {
            (true, true) => Err(ConfigError::new(
                "controller.model",
                "give the physical form (mass_kg, container_length_m, ...) or the identified one \
                 (stiffness_s2, damping_s1, authority_times_rope_length), not both",
            )),
            (false, false) => Err(ConfigError::new(
                "controller.model",
                "missing the model: the physical form (mass_kg, gravity_m_s2, container_length_m, \
                 container_width_m, twist_stiffness_nm_rad, air_damping_coefficient) or the \
                 identified one (stiffness_s2, damping_s1, authority_times_rope_length)",
            )),
            (true, false) => {
                if let Some(e) = missing(&physical, "physical") {
                    return Err(e);
                }
                let v = |i: usize| physical[i].1.unwrap_or(f64::NAN);
                for (i, (name, _)) in physical.iter().enumerate() {
                    match i {
                        0..4 => require_positive(&key(name), v(i))?,
                        _ => protocol::sections::require_non_negative(&key(name), v(i))?,
                    }
                }
                Ok(ModelForm::Physical {
                    mass_kg: v(0),
                    gravity_m_s2: v(1),
                    container_length_m: v(2),
                    container_width_m: v(3),
                    twist_stiffness_nm_rad: v(4),
                    air_damping_coefficient: v(5),
                })
            }
            (false, true) => {
                if let Some(e) = missing(&identified, "identified") {
                    return Err(e);
                }
                let v = |i: usize| identified[i].1.unwrap_or(f64::NAN);
                protocol::sections::require_non_negative(&key("stiffness_s2"), v(0))?;
                protocol::sections::require_non_negative(&key("damping_s1"), v(1))?;
                let b = v(2);
                if !(b.is_finite() && b > 0.0) {
                    return Err(ConfigError::new(
                        key("authority_times_rope_length"),
                        format!(
                            "must be positive, got {b}: a negative one is a couple that turns the \
                             container the wrong way (a drive's polarity or the couple's sign \
                             wired the wrong way round), which must never be closed into a loop"
                        ),
                    ));
                }
                Ok(ModelForm::Identified {
                    stiffness_s2: v(0),
                    damping_s1: v(1),
                    authority_times_rope_length: b,
                })
            }
        }
    }
}

fn default_design_twist() -> f64 {
    2.5
}
fn default_damping() -> f64 {
    std::f64::consts::FRAC_1_SQRT_2
}
fn default_pf() -> f64 {
    10.0
}
fn default_pg() -> f64 {
    1.0
}
fn default_initial_gain() -> InitialGain {
    InitialGain::ModelMatching
}
fn default_reference_start() -> ReferenceStart {
    ReferenceStart::Rest
}
fn default_intervals() -> usize {
    6
}
fn default_max_condition() -> f64 {
    1e6
}
fn default_min_excitation() -> f64 {
    1e-6
}

fn default_window() -> IrlWindow {
    IrlWindow::Batches
}

fn default_gain_margin() -> f64 {
    2.0
}

fn default_phase_margin() -> f64 {
    30.0
}

impl ControllerConfig {
    /// Parses and validates `[controller]` from a scenario or deployment file.
    pub fn from_table(table: &toml::Table) -> Result<Self, ConfigError> {
        let section = table
            .get("controller")
            .cloned()
            .ok_or_else(|| ConfigError::new("controller", "missing section [controller]"))?;
        let config: ControllerConfig = parse_section("controller", section)?;
        config.validate()?;
        Ok(config)
    }

    /// Range checks serde cannot express.
    pub fn validate(&self) -> Result<(), ConfigError> {
        require_positive("controller.nominal_period_s", self.nominal_period_s)?;
        require_positive("controller.skew_limit_m", self.skew_limit_m)?;
        require_positive("controller.design_twist_deg", self.design_twist_deg)?;
        require_positive(
            "controller.reference_damping_ratio",
            self.reference_damping_ratio,
        )?;
        if let Some(w) = self.reference_bandwidth_rad_s {
            require_positive("controller.reference_bandwidth_rad_s", w)?;
        }
        if let Some(q) = self.q_diag {
            require_positive("controller.q_diag[0]", q[0])?;
            require_positive("controller.q_diag[1]", q[1])?;
        }
        if let Some(r) = self.r {
            require_positive("controller.r", r)?;
        }
        require_positive("controller.adaptation_gain_f", self.adaptation_gain_f)?;
        require_positive("controller.adaptation_gain_g", self.adaptation_gain_g)?;
        if !(self.prediction_delay_s.is_finite() && (0.0..=1.0).contains(&self.prediction_delay_s))
        {
            return Err(ConfigError::new(
                "controller.prediction_delay_s",
                format!("must be between 0 and 1 s, got {}", self.prediction_delay_s),
            ));
        }
        let irl = &self.irl;
        if let Some(t) = irl.interval_s {
            require_positive("controller.irl.interval_s", t)?;
            let samples = t / self.nominal_period_s;
            if samples < 1.0 - 1e-9 || (samples - samples.round()).abs() > 1e-6 {
                return Err(ConfigError::new(
                    "controller.irl.interval_s",
                    format!(
                        "{t} s is not a whole number of control periods of {} s",
                        self.nominal_period_s
                    ),
                ));
            }
        }
        if irl.intervals < 3 {
            return Err(ConfigError::new(
                "controller.irl.intervals",
                format!(
                    "N = {} is below n(n+1)/2 = 3, the number of unknowns in P (eq. 45)",
                    irl.intervals
                ),
            ));
        }
        if irl.max_condition.is_nan() || irl.max_condition <= 0.0 {
            return Err(ConfigError::new(
                "controller.irl.max_condition",
                format!(
                    "must be positive (inf disables the guard), got {}",
                    irl.max_condition
                ),
            ));
        }
        protocol::sections::require_non_negative(
            "controller.irl.min_excitation",
            irl.min_excitation,
        )?;
        let m = &self.model;
        m.form()?;
        require_positive("controller.model.rope_length_m", m.rope_length_m)?;
        if let Some([lo, hi]) = m.rope_length_range_m {
            require_positive("controller.model.rope_length_range_m[0]", lo)?;
            if !(hi.is_finite() && lo <= m.rope_length_m && m.rope_length_m <= hi) {
                return Err(ConfigError::new(
                    "controller.model.rope_length_range_m",
                    format!(
                        "[{lo}, {hi}] must be [shortest, longest] and hold rope_length_m = {}",
                        m.rope_length_m
                    ),
                ));
            }
        }
        if let Some(w) = m.actuator_bandwidth_rad_s {
            require_positive("controller.model.actuator_bandwidth_rad_s", w)?;
        }
        if let Some(w) = m.rate_filter_bandwidth_rad_s {
            require_positive("controller.model.rate_filter_bandwidth_rad_s", w)?;
        }
        let margins = &self.margins;
        if !(margins.gain_margin.is_finite() && margins.gain_margin >= 1.0) {
            return Err(ConfigError::new(
                "controller.margins.gain_margin",
                format!("must be at least 1, got {}", margins.gain_margin),
            ));
        }
        if !(0.0..90.0).contains(&margins.phase_margin_deg) {
            return Err(ConfigError::new(
                "controller.margins.phase_margin_deg",
                format!(
                    "must be between 0 and 90 degrees, got {}",
                    margins.phase_margin_deg
                ),
            ));
        }
        protocol::sections::require_non_negative(
            "controller.margins.extra_delay_s",
            margins.extra_delay_s,
        )?;
        // The law's design, its certification included, before anything
        // runs: a configuration that would leave the crane uncontrolled or
        // unstable is refused here, naming why.
        match crate::laws::Law::build(self) {
            Ok(_) => {}
            Err(crate::design::DesignError::Uncertified { key, reason }) => {
                return Err(ConfigError::new(key, reason))
            }
            Err(e) => return Err(ConfigError::new("controller", e.to_string())),
        }
        Ok(())
    }
}
