//! A commissioning test of the twist, as an operator asks for it and as
//! the gateway runs it ([`crate::OperatorAction::StartTest`]): an
//! excitation of the skew couple that the gateway itself generates, then
//! an observation of the twist (its free decay, or the controller's
//! closed loop for a verification).
//!
//! The signal is a pure function of the time since the test began
//! ([`TwistTest::couple_m`]), so the identification reads from the run
//! record which test ran and recomputes what the couple was commanded,
//! sample by sample, exactly as the gateway did. Every change of level is
//! a ramp at the test's own rate ([`TwistTest::rate_mm_s`]), which the
//! gateway bounds below its limiter's: the limiter then never alters the
//! signal, and the commanded couple is the signal.
//!
//! Integers on the wire (millimetres, milliseconds, millidegrees): a
//! signed command compares and hashes exactly, and a test asked for is
//! the test run.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The longest test, excitation and observation, ms (10 minutes: a test
/// that long is a mistake, and the records of one are large).
pub const MAX_TEST_MS: u32 = 600_000;

/// What the couple does during the excitation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum TestSignal {
    /// To +amplitude at the start, held to the excitation's end.
    Step,
    /// +amplitude for the excitation's first half, -amplitude for its
    /// second.
    Doublet,
    /// amplitude x sin of a sweep whose frequency rises linearly from
    /// `from_mhz` to `to_mhz` over the excitation.
    Chirp {
        /// The sweep's first frequency, mHz.
        from_mhz: u32,
        /// Its last, mHz.
        to_mhz: u32,
    },
    /// A pseudo-random binary sequence: +-amplitude, a new level drawn
    /// every `hold_ms` from a 16-bit maximal-length LFSR (taps 16, 14, 13,
    /// 11) started at `seed` (0 starts it at 0xACE1: an LFSR at 0 stays
    /// there).
    Prbs {
        /// How long each level is held, ms.
        hold_ms: u32,
        /// The LFSR's start.
        seed: u16,
    },
}

/// What follows the excitation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum AfterExcitation {
    /// The couple back at zero and held there: the free decay, for an
    /// identification. The controller's commands stay refused.
    FreeDecay,
    /// The controller's commands taken again: a closed-loop release from
    /// the twist the excitation left, for a verification. The test's
    /// bound and its growth check still apply.
    ClosedLoop,
}

/// A twist test: the signal, its size, and how long each part lasts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct TwistTest {
    /// The excitation's signal.
    pub signal: TestSignal,
    /// Its amplitude on the couple, mm (each drive moves this much).
    pub amplitude_mm: u16,
    /// The slope of every change of level, mm/s (and the chirp's largest
    /// slope at most this).
    pub rate_mm_s: u16,
    /// The excitation's length, ms.
    pub excite_ms: u32,
    /// The observation after it, ms.
    pub observe_ms: u32,
    /// The twist the test aborts at, either way, millidegrees.
    pub twist_bound_mdeg: u32,
    /// What follows the excitation.
    pub after: AfterExcitation,
}

/// Where a test is, as the gateway's status shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct TestProgress {
    /// The test.
    pub test: TwistTest,
    /// The seq of its first sample (t = 0 of [`TwistTest::couple_m`]).
    pub first_seq: u64,
    /// Samples of it so far.
    pub samples: u64,
    /// Where it is.
    pub state: TestState,
}

/// A test's state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum TestState {
    /// The gateway's excitation has the couple.
    Exciting,
    /// The excitation is over: the free decay, or the controller's closed
    /// loop.
    Observing,
    /// It ran to its end.
    Done,
    /// It was stopped before its end, for this reason.
    Aborted {
        /// Why, in words.
        reason: String,
    },
}

/// Why a test cannot be run as asked, whatever the crane.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TestError {
    /// A size that must be positive is zero.
    #[error("{0} must be more than zero")]
    Zero(&'static str),
    /// Longer than [`MAX_TEST_MS`].
    #[error("the test lasts {0} ms, more than the {MAX_TEST_MS} ms a test may")]
    TooLong(u64),
    /// A change of level does not finish within the time it is held.
    #[error("a change of level takes {ramp_ms:.0} ms at {rate_mm_s} mm/s, longer than the {held_ms:.0} ms it is held: raise the rate or hold longer")]
    RampTooSlow {
        /// How long the ramp takes, ms.
        ramp_ms: f64,
        /// The rate, mm/s.
        rate_mm_s: u16,
        /// How long the level is held, ms.
        held_ms: f64,
    },
    /// A chirp whose frequencies are not increasing.
    #[error("a chirp sweeps up: from {from_mhz} mHz to {to_mhz} mHz is not")]
    ChirpDown {
        /// Its first frequency, mHz.
        from_mhz: u32,
        /// Its last, mHz.
        to_mhz: u32,
    },
    /// A chirp steeper than the test's rate.
    #[error("the chirp's steepest slope, {slope_mm_s:.0} mm/s at {to_mhz} mHz, is more than the test's rate {rate_mm_s} mm/s: lower the amplitude or the last frequency")]
    ChirpTooSteep {
        /// amplitude x 2 pi x the last frequency, mm/s.
        slope_mm_s: f64,
        /// Its last frequency, mHz.
        to_mhz: u32,
        /// The rate, mm/s.
        rate_mm_s: u16,
    },
}

impl TwistTest {
    /// The amplitude, m.
    pub fn amplitude_m(&self) -> f64 {
        f64::from(self.amplitude_mm) * 1e-3
    }

    /// The slope of a change of level, m/s.
    pub fn rate_m_s(&self) -> f64 {
        f64::from(self.rate_mm_s) * 1e-3
    }

    /// The excitation's length, s.
    pub fn excite_s(&self) -> f64 {
        f64::from(self.excite_ms) * 1e-3
    }

    /// The whole test, excitation and observation, s.
    pub fn duration_s(&self) -> f64 {
        (u64::from(self.excite_ms) + u64::from(self.observe_ms)) as f64 * 1e-3
    }

    /// The abort bound on the twist, rad.
    pub fn twist_bound_rad(&self) -> f64 {
        (f64::from(self.twist_bound_mdeg) * 1e-3).to_radians()
    }

    /// When the couple is back at zero after the excitation, s from the
    /// test's start: the observation's free part begins there.
    pub fn back_at_zero_s(&self) -> f64 {
        let last = self.signal_at(self.excite_s());
        self.excite_s() + last.abs() / self.rate_m_s().max(f64::MIN_POSITIVE)
    }

    /// Checks the test against itself (sizes, lengths, ramps that finish);
    /// the gateway checks it against the crane's limits besides.
    pub fn check(&self) -> Result<(), TestError> {
        for (what, value) in [
            ("the amplitude", u64::from(self.amplitude_mm)),
            ("the rate", u64::from(self.rate_mm_s)),
            ("the excitation's length", u64::from(self.excite_ms)),
            ("the twist bound", u64::from(self.twist_bound_mdeg)),
        ] {
            if value == 0 {
                return Err(TestError::Zero(what));
            }
        }
        let total = u64::from(self.excite_ms) + u64::from(self.observe_ms);
        if total > u64::from(MAX_TEST_MS) {
            return Err(TestError::TooLong(total));
        }
        // The largest change of level each signal makes, and how long the
        // level before it is held.
        let a = f64::from(self.amplitude_mm);
        let excite = f64::from(self.excite_ms);
        let (change_mm, held_ms) = match self.signal {
            TestSignal::Step => (a, excite),
            TestSignal::Doublet => (2.0 * a, excite / 2.0),
            TestSignal::Prbs { hold_ms, .. } => {
                if hold_ms == 0 {
                    return Err(TestError::Zero("the PRBS's hold"));
                }
                (2.0 * a, f64::from(hold_ms).min(excite))
            }
            TestSignal::Chirp { from_mhz, to_mhz } => {
                if from_mhz >= to_mhz {
                    return Err(TestError::ChirpDown { from_mhz, to_mhz });
                }
                let slope_mm_s = a * std::f64::consts::TAU * f64::from(to_mhz) * 1e-3;
                if slope_mm_s > f64::from(self.rate_mm_s) {
                    return Err(TestError::ChirpTooSteep {
                        slope_mm_s,
                        to_mhz,
                        rate_mm_s: self.rate_mm_s,
                    });
                }
                (0.0, excite)
            }
        };
        let ramp_ms = change_mm / f64::from(self.rate_mm_s) * 1e3;
        if ramp_ms > held_ms {
            return Err(TestError::RampTooSlow {
                ramp_ms,
                rate_mm_s: self.rate_mm_s,
                held_ms,
            });
        }
        Ok(())
    }

    /// The couple the test commands `t_s` seconds after it began, m
    /// (drive 1 at +couple, drive 2 at -couple): the signal during the
    /// excitation, then back to zero at the test's rate and zero after
    /// (a free decay's; a closed loop's release hands the couple to the
    /// controller at the excitation's end instead). Zero before the start.
    pub fn couple_m(&self, t_s: f64) -> f64 {
        if t_s < 0.0 {
            return 0.0;
        }
        let excite_s = self.excite_s();
        if t_s < excite_s {
            return self.signal_at(t_s);
        }
        let last = self.signal_at(excite_s);
        let back = self.rate_m_s() * (t_s - excite_s);
        last.signum() * (last.abs() - back).max(0.0)
    }

    /// The excitation's value at `t_s` (0 <= t_s <= its length), m; at its
    /// very end, the value its last level ramped to.
    fn signal_at(&self, t_s: f64) -> f64 {
        let a = self.amplitude_m();
        let rate = self.rate_m_s();
        let excite_s = self.excite_s();
        // A level `level` reached from `from` at the rate, `since_s` after
        // the change began.
        let ramp = |from: f64, level: f64, since_s: f64| {
            let step = rate * since_s.max(0.0);
            from + (level - from).clamp(-step, step)
        };
        match self.signal {
            TestSignal::Step => ramp(0.0, a, t_s),
            TestSignal::Doublet => {
                let half = excite_s / 2.0;
                if t_s < half {
                    ramp(0.0, a, t_s)
                } else {
                    ramp(a, -a, t_s - half)
                }
            }
            TestSignal::Chirp { from_mhz, to_mhz } => {
                let t = t_s.min(excite_s);
                let (f0, f1) = (f64::from(from_mhz) * 1e-3, f64::from(to_mhz) * 1e-3);
                let phase = std::f64::consts::TAU * (f0 * t + (f1 - f0) * t * t / (2.0 * excite_s));
                a * phase.sin()
            }
            TestSignal::Prbs { hold_ms, seed } => {
                let hold_s = f64::from(hold_ms) * 1e-3;
                // The level index; at the excitation's end, its last level.
                let n = ((t_s / hold_s).floor() as u64)
                    .min(((excite_s / hold_s).ceil() as u64).saturating_sub(1));
                let (before, level) = prbs_levels(seed, n);
                let (before, level) = (if n == 0 { 0.0 } else { a * before }, a * level);
                ramp(before, level, t_s - n as f64 * hold_s)
            }
        }
    }
}

/// The PRBS's levels (+-1) number `n - 1` and `n`.
fn prbs_levels(seed: u16, n: u64) -> (f64, f64) {
    let mut lfsr = if seed == 0 { 0xACE1u16 } else { seed };
    let bit = |lfsr: &mut u16| {
        let b = (*lfsr ^ (*lfsr >> 2) ^ (*lfsr >> 3) ^ (*lfsr >> 5)) & 1;
        *lfsr = (*lfsr >> 1) | (b << 15);
        if b == 1 {
            1.0
        } else {
            -1.0
        }
    };
    let mut before = 0.0;
    let mut level = bit(&mut lfsr);
    for _ in 0..n {
        before = level;
        level = bit(&mut lfsr);
    }
    (before, level)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn test(signal: TestSignal) -> TwistTest {
        TwistTest {
            signal,
            amplitude_mm: 10,
            rate_mm_s: 100,
            excite_ms: 10_000,
            observe_ms: 5_000,
            twist_bound_mdeg: 2_000,
            after: AfterExcitation::FreeDecay,
        }
    }

    #[test]
    fn every_signal_starts_and_ends_at_zero_within_its_amplitude_and_rate() {
        for signal in [
            TestSignal::Step,
            TestSignal::Doublet,
            TestSignal::Chirp {
                from_mhz: 100,
                to_mhz: 1_000,
            },
            TestSignal::Prbs {
                hold_ms: 300,
                seed: 7,
            },
        ] {
            let t = test(signal);
            t.check().unwrap();
            let dt = 1e-3;
            let values: Vec<f64> = (0..=16_000).map(|k| t.couple_m(k as f64 * dt)).collect();
            assert_eq!(values[0], 0.0, "{signal:?}");
            assert_eq!(*values.last().unwrap(), 0.0, "{signal:?}");
            let steepest = values
                .windows(2)
                .map(|w| (w[1] - w[0]).abs() / dt)
                .fold(0.0, f64::max);
            assert!(
                steepest <= t.rate_m_s() * 1.000_001,
                "{signal:?}: {steepest}"
            );
            let largest = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(largest <= t.amplitude_m() + 1e-12, "{signal:?}");
            assert!(largest > 0.9 * t.amplitude_m(), "{signal:?}: {largest}");
            assert!(
                t.back_at_zero_s() <= t.excite_s() + 0.2 + 1e-9,
                "{signal:?}"
            );
        }
    }

    #[test]
    fn the_prbs_is_maximal_and_seeded() {
        // A maximal 16-bit LFSR repeats after 65535 levels, not before.
        let first = prbs_levels(1, 0).1;
        let levels: Vec<f64> = (0..40).map(|n| prbs_levels(1, n).1).collect();
        assert_eq!(levels[0], first);
        assert!(levels.iter().any(|l| *l > 0.0) && levels.iter().any(|l| *l < 0.0));
        assert_ne!(
            (0..40).map(|n| prbs_levels(2, n).1).collect::<Vec<_>>(),
            levels
        );
        let mut lfsr = 1u16;
        let mut period = 0;
        loop {
            let b = (lfsr ^ (lfsr >> 2) ^ (lfsr >> 3) ^ (lfsr >> 5)) & 1;
            lfsr = (lfsr >> 1) | (b << 15);
            period += 1;
            if lfsr == 1 {
                break;
            }
        }
        assert_eq!(period, 65_535);
    }

    #[test]
    fn a_test_that_cannot_be_run_as_asked_is_refused_by_name() {
        let mut t = test(TestSignal::Prbs {
            hold_ms: 100,
            seed: 1,
        });
        t.rate_mm_s = 100; // 20 mm in 200 ms > 100 ms held
        assert!(matches!(t.check(), Err(TestError::RampTooSlow { .. })));
        let mut t = test(TestSignal::Chirp {
            from_mhz: 100,
            to_mhz: 5_000,
        });
        assert!(matches!(t.check(), Err(TestError::ChirpTooSteep { .. })));
        t.signal = TestSignal::Chirp {
            from_mhz: 500,
            to_mhz: 100,
        };
        assert!(matches!(t.check(), Err(TestError::ChirpDown { .. })));
        let mut t = test(TestSignal::Step);
        t.amplitude_mm = 0;
        assert_eq!(t.check(), Err(TestError::Zero("the amplitude")));
        let mut t = test(TestSignal::Step);
        t.observe_ms = MAX_TEST_MS;
        assert!(matches!(t.check(), Err(TestError::TooLong(_))));
    }
}
