//! The controller configuration of an identified crane (issue 31, design).
//!
//! From the identifications of tests at one or more rope lengths and the
//! crane's own `[controller]` (its period, travel, design twist: what no
//! test measures), it writes `[controller.model]` in the identified form
//! and `[controller.margins]` from a preset, then, before anything is
//! enabled:
//!
//! - b(l) l from every test, combined by inverse-variance weighting, must
//!   be one number (b proportional to 1 / l, as eq. 17 says) and positive:
//!   a negative one is a couple wired the wrong way round, refused;
//! - every law is designed and certified on the identified model
//!   (`CraneController::new` refuses an uncertified one, naming the key);
//! - each law, designed on the identified model, is run in closed loop on
//!   it and on the eight corners of the identified box (stiffness, damping
//!   and b(l) l each at the ends of its 95 % interval, the stiffness's
//!   range widened to every tested rope length's), from the design twist:
//!   its predicted settling time, overshoot and largest |u|, and the worst
//!   corner's settling; a law that does not settle on a corner is not
//!   robust to what was measured, and is said so.
//!
//! The model's stiffness: the controller's model (eq. 21) has one, the
//! crane's is 3 g / l with ropes at the corners (the identification says
//! which). The design takes the one identified nearest the nominal rope
//! length and lets the corners span the others, so the laws are checked
//! over the rope lengths tested.

use serde::Serialize;

use controller::{ControllerConfig, CraneController, LawName};

use crate::identify::{Estimate, Identification};

/// The margins a preset asks of the certified gain set
/// (`[controller.margins]`), tied to names a drive tuner's user knows
/// (Siemens' One Button Tuning: conservative, standard, dynamic).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Preset {
    /// Gain margin 3, phase margin 45 deg.
    Conservative,
    /// Gain margin 2, phase margin 30 deg (the controller's defaults).
    Standard,
    /// Gain margin 1.5, phase margin 20 deg.
    Dynamic,
}

impl Preset {
    /// (gain margin, phase margin in degrees).
    pub fn margins(self) -> (f64, f64) {
        match self {
            Preset::Conservative => (3.0, 45.0),
            Preset::Standard => (2.0, 30.0),
            Preset::Dynamic => (1.5, 20.0),
        }
    }

    /// The preset of a name.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "conservative" => Some(Preset::Conservative),
            "standard" => Some(Preset::Standard),
            "dynamic" => Some(Preset::Dynamic),
            _ => None,
        }
    }
}

/// Why no configuration is written.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    /// No identification was given.
    #[error("no identification to design from")]
    Nothing,
    /// The base `[controller]` is not one.
    #[error("the crane's [controller]: {0}")]
    Base(String),
    /// b(l) l is negative: the couple turns the container the wrong way.
    #[error("b(l) l = {value:.4} at {rope_length_m} m is negative: the couple turns the container the wrong way (a drive's polarity or the couple's sign wired the wrong way round): check the wiring (rtg-commission check) before any closed loop")]
    WrongSign {
        /// The identified b(l) l.
        value: f64,
        /// The test's rope length.
        rope_length_m: f64,
    },
    /// The tests disagree on b(l) l: b is not proportional to 1 / l.
    #[error("b(l) l differs between the rope lengths tested: {0} (b is not proportional to 1 / l: a rope geometry the model does not have, or a test to repeat)")]
    Inconsistent(String),
    /// A law is not certified on the identified model.
    #[error("{law}: {reason}")]
    Uncertified {
        /// The law.
        law: &'static str,
        /// The controller's reason, naming the key.
        reason: String,
    },
}

/// A law's closed loop, predicted by simulation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Prediction {
    /// Settling time into the band, s (None: not in the band at the end).
    pub settling_time_s: Option<f64>,
    /// The largest excursion past zero, opposite the initial twist, deg.
    pub overshoot_deg: f64,
    /// The largest |u| commanded, m.
    pub max_abs_u_m: f64,
}

/// One law's design and predictions.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LawDesign {
    /// The law's key.
    pub law: &'static str,
    /// On the identified model.
    pub nominal: Prediction,
    /// The slowest corner of the identified box (None: a corner where it
    /// does not settle).
    pub worst_corner_settling_time_s: Option<f64>,
    /// Corners where it does not settle within the simulated time.
    pub corners_unsettled: usize,
}

/// The configuration and what it predicts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Designed {
    /// The `[controller]` table with the identified model and the preset's
    /// margins (write it as TOML).
    #[serde(skip)]
    pub controller: toml::Table,
    /// The preset.
    pub preset: Preset,
    /// The stiffness the laws were designed with, s^-2: the identified one,
    /// or 0 (eq. 21's form) when no law is certified with it (`note`).
    pub model_stiffness_s2: f64,
    /// What the design chose that the user should know.
    pub note: Option<String>,
    /// The identified model used: stiffness s^-2, damping s^-1, b(l) l.
    pub stiffness_s2: Estimate,
    /// Damping, s^-1.
    pub damping_s1: Estimate,
    /// b(l) l.
    pub authority_times_rope_length: Estimate,
    /// The actuator bandwidth from the identified lag, rad/s (None: ideal).
    pub actuator_bandwidth_rad_s: Option<f64>,
    /// The settle band the predictions use, deg.
    pub settle_band_deg: f64,
    /// Every law's predictions.
    pub laws: Vec<LawDesign>,
}

/// The laws designed and predicted.
pub const LAWS: [LawName; 3] = [LawName::Lqr, LawName::Adaptive, LawName::Irl];

/// Designs from `found` (one per rope length tested) on the crane's
/// `[controller]` in `base` (a table holding a `controller` section).
/// `speed_limit_m_s`: the trolleys' speed limit as the drives are set (no
/// test identifies it; the predictions move the couple no faster).
pub fn design(
    found: &[Identification],
    base: &toml::Table,
    preset: Preset,
    settle_band_deg: f64,
    speed_limit_m_s: Option<f64>,
) -> Result<Designed, DesignError> {
    if found.is_empty() {
        return Err(DesignError::Nothing);
    }
    for f in found {
        if f.authority.value <= 0.0 {
            return Err(DesignError::WrongSign {
                value: f.authority.value * f.rope_length_m,
                rope_length_m: f.rope_length_m,
            });
        }
    }
    let base_config =
        ControllerConfig::from_table(base).map_err(|e| DesignError::Base(e.to_string()))?;
    let l0 = base_config.model.rope_length_m;
    let bl = combine(found.iter().map(|f| Estimate {
        value: f.authority.value * f.rope_length_m,
        half_width_95: f.authority.half_width_95 * f.rope_length_m,
    }))?;
    let nearest = found
        .iter()
        .min_by(|a, b| {
            (a.rope_length_m - l0)
                .abs()
                .total_cmp(&(b.rope_length_m - l0).abs())
        })
        .expect("found is not empty");
    let stiffness = nearest.stiffness_s2;
    let damping = nearest.damping_s1;
    // The corners' stiffness spans every test's interval.
    let stiffness_range = found.iter().fold(
        (
            stiffness.value - stiffness.half_width_95,
            stiffness.value + stiffness.half_width_95,
        ),
        |(lo, hi), f| {
            (
                lo.min(f.stiffness_s2.value - f.stiffness_s2.half_width_95),
                hi.max(f.stiffness_s2.value + f.stiffness_s2.half_width_95),
            )
        },
    );
    let actuator_bandwidth_rad_s = nearest
        .actuator
        .map(|a| a.time_constant_s.value)
        .filter(|tau| *tau > 1e-6)
        .map(|tau| 1.0 / tau);

    // The configuration with `model_stiffness` in its model, checked: it
    // loads (the certified gain set of every law) and each law builds.
    let configure = |model_stiffness: f64| -> Result<(toml::Table, ControllerConfig), DesignError> {
        let mut table = base.clone();
        let controller = table
            .get_mut("controller")
            .and_then(|c| c.as_table_mut())
            .ok_or_else(|| DesignError::Base("no [controller] section".into()))?;
        let mut model = toml::Table::new();
        model.insert("rope_length_m".into(), l0.into());
        if let Some([lo, hi]) = base_config.model.rope_length_range_m {
            model.insert(
                "rope_length_range_m".into(),
                toml::Value::Array(vec![lo.into(), hi.into()]),
            );
        }
        model.insert("stiffness_s2".into(), model_stiffness.into());
        model.insert("damping_s1".into(), damping.value.max(0.0).into());
        model.insert("authority_times_rope_length".into(), bl.value.into());
        if let Some(w) = actuator_bandwidth_rad_s {
            model.insert("actuator_bandwidth_rad_s".into(), w.into());
        }
        if let Some(w) = base_config.model.rate_filter_bandwidth_rad_s {
            model.insert("rate_filter_bandwidth_rad_s".into(), w.into());
        }
        controller.insert("model".into(), model.into());
        let (gain_margin, phase_margin_deg) = preset.margins();
        let mut margins = toml::Table::new();
        margins.insert("gain_margin".into(), gain_margin.into());
        margins.insert("phase_margin_deg".into(), phase_margin_deg.into());
        margins.insert(
            "extra_delay_s".into(),
            base_config.margins.extra_delay_s.into(),
        );
        controller.insert("margins".into(), margins.into());
        let controller = controller.clone();
        let config =
            ControllerConfig::from_table(&table).map_err(|e| DesignError::Uncertified {
                law: "the certified gain set",
                reason: e.to_string(),
            })?;
        for law in LAWS {
            let mut c = config.clone();
            c.law = law;
            CraneController::new(1, &c).map_err(|e| DesignError::Uncertified {
                law: law.key(),
                reason: e.to_string(),
            })?;
        }
        Ok((controller, config))
    };
    // The adaptive laws match a reference model (eq. 22) with positive
    // gains (controller/src/certified.rs): a crane whose own gravity
    // stiffness is above the reference's omega_m^2 (the lab rig: 19.7 s^-2
    // against 12) has no such gain on its identified model. The design
    // then takes eq. 21's form, the stiffness left out as the paper leaves
    // it (the crane's own adds to what the law supplies), and says so; the
    // predictions below run on the identified crane, stiffness included.
    let identified_stiffness = stiffness.value.max(0.0);
    let (controller, designed, model_stiffness_s2, note) = match configure(identified_stiffness) {
        Ok((t, c)) => (t, c, identified_stiffness, None),
        Err(first) if identified_stiffness > 0.0 => match configure(0.0) {
            Ok((t, c)) => (
                t,
                c,
                0.0,
                Some(format!(
                    "designed without the identified stiffness {identified_stiffness:.4} s^-2 (eq. 21's form): with it, {first}"
                )),
            ),
            Err(_) => return Err(first),
        },
        Err(first) => return Err(first),
    };
    let nominal_plant = Plant {
        stiffness_s2: stiffness.value.max(0.0),
        damping_s1: damping.value.max(0.0),
        authority_times_rope_length: bl.value,
        actuator_time_constant_s: actuator_bandwidth_rad_s.map_or(0.0, |w| 1.0 / w),
        speed_limit_m_s: speed_limit_m_s.unwrap_or(f64::INFINITY),
        rope_length_m: l0,
        delay_samples: nearest.actuator.map_or(0, |a| a.delay_samples),
        rate_bandwidth_rad_s: None,
    };
    let mut laws = Vec::new();
    for law in LAWS {
        let mut config = designed.clone();
        config.law = law;
        let nominal = predict(&config, &nominal_plant, settle_band_deg);
        let mut worst: Option<f64> = Some(0.0);
        let mut unsettled = 0;
        for s in [stiffness_range.0.max(0.0), stiffness_range.1] {
            for c in [
                damping.value - damping.half_width_95,
                damping.value + damping.half_width_95,
            ] {
                for b in [bl.value - bl.half_width_95, bl.value + bl.half_width_95] {
                    let corner = Plant {
                        stiffness_s2: s,
                        damping_s1: c.max(0.0),
                        authority_times_rope_length: b,
                        ..nominal_plant
                    };
                    match predict(&config, &corner, settle_band_deg).settling_time_s {
                        Some(t) => worst = worst.map(|w| w.max(t)),
                        None => {
                            unsettled += 1;
                            worst = None;
                        }
                    }
                }
            }
        }
        laws.push(LawDesign {
            law: law.key(),
            nominal,
            worst_corner_settling_time_s: worst,
            corners_unsettled: unsettled,
        });
    }
    Ok(Designed {
        controller,
        preset,
        model_stiffness_s2,
        note,
        stiffness_s2: stiffness,
        damping_s1: damping,
        authority_times_rope_length: bl,
        actuator_bandwidth_rad_s,
        settle_band_deg,
        laws,
    })
}

/// Inverse-variance weighted mean of several estimates of one quantity;
/// refused when one lies outside the others' combined interval.
fn combine(estimates: impl Iterator<Item = Estimate>) -> Result<Estimate, DesignError> {
    let all: Vec<Estimate> = estimates.collect();
    let weight = |e: &Estimate| 1.0 / (e.half_width_95 / 1.96).powi(2).max(1e-300);
    let total: f64 = all.iter().map(weight).sum();
    let mean = all.iter().map(|e| weight(e) * e.value).sum::<f64>() / total;
    let combined = Estimate {
        value: mean,
        half_width_95: 1.96 / total.sqrt(),
    };
    // Each test within its own interval (and 1 % for what the linear model
    // leaves out) of the combined value.
    if let Some(off) = all.iter().find(|e| {
        (e.value - mean).abs() > e.half_width_95 + combined.half_width_95 + 0.01 * mean.abs()
    }) {
        return Err(DesignError::Inconsistent(format!(
            "{:.4} +- {:.4} against the combined {:.4} +- {:.4}",
            off.value, off.half_width_95, mean, combined.half_width_95
        )));
    }
    Ok(combined)
}

/// The identified plant a prediction runs on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Plant {
    pub(crate) stiffness_s2: f64,
    pub(crate) damping_s1: f64,
    pub(crate) authority_times_rope_length: f64,
    pub(crate) actuator_time_constant_s: f64,
    pub(crate) speed_limit_m_s: f64,
    pub(crate) rope_length_m: f64,
    /// Whole periods a command waits beyond the one every command waits
    /// (the identified lag's delay).
    pub(crate) delay_samples: u32,
    /// The plant edge's rate tracker the law is fed through, rad/s (the
    /// gateway's `rate_bandwidth_rad_s`; None: the true rate).
    pub(crate) rate_bandwidth_rad_s: Option<f64>,
}

impl Plant {
    /// The crane of one identification, at its rope length.
    pub(crate) fn identified(found: &Identification, speed_limit_m_s: Option<f64>) -> Self {
        Plant {
            stiffness_s2: found.stiffness_s2.value.max(0.0),
            damping_s1: found.damping_s1.value.max(0.0),
            authority_times_rope_length: found.authority.value * found.rope_length_m,
            actuator_time_constant_s: found
                .actuator
                .map_or(0.0, |a| a.time_constant_s.value.max(0.0)),
            speed_limit_m_s: speed_limit_m_s.unwrap_or(f64::INFINITY),
            rope_length_m: found.rope_length_m,
            delay_samples: found.actuator.map_or(0, |a| a.delay_samples),
            rate_bandwidth_rad_s: None,
        }
    }
}

/// The law of `config` in closed loop on `plant` from the design twist at
/// rest, for 60 s or 20 of the plant's periods, whichever is longer.
fn predict(config: &ControllerConfig, plant: &Plant, band_deg: f64) -> Prediction {
    let period = config.nominal_period_s;
    let omega = plant.stiffness_s2.sqrt();
    let duration = if omega > 0.0 {
        (20.0 * 2.0 * std::f64::consts::PI / omega).clamp(60.0, 600.0)
    } else {
        60.0
    };
    let n = (duration / period).round() as u64;
    let phi0 = config.design_twist_deg.to_radians();
    let Some(run) = closed_loop(config, plant, [phi0, 0.0, 0.0], n) else {
        return Prediction {
            settling_time_s: None,
            overshoot_deg: f64::NAN,
            max_abs_u_m: f64::NAN,
        };
    };
    let twist: Vec<f64> = run.iter().map(|(phi, _)| *phi).collect();
    let (settling_time_s, overshoot_deg) = response(&twist, period, band_deg);
    Prediction {
        settling_time_s,
        overshoot_deg,
        max_abs_u_m: run.iter().fold(0.0, |m, (_, u)| m.max(u.abs())),
    }
}

/// A twist response sampled every `period` s: its settling time into the
/// band (None: outside it at the end) and its largest excursion past zero
/// opposite its first value, deg.
pub(crate) fn response(twist_rad: &[f64], period: f64, band_deg: f64) -> (Option<f64>, f64) {
    let band = band_deg.to_radians();
    let sign = twist_rad.first().map_or(1.0, |phi| phi.signum());
    let last_out = twist_rad.iter().rposition(|phi| phi.abs() > band);
    let settled = twist_rad
        .last()
        .is_some_and(|phi| phi.is_finite() && phi.abs() <= band);
    let overshoot = twist_rad
        .iter()
        .filter(|phi| phi.is_finite())
        .fold(0.0f64, |m, phi| m.max(-sign * phi));
    (
        settled.then(|| last_out.map_or(0.0, |k| (k + 1) as f64 * period)),
        overshoot.to_degrees(),
    )
}

/// The law of `config` in closed loop on `plant` from `x0` (twist rad,
/// rate rad/s, couple m) for `n` periods: each sample's twist and the
/// couple commanded for it (None: the law cannot be built). RK4 at a tenth
/// of the control period, the command held over each period (as the
/// drives hold it) after the plant's delay, the rate measured through the
/// plant edge's tracker when the plant has one (its filtered angle is then
/// the twist returned, as the edge publishes it), else the true rate.
pub(crate) fn closed_loop(
    config: &ControllerConfig,
    plant: &Plant,
    x0: [f64; 3],
    n: u64,
) -> Option<Vec<(f64, f64)>> {
    let period = config.nominal_period_s;
    let mut controller = CraneController::new(1, config).ok()?;
    let b = plant.authority_times_rope_length / plant.rope_length_m;
    let tau = plant.actuator_time_constant_s;
    let v = plant.speed_limit_m_s;
    let f = |x: [f64; 3], u: f64| {
        let couple_rate = if tau > 0.0 {
            ((u - x[2]) / tau).clamp(-v, v)
        } else {
            0.0
        };
        [
            x[1],
            -plant.stiffness_s2 * x[0] - plant.damping_s1 * x[1] + b * x[2],
            couple_rate,
        ]
    };
    let mut x = x0;
    let mut out = Vec::with_capacity(n as usize + 1);
    // The commands on their way: the couple stood at x0's before.
    let mut pending: std::collections::VecDeque<f64> =
        std::iter::repeat_n(x0[2], plant.delay_samples as usize).collect();
    let mut tracker = plant.rate_bandwidth_rad_s.map(|w| {
        let mut t = plant_edge::rate_estimator::RateEstimator::new(w, period);
        t.reset(x0[0], x0[1]);
        t
    });
    for k in 0..=n {
        let t = k as f64 * period;
        let (angle, rate, status) = match tracker.as_mut() {
            // The tracker was primed with x0 itself.
            Some(t) if k > 0 => {
                let (angle, rate) = t.update(x[0]);
                (angle, rate, protocol::StatusBits::empty())
            }
            _ => (x[0], x[1], protocol::StatusBits::TRUE_RATE),
        };
        if k == n || !x[0].is_finite() {
            out.push((angle, 0.0));
            break;
        }
        let sample = protocol::StateSample {
            crane_id: 1,
            seq: k,
            sample_time_ns: (t * 1e9).round() as u64,
            publish_unix_ns: 0,
            twist_angle_rad: angle,
            twist_rate_rad_s: rate,
            rope_length_m: plant.rope_length_m,
            skew_position_1_m: x[2],
            skew_position_2_m: -x[2],
            status,
        };
        let u = match controller.on_sample(&sample, 0) {
            Ok(step) => step.command.skew_displacement_m,
            Err(_) => 0.0,
        };
        out.push((angle, u));
        pending.push_back(u);
        let u = pending.pop_front().unwrap_or(u);
        if tau <= 0.0 {
            // An ideal servo is where it is told, as fast as it may go.
            x[2] += (u - x[2]).clamp(-v * period, v * period);
        }
        let h = period / 10.0;
        for _ in 0..10 {
            let k1 = f(x, u);
            let k2 = f(std::array::from_fn(|i| x[i] + 0.5 * h * k1[i]), u);
            let k3 = f(std::array::from_fn(|i| x[i] + 0.5 * h * k2[i]), u);
            let k4 = f(std::array::from_fn(|i| x[i] + h * k3[i]), u);
            x = std::array::from_fn(|i| {
                x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            });
        }
    }
    Some(out)
}
