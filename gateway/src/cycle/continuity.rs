//! Sensor continuity (issue 36, docs/safety.md "A sensor back where the
//! crane could not have gone"): a reading of the twist encoder or of the
//! hoist's rope length that the crane could not have reached since the
//! last good one is a sensor fault, not a motion. It catches an encoder
//! back from a reboot with its preset lost, one replaced, and a glitch or
//! a wrap while it stays present; the loop never closes on such a reading.
//!
//! The twist's bound comes from the dynamics the gateway knows without a
//! model: with ropes at the corners the gravity stiffness alone makes the
//! twist oscillate at omega^2 = 3 g / l, whatever the container
//! (plant-sim/src/suspension.rs, S2), and a held couple u shifts its rest
//! to at most |u| / b for any container length (2 a / (a^2 + b^2) <= 1 / b,
//! b the container's width). From the last good angle phi and rate phi',
//! and the couple's range [u_lo, u_hi] since then, with e = max |u| / b and
//! v = (u_hi - u_lo) / b (how far the rest moved, the couple moving one
//! way, as the safe stop's ramp does):
//!
//! ```text
//! d = sqrt((|phi| + e)^2 + (phi' / omega)^2)   the amplitude about a rest
//! |phi(t)|            <= d + e + v              at any time
//! |phi(t) - phi|      <= omega (d + v) T        after an outage T
//! ```
//!
//! each plus the encoder's resolution and the crane file's margin (the rate
//! tracker's error, a gust). Damping only shrinks the motion, so the bound
//! holds for any damping. The paper's eq. 21 drops the gravity stiffness
//! (its k_l is 0.01 N m/rad): a crane has it, and a model without it is
//! not what this bound is about.
//!
//! The rope's bound: |l(t) - l| <= v_hoist T, plus the drum's resolution
//! and the margin.

use std::f64::consts::PI;

/// Standard gravity, m/s^2.
const GRAVITY_M_S2: f64 = 9.81;

/// The shortest rope length the bound takes, m (a rope cannot be shorter
/// than its sheaves: below it omega only grows, which loosens the rate
/// bound, never the amplitude's).
const SHORTEST_ROPE_M: f64 = 0.1;

/// The last good reading of the twist encoder, and what the couple did
/// since.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct TwistReference {
    /// Its count.
    pub counts: u32,
    /// The angle it read, rad.
    pub angle_rad: f64,
    /// The rate tracker's rate after it, rad/s.
    pub rate_rad_s: f64,
    /// The SYNC it answered.
    pub sync: u64,
    /// Its TPDO's bus time, ns.
    pub time_ns: u64,
    /// The couple's lowest and highest setpoint since it, m.
    pub couple_range_m: (f64, f64),
}

/// The last good rope length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct RopeReference {
    /// Its count.
    pub counts: u32,
    /// The length it read, m.
    pub length_m: f64,
    /// The SYNC it answered.
    pub sync: u64,
    /// Its TPDO's bus time, ns.
    pub time_ns: u64,
}

/// What the twist can have done since a reference, rad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistBound {
    /// The largest |phi| it can have.
    pub max_abs_rad: f64,
    /// The largest |phi - phi_ref| it can have.
    pub max_change_rad: f64,
}

/// The twist's bound after `outage_s` from `reference` (the module doc),
/// at rope length `rope_length_m`, for a container `width_m` wide, an
/// encoder of `resolution_rad` and the file's `margin_rad`.
pub(super) fn twist_bound(
    reference: &TwistReference,
    rope_length_m: f64,
    width_m: f64,
    outage_s: f64,
    (resolution_rad, margin_rad): (f64, f64),
) -> TwistBound {
    let omega = (3.0 * GRAVITY_M_S2 / rope_length_m.max(SHORTEST_ROPE_M)).sqrt();
    let (lo, hi) = reference.couple_range_m;
    let e = lo.abs().max(hi.abs()) / width_m;
    let v = (hi - lo).abs() / width_m;
    let d = (reference.angle_rad.abs() + e).hypot(reference.rate_rad_s / omega);
    let slack = resolution_rad + margin_rad;
    TwistBound {
        max_abs_rad: d + e + v + slack,
        // Never more than the whole swing: the change cannot exceed
        // twice the largest |phi|.
        max_change_rad: (omega * (d + v) * outage_s).min(2.0 * (d + e + v)) + slack,
    }
}

/// Whether `angle_rad` is within `bound` of `reference`.
pub(super) fn twist_possible(
    reference: &TwistReference,
    angle_rad: f64,
    bound: &TwistBound,
) -> bool {
    angle_rad.abs() <= bound.max_abs_rad
        && (angle_rad - reference.angle_rad).abs() <= bound.max_change_rad
}

/// The largest rope length change after `outage_s`, m.
pub(super) fn rope_bound(
    hoist_speed_m_s: f64,
    outage_s: f64,
    (resolution_m, margin_m): (f64, f64),
) -> f64 {
    hoist_speed_m_s * outage_s + resolution_m + margin_m
}

/// One encoder count, rad.
pub(super) fn encoder_resolution_rad(counts_per_revolution: u32) -> f64 {
    2.0 * PI / f64::from(counts_per_revolution.max(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at_rest(angle_rad: f64, rate_rad_s: f64, couple_m: f64) -> TwistReference {
        TwistReference {
            counts: 0,
            angle_rad,
            rate_rad_s,
            sync: 0,
            time_ns: 0,
            couple_range_m: (couple_m, couple_m),
        }
    }

    #[test]
    fn a_crane_at_rest_cannot_come_back_five_degrees_off() {
        // Issue 36's case: full size, 20 m ropes, at rest, a 16-bit encoder
        // back after 2 s at +5.49 deg.
        let r = at_rest(0.01_f64.to_radians(), 0.0, 0.0);
        let slack = (encoder_resolution_rad(65536), 0.2_f64.to_radians());
        let b = twist_bound(&r, 20.0, 2.438, 2.0, slack);
        assert!(b.max_abs_rad.to_degrees() < 0.3, "{b:?}");
        assert!(!twist_possible(&r, 5.49_f64.to_radians(), &b));
        assert!(twist_possible(&r, 0.15_f64.to_radians(), &b));
    }

    #[test]
    fn a_swinging_container_can_come_back_anywhere_in_its_swing() {
        // Mid-oscillation: through zero at the free oscillation's top rate
        // for a 3 deg amplitude; back after half a period at -3 deg is
        // what it does, 6 deg is not.
        let l = 20.0;
        let omega = (3.0 * GRAVITY_M_S2 / l).sqrt();
        let amplitude = 3.0_f64.to_radians();
        let r = at_rest(0.0, omega * amplitude, 0.0);
        let half_period = PI / omega;
        let b = twist_bound(&r, l, 2.438, half_period, (1e-4, 0.2_f64.to_radians()));
        assert!(twist_possible(&r, -amplitude, &b), "{b:?}");
        assert!(!twist_possible(&r, 6.0_f64.to_radians(), &b), "{b:?}");
        // One period of 10 ms: it can move by omega A T, not by a degree.
        let b = twist_bound(&r, l, 2.438, 0.01, (1e-4, 0.0));
        assert!(twist_possible(&r, omega * amplitude * 0.01, &b), "{b:?}");
        assert!(!twist_possible(&r, 1.0_f64.to_radians(), &b), "{b:?}");
    }

    #[test]
    fn a_held_couple_widens_the_bound_by_the_rest_it_makes() {
        let quiet = twist_bound(&at_rest(0.0, 0.0, 0.0), 20.0, 2.438, 5.0, (0.0, 0.0));
        let held = twist_bound(&at_rest(0.0, 0.0, 0.4), 20.0, 2.438, 5.0, (0.0, 0.0));
        assert_eq!(quiet.max_abs_rad, 0.0);
        // 0.4 m on a 2.438 m container: a rest up to 9.4 deg away, and a
        // swing about it of as much again.
        let e = 0.4 / 2.438;
        assert!((held.max_abs_rad - 2.0 * e).abs() < 1e-12, "{held:?}");
    }

    #[test]
    fn the_rope_moves_at_most_at_the_hoists_speed() {
        assert!((rope_bound(1.0, 2.0, (0.001, 0.05)) - 2.051).abs() < 1e-12);
    }
}
