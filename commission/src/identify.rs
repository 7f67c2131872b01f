//! The twist model identified from one test at a steady rope length.
//!
//! The model is the linear twist of the paper's eq. 17 / 21 with the
//! stiffness left free, so that the data say which model they support
//! (eq. 21's k_l / J_z, about zero, or the physical suspension's gravity
//! stiffness 3 g / l with ropes at the corners, plant-sim's [`suspension`]):
//!
//! ```text
//! phi'' = -stiffness phi - damping phi' + authority u,   u = (x_s1 - x_s2) / 2
//! ```
//!
//! with `stiffness` = k / J_z (s^-2), `damping` = (k_c a / 2) / J_z (s^-1)
//! and `authority` = b(l) = M g a / (2 l J_z) = 6 g a / (l (a^2 + b^2))
//! (rad s^-2 per m of couple): the identifiable products (the mass cancels
//! from b(l), so it cannot be measured from the twist). The input is the
//! couple the drives measured, held over each sample period at the mean of
//! its two ends (an ideal servo is where the command says from the period's
//! start, a lagging one moves across it; the mean is right to first order
//! in both); the actuator's lag is fitted apart, from the commanded couple
//! to the measured one.
//!
//! The fit is an output-error one, as MATLAB's `oe` and `compare` mean it:
//! the parameters and the initial state minimise the error of the model's
//! *simulation* (exact zero-order-hold discretisation) against the measured
//! angle, not of a one-step prediction, so encoder noise and quantization
//! do not bias them; started from the best of an ARX fit and a grid of
//! periods ([`initial_guess`] says why), refined by Levenberg-Marquardt. The 95 % intervals are the Gauss approximation
//! (the parameter covariance sigma^2 (J^T J)^-1 of the last step, MATLAB's
//! `getcov`). The first `1 - validation_fraction` of the test is fitted;
//! the rest is predicted by simulation from the fitted state and reported as
//! MATLAB's fit % = (1 - NRMSE) x 100. The residuals are tested as `resid`
//! does (autocorrelation at lags 1..25, cross-correlation with the input at
//! lags -25..25, against the 99 % band 2.58 / sqrt(N)). And the answer is
//! refused, naming why, when the test could not tell the parameters apart:
//! a twist of too few encoder steps, fewer than two periods of an
//! oscillating crane, an interval wider than asked, two parameters whose
//! estimates are nearly one.
//!
//! [`suspension`]: https://docs.rs/rtg-plant-sim (plant-sim/src/suspension.rs)

use nalgebra::{DMatrix, DVector, Matrix3, Vector2};
use serde::{Deserialize, Serialize};

/// A test to identify from: one sample per period.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// The sample period, s.
    pub sample_period_s: f64,
    /// The measured twist angle, rad.
    pub twist_angle_rad: Vec<f64>,
    /// The couple the drives measured, (x_s1 - x_s2) / 2, m.
    pub couple_m: Vec<f64>,
    /// The couple commanded for the period after each sample, m (none:
    /// the lag is not fitted).
    pub commanded_m: Option<Vec<f64>>,
    /// The rope length, m.
    pub rope_length_m: Vec<f64>,
}

/// What the identification is told besides the data.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Options {
    /// The share of the test kept for validation (its end), 0..1.
    pub validation_fraction: f64,
    /// The twist encoder's step, rad (None: the smallest step in the data).
    pub encoder_resolution_rad: Option<f64>,
    /// The widest 95 % interval accepted, relative to the value (the
    /// stiffness: to its value or to the test's frequency resolution
    /// (2 pi / duration)^2, whichever is larger).
    pub max_relative_half_width: f64,
    /// The rope is steady when it varies less than this, m.
    pub rope_tolerance_m: f64,
    /// The least twist range, in encoder steps (or noise deviations).
    pub min_twist_steps: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            validation_fraction: 1.0 / 3.0,
            encoder_resolution_rad: None,
            max_relative_half_width: 0.05,
            rope_tolerance_m: 0.01,
            min_twist_steps: 20.0,
        }
    }
}

/// Why a test gives no answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    /// The trace's columns differ in length, or it is too short.
    #[error("the test has {samples} samples: at least {needed} are needed ({why})")]
    TooShort {
        /// Samples in the test.
        samples: usize,
        /// Samples needed.
        needed: usize,
        /// What for.
        why: &'static str,
    },
    /// A column holds a value that is not a number.
    #[error("sample {index} of the {column} is not finite")]
    NotFinite {
        /// The column.
        column: &'static str,
        /// The sample.
        index: usize,
    },
    /// The rope length changed during the test: b(l) and the frequency
    /// depend on it.
    #[error("the rope length varied from {min_m:.3} m to {max_m:.3} m during the test (more than {tolerance_m} m): test at a steady rope length")]
    RopeNotSteady {
        /// Shortest, m.
        min_m: f64,
        /// Longest, m.
        max_m: f64,
        /// The tolerance, m.
        tolerance_m: f64,
    },
    /// The test could not tell the parameters apart.
    #[error("the test was not enough to identify the twist: {0}")]
    NotExcited(String),
    /// The fit did not converge to finite values.
    #[error("the fit failed: {0}")]
    FitFailed(String),
}

/// An estimate with its 95 % interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// The value.
    pub value: f64,
    /// Half the 95 % interval (1.96 standard deviations).
    pub half_width_95: f64,
}

impl Estimate {
    /// Whether `x` lies in the 95 % interval.
    pub fn contains(&self, x: f64) -> bool {
        (x - self.value).abs() <= self.half_width_95
    }

    fn relative(&self) -> f64 {
        self.half_width_95 / self.value.abs().max(f64::MIN_POSITIVE)
    }
}

/// A residual test against its 99 % band.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorrelationTest {
    /// The largest normalised correlation over the lags tested.
    pub largest: f64,
    /// Its lag, samples.
    pub at_lag: i32,
    /// The band, 2.58 / sqrt(N).
    pub band: f64,
    /// Whether every lag is inside the band.
    pub passed: bool,
}

/// Which stiffness the data support.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum StiffnessModel {
    /// No stiffness to speak of: the paper's eq. 21 (k_l / J_z ~ 0).
    Paper,
    /// The gravity stiffness of ropes at the corners, 3 g / l.
    GravityAtCorners,
    /// Neither lies in the interval: a suspension of another geometry.
    Other,
}

/// The actuator's lag: the measured couple as a first-order lag of the
/// commanded one, x[k+1] = alpha x[k] + (1 - alpha) u[k - delay].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActuatorLag {
    /// The time constant, s (0: the couple is where it was commanded one
    /// period later, an ideal servo).
    pub time_constant_s: Estimate,
    /// Whole sample periods between a command and its first effect,
    /// beyond the one every command waits.
    pub delay_samples: u32,
    /// The fit of the measured couple, %.
    pub fit_percent: f64,
}

/// What one test says of the crane.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Identification {
    /// The rope length of the test, m.
    pub rope_length_m: f64,
    /// Samples fitted, and samples kept for validation.
    pub samples_fitted: usize,
    /// Samples kept for validation.
    pub samples_validated: usize,
    /// stiffness = k / J_z, s^-2.
    pub stiffness_s2: Estimate,
    /// damping = (k_c a / 2) / J_z, s^-1.
    pub damping_s1: Estimate,
    /// b(l) = M g a / (2 l J_z), rad s^-2 per m of couple.
    pub authority: Estimate,
    /// The undamped twist period, s, when the crane oscillates.
    pub twist_period_s: Option<f64>,
    /// Which model the stiffness supports.
    pub stiffness_model: StiffnessModel,
    /// The actuator's lag, when the commands were recorded.
    pub actuator: Option<ActuatorLag>,
    /// The simulated model against the data it was not fitted on, %.
    pub validation_fit_percent: f64,
    /// The same on the fitted data, %.
    pub estimation_fit_percent: f64,
    /// The residuals' deviation, rad (the encoder's noise and steps).
    pub residual_std_rad: f64,
    /// The encoder step used by the excitation check, rad.
    pub encoder_resolution_rad: f64,
    /// Residual whiteness (`resid`'s autocorrelation test).
    pub whiteness: CorrelationTest,
    /// Residual-input independence (`resid`'s cross-correlation test).
    pub independence: CorrelationTest,
    /// The largest correlation between two of the three estimates.
    pub largest_parameter_correlation: f64,
    /// The fitted initial angle and rate (rad, rad/s).
    pub initial_state: [f64; 2],
}

impl Identification {
    /// Whether the residual tests passed: the model explains the data up to
    /// white noise independent of the input (a gust during the test, an
    /// unmodelled mode or a nonlinearity fail them).
    pub fn residuals_pass(&self) -> bool {
        self.whiteness.passed && self.independence.passed
    }
}

const LAGS: i32 = 25;
/// The 99 % band of `resid` for N samples: 2.58 / sqrt(N).
const BAND_99: f64 = 2.58;

/// The twist model of `trace`, or why the test does not give one.
pub fn identify(trace: &Trace, options: &Options) -> Result<Identification, IdentifyError> {
    let n = checked_len(trace)?;
    let rope_length_m = steady_rope(trace, options)?;
    let t = trace.sample_period_s;
    let lag = trace
        .commanded_m
        .as_ref()
        .and_then(|u| actuator_lag(u, &trace.couple_m, t).map(|l| (l, u.as_slice())));
    let input = held_input(&trace.couple_m, lag.as_ref());
    let y = &trace.twist_angle_rad;
    let n_fit = ((n as f64) * (1.0 - options.validation_fraction)).round() as usize;
    let n_fit = n_fit.clamp(2, n);
    if n_fit < 50 {
        return Err(IdentifyError::TooShort {
            samples: n,
            needed: (50.0 / (1.0 - options.validation_fraction)).ceil() as usize,
            why: "50 fitted samples",
        });
    }
    let resolution = options
        .encoder_resolution_rad
        .unwrap_or_else(|| smallest_step(&y[..n_fit]));
    let range = y[..n_fit].iter().fold(f64::NEG_INFINITY, |m, v| m.max(*v))
        - y[..n_fit].iter().fold(f64::INFINITY, |m, v| m.min(*v));

    // Too few encoder steps for any fit: said before one is tried.
    if range < options.min_twist_steps * resolution {
        return Err(not_enough_steps(range, resolution, options));
    }
    let initial = initial_guess(&y[..n_fit], &input[..n_fit], t);
    let theta = levenberg_marquardt(&y[..n_fit], &input[..n_fit], t, initial)?;
    let simulated = simulate(&theta, &input, t);
    let residuals: Vec<f64> = y[..n_fit]
        .iter()
        .zip(&simulated)
        .map(|(a, b)| a - b)
        .collect();
    let dof = (n_fit - theta.len()) as f64;
    let sse: f64 = residuals.iter().map(|r| r * r).sum();
    let sigma2 = sse / dof;
    let jac = jacobian(&theta, &input[..n_fit], t);
    let information = jac.transpose() * &jac;
    let covariance = information
        .clone()
        .try_inverse()
        .ok_or_else(|| {
            IdentifyError::NotExcited(
                "the parameters' information matrix is singular: the test moved the twist along too few directions (a longer or richer excitation)".into(),
            )
        })?
        * sigma2;
    let estimate = |i: usize| Estimate {
        value: theta[i],
        half_width_95: 1.96 * covariance[(i, i)].max(0.0).sqrt(),
    };
    let (stiffness, damping, authority) = (estimate(0), estimate(1), estimate(2));
    let noise = sigma2.sqrt();

    // The excitation check.
    let q = resolution.max(noise);
    if range < options.min_twist_steps * q {
        return Err(not_enough_steps(range, q, options));
    }
    let duration = n_fit as f64 * t;
    let oscillation = stiffness.value - damping.value * damping.value / 4.0;
    // The slowest oscillation a test of this length resolves, s^-2: one
    // period over the whole fitted part. A stiffness below it, or one the
    // interval cannot tell from zero (the paper's eq. 21), has no period
    // the test must span.
    let frequency_resolution = (2.0 * std::f64::consts::PI / duration).powi(2);
    let oscillates =
        oscillation > frequency_resolution && stiffness.value - stiffness.half_width_95 > 0.0;
    let twist_period_s = oscillates.then(|| 2.0 * std::f64::consts::PI / oscillation.sqrt());
    if let Some(period) = twist_period_s {
        if duration < 2.0 * period {
            return Err(IdentifyError::NotExcited(format!(
                "the fitted part lasted {duration:.1} s, less than two twist periods ({period:.2} s each): a longer test"
            )));
        }
    }
    let max = options.max_relative_half_width;
    if authority.relative() > max {
        return Err(IdentifyError::NotExcited(format!(
            "b(l) = {:.4} +- {:.4} (95 %): wider than {:.0} % (a larger or longer excitation)",
            authority.value,
            authority.half_width_95,
            max * 100.0
        )));
    }
    if stiffness.half_width_95 > max * stiffness.value.abs().max(frequency_resolution) {
        return Err(IdentifyError::NotExcited(format!(
            "the stiffness {:.4} +- {:.4} s^-2 (95 %) is not resolved to {:.0} % (a longer test)",
            stiffness.value,
            stiffness.half_width_95,
            max * 100.0
        )));
    }
    let names = ["stiffness", "damping", "b(l)"];
    let mut largest_correlation: f64 = 0.0;
    for i in 0..3 {
        for j in (i + 1)..3 {
            let rho = covariance[(i, j)] / (covariance[(i, i)] * covariance[(j, j)]).sqrt();
            largest_correlation = largest_correlation.max(rho.abs());
            if rho.abs() > 0.999 {
                return Err(IdentifyError::NotExcited(format!(
                    "the {} and {} estimates are {rho:.4} correlated: the test cannot tell them apart (another excitation: a chirp or PRBS instead of a step)",
                    names[i], names[j]
                )));
            }
        }
    }

    let gravity = 3.0 * 9.81 / rope_length_m;
    let stiffness_model = if stiffness.contains(0.0) || stiffness.value.abs() < frequency_resolution
    {
        StiffnessModel::Paper
    } else if (stiffness.value - gravity).abs() <= stiffness.half_width_95.max(0.02 * gravity) {
        StiffnessModel::GravityAtCorners
    } else {
        StiffnessModel::Other
    };
    let n_val = n - n_fit;
    Ok(Identification {
        rope_length_m,
        samples_fitted: n_fit,
        samples_validated: n_val,
        stiffness_s2: stiffness,
        damping_s1: damping,
        authority,
        twist_period_s,
        stiffness_model,
        actuator: lag.map(|(l, _)| l.lag),
        validation_fit_percent: fit_percent(&y[n_fit..], &simulated[n_fit..]),
        estimation_fit_percent: fit_percent(&y[..n_fit], &simulated[..n_fit]),
        residual_std_rad: noise,
        encoder_resolution_rad: resolution,
        whiteness: autocorrelation_test(&residuals),
        independence: cross_correlation_test(&residuals, &input[..n_fit]),
        largest_parameter_correlation: largest_correlation,
        initial_state: [theta[3], theta[4]],
    })
}

fn not_enough_steps(range: f64, step: f64, options: &Options) -> IdentifyError {
    IdentifyError::NotExcited(format!(
        "the twist moved {range:.3e} rad over the fitted part, {:.1} encoder steps or noise deviations ({step:.2e} rad): at least {} are needed (a larger amplitude)",
        range / step,
        options.min_twist_steps
    ))
}

fn checked_len(trace: &Trace) -> Result<usize, IdentifyError> {
    let n = trace.twist_angle_rad.len();
    let same = trace.couple_m.len() == n
        && trace.rope_length_m.len() == n
        && trace.commanded_m.as_ref().is_none_or(|u| u.len() == n);
    if !same {
        return Err(IdentifyError::TooShort {
            samples: n.min(trace.couple_m.len()).min(trace.rope_length_m.len()),
            needed: n,
            why: "every column as long as the twist angle's",
        });
    }
    if !(trace.sample_period_s.is_finite() && trace.sample_period_s > 0.0) {
        return Err(IdentifyError::NotFinite {
            column: "sample period",
            index: 0,
        });
    }
    let columns: [(&'static str, &[f64]); 3] = [
        ("twist angle", &trace.twist_angle_rad),
        ("couple", &trace.couple_m),
        ("rope length", &trace.rope_length_m),
    ];
    for (column, values) in columns.into_iter().chain(
        trace
            .commanded_m
            .as_deref()
            .map(|u| ("commanded couple", u)),
    ) {
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(IdentifyError::NotFinite { column, index });
        }
    }
    Ok(n)
}

fn steady_rope(trace: &Trace, options: &Options) -> Result<f64, IdentifyError> {
    let l = &trace.rope_length_m;
    let min_m = l.iter().copied().fold(f64::INFINITY, f64::min);
    let max_m = l.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if max_m - min_m > options.rope_tolerance_m {
        return Err(IdentifyError::RopeNotSteady {
            min_m,
            max_m,
            tolerance_m: options.rope_tolerance_m,
        });
    }
    Ok(l.iter().sum::<f64>() / l.len().max(1) as f64)
}

/// The couple held over period k: its mean over the period. With the
/// commands and the fitted lag, the mean of the lag's path from x[k]
/// toward the command, u + (x[k] - u) (1 - alpha) tau / T (an ideal servo,
/// tau = 0: the commanded position, where the trolley is from the period's
/// start), kept between the period's two measured ends (a rate-limited
/// move is not a first-order lag); without them, the mean of the two ends.
fn held_input(couple: &[f64], lag: Option<&(FittedLag, &[f64])>) -> Vec<f64> {
    let n = couple.len();
    (0..n)
        .map(|k| {
            let (start, end) = (couple[k], couple[(k + 1).min(n - 1)]);
            match lag {
                Some((fitted, commanded)) if k >= fitted.lag.delay_samples as usize => {
                    let u = commanded[k - fitted.lag.delay_samples as usize];
                    let mean = u + (start - u) * fitted.mean_share;
                    mean.clamp(start.min(end), start.max(end))
                }
                _ => 0.5 * (start + end),
            }
        })
        .collect()
}

/// The smallest step between two distinct measured values: an encoder's
/// resolution (or, without quantization, a bound below the noise).
fn smallest_step(y: &[f64]) -> f64 {
    let mut sorted: Vec<f64> = y.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 1e-15)
        .fold(f64::INFINITY, f64::min)
        .min(1.0)
}

/// The exact zero-order-hold discretisation of the twist over one period.
fn discretise(
    stiffness: f64,
    damping: f64,
    authority: f64,
    t: f64,
) -> (nalgebra::Matrix2<f64>, Vector2<f64>) {
    let a = Matrix3::new(
        0.0, 1.0, 0.0, -stiffness, -damping, authority, 0.0, 0.0, 0.0,
    ) * t;
    let m = a.exp();
    (
        nalgebra::Matrix2::new(m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]),
        Vector2::new(m[(0, 2)], m[(1, 2)]),
    )
}

/// The model's angle at every sample, from its initial state (theta[3..5]).
fn simulate(theta: &[f64; 5], input: &[f64], t: f64) -> Vec<f64> {
    let (ad, bd) = discretise(theta[0], theta[1], theta[2], t);
    let mut x = Vector2::new(theta[3], theta[4]);
    let mut out = Vec::with_capacity(input.len());
    for u in input {
        out.push(x[0]);
        x = ad * x + bd * *u;
        if !x[0].is_finite() {
            x = Vector2::new(f64::NAN, f64::NAN);
        }
    }
    out
}

/// The simulation's error against `y`, and its sum of squares.
fn residuals(theta: &[f64; 5], y: &[f64], input: &[f64], t: f64) -> (Vec<f64>, f64) {
    let r: Vec<f64> = simulate(theta, input, t)
        .iter()
        .zip(y)
        .map(|(s, m)| m - s)
        .collect();
    let cost = r.iter().map(|e| e * e).sum::<f64>();
    (r, cost)
}

/// The sensitivity of the simulation to each parameter (central
/// differences, steps scaled to each parameter).
fn jacobian(theta: &[f64; 5], input: &[f64], t: f64) -> DMatrix<f64> {
    let n = input.len();
    let mut j = DMatrix::zeros(n, 5);
    for p in 0..5 {
        let h = 1e-6 * theta[p].abs().max(1e-3);
        let (mut up, mut down) = (*theta, *theta);
        up[p] += h;
        down[p] -= h;
        let (a, b) = (simulate(&up, input, t), simulate(&down, input, t));
        for k in 0..n {
            j[(k, p)] = (a[k] - b[k]) / (2.0 * h);
        }
    }
    j
}

/// A first guess. The simulation error of a lightly damped oscillator has
/// a minimum near every harmonic of its frequency, so a local fit must start
/// near the right one: the stiffness and damping of a least-squares
/// ARX(2, 2) fit's poles (biased by noise) compete with a grid of periods
/// (from four samples to the test's length, and none: the paper's model)
/// and damping ratios; for each, b(l) and the initial state are solved by
/// linear least squares (the simulation is linear in them), and the pair
/// with the least error wins.
fn initial_guess(y: &[f64], input: &[f64], t: f64) -> [f64; 5] {
    let n = y.len();
    let mut candidates = vec![arx_poles(y, input, t), (0.0, 0.0), (0.0, 0.1)];
    let duration = n as f64 * t;
    let (shortest, longest) = (4.0 * t, duration);
    let steps = 300;
    for i in 0..=steps {
        let period = shortest * (longest / shortest).powf(i as f64 / steps as f64);
        let omega = 2.0 * std::f64::consts::PI / period;
        for zeta in [0.001, 0.01, 0.05, 0.2] {
            candidates.push((omega * omega, 2.0 * zeta * omega));
        }
    }
    let rhs = DVector::from_column_slice(y);
    let mut best = ([0.0, 0.0, 0.0, y[0], 0.0], f64::INFINITY);
    for (stiffness, damping) in candidates {
        let basis = [
            simulate(&[stiffness, damping, 1.0, 0.0, 0.0], input, t),
            simulate(&[stiffness, damping, 0.0, 1.0, 0.0], input, t),
            simulate(&[stiffness, damping, 0.0, 0.0, 1.0], input, t),
        ];
        let m = DMatrix::from_fn(n, 3, |k, c| basis[c][k]);
        let Ok(c) = m.clone().svd(true, true).solve(&rhs, 1e-12) else {
            continue;
        };
        let theta = [stiffness, damping, c[0], c[1], c[2]];
        let cost = (&m * c - &rhs).norm_squared();
        if cost.is_finite() && cost < best.1 {
            best = (theta, cost);
        }
    }
    best.0
}

/// Stiffness and damping from a least-squares ARX(2, 2) fit's poles.
fn arx_poles(y: &[f64], input: &[f64], t: f64) -> (f64, f64) {
    let n = y.len();
    let rows = n - 2;
    let mut phi = DMatrix::zeros(rows, 4);
    let mut rhs = DVector::zeros(rows);
    for k in 2..n {
        phi[(k - 2, 0)] = y[k - 1];
        phi[(k - 2, 1)] = y[k - 2];
        phi[(k - 2, 2)] = input[k - 1];
        phi[(k - 2, 3)] = input[k - 2];
        rhs[k - 2] = y[k];
    }
    match phi.svd(true, true).solve(&rhs, 1e-12) {
        Ok(a) => continuous_poles(a[0], a[1], t),
        Err(_) => (0.0, 0.0),
    }
}

/// The continuous stiffness and damping of the discrete characteristic
/// polynomial z^2 - a1 z - a2.
fn continuous_poles(a1: f64, a2: f64, t: f64) -> (f64, f64) {
    let disc = a1 * a1 + 4.0 * a2;
    if disc < 0.0 {
        // z = r e^(+-j w T): s = ln r / T +- j w.
        let r = (-a2).sqrt();
        let w = (a1 / (2.0 * r)).clamp(-1.0, 1.0).acos() / t;
        let sigma = r.ln() / t;
        (sigma * sigma + w * w, -2.0 * sigma)
    } else {
        let (z1, z2) = ((a1 + disc.sqrt()) / 2.0, (a1 - disc.sqrt()) / 2.0);
        if z1 <= 0.0 || z2 <= 0.0 {
            return (0.0, 0.0);
        }
        let (s1, s2) = (z1.ln() / t, z2.ln() / t);
        (s1 * s2, -(s1 + s2))
    }
}

/// Levenberg-Marquardt on the simulation error.
fn levenberg_marquardt(
    y: &[f64],
    input: &[f64],
    t: f64,
    start: [f64; 5],
) -> Result<[f64; 5], IdentifyError> {
    let mut theta = start;
    // The residuals of the current estimate, kept from the step that made
    // it (simulating it again would give the same numbers).
    let (mut r, mut cost) = residuals(&theta, y, input, t);
    if !cost.is_finite() {
        return Err(IdentifyError::FitFailed(format!(
            "the first guess {start:?} does not simulate"
        )));
    }
    let mut lambda = 1e-3;
    for _ in 0..200 {
        let j = jacobian(&theta, input, t);
        let jtj = j.transpose() * &j;
        let jtr = j.transpose() * DVector::from_column_slice(&r);
        let mut improved = false;
        while lambda < 1e12 {
            let mut damped = jtj.clone();
            for i in 0..5 {
                damped[(i, i)] += lambda * jtj[(i, i)].max(1e-30);
            }
            let Some(step) = damped.lu().solve(&jtr) else {
                lambda *= 10.0;
                continue;
            };
            let candidate: [f64; 5] = std::array::from_fn(|i| theta[i] + step[i]);
            let (candidate_r, c) = residuals(&candidate, y, input, t);
            if c.is_finite() && c < cost {
                let converged = (cost - c) <= 1e-12 * cost.max(1e-300);
                theta = candidate;
                cost = c;
                r = candidate_r;
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                if converged {
                    return Ok(theta);
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            return Ok(theta);
        }
    }
    Ok(theta)
}

/// MATLAB's fit %: (1 - |y - y_model| / |y - mean(y)|) x 100.
pub fn fit_percent(measured: &[f64], model: &[f64]) -> f64 {
    let mean = measured.iter().sum::<f64>() / measured.len().max(1) as f64;
    let err: f64 = measured
        .iter()
        .zip(model)
        .map(|(m, s)| (m - s) * (m - s))
        .sum();
    let spread: f64 = measured.iter().map(|m| (m - mean) * (m - mean)).sum();
    (1.0 - (err / spread.max(f64::MIN_POSITIVE)).sqrt()) * 100.0
}

fn correlation(a: &[f64], b: &[f64], lag: i32) -> f64 {
    let n = a.len() as i32;
    let mut s = 0.0;
    for k in 0..n {
        let j = k - lag;
        if (0..n).contains(&j) {
            s += a[k as usize] * b[j as usize];
        }
    }
    s / n as f64
}

fn autocorrelation_test(e: &[f64]) -> CorrelationTest {
    let r0 = correlation(e, e, 0).max(f64::MIN_POSITIVE);
    lag_test((1..=LAGS).map(|l| (l, correlation(e, e, l) / r0)), e.len())
}

fn cross_correlation_test(e: &[f64], u: &[f64]) -> CorrelationTest {
    let mean = u.iter().sum::<f64>() / u.len() as f64;
    let u: Vec<f64> = u.iter().map(|v| v - mean).collect();
    let norm = (correlation(e, e, 0) * correlation(&u, &u, 0))
        .sqrt()
        .max(f64::MIN_POSITIVE);
    lag_test(
        (-LAGS..=LAGS).map(|l| (l, correlation(e, &u, l) / norm)),
        e.len(),
    )
}

fn lag_test(values: impl Iterator<Item = (i32, f64)>, n: usize) -> CorrelationTest {
    let band = BAND_99 / (n as f64).sqrt();
    let (at_lag, largest) = values.fold((0, 0.0f64), |(l0, m), (l, v)| {
        if v.abs() > m.abs() {
            (l, v)
        } else {
            (l0, m)
        }
    });
    CorrelationTest {
        largest,
        at_lag,
        band,
        passed: largest.abs() <= band,
    }
}

/// The measured couple as a first-order lag of the commanded one, at the
/// delay (0..=3 periods) that fits best; None when the commands never
/// moved the couple.
/// The lag as fitted, with what [`held_input`] needs of it.
struct FittedLag {
    lag: ActuatorLag,
    /// (1 - alpha) tau / T: how much of the distance to the command the
    /// trolley's mean over a period has still to go.
    mean_share: f64,
}

fn actuator_lag(commanded: &[f64], measured: &[f64], t: f64) -> Option<FittedLag> {
    let n = measured.len();
    let mut best: Option<(f64, u32, f64, f64)> = None; // (sse, delay, alpha, var)
    for delay in 0..=3usize {
        // x[k+1] - u[k-d] = alpha (x[k] - u[k-d]).
        let (mut sxx, mut sxy, mut rows) = (0.0, 0.0, 0usize);
        for k in delay..n - 1 {
            let u = commanded[k - delay];
            let (a, b) = (measured[k] - u, measured[k + 1] - u);
            sxx += a * a;
            sxy += a * b;
            rows += 1;
        }
        if sxx <= 0.0 || rows < 10 {
            continue;
        }
        let alpha = (sxy / sxx).clamp(0.0, 0.999_999);
        let mut sse = 0.0;
        for k in delay..n - 1 {
            let u = commanded[k - delay];
            let e = measured[k + 1] - u - alpha * (measured[k] - u);
            sse += e * e;
        }
        let var = sse / (rows as f64 - 1.0) / sxx;
        if best.is_none_or(|b| sse < b.0) {
            best = Some((sse, delay as u32, alpha, var));
        }
    }
    let (_, delay, alpha, var) = best?;
    // tau = -T / ln(alpha); d tau / d alpha = T / (alpha ln(alpha)^2).
    let (tau, half) = if alpha <= 1e-9 {
        (0.0, 1.96 * var.sqrt() * t)
    } else {
        let l = alpha.ln();
        (-t / l, 1.96 * var.sqrt() * t / (alpha * l * l))
    };
    let model: Vec<f64> = (0..n)
        .map(|k| {
            if k <= delay as usize {
                measured[k]
            } else {
                let u = commanded[k - 1 - delay as usize];
                u + alpha * (measured[k - 1] - u)
            }
        })
        .collect();
    Some(FittedLag {
        lag: ActuatorLag {
            time_constant_s: Estimate {
                value: tau,
                half_width_95: half,
            },
            delay_samples: delay,
            fit_percent: fit_percent(measured, &model),
        },
        mean_share: (1.0 - alpha) * tau / t,
    })
}
