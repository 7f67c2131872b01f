//! The scenario sections plant-sim owns: `[plant]`, `[profile]`,
//! `[disturbance]` and `[simulation]`. Each is parsed with unknown keys
//! refused and then validated; every error names its key.

use protocol::sections::{
    check_sections, parse_section, require_non_negative, require_positive, ConfigError,
};
use serde::Deserialize;

use crate::profile::RopeProfile;

/// Which twist model plant-sim integrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    /// The paper's linear model, eq. 17/21: no gravity restoring torque.
    Paper,
    /// The four-rope suspension with its gravity restoring torque (see
    /// [`crate::suspension`]): the model that oscillates, as the lab rig does.
    Physical,
    /// A co-simulation FMU of the user's own (`[plant.fmu]`): its physics
    /// replaces the twist model; plant-sim keeps the trolleys' servos, the
    /// rope profile it feeds in, the encoder and the rate estimator.
    Fmu,
}

/// `[plant]`: the true crane.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// Which model to integrate.
    pub model: ModelKind,
    /// Container mass M, kg.
    pub mass_kg: f64,
    /// Gravity g, m/s^2.
    pub gravity_m_s2: f64,
    /// Container length a, m (the paper's "alpha = 12 m").
    pub container_length_m: f64,
    /// Container width b, m (not given by the paper).
    pub container_width_m: f64,
    /// Twist stiffness of the ropes k_l, N m/rad (eq. 11).
    pub twist_stiffness_nm_rad: f64,
    /// Air damping coefficient k_c, N m s/(rad m): the damping torque is
    /// (k_c a / 2) * rate (eq. 16-17; eq. 3 writes a/3, see the model docs).
    pub air_damping_coefficient: f64,
    /// `[plant.actuator]`.
    pub actuator: ActuatorConfig,
    /// `[plant.encoder]`.
    pub encoder: EncoderConfig,
    /// `[plant.fmu]`: the FMU, with `model = "fmu"` only.
    pub fmu: Option<FmuConfig>,
}

/// `[plant.fmu]`: a user's FMU as the crane's twist, its variables mapped to
/// the loop's signals by name. The `[plant]` numbers stay the crane's
/// nominal ones (the rope-length bounds, the emulated devices' scaling);
/// the FMU's own parameters are set in `[plant.fmu.parameters]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FmuConfig {
    /// The `.fmu` file (relative paths from the working directory).
    pub file: std::path::PathBuf,
    /// The communication step, s: a whole number of physics steps that
    /// divides the sample period. Absent: the physics step.
    pub step_s: Option<f64>,
    /// `[plant.fmu.inputs]`.
    pub inputs: FmuInputs,
    /// `[plant.fmu.outputs]`.
    pub outputs: FmuOutputs,
    /// `[plant.fmu.initial]`.
    #[serde(default)]
    pub initial: FmuInitial,
    /// `[plant.fmu.parameters]`: start values by variable name (a float for
    /// a Real, an integer for an Integer, true/false for a Boolean).
    #[serde(default)]
    pub parameters: std::collections::BTreeMap<String, toml::Value>,
}

/// `[plant.fmu.inputs]`: which FMU input receives which signal. The skew
/// trolleys are either one couple (`skew_displacement`, u = x_s1 = -x_s2 as
/// eq. 17 writes it) or the two positions.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FmuInputs {
    /// u = (x_s1 - x_s2) / 2, m.
    pub skew_displacement: Option<String>,
    /// x_s1, m.
    pub skew_position_1: Option<String>,
    /// x_s2, m.
    pub skew_position_2: Option<String>,
    /// l(t) from `[profile]`, m: the rope length, or the hoist's command
    /// where the FMU models its hoist (then map its length as an output).
    pub rope_length: Option<String>,
    /// tau_w from `[disturbance]`, N m. Without it `[disturbance]` is
    /// refused: the wind would silently not blow.
    pub disturbance_torque: Option<String>,
}

/// `[plant.fmu.outputs]`: the FMU outputs plant-sim reads.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FmuOutputs {
    /// phi, rad.
    pub twist_angle: String,
    /// phi', rad/s. Without it the published rate must be estimated
    /// (`[plant.encoder] rate = "estimated"`) and the record's true rate is
    /// the angle's difference quotient over each communication step.
    pub twist_rate: Option<String>,
    /// The rope length the FMU computes, m (published instead of l(t)).
    pub rope_length: Option<String>,
}

/// `[plant.fmu.initial]`: the parameters that receive `[simulation]`'s
/// initial state, in SI (rad, rad/s). Without them the FMU starts from its
/// own initial state, and a nonzero initial twist or rate is refused.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FmuInitial {
    /// Receives `initial_twist_deg`, in rad.
    pub twist_angle: Option<String>,
    /// Receives `initial_rate_deg_s`, in rad/s.
    pub twist_rate: Option<String>,
}

impl FmuConfig {
    /// Physics steps per communication step (validated scenario).
    pub fn steps_per_communication(&self, physics_step_s: f64) -> u32 {
        self.step_s
            .map_or(1, |h| (h / physics_step_s).round() as u32)
            .max(1)
    }
}

/// `[plant.actuator]`: the two skew trolley servo drives.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorConfig {
    /// Closed-loop bandwidth of each position servo, rad/s (a first-order
    /// lag). Absent: an ideal servo that is where it is told (the paper's
    /// u = x_s1).
    pub bandwidth_rad_s: Option<f64>,
    /// Speed limit of each trolley, m/s; also the setpoint rate limit the
    /// plant edge applies to accepted commands.
    pub speed_limit_m_s: f64,
    /// Travel limit |x_s| of each trolley, m.
    pub travel_limit_m: f64,
}

/// How the published angular rate is obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RateSource {
    /// The simulator's true rate (the paper's full-state feedback).
    True,
    /// Estimated from the measured angle by protocol's rate estimator, as the
    /// gateway does on a crane.
    Estimated,
}

/// `[plant.encoder]`: the twist-angle encoder.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    /// Counts per revolution = 2^resolution_bits. Absent: exact angle.
    pub resolution_bits: Option<u32>,
    /// Standard deviation of white measurement noise, degrees (seeded).
    #[serde(default)]
    pub noise_std_deg: f64,
    /// Where the published rate comes from.
    pub rate: RateSource,
    /// Bandwidth of the rate estimator, rad/s (used when `rate = "estimated"`).
    #[serde(default = "default_rate_bandwidth")]
    pub rate_bandwidth_rad_s: f64,
}

fn default_rate_bandwidth() -> f64 {
    30.0
}

/// `[profile]`: the rope length l(t).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ProfileConfig {
    /// A constant rope length.
    Constant {
        /// l, m.
        rope_length_m: f64,
    },
    /// The paper's Figure 5: 20 -> 5 m at 1 m/s over 15 s, hold 15 s,
    /// 5 -> 20 m over 15 s.
    PaperHoistHoldLower,
    /// Piecewise linear through (time_s, rope_length_m) points, held constant
    /// after the last one. Times must increase, starting at 0.
    Piecewise {
        /// The breakpoints.
        points: Vec<[f64; 2]>,
    },
}

/// `[disturbance]`: wind torque about the vertical axis.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// Steady wind torque, N m.
    #[serde(default)]
    pub steady_torque_nm: f64,
    /// Discrete gusts (`[[disturbance.gusts]]`).
    #[serde(default)]
    pub gusts: Vec<GustConfig>,
}

/// One 1-cos gust.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GustConfig {
    /// Start time, s.
    pub start_s: f64,
    /// Duration, s.
    pub duration_s: f64,
    /// Peak torque, N m (may be negative).
    pub peak_torque_nm: f64,
}

/// `[simulation]`: the clock and the initial state.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationConfig {
    /// RK4 step, s; must divide the sample period.
    pub physics_step_s: f64,
    /// Sample (control) period, s: the loop's clock.
    pub sample_period_s: f64,
    /// Length of the run, s.
    pub duration_s: f64,
    /// Initial twist angle, degrees.
    pub initial_twist_deg: f64,
    /// Initial twist rate, degrees/s.
    #[serde(default)]
    pub initial_rate_deg_s: f64,
    /// Seed of every random source (encoder noise).
    #[serde(default)]
    pub seed: u64,
    /// Control periods without an accepted command before the plant edge's
    /// watchdog trips (k).
    #[serde(default = "default_watchdog_periods")]
    pub watchdog_periods: u32,
    /// A command may answer a sample at most this many samples old.
    #[serde(default = "default_max_age")]
    pub command_max_age_samples: u64,
    /// Control periods between the edge's setpoint and its effect on the
    /// skew servos. 0, the default, is the ideal direct chain: the command
    /// answering sample k drives the servos from sample k on. 1 is what a
    /// CiA 402 drive in cyclic synchronous position mode does, and so what
    /// the HIL chain has by construction: the target answering the sample
    /// taken at SYNC k reaches the drive after that SYNC and is latched at
    /// SYNC k + 1. Set it to compare the direct chain with the HIL chain
    /// like for like.
    #[serde(default)]
    pub actuation_delay_periods: u32,
}

fn default_watchdog_periods() -> u32 {
    3
}

fn default_max_age() -> u64 {
    1
}

/// The sections of a scenario file that plant-sim owns, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantScenario {
    /// `[plant]`.
    pub plant: PlantConfig,
    /// `[profile]`.
    pub profile: ProfileConfig,
    /// `[disturbance]` (optional: no wind).
    pub disturbance: DisturbanceConfig,
    /// `[simulation]`.
    pub simulation: SimulationConfig,
    /// `[impairment]` (optional: a perfect network at the plant's edge).
    pub impairment: Option<plant_edge::impairment::LinkImpairment>,
}

/// Why a scenario cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    /// Not valid TOML.
    #[error("not valid TOML: {0}")]
    Toml(String),
    /// A top-level section nobody owns.
    #[error(transparent)]
    UnknownSection(#[from] protocol::sections::UnknownSection),
    /// A required section is missing.
    #[error("missing section [{0}]")]
    MissingSection(&'static str),
    /// A key is missing, unknown, mistyped or out of range.
    #[error(transparent)]
    Invalid(#[from] ConfigError),
}

impl PlantScenario {
    /// Parses and validates plant-sim's sections of a scenario file; other
    /// crates' sections are left alone, unknown top-level sections refused.
    pub fn from_toml_str(text: &str) -> Result<Self, ScenarioError> {
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| ScenarioError::Toml(e.to_string()))?;
        Self::from_table(&table)
    }

    /// As [`Self::from_toml_str`], from a parsed document.
    pub fn from_table(table: &toml::Table) -> Result<Self, ScenarioError> {
        check_sections(table.keys().map(String::as_str))?;
        let section = |name: &'static str| -> Result<toml::Value, ScenarioError> {
            table
                .get(name)
                .cloned()
                .ok_or(ScenarioError::MissingSection(name))
        };
        let disturbance = match table.get("disturbance") {
            Some(v) => parse_section("disturbance", v.clone())?,
            None => DisturbanceConfig::default(),
        };
        let impairment = match table.get("impairment") {
            Some(v) => Some(parse_section("impairment", v.clone())?),
            None => None,
        };
        let scenario = PlantScenario {
            plant: parse_section("plant", section("plant")?)?,
            profile: parse_section("profile", section("profile")?)?,
            disturbance,
            simulation: parse_section("simulation", section("simulation")?)?,
            impairment,
        };
        scenario.validate()?;
        Ok(scenario)
    }

    /// Range and consistency checks that serde cannot express.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let p = &self.plant;
        require_positive("plant.mass_kg", p.mass_kg)?;
        require_positive("plant.gravity_m_s2", p.gravity_m_s2)?;
        require_positive("plant.container_length_m", p.container_length_m)?;
        require_positive("plant.container_width_m", p.container_width_m)?;
        require_non_negative("plant.twist_stiffness_nm_rad", p.twist_stiffness_nm_rad)?;
        require_non_negative("plant.air_damping_coefficient", p.air_damping_coefficient)?;
        let a = &p.actuator;
        if let Some(bw) = a.bandwidth_rad_s {
            require_positive("plant.actuator.bandwidth_rad_s", bw)?;
        }
        require_positive("plant.actuator.speed_limit_m_s", a.speed_limit_m_s)?;
        require_positive("plant.actuator.travel_limit_m", a.travel_limit_m)?;
        let e = &p.encoder;
        if let Some(bits) = e.resolution_bits {
            if !(8..=31).contains(&bits) {
                return Err(ConfigError::new(
                    "plant.encoder.resolution_bits",
                    format!("must be between 8 and 31, got {bits}"),
                ));
            }
        }
        require_non_negative("plant.encoder.noise_std_deg", e.noise_std_deg)?;
        require_positive("plant.encoder.rate_bandwidth_rad_s", e.rate_bandwidth_rad_s)?;

        let s = &self.simulation;
        require_positive("simulation.physics_step_s", s.physics_step_s)?;
        require_positive("simulation.sample_period_s", s.sample_period_s)?;
        require_positive("simulation.duration_s", s.duration_s)?;
        let ratio = s.sample_period_s / s.physics_step_s;
        if ratio < 1.0 - 1e-9 || (ratio - ratio.round()).abs() > 1e-6 {
            return Err(ConfigError::new(
                "simulation.physics_step_s",
                format!(
                    "{} s does not divide the sample period {} s into whole steps",
                    s.physics_step_s, s.sample_period_s
                ),
            ));
        }
        let period_ns = s.sample_period_s * 1e9;
        if (period_ns - period_ns.round()).abs() > 1e-3 {
            return Err(ConfigError::new(
                "simulation.sample_period_s",
                "must be a whole number of nanoseconds",
            ));
        }
        if s.duration_s < s.sample_period_s {
            return Err(ConfigError::new(
                "simulation.duration_s",
                "is shorter than one sample period",
            ));
        }
        if !s.initial_twist_deg.is_finite() || s.initial_twist_deg.abs() >= 45.0 {
            return Err(ConfigError::new(
                "simulation.initial_twist_deg",
                format!("must be within +-45 degrees, got {}", s.initial_twist_deg),
            ));
        }
        if !s.initial_rate_deg_s.is_finite() {
            return Err(ConfigError::new(
                "simulation.initial_rate_deg_s",
                "must be finite",
            ));
        }
        if s.watchdog_periods == 0 {
            return Err(ConfigError::new(
                "simulation.watchdog_periods",
                "must be at least 1",
            ));
        }

        for (i, g) in self.disturbance.gusts.iter().enumerate() {
            let key = |k: &str| format!("disturbance.gusts[{i}].{k}");
            require_non_negative(&key("start_s"), g.start_s)?;
            require_positive(&key("duration_s"), g.duration_s)?;
            if !g.peak_torque_nm.is_finite() {
                return Err(ConfigError::new(key("peak_torque_nm"), "must be finite"));
            }
        }
        if !self.disturbance.steady_torque_nm.is_finite() {
            return Err(ConfigError::new(
                "disturbance.steady_torque_nm",
                "must be finite",
            ));
        }

        if let Some(i) = &self.impairment {
            i.validate("impairment")?;
        }
        self.validate_fmu()?;
        self.validate_profile()
    }

    /// `[plant.fmu]` against the rest of the scenario, without the file:
    /// what the FMU itself declares is checked when it is loaded.
    fn validate_fmu(&self) -> Result<(), ConfigError> {
        let p = &self.plant;
        let fmu = match (p.model, &p.fmu) {
            (ModelKind::Fmu, Some(fmu)) => fmu,
            (ModelKind::Fmu, None) => {
                return Err(ConfigError::new(
                    "plant.fmu",
                    "model = \"fmu\" needs a [plant.fmu] table (the file and its variables)",
                ))
            }
            (_, Some(_)) => {
                return Err(ConfigError::new(
                    "plant.fmu",
                    "is only read with model = \"fmu\"",
                ))
            }
            (_, None) => return Ok(()),
        };
        let s = &self.simulation;
        if let Some(h) = fmu.step_s {
            require_positive("plant.fmu.step_s", h)?;
            let steps = h / s.physics_step_s;
            let per_period = s.sample_period_s / h;
            if steps < 1.0 - 1e-9
                || (steps - steps.round()).abs() > 1e-6
                || (per_period - per_period.round()).abs() > 1e-6
            {
                return Err(ConfigError::new(
                    "plant.fmu.step_s",
                    format!(
                        "{h} s must be a whole number of physics steps ({} s) that divides the \
                         sample period ({} s)",
                        s.physics_step_s, s.sample_period_s
                    ),
                ));
            }
        }
        let i = &fmu.inputs;
        match (&i.skew_displacement, &i.skew_position_1, &i.skew_position_2) {
            (Some(_), None, None) | (None, Some(_), Some(_)) => {}
            _ => {
                return Err(ConfigError::new(
                    "plant.fmu.inputs",
                    "map either skew_displacement (the couple) or both skew_position_1 and \
                     skew_position_2",
                ))
            }
        }
        let d = &self.disturbance;
        if i.disturbance_torque.is_none() && (d.steady_torque_nm != 0.0 || !d.gusts.is_empty()) {
            return Err(ConfigError::new(
                "disturbance",
                "the FMU plant has no disturbance torque input: map one in [plant.fmu.inputs] \
                 disturbance_torque, or leave out [disturbance]",
            ));
        }
        if fmu.outputs.twist_rate.is_none() && p.encoder.rate == RateSource::True {
            return Err(ConfigError::new(
                "plant.encoder.rate",
                "\"true\" needs the FMU's rate: map [plant.fmu.outputs] twist_rate, or set \
                 rate = \"estimated\"",
            ));
        }
        if fmu.initial.twist_angle.is_none() && s.initial_twist_deg != 0.0 {
            return Err(ConfigError::new(
                "simulation.initial_twist_deg",
                "the FMU starts from its own state: map a parameter to receive it in \
                 [plant.fmu.initial] twist_angle, or set 0",
            ));
        }
        if fmu.initial.twist_rate.is_none() && s.initial_rate_deg_s != 0.0 {
            return Err(ConfigError::new(
                "simulation.initial_rate_deg_s",
                "the FMU starts from its own state: map a parameter to receive it in \
                 [plant.fmu.initial] twist_rate, or set 0",
            ));
        }
        for (name, value) in &fmu.parameters {
            let key = format!("plant.fmu.parameters.{name}");
            match value {
                toml::Value::Float(v) if !v.is_finite() => {
                    return Err(ConfigError::new(key, "must be finite"))
                }
                toml::Value::Float(_) | toml::Value::Integer(_) | toml::Value::Boolean(_) => {}
                other => {
                    return Err(ConfigError::new(
                        key,
                        format!(
                            "a {} cannot be set: a Real, Integer or Boolean only",
                            other.type_str()
                        ),
                    ))
                }
            }
        }
        Ok(())
    }

    fn validate_profile(&self) -> Result<(), ConfigError> {
        let min_rope = self.shortest_rope_allowed_m();
        let check_length = |key: String, l: f64| -> Result<(), ConfigError> {
            require_positive(&key, l)?;
            if l <= min_rope {
                return Err(ConfigError::new(
                    key,
                    format!(
                        "rope length {l} m is not longer than {min_rope:.3} m, the largest horizontal \
                         rope offset this geometry produces (initial twist plus full skew travel)"
                    ),
                ));
            }
            Ok(())
        };
        if let ProfileConfig::Piecewise { points } = &self.profile {
            if points.is_empty() {
                return Err(ConfigError::new(
                    "profile.points",
                    "needs at least one point",
                ));
            }
            if points[0][0] != 0.0 {
                return Err(ConfigError::new(
                    "profile.points[0]",
                    "must start at time 0",
                ));
            }
            for (i, w) in points.windows(2).enumerate() {
                if w[1][0].partial_cmp(&w[0][0]) != Some(std::cmp::Ordering::Greater) {
                    return Err(ConfigError::new(
                        format!("profile.points[{}]", i + 1),
                        "times must increase",
                    ));
                }
            }
            for (i, p) in points.iter().enumerate() {
                check_length(format!("profile.points[{i}]"), p[1])?;
            }
        }
        let key = match &self.profile {
            ProfileConfig::Constant { .. } => "profile.rope_length_m",
            ProfileConfig::PaperHoistHoldLower => "profile.kind",
            ProfileConfig::Piecewise { .. } => "profile.points",
        };
        check_length(key.into(), RopeProfile::new(&self.profile).shortest_m())
    }

    /// The shortest rope the physical model can hang the container from: the
    /// largest horizontal offset of a rope, from the initial twist (each
    /// corner moves on a chord 2 r sin(phi/2)) and the full skew travel. The
    /// paper's model has no geometry, but the same bound keeps its scenarios
    /// physically meaningful.
    pub fn shortest_rope_allowed_m(&self) -> f64 {
        let p = &self.plant;
        let half_diagonal = 0.5 * p.container_length_m.hypot(p.container_width_m);
        let phi0 = self.simulation.initial_twist_deg.to_radians().abs();
        2.0 * half_diagonal * (0.5 * phi0).sin() + p.actuator.travel_limit_m
    }

    /// Samples in a run: floor(duration / period).
    pub fn sample_count(&self) -> u64 {
        let s = &self.simulation;
        (s.duration_s / s.sample_period_s + 1e-9).floor() as u64
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) const MINIMAL: &str = r#"
[plant]
model = "paper"
mass_kg = 40000.0
gravity_m_s2 = 9.81
container_length_m = 12.0
container_width_m = 2.438
twist_stiffness_nm_rad = 0.01
air_damping_coefficient = 0.01
[plant.actuator]
speed_limit_m_s = 1.0
travel_limit_m = 0.4
[plant.encoder]
rate = "true"
[profile]
kind = "paper-hoist-hold-lower"
[simulation]
physics_step_s = 0.001
sample_period_s = 0.01
duration_s = 45.0
initial_twist_deg = 2.5
[controller]
anything = "is not ours to check"
"#;

    fn err(text: &str) -> String {
        PlantScenario::from_toml_str(text).unwrap_err().to_string()
    }

    #[test]
    fn minimal_scenario_loads() {
        let s = PlantScenario::from_toml_str(MINIMAL).unwrap();
        assert_eq!(s.sample_count(), 4500);
        assert_eq!(s.disturbance, DisturbanceConfig::default());
    }

    #[test]
    fn bad_files_are_refused_with_the_key_named() {
        let e = err(&MINIMAL.replace("mass_kg = 40000.0", "mass_kg = -1.0"));
        assert!(
            e.starts_with("plant.mass_kg: must be a positive number"),
            "{e}"
        );

        let e = err(&MINIMAL.replace("speed_limit_m_s", "sped_limit_m_s"));
        assert!(
            e.starts_with("plant.actuator.sped_limit_m_s: unknown field `sped_limit_m_s`"),
            "{e}"
        );

        let e = err(&MINIMAL.replace("physics_step_s = 0.001", "physics_step_s = 0.003"));
        assert!(e.starts_with("simulation.physics_step_s:"), "{e}");
        assert!(e.contains("does not divide"), "{e}");

        let e = err(&MINIMAL.replace("[controller]", "[controler]"));
        assert!(e.contains("unknown top-level section [controler]"), "{e}");

        let e = err(&MINIMAL.replace(
            "kind = \"paper-hoist-hold-lower\"",
            "kind = \"constant\"\nrope_length_m = 0.5",
        ));
        assert!(e.starts_with("profile.rope_length_m:"), "{e}");
        assert!(e.contains("not longer than"), "{e}");

        let e = err(&MINIMAL.replace(
            "kind = \"paper-hoist-hold-lower\"",
            "kind = \"piecewise\"\npoints = [[0.0, 20.0], [0.0, 5.0]]",
        ));
        assert!(
            e.starts_with("profile.points[1]: times must increase"),
            "{e}"
        );

        let e = err(&MINIMAL.replace("model = \"paper\"", "model = \"papr\""));
        assert!(e.starts_with("plant.model: unknown variant `papr`"), "{e}");

        let e = err(&MINIMAL.replace("mass_kg = 40000.0", "mass_kg = \"heavy\""));
        assert!(e.starts_with("plant.mass_kg: invalid type"), "{e}");

        let e = err(&MINIMAL.replace("[simulation]", "[simulation]\nseed = -3"));
        assert!(e.starts_with("simulation.seed"), "{e}");

        let e = err(&MINIMAL.replace("duration_s = 45.0", ""));
        assert!(
            e.starts_with("simulation: missing field `duration_s`"),
            "{e}"
        );
    }

    #[test]
    fn an_fmu_plant_is_written_as_the_readme_shows() {
        let text = MINIMAL
            .replace("model = \"paper\"", "model = \"fmu\"")
            .replace(
                "[profile]",
                r#"[plant.fmu]
file = "my_crane.fmu"
inputs = { skew_displacement = "u", rope_length = "l", disturbance_torque = "tau_w" }
outputs = { twist_angle = "phi", twist_rate = "phi_dot" }
initial = { twist_angle = "phi0" }
parameters = { M = 40000.0 }

[profile]"#,
            );
        let s = PlantScenario::from_toml_str(&text).unwrap();
        let fmu = s.plant.fmu.unwrap();
        assert_eq!(fmu.inputs.skew_displacement.as_deref(), Some("u"));
        assert_eq!(fmu.outputs.twist_rate.as_deref(), Some("phi_dot"));
        assert_eq!(fmu.steps_per_communication(0.001), 1);
        let e = err(&text.replace("twist_angle = \"phi\"", "twist_angel = \"phi\""));
        assert!(
            e.starts_with("plant.fmu.outputs.twist_angel: unknown field"),
            "{e}"
        );
    }
}
