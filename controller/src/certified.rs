//! The certified gain set: the feedback gains F = [F_phi, F_rate] that
//! stabilise the nominal twist model (eq. 21) with stated stability margins
//! at every rope length the crane may hoist to, with the loop's delays
//! counted. The adaptive laws are kept inside it by parameter projection,
//! and the learning laws accept a new P only if the law it leads to stays
//! inside it (issue 21: without this, settings that the configuration
//! accepts drove F_phi negative, positive feedback on the twist).
//!
//! For a gain F at rope length l the loop broken at u is
//!
//! ```text
//! L(s) = b(l) (F_phi + F_rate s) e^(-s tau) / (s^2 - a22 s - a21)
//! ```
//!
//! with A = [0, 1; a21, a22], B(l) = [0; b(l)] the nominal model and tau the
//! loop's delay: half the control period (the command's zero-order hold),
//! plus 1/omega for each first-order lag the nominal model names (the
//! servo's position loop and the rate measurement's filter: a first-order
//! lag's phase atan(w/omega) never exceeds a delay of 1/omega's, w/omega),
//! plus any delay stated in `[controller.margins]`. The open loop is stable
//! (k_l, k_c >= 0: poles in the closed left half-plane; poles on the axis
//! are taken as the limit of light damping), so by Nyquist the closed loop
//! is stable when |L| < 1 wherever arg L crosses -180 degrees. A gain is
//! certified at l when both gains are positive (the law supplies the
//! stiffness and the damping: eq. 21's own are negligible, and with F = 0
//! the nominal crane is stable by Routh's test only in the sense that it
//! decays over months), the gain margin
//! (1/|L| at every phase crossover) is at least `gain_margin` and the phase
//! margin (180 degrees + arg L at every gain crossover) at least
//! `phase_margin_deg`. The defaults, GM >= 2 and PM >= 30 degrees, are the
//! usual minimum requirements (Skogestad and Postlethwaite, Multivariable
//! Feedback Control, 2nd ed., section 2.4.3), not tuned to any plant.
//!
//! Margins are evaluated on a frequency sweep, 1e-4 to 1e4 rad/s on a
//! logarithmic grid of 20 points per decade, each crossing refined by
//! bisection (a phase crossing where |L| < 1e-3 is bounded, not refined);
//! rope lengths on a geometric grid over the configured range (b is
//! proportional to 1/l).
//!
//! The set used for projection is a box of gains, [F_m / rho, F_m rho]
//! component-wise around the model-matching gain F_m (eq. 27), with rho the
//! largest ratio up to 10 (one decade each way) for which every gain on the
//! box's boundary and its centre is certified at every rope length of the
//! grid. A box is convex, so projecting onto it (clamping each component)
//! never moves F further from any gain inside it, the property the
//! projection modification of the adaptive law needs (Ioannou and Sun,
//! Robust Adaptive Control, 1996, section 8.5.5; Lavretsky and Wise,
//! Robust and Adaptive Control, 2013, chapter 11): with the ideal gain F_m
//! inside, the Lyapunov argument of eq. 30-33 holds with projection.

use std::fmt;

use crate::config::ControllerConfig;
use crate::design::TwistModel;

/// Frequency sweep: points per decade and range, rad/s.
const SWEEP_POINTS_PER_DECADE: usize = 20;
const SWEEP_LOW_RAD_S: f64 = 1e-4;
const SWEEP_DECADES: usize = 8;
/// Rope lengths checked across the range (both ends included).
const ROPE_LENGTH_POINTS: usize = 5;
/// Gains checked per side of a box (corners included), plus its centre.
const BOX_POINTS_PER_SIDE: usize = 5;
/// The widest box searched, as a ratio each way around F_m.
const MAX_BOX_RATIO: f64 = 10.0;
/// Bisection steps on ln(rho): the box ratio to 0.1 %.
const BOX_BISECTIONS: usize = 12;

/// Why a gain is not certified.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Uncertified {
    /// A gain is not positive: the law supplies no stiffness or no damping
    /// (eq. 21's own, k_l and k_c, are negligible: the twist would decay
    /// over months).
    NotStabilising {
        /// The gain.
        gain: [f64; 2],
    },
    /// The phase margin is below the requirement at this rope length.
    PhaseMargin {
        /// The gain.
        gain: [f64; 2],
        /// Rope length, m.
        rope_length_m: f64,
        /// The margin found, degrees (negative: unstable).
        found_deg: f64,
        /// The margin required, degrees.
        required_deg: f64,
    },
    /// The gain margin is below the requirement at this rope length.
    GainMargin {
        /// The gain.
        gain: [f64; 2],
        /// Rope length, m.
        rope_length_m: f64,
        /// The margin found (below 1: unstable).
        found: f64,
        /// The margin required.
        required: f64,
    },
}

impl fmt::Display for Uncertified {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Uncertified::NotStabilising { gain } => write!(
                f,
                "F = [{:.4}, {:.4}] does not stabilise the nominal model: both gains must be positive (the law must supply the stiffness and the damping; eq. 21's own are negligible)",
                gain[0], gain[1]
            ),
            Uncertified::PhaseMargin {
                gain,
                rope_length_m,
                found_deg,
                required_deg,
            } => write!(
                f,
                "F = [{:.4}, {:.4}] has a phase margin of {found_deg:.1} degrees at rope length {rope_length_m:.2} m, below the {required_deg:.1} required",
                gain[0], gain[1]
            ),
            Uncertified::GainMargin {
                gain,
                rope_length_m,
                found,
                required,
            } => write!(
                f,
                "F = [{:.4}, {:.4}] has a gain margin of {found:.2} at rope length {rope_length_m:.2} m, below the {required:.2} required",
                gain[0], gain[1]
            ),
        }
    }
}

/// The worst margins of one gain at one rope length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Margins {
    /// The least phase margin over the gain crossovers, rad (infinite
    /// without a crossover).
    pub phase_margin_rad: f64,
    /// The least gain margin over the phase crossovers (infinite without
    /// one).
    pub gain_margin: f64,
}

/// What a gain is certified against: the nominal model over the rope
/// length range, the loop delay and the margins required.
#[derive(Debug, Clone, PartialEq)]
pub struct Certification {
    model: TwistModel,
    rope_lengths_m: [f64; ROPE_LENGTH_POINTS],
    /// The loop delay, s.
    pub delay_s: f64,
    /// The gain margin required.
    pub gain_margin: f64,
    /// The phase margin required, rad.
    pub phase_margin_rad: f64,
}

impl Certification {
    /// The certification a validated `[controller]` asks for.
    pub fn of(config: &ControllerConfig) -> Self {
        let m = &config.model;
        let [l_lo, l_hi] = m
            .rope_length_range_m
            .unwrap_or([m.rope_length_m, m.rope_length_m]);
        let lag = |bandwidth: Option<f64>| bandwidth.map_or(0.0, |w| 1.0 / w);
        let delay_s = 0.5 * config.nominal_period_s
            + lag(m.actuator_bandwidth_rad_s)
            + lag(m.rate_filter_bandwidth_rad_s)
            + config.margins.extra_delay_s;
        let ratio = l_hi / l_lo;
        let rope_lengths_m =
            std::array::from_fn(|i| l_lo * ratio.powf(i as f64 / (ROPE_LENGTH_POINTS - 1) as f64));
        Certification {
            model: TwistModel::new(m),
            rope_lengths_m,
            delay_s,
            gain_margin: config.margins.gain_margin,
            phase_margin_rad: config.margins.phase_margin_deg.to_radians(),
        }
    }

    /// The rope lengths checked, m.
    pub fn rope_lengths_m(&self) -> &[f64] {
        &self.rope_lengths_m
    }

    /// Whether `gain` is certified at every rope length of the range.
    pub fn check(&self, gain: [f64; 2]) -> Result<(), Uncertified> {
        self.rope_lengths_m
            .iter()
            .try_for_each(|&l| self.check_at(gain, l))
    }

    /// Whether `gain` is certified at rope length `l`.
    pub fn check_at(&self, gain: [f64; 2], rope_length_m: f64) -> Result<(), Uncertified> {
        let Some(m) = self.margins_at(gain, rope_length_m) else {
            return Err(Uncertified::NotStabilising { gain });
        };
        if m.phase_margin_rad < self.phase_margin_rad {
            return Err(Uncertified::PhaseMargin {
                gain,
                rope_length_m,
                found_deg: m.phase_margin_rad.to_degrees(),
                required_deg: self.phase_margin_rad.to_degrees(),
            });
        }
        if m.gain_margin < self.gain_margin {
            return Err(Uncertified::GainMargin {
                gain,
                rope_length_m,
                found: m.gain_margin,
                required: self.gain_margin,
            });
        }
        Ok(())
    }

    /// The margins of `gain` at rope length `l`; `None` when a gain is not
    /// positive.
    pub fn margins_at(&self, gain: [f64; 2], rope_length_m: f64) -> Option<Margins> {
        let [f_phi, f_rate] = gain;
        let b = self.model.b(rope_length_m);
        let (a21, a22) = (self.model.a21, self.model.a22);
        // The law must supply stiffness and damping itself: eq. 21's own
        // (k_l / J_z = 2e-8 s^-2 on the crane) is "stable" by Routh with
        // F = 0, decaying over months. Positive gains also make the
        // closed loop s^2 + (b F_rate - a22) s + (b F_phi - a21) stable
        // without delay (a21, a22 <= 0).
        if !(f_phi > 0.0 && f_rate > 0.0 && f_phi.is_finite() && f_rate.is_finite()) {
            return None;
        }
        let tau = self.delay_s;
        // ln|L| and the continuous arg L at w.
        let eval = |w: f64| {
            let magnitude_num = b * f_phi.hypot(w * f_rate);
            let re = -a21 - w * w;
            // Poles on the axis (no damping) as the limit of light damping.
            let im = (-a22).max(1e-12) * w;
            let phase = (w * f_rate).atan2(f_phi) - w * tau - im.atan2(re);
            ((magnitude_num / re.hypot(im)).ln(), phase)
        };
        let pi = std::f64::consts::PI;
        // The odd multiple of -pi at or below `phase`: the next crossing.
        let crossing_below = |phase: f64| -pi * (2.0 * ((-phase / pi - 1.0) / 2.0).ceil() + 1.0);
        let mut margins = Margins {
            phase_margin_rad: f64::INFINITY,
            gain_margin: f64::INFINITY,
        };
        let points = SWEEP_POINTS_PER_DECADE * SWEEP_DECADES;
        let w_at =
            |i: usize| SWEEP_LOW_RAD_S * 10f64.powf(i as f64 / SWEEP_POINTS_PER_DECADE as f64);
        let (mut w0, (mut lm0, mut ph0)) = (w_at(0), eval(w_at(0)));
        if ph0 <= -pi && lm0 >= 0.0 {
            // Below -180 degrees with gain above one from the start: the
            // Nyquist curve already encircles -1.
            margins.gain_margin = (-lm0).exp();
            margins.phase_margin_rad = ph0 + pi;
            return Some(margins);
        }
        for i in 1..=points {
            let w1 = w_at(i);
            let (lm1, ph1) = eval(w1);
            if (lm0 >= 0.0) != (lm1 >= 0.0) {
                let wc = bisect(w0, w1, |w| eval(w).0 >= 0.0, lm0 >= 0.0);
                margins.phase_margin_rad = margins.phase_margin_rad.min(eval(wc).1 + pi);
            }
            let target = crossing_below(ph0);
            if ph1 <= target && ph0 > target {
                // Far above the crossover the delay makes a phase crossing
                // every 2 pi / tau rad/s where |L| is tiny: bounded by the
                // larger end's |L| instead of refined (|L| changes little
                // over one grid step there).
                let bound = (-lm0.max(lm1)).exp();
                margins.gain_margin = margins.gain_margin.min(if bound > 1e3 {
                    bound
                } else {
                    let wp = bisect(w0, w1, |w| eval(w).1 > target, true);
                    (-eval(wp).0).exp()
                });
            }
            (w0, lm0, ph0) = (w1, lm1, ph1);
        }
        Some(margins)
    }

    /// The certified box around `anchor` (the model-matching gain F_m):
    /// the widest [anchor / rho, anchor rho], rho <= 10, whose boundary
    /// and centre are certified at every rope length. Refused when
    /// `anchor` itself is not certified.
    pub fn box_around(&self, anchor: [f64; 2]) -> Result<GainBox, Uncertified> {
        self.check(anchor)?;
        let fits = |rho: f64| {
            GainBox::around(anchor, rho)
                .points()
                .all(|g| self.check(g).is_ok())
        };
        if fits(MAX_BOX_RATIO) {
            return Ok(GainBox::around(anchor, MAX_BOX_RATIO));
        }
        let (mut lo, mut hi) = (0.0, MAX_BOX_RATIO.ln());
        for _ in 0..BOX_BISECTIONS {
            let mid = 0.5 * (lo + hi);
            if fits(mid.exp()) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Ok(GainBox::around(anchor, lo.exp()))
    }
}

/// The w in [w0, w1] where `above` changes from `starts` (geometric
/// bisection, to 1e-7 relative).
fn bisect(mut w0: f64, mut w1: f64, above: impl Fn(f64) -> bool, starts: bool) -> f64 {
    while w1 / w0 > 1.0 + 1e-7 {
        let mid = (w0 * w1).sqrt();
        if above(mid) == starts {
            w0 = mid;
        } else {
            w1 = mid;
        }
    }
    (w0 * w1).sqrt()
}

/// A box of certified gains, [lo, hi] component-wise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainBox {
    /// The least gains [F_phi, F_rate].
    pub lo: [f64; 2],
    /// The largest gains.
    pub hi: [f64; 2],
    /// The ratio each way around the anchor.
    pub ratio: f64,
}

impl GainBox {
    fn around(anchor: [f64; 2], ratio: f64) -> Self {
        // A negative anchor (a nominal model stiffer than the reference
        // model) spans [f ratio, f / ratio].
        GainBox {
            lo: anchor.map(|f| (f / ratio).min(f * ratio)),
            hi: anchor.map(|f| (f / ratio).max(f * ratio)),
            ratio,
        }
    }

    /// Whether `gain` lies in the box.
    pub fn contains(&self, gain: [f64; 2]) -> bool {
        (0..2).all(|i| (self.lo[i]..=self.hi[i]).contains(&gain[i]))
    }

    /// The point of the box nearest to `gain` (its Euclidean projection:
    /// each component clamped).
    pub fn project(&self, gain: [f64; 2]) -> [f64; 2] {
        std::array::from_fn(|i| gain[i].clamp(self.lo[i], self.hi[i]))
    }

    /// The gains checked for the box: its boundary, on a grid, and its
    /// centre (in logarithmic coordinates, the anchor).
    fn points(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        let n = BOX_POINTS_PER_SIDE;
        // Geometric steps between the bounds (of one sign: the box spans a
        // ratio around its anchor); linear for a degenerate bound at 0.
        let at = move |i: usize, d: usize| {
            let t = i as f64 / (n - 1) as f64;
            let (lo, hi) = (self.lo[d], self.hi[d]);
            if lo * hi > 0.0 {
                lo * (hi / lo).powf(t)
            } else {
                lo + (hi - lo) * t
            }
        };
        let boundary = (0..n).flat_map(move |i| {
            [
                [at(i, 0), self.lo[1]],
                [at(i, 0), self.hi[1]],
                [self.lo[0], at(i, 1)],
                [self.hi[0], at(i, 1)],
            ]
        });
        let centre = [at(n / 2, 0), at(n / 2, 1)];
        boundary.chain(std::iter::once(centre))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pure double integrator, b = 1, with delay tau.
    fn double_integrator(tau: f64) -> Certification {
        Certification {
            model: TwistModel {
                a21: 0.0,
                a22: 0.0,
                b_times_l: 1.0,
            },
            rope_lengths_m: [1.0; ROPE_LENGTH_POINTS],
            delay_s: tau,
            gain_margin: 2.0,
            phase_margin_rad: 30f64.to_radians(),
        }
    }

    #[test]
    fn the_margins_of_a_pd_loop_on_a_double_integrator_match_the_closed_form() {
        // F = [w^2, 2 zeta w] with w = 1, zeta = 1/sqrt 2, no delay: the
        // crossover at x^2 = 1 + 2 zeta^2 x^2 ... solved below, PM =
        // atan(2 zeta x); no phase crossover (the phase stays above -180).
        let c = double_integrator(0.0);
        let z = std::f64::consts::FRAC_1_SQRT_2;
        let m = c.margins_at([1.0, 2.0 * z], 1.0).unwrap();
        // |L| = sqrt(1 + 2 x^2) / x^2 = 1 at x^2 = 1 + sqrt 2.
        let x = (1.0 + 2f64.sqrt()).sqrt();
        assert!(
            (m.phase_margin_rad - (2.0 * z * x).atan()).abs() < 1e-6,
            "{m:?}"
        );
        assert!(m.gain_margin.is_infinite(), "{m:?}");
        // A delay takes w_c tau off the phase margin, and makes a phase
        // crossover, where the gain margin is finite.
        let tau = 0.1;
        let delayed = double_integrator(tau)
            .margins_at([1.0, 2.0 * z], 1.0)
            .unwrap();
        assert!(
            (delayed.phase_margin_rad - (m.phase_margin_rad - x * tau)).abs() < 1e-6,
            "{delayed:?}"
        );
        assert!(delayed.gain_margin.is_finite() && delayed.gain_margin > 1.0);
    }

    #[test]
    fn a_delay_limits_the_gain_and_the_gain_margin_finds_where() {
        // Pure gain on the rate, F_rate = k, tiny stiffness: L ~ k e^(-s tau)/s,
        // phase crossover at w tau = pi/2 (plus the small stiffness term),
        // gain margin about pi / (2 k tau).
        let tau = 0.05;
        let c = double_integrator(tau);
        let k = 2.0;
        let m = c.margins_at([1e-6, k], 1.0).unwrap();
        let expected = std::f64::consts::FRAC_PI_2 / (k * tau);
        assert!(
            (m.gain_margin / expected - 1.0).abs() < 1e-3,
            "{m:?} vs {expected}"
        );
    }

    #[test]
    fn negative_or_zero_gains_are_never_certified() {
        // Eq. 21's own stiffness and damping (paper-digital: k_l / J_z =
        // 2e-8 s^-2) make F = 0 "stable" by Routh's test, decaying over
        // months: not certified, or IRL policy iteration would start from
        // a policy that never acts.
        let mut c = double_integrator(0.005);
        c.model.a21 = -2e-8;
        c.model.a22 = -1.2e-7;
        for g in [[-1.87, 1.0], [1.0, 0.0], [0.0, 0.0], [f64::NAN, 1.0]] {
            assert!(
                matches!(c.check(g), Err(Uncertified::NotStabilising { .. })),
                "{g:?}"
            );
        }
    }

    #[test]
    fn the_box_is_certified_and_projection_keeps_gains_in_it() {
        let c = double_integrator(0.05);
        let anchor = [1.0, 1.4];
        let b = c.box_around(anchor).unwrap();
        assert!(b.ratio > 1.0 && b.ratio <= MAX_BOX_RATIO, "{b:?}");
        assert!(b.points().all(|g| c.check(g).is_ok()));
        // Wider by 1 % fails somewhere (the search found the edge), unless
        // the search stopped at its cap.
        if b.ratio < MAX_BOX_RATIO {
            let wider = GainBox::around(anchor, b.ratio * 1.01);
            assert!(wider.points().any(|g| c.check(g).is_err()));
        }
        assert_eq!(b.project([-1.87, 100.0]), [b.lo[0], b.hi[1]]);
        assert!(b.contains(b.project([0.0, 0.0])));
    }
}
