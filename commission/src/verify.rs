//! Verify (issue 31, item 6): a closed-loop release on the crane against
//! the design's prediction.
//!
//! The release is an operator's twist test with `--release`
//! ([`AfterExcitation::ClosedLoop`]): the gateway's excitation leaves a
//! twist, then hands the couple to the controller running the designed
//! configuration, under the test's abort bound and growth check. The
//! prediction starts where the crane stood at the hand-over (its measured
//! twist, its rate from the twist's central difference, the couple the
//! drives reported) and runs the same law, freshly built from the same
//! configuration, on the identified model with its delay, fed through the
//! gateway's rate tracker as the live law was. Reported: both responses'
//! settling time into the band and overshoot, the difference between the
//! two twists (RMS and largest), and the acceptance a terminal's
//! specification asks: the measured twist inside the band within the
//! predicted time (10 % and one period of slack) and its overshoot within
//! 0.1 deg of the predicted one.
//!
//! The live controller had been running through the excitation (its
//! commands refused), so an adaptive law's state at the hand-over is not
//! the fresh one the prediction starts from: for LQR the two are the same
//! law; for the adaptive laws the difference shows in the report.

use serde::Serialize;

use controller::ControllerConfig;
use protocol::twist_test::{AfterExcitation, TwistTest};

use crate::design::{closed_loop, response, Plant};
use crate::identify::{Identification, Trace};

/// Slack on the predicted settling time: 10 %, and one period.
pub const SETTLING_SLACK: f64 = 0.10;

/// Slack on the predicted overshoot, deg.
pub const OVERSHOOT_SLACK_DEG: f64 = 0.1;

/// Why a record cannot verify a design.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VerifyError {
    /// The test was a free decay: nothing closed the loop.
    #[error(
        "the record's test is a free decay: a verification is a release, `rtg-ctl test --release`"
    )]
    NotARelease,
    /// The test ended before the hand-over, or right at it.
    #[error("the test's record ends {0} samples after the hand-over: too short to judge")]
    TooShort(usize),
    /// The law cannot be built from the configuration.
    #[error("the configuration's law cannot be built: {0}")]
    Law(String),
}

/// A response's figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Response {
    /// Settling time into the band after the hand-over, s (None: outside
    /// it at the end).
    pub settling_time_s: Option<f64>,
    /// The largest excursion past zero, opposite the twist at the
    /// hand-over, deg.
    pub overshoot_deg: f64,
}

/// A release measured against its prediction.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verification {
    /// The law.
    pub law: &'static str,
    /// The settle band, deg.
    pub settle_band_deg: f64,
    /// The twist at the hand-over, deg.
    pub twist_at_release_deg: f64,
    /// Measured on the crane.
    pub measured: Response,
    /// Predicted on the identified model.
    pub predicted: Response,
    /// RMS of measured minus predicted twist over the release, deg.
    pub rms_difference_deg: f64,
    /// The largest |measured - predicted|, deg.
    pub largest_difference_deg: f64,
    /// The acceptance: inside the band within the predicted time, and the
    /// overshoot within the predicted one.
    pub accepted: bool,
    /// The acceptance in words.
    pub verdict: String,
    /// Time since the hand-over, s; measured and predicted twist, deg.
    #[serde(skip)]
    pub series: Vec<(f64, f64, f64)>,
}

/// Verifies the release of `trace` (the record's twist test `test`) with
/// `config`'s law against its prediction on `found`, the identification at
/// the release's rope length: the trolleys no faster than the speed limit,
/// the law fed through the gateway's rate tracker of that bandwidth (its
/// `rate_bandwidth_rad_s`; None: the true rate).
pub fn verify(
    trace: &Trace,
    test: &TwistTest,
    found: &Identification,
    config: &ControllerConfig,
    settle_band_deg: f64,
    (speed_limit_m_s, rate_bandwidth_rad_s): (Option<f64>, Option<f64>),
) -> Result<Verification, VerifyError> {
    if test.after != AfterExcitation::ClosedLoop {
        return Err(VerifyError::NotARelease);
    }
    let period = trace.sample_period_s;
    let at = (test.excite_s() / period).round() as usize;
    let measured_rad = trace.twist_angle_rad.get(at..).unwrap_or(&[]);
    if measured_rad.len() < 10 || at == 0 {
        return Err(VerifyError::TooShort(measured_rad.len()));
    }
    let twist = &trace.twist_angle_rad;
    let rate = (twist[at + 1] - twist[at - 1]) / (2.0 * period);
    let x0 = [twist[at], rate, trace.couple_m[at]];
    let plant = Plant {
        rate_bandwidth_rad_s,
        ..Plant::identified(found, speed_limit_m_s)
    };
    let n = (measured_rad.len() - 1) as u64;
    let predicted: Vec<f64> = closed_loop(config, &plant, x0, n)
        .ok_or_else(|| VerifyError::Law(config.law.key().to_owned()))?
        .into_iter()
        .map(|(phi, _)| phi)
        .collect();
    let (m_settle, m_over) = response(measured_rad, period, settle_band_deg);
    let (p_settle, p_over) = response(&predicted, period, settle_band_deg);
    let differences: Vec<f64> = measured_rad
        .iter()
        .zip(&predicted)
        .map(|(m, p)| (m - p).to_degrees())
        .collect();
    let rms = (differences.iter().map(|d| d * d).sum::<f64>() / differences.len() as f64).sqrt();
    let largest = differences.iter().fold(0.0f64, |m, d| m.max(d.abs()));
    let (accepted, verdict) = match (m_settle, p_settle) {
        (Some(m), Some(p)) if m <= p * (1.0 + SETTLING_SLACK) + period => {
            if m_over <= p_over + OVERSHOOT_SLACK_DEG {
                (true, format!("accepted: inside ±{settle_band_deg} deg after {m:.2} s (predicted {p:.2} s), overshoot {m_over:.3} deg (predicted {p_over:.3})"))
            } else {
                (false, format!("refused: the overshoot {m_over:.3} deg is more than the predicted {p_over:.3} deg + {OVERSHOOT_SLACK_DEG}"))
            }
        }
        (Some(m), Some(p)) => (
            false,
            format!("refused: inside the band after {m:.2} s, later than the predicted {p:.2} s + {:.0} %", SETTLING_SLACK * 100.0),
        ),
        (None, _) => (false, format!("refused: the twist is not inside ±{settle_band_deg} deg at the test's end")),
        (Some(_), None) => (false, "refused: the prediction does not settle within the test: observe longer, or the design does not hold".to_owned()),
    };
    Ok(Verification {
        law: config.law.key(),
        settle_band_deg,
        twist_at_release_deg: twist[at].to_degrees(),
        measured: Response {
            settling_time_s: m_settle,
            overshoot_deg: m_over,
        },
        predicted: Response {
            settling_time_s: p_settle,
            overshoot_deg: p_over,
        },
        rms_difference_deg: rms,
        largest_difference_deg: largest,
        accepted,
        verdict,
        series: measured_rad
            .iter()
            .zip(&predicted)
            .enumerate()
            .map(|(k, (m, p))| (k as f64 * period, m.to_degrees(), p.to_degrees()))
            .collect(),
    })
}
