//! An operator's twist test inside the cycle ([`protocol::twist_test`]):
//! the gateway's own excitation of the couple, through the same gate,
//! limiter, watchdog and latches as the controller's commands (never a
//! second, weaker path), then the observation of the twist.
//!
//! Refused unless the crane is at rest ([`REST_WINDOW_S`] of samples
//! with the twist steady, the rope steady and the couple at zero), the
//! drives enabled and following, and the test within a share of the
//! crane's travel and rate ([`TEST_TRAVEL_SHARE`],
//! [`crate::config::JOG_RATE_SHARE`]). While it excites, the controller's
//! commands are refused ([`Rejection::Testing`]); a fault, a disable or
//! the test's own abort ends it. It aborts, latching
//! [`FaultCode::TestAborted`] on the gateway (the couple brought to rest
//! at zero), when the twist passes the test's bound, or when, after the
//! excitation, the twist's envelope grows: the largest |twist| over a
//! window longer than two periods of the crane's twist more than
//! [`GROWTH_FACTOR`] times the one over the window before (plus two
//! encoder steps for the quantization). A free decay never grows; a
//! closed loop that does is unstable, or wired the wrong way round.

use std::collections::VecDeque;

use protocol::twist_test::{AfterExcitation, TestError, TestProgress, TestState, TwistTest};

use super::*;

/// How long the crane must have been at rest before a test starts, s.
pub const REST_WINDOW_S: f64 = 2.0;

/// At rest: the twist moved less than this over the window, rad (0.1
/// deg: two steps of a 13-bit encoder).
pub const REST_TWIST_RANGE_RAD: f64 = 0.1 * std::f64::consts::PI / 180.0;

/// At rest: the rope's length moved less than this over the window, m.
pub const REST_ROPE_RANGE_M: f64 = 0.01;

/// At rest: the applied couple within this of zero over the window, m
/// (the signal is about zero; a couple held elsewhere is control on).
pub const REST_COUPLE_M: f64 = 0.001;

/// A test's amplitude is at most this share of the travel.
pub const TEST_TRAVEL_SHARE: f64 = 0.25;

/// The largest abort bound a test may ask for, rad (5 deg).
pub const MAX_TEST_TWIST_RAD: f64 = 5.0 * std::f64::consts::PI / 180.0;

/// How much the twist's envelope may grow from one window to the next
/// after the excitation before the test aborts.
pub const GROWTH_FACTOR: f64 = 1.25;

/// Why a test was not started: nothing moved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TestRefused {
    /// The test is not one that can run as asked.
    #[error("{0}: nothing moved")]
    Invalid(#[from] TestError),
    /// A fault is latched.
    #[error("a fault is latched: acknowledge it first; nothing moved")]
    FaultLatched,
    /// An operator disabled the drives.
    #[error("the drives are disabled: enable them first; nothing moved")]
    Disabled,
    /// The drives are being enabled, or a drive brought inside.
    #[error("the drives are being enabled or a drive brought inside: wait for them to follow the couple; nothing moved")]
    Enabling,
    /// A test is already running.
    #[error("a twist test is already running: nothing changed")]
    Running,
    /// An amplitude above the share of the travel a test may use.
    #[error("the amplitude {amplitude_mm} mm is more than {share:.0} % of the travel ±{travel_mm:.0} mm: nothing moved")]
    TooLarge {
        /// Asked, mm.
        amplitude_mm: u16,
        /// The share allowed, %.
        share: f64,
        /// The travel, mm.
        travel_mm: f64,
    },
    /// A rate above the jog's.
    #[error(
        "the test's rate {rate_mm_s} mm/s is more than the jog's {jog_mm_s:.0} mm/s: nothing moved"
    )]
    TooFast {
        /// Asked, mm/s.
        rate_mm_s: u16,
        /// The jog's rate, mm/s.
        jog_mm_s: f64,
    },
    /// An abort bound above what a test may twist.
    #[error("the bound {bound_deg:.2} deg is more than a test may twist ({max_deg:.1} deg): nothing moved")]
    BoundTooLarge {
        /// Asked, deg.
        bound_deg: f64,
        /// The most, deg.
        max_deg: f64,
    },
    /// The crane is not at rest.
    #[error("the crane is not at rest: {0}; nothing moved")]
    NotAtRest(String),
}

/// The last [`REST_WINDOW_S`] of samples, for the at-rest check.
#[derive(Debug, Clone, Default)]
pub(super) struct RestWatch {
    /// (twist, rope length, applied couple) per sample.
    samples: VecDeque<(f64, f64, f64)>,
    capacity: usize,
}

impl RestWatch {
    pub(super) fn new(period_s: f64) -> Self {
        let capacity = (REST_WINDOW_S / period_s).ceil().max(1.0) as usize;
        Self {
            samples: VecDeque::with_capacity(capacity),
            capacity,
        }
    }

    pub(super) fn push(&mut self, twist_rad: f64, rope_m: f64, couple_m: f64) {
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back((twist_rad, rope_m, couple_m));
    }

    /// A gap (an incomplete SYNC, a fault) starts the window again.
    pub(super) fn clear(&mut self) {
        self.samples.clear();
    }

    /// Why the crane is not at rest, if it is not.
    fn not_at_rest(&self) -> Option<String> {
        if self.samples.len() < self.capacity {
            return Some(format!(
                "{REST_WINDOW_S:.0} s of complete samples are needed, {} in a row so far",
                self.samples.len()
            ));
        }
        let range = |f: fn(&(f64, f64, f64)) -> f64| {
            self.samples
                .iter()
                .map(f)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                    (lo.min(v), hi.max(v))
                })
        };
        let (lo, hi) = range(|s| s.0);
        if hi - lo > REST_TWIST_RANGE_RAD {
            return Some(format!(
                "the twist moved {:.2} deg in the last {REST_WINDOW_S:.0} s (at most {:.2})",
                (hi - lo).to_degrees(),
                REST_TWIST_RANGE_RAD.to_degrees()
            ));
        }
        let (lo, hi) = range(|s| s.1);
        if hi - lo > REST_ROPE_RANGE_M {
            return Some(format!(
                "the rope moved {:.3} m in the last {REST_WINDOW_S:.0} s (at most {REST_ROPE_RANGE_M} m): hoist stopped?",
                hi - lo
            ));
        }
        let (lo, hi) = range(|s| s.2);
        if lo.abs().max(hi.abs()) > REST_COUPLE_M {
            return Some(format!(
                "the couple stood up to {:.1} mm from zero in the last {REST_WINDOW_S:.0} s (at most {:.1}): anti-twist control is on?",
                lo.abs().max(hi.abs()) * 1e3,
                REST_COUPLE_M * 1e3
            ));
        }
        None
    }
}

/// A test the cycle runs.
#[derive(Debug, Clone)]
pub(super) struct TestRun {
    pub(super) progress: TestProgress,
    /// The seq of the test's next command to the gate.
    next_seq: u64,
    /// The envelope windows after the excitation: the current one's start
    /// (s into the test) and peak, and the previous one's peak.
    window: (f64, f64, Option<f64>),
    window_s: f64,
    resolution_rad: f64,
}

impl TestRun {
    fn running(&self) -> bool {
        matches!(
            self.progress.state,
            TestState::Exciting | TestState::Observing
        )
    }
}

impl Cycle {
    /// An operator's twist test, started at the next sample; refused,
    /// touching nothing, unless the crane is at rest with its drives
    /// following and the test within the crane's limits.
    pub fn start_test(&mut self, test: TwistTest) -> Result<(), TestRefused> {
        test.check()?;
        if !self.latched.is_empty() {
            return Err(TestRefused::FaultLatched);
        }
        if self.disabled {
            return Err(TestRefused::Disabled);
        }
        if self.enabling() || self.bringing_inside.is_some() {
            return Err(TestRefused::Enabling);
        }
        if self.testing() {
            return Err(TestRefused::Running);
        }
        let travel_m = self.config.can.drive_limit_m;
        if test.amplitude_m() > TEST_TRAVEL_SHARE * travel_m {
            return Err(TestRefused::TooLarge {
                amplitude_mm: test.amplitude_mm,
                share: TEST_TRAVEL_SHARE * 100.0,
                travel_mm: travel_m * 1e3,
            });
        }
        let jog_m_s = self.config.gateway.skew_rate_limit_m_s * crate::config::JOG_RATE_SHARE;
        if test.rate_m_s() > jog_m_s {
            return Err(TestRefused::TooFast {
                rate_mm_s: test.rate_mm_s,
                jog_mm_s: jog_m_s * 1e3,
            });
        }
        if test.twist_bound_rad() > MAX_TEST_TWIST_RAD {
            return Err(TestRefused::BoundTooLarge {
                bound_deg: test.twist_bound_rad().to_degrees(),
                max_deg: MAX_TEST_TWIST_RAD.to_degrees(),
            });
        }
        if let Some(why) = self.rest.not_at_rest() {
            return Err(TestRefused::NotAtRest(why));
        }
        // Two periods of a twist whose ropes hang at the container's
        // corners (omega^2 = 3 g / l), the longest the gravity model gives
        // for ropes that do not lean outward; a second at least.
        let rope_m = self.rope_ref.map_or(0.0, |r| r.length_m);
        let corner_period_s = std::f64::consts::TAU * (rope_m / (3.0 * 9.81)).sqrt();
        self.test = Some(TestRun {
            progress: TestProgress {
                test,
                first_seq: self.syncs,
                samples: 0,
                state: TestState::Exciting,
            },
            next_seq: self.gate.last_seq().map_or(0, |s| s.saturating_add(1)),
            window: (test.back_at_zero_s(), 0.0, None),
            window_s: (2.0 * corner_period_s).max(1.0),
            resolution_rad: continuity::encoder_resolution_rad(
                self.config.can.encoder_counts_per_revolution,
            ),
        });
        tracing::info!(?test, first_seq = self.syncs, "twist test started");
        Ok(())
    }

    /// Whether an operator's twist test is running.
    pub fn testing(&self) -> bool {
        self.test.as_ref().is_some_and(TestRun::running)
    }

    /// The twist test running, or the last one.
    pub fn test_progress(&self) -> Option<&TestProgress> {
        self.test.as_ref().map(|t| &t.progress)
    }

    /// Whether the controller's commands are refused for the test: while
    /// it excites, and after it for a free decay (the loop judges no
    /// deadline then).
    pub fn test_refuses_commands(&self) -> bool {
        self.test.as_ref().is_some_and(|t| match t.progress.state {
            TestState::Exciting => true,
            TestState::Observing => t.progress.test.after == AfterExcitation::FreeDecay,
            _ => false,
        })
    }

    /// A running test stopped by something else (a fault latched, a
    /// disable): named, its couple left to the safe stop.
    pub(super) fn stop_test(&mut self, reason: &str) {
        if let Some(t) = self.test.as_mut().filter(|t| t.running()) {
            tracing::warn!(reason, "twist test stopped");
            t.progress.state = TestState::Aborted {
                reason: reason.to_owned(),
            };
        }
    }

    /// The test's part of a complete sample: its status bit, its abort
    /// checks, and its command for the next period to the gate.
    pub(super) fn test_sample(&mut self, sample: &mut StateSample, events: &mut Vec<SafetyEvent>) {
        let period_s = self.period_ns as f64 * 1e-9;
        let Some(run) = self.test.as_mut().filter(|t| t.running()) else {
            return;
        };
        sample.status = sample.status | StatusBits::TWIST_TEST;
        let test = run.progress.test;
        let t_s = sample.seq.saturating_sub(run.progress.first_seq) as f64 * period_s;
        run.progress.samples += 1;
        match run.judge(t_s, sample.twist_angle_rad) {
            Some(reason) => {
                tracing::error!(reason, "twist test aborted");
                run.progress.state = TestState::Aborted {
                    reason: reason.clone(),
                };
                let node = self.own_node();
                self.details.push((node, FaultCode::TestAborted, reason));
                self.latch_about(node, FaultCode::TestAborted, events);
            }
            None if t_s >= test.duration_s() => {
                tracing::info!(samples = run.progress.samples, "twist test done");
                run.progress.state = TestState::Done;
                if test.after == AfterExcitation::FreeDecay {
                    // The controller's next command is taken whatever its
                    // seq (the test's came after its last), and until then
                    // zero is held.
                    self.gate.safe_stop();
                }
            }
            None if t_s >= test.excite_s() && test.after == AfterExcitation::ClosedLoop => {
                if run.progress.state == TestState::Exciting {
                    run.progress.state = TestState::Observing;
                    // The controller's next command takes the couple,
                    // whatever its seq.
                    self.gate.safe_stop();
                }
            }
            None => {
                if t_s >= test.excite_s() {
                    run.progress.state = TestState::Observing;
                }
                let command = ActuatorCommand {
                    crane_id: self.config.gateway.crane,
                    seq: run.next_seq,
                    answers_state_seq: sample.seq,
                    state_receive_unix_ns: 0,
                    publish_unix_ns: 0,
                    skew_displacement_m: test.couple_m(t_s),
                    mode: protocol::CommandMode::Track,
                };
                run.next_seq = run.next_seq.saturating_add(1);
                if let Err(e) = self.gate.offer(&command, sample.seq) {
                    // Cannot happen for a test that passed its checks; if
                    // it does, the test ends rather than run on a gate it
                    // cannot drive.
                    self.stop_test(&format!("the gate refused the test's command: {e}"));
                }
            }
        }
    }
}

impl TestRun {
    /// Why the test must abort at `t_s` with the twist at `twist_rad`, if
    /// it must: past its bound, or (once the couple is free) an envelope
    /// that grows.
    fn judge(&mut self, t_s: f64, twist_rad: f64) -> Option<String> {
        let test = self.progress.test;
        if twist_rad.abs() > test.twist_bound_rad() {
            return Some(format!(
                "the twist reached {:+.2} deg {t_s:.2} s into the test, past its bound ±{:.2} deg",
                twist_rad.to_degrees(),
                test.twist_bound_rad().to_degrees()
            ));
        }
        // The envelope, once the couple is back at zero (a free decay) or
        // handed to the controller (a release).
        let free_from = match test.after {
            AfterExcitation::FreeDecay => test.back_at_zero_s(),
            AfterExcitation::ClosedLoop => test.excite_s(),
        };
        if t_s < free_from {
            return None;
        }
        let (start, peak, before) = &mut self.window;
        if t_s >= *start + self.window_s {
            (*start, *before, *peak) = (t_s, Some(*peak), 0.0);
        }
        *peak = peak.max(twist_rad.abs());
        // Judged as the window fills: a growth is caught at once, not at
        // the window's end.
        let before = (*before)?;
        let allowed = GROWTH_FACTOR * before + 2.0 * self.resolution_rad;
        let grew = (*peak > allowed).then(|| {
            format!(
                "the twist grew from ±{:.2} deg to ±{:.2} deg within {:.1} s after the excitation, where it should decay (more than {GROWTH_FACTOR} times): unstable, or the couple wired the wrong way round?",
                before.to_degrees(),
                peak.to_degrees(),
                self.window_s
            )
        });
        grew
    }
}
