//! One crane's controller: checks each incoming state sample, runs the law,
//! and builds the command and the telemetry. Pure (the caller supplies the
//! wall-clock times), so the in-process harness and the Zenoh service run the
//! very same code and a lockstep run reproduces an in-process one exactly.

use protocol::{
    ActuatorCommand, CommandMode, ControllerTelemetry, CraneId, StateSample, StatusBits,
};
use thiserror::Error;

use nalgebra::Vector2;

use crate::config::ControllerConfig;
use crate::design::DesignError;
use crate::design::TwistModel;
use crate::laws::{ControlLaw, Law, LawInput, LawOutput, LawState};
use crate::predictor::DelayPredictor;

/// Why a state sample was not used. Each is counted by the caller.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum SampleRejection {
    /// For another crane.
    #[error("sample for crane {got}, this controller serves crane {expected}")]
    WrongCrane {
        /// Our crane.
        expected: CraneId,
        /// The sample's.
        got: CraneId,
    },
    /// Not newer than the last sample used.
    #[error("sample seq {got} is not after the last used seq {last}")]
    OutOfOrder {
        /// Last used seq.
        last: u64,
        /// This seq.
        got: u64,
    },
    /// Its plant time does not advance.
    #[error("sample time {got_ns} ns does not advance past {last_ns} ns")]
    TimeNotIncreasing {
        /// Last sample time.
        last_ns: u64,
        /// This sample time.
        got_ns: u64,
    },
    /// The law's output was not finite: the law was started again.
    #[error("the law's output was not finite; it was started again")]
    LawDiverged,
    /// A physical value is NaN, infinite or impossible (see the MAX_
    /// bounds), or the rope length not positive.
    #[error("sample field {field} is invalid: {value}")]
    InvalidValue {
        /// Which field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
}

/// The result of one accepted sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The command to publish (its `publish_unix_ns` is for the caller to set
    /// just before publishing).
    pub command: ActuatorCommand,
    /// The law's output.
    pub output: LawOutput,
    /// The dt used, s.
    pub dt_s: f64,
}

/// Samples in a row refused as behind the newest one taken before the
/// controller follows the stream it is being sent (a resync). Without it,
/// one forged or corrupted sample with a seq or time far ahead would blind
/// the controller for good (found by the hostile-payload test); with it,
/// the real stream wins back after 10 samples (100 ms at 100 Hz), while the
/// plant edge's watchdog (3 periods) has already brought the trolleys to a
/// safe stop. Keeping forged samples off the key at all is the router's
/// access control's job.
pub const RESYNC_AFTER_SAMPLES: u32 = 10;

/// The samples behind the newest one taken, on their way to a resync
/// ([`RESYNC_AFTER_SAMPLES`]). Only a stream that advances counts: a plant
/// that restarted, or a gateway that replaced it, publishes seq 0, 1, 2 ...
/// again, while a replay of one old sample (a rogue on the key, a looping
/// recorder) repeats a seq. Ten replays of one old sample in a burst once
/// made the controller follow the replay for a period (the rogue-payload
/// test, in about one run of twenty); now a sample counts only if its seq
/// is above the previous one behind. The comparison is with the previous
/// sample, not the highest seen, so that one forged seq far ahead among
/// the samples behind cannot hold a real stream back for good.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct BehindStream {
    in_a_row: u32,
    previous_seq: Option<u64>,
}

impl BehindStream {
    /// A sample ahead of the newest taken arrived: nothing is behind.
    pub fn caught_up(&mut self) {
        *self = BehindStream::default();
    }

    /// A sample `seq` behind the newest taken arrived: true when the
    /// stream behind has advanced for [`RESYNC_AFTER_SAMPLES`] samples in
    /// a row and is now the one to follow (the count starts again).
    pub fn behind(&mut self, seq: u64) -> bool {
        let advances = self.previous_seq.is_none_or(|previous| seq > previous);
        self.previous_seq = Some(seq);
        if !advances {
            return false;
        }
        self.in_a_row += 1;
        if self.in_a_row < RESYNC_AFTER_SAMPLES {
            return false;
        }
        self.caught_up();
        true
    }
}

/// The state subscriber's filter, written once for the service and its
/// tests: a sample is taken when it is newer than the newest taken, or
/// when the stream behind it has advanced for [`RESYNC_AFTER_SAMPLES`]
/// samples in a row ([`BehindStream`]); anything else (a replay, a stale
/// sample) is refused.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct StateFilter {
    /// The newest seq taken, plus one (0: none yet).
    newest: u64,
    behind: BehindStream,
}

impl StateFilter {
    /// Whether the sample `seq` is taken.
    pub fn admit(&mut self, seq: u64) -> bool {
        let fresh = seq.saturating_add(1) > self.newest;
        let resync = !fresh && self.behind.behind(seq);
        if fresh || resync {
            self.behind.caught_up();
            self.newest = seq.saturating_add(1);
        }
        fresh || resync
    }
}

/// A gap between samples longer than this many nominal periods starts a
/// new stream (dt = one period).
pub const MAX_DT_PERIODS: u64 = 100;

/// The largest twist a sample may report, rad: a quarter turn, far past
/// anything the models cover (scenarios start within 45 degrees).
pub const MAX_TWIST_RAD: f64 = std::f64::consts::FRAC_PI_2;
/// The largest twist rate, rad/s (a full turn in 0.6 s).
pub const MAX_TWIST_RATE_RAD_S: f64 = 10.0;
/// The largest skew trolley position, m (a skew trolley travels
/// centimetres to decimetres).
pub const MAX_SKEW_M: f64 = 10.0;
/// The longest rope, m (an RTG lifts some 20 m).
pub const MAX_ROPE_M: f64 = 200.0;

/// One crane's controller.
#[derive(Debug, Clone)]
pub struct CraneController {
    crane_id: CraneId,
    law: Law,
    nominal_period_ns: u64,
    last: Option<(u64, u64)>,
    behind: BehindStream,
    resyncs: u64,
    law_resets: u64,
    config: ControllerConfig,
    next_command_seq: u64,
    next_telemetry_seq: u64,
    period_mismatches: u64,
    last_output: Option<LawOutput>,
    last_state_seq: u64,
    last_sample_time_ns: u64,
    predictor: Option<DelayPredictor>,
}

impl CraneController {
    /// How often the law diverged and was started again.
    pub fn law_resets(&self) -> u64 {
        self.law_resets
    }

    /// How often the controller followed a stream that had fallen behind
    /// its newest sample ([`RESYNC_AFTER_SAMPLES`]).
    pub fn resyncs(&self) -> u64 {
        self.resyncs
    }

    /// A controller for `crane_id` running the configured law.
    pub fn new(crane_id: CraneId, config: &ControllerConfig) -> Result<Self, DesignError> {
        Ok(CraneController {
            crane_id,
            law: Law::build(config)?,
            nominal_period_ns: (config.nominal_period_s * 1e9).round() as u64,
            last: None,
            behind: BehindStream::default(),
            resyncs: 0,
            law_resets: 0,
            config: config.clone(),
            next_command_seq: 0,
            next_telemetry_seq: 0,
            period_mismatches: 0,
            last_output: None,
            last_state_seq: 0,
            last_sample_time_ns: 0,
            predictor: DelayPredictor::new(
                TwistModel::new(&config.model),
                config.prediction_delay_s,
            ),
        })
    }

    /// Checks a sample, runs the law on it, returns the command.
    pub fn on_sample(
        &mut self,
        sample: &StateSample,
        receive_unix_ns: u64,
    ) -> Result<Step, SampleRejection> {
        if sample.crane_id != self.crane_id {
            return Err(SampleRejection::WrongCrane {
                expected: self.crane_id,
                got: sample.crane_id,
            });
        }
        // Finite and physically possible: a finite but absurd value (a twist
        // of 1e300 rad) would drive the adaptive laws' gains to infinity
        // and every later command to NaN (found by the hostile-payload test).
        for (field, value, bound) in [
            ("twist_angle_rad", sample.twist_angle_rad, MAX_TWIST_RAD),
            (
                "twist_rate_rad_s",
                sample.twist_rate_rad_s,
                MAX_TWIST_RATE_RAD_S,
            ),
            ("skew_position_1_m", sample.skew_position_1_m, MAX_SKEW_M),
            ("skew_position_2_m", sample.skew_position_2_m, MAX_SKEW_M),
        ] {
            if !(value.is_finite() && value.abs() <= bound) {
                return Err(SampleRejection::InvalidValue { field, value });
            }
        }
        if !(sample.rope_length_m.is_finite()
            && sample.rope_length_m > 0.0
            && sample.rope_length_m <= MAX_ROPE_M)
        {
            return Err(SampleRejection::InvalidValue {
                field: "rope_length_m",
                value: sample.rope_length_m,
            });
        }
        let behind = match self.last {
            Some((last_seq, _)) if sample.seq <= last_seq => Some(SampleRejection::OutOfOrder {
                last: last_seq,
                got: sample.seq,
            }),
            Some((_, last_ns)) if sample.sample_time_ns <= last_ns => {
                Some(SampleRejection::TimeNotIncreasing {
                    last_ns,
                    got_ns: sample.sample_time_ns,
                })
            }
            _ => None,
        };
        if let Some(rejection) = behind {
            if !self.behind.behind(sample.seq) {
                return Err(rejection);
            }
            self.resyncs += 1;
            self.last = None;
            // The commands in flight belong to the stream left behind.
            if let Some(p) = self.predictor.as_mut() {
                p.clear();
            }
        }
        self.behind.caught_up();
        let dt_ns = match self.last {
            None => self.nominal_period_ns,
            // A gap of more than MAX_DT_PERIODS is a new stream, not a step
            // to integrate over (a corrupted time would otherwise hand the
            // law a dt of hours).
            Some((_, last_ns))
                if sample.sample_time_ns - last_ns > MAX_DT_PERIODS * self.nominal_period_ns =>
            {
                self.nominal_period_ns
            }
            Some((_, last_ns)) => sample.sample_time_ns - last_ns,
        };
        // A dt that is not the nominal period (a lost sample, another plant
        // rate) is used as measured, and counted.
        if dt_ns.abs_diff(self.nominal_period_ns) * 100 > self.nominal_period_ns {
            self.period_mismatches += 1;
        }
        self.last = Some((sample.seq, sample.sample_time_ns));
        let dt_s = dt_ns as f64 * 1e-9;
        let measured = Vector2::new(sample.twist_angle_rad, sample.twist_rate_rad_s);
        let state = match self.predictor.as_mut() {
            Some(p) => p.predict(
                sample.sample_time_ns,
                measured,
                sample.skew_position_1_m,
                sample.rope_length_m,
            ),
            None => measured,
        };
        let output = self.law.update(&LawInput {
            dt_s,
            twist_angle_rad: state[0],
            twist_rate_rad_s: state[1],
            rope_length_m: sample.rope_length_m,
            command_overridden: sample.status.contains(StatusBits::RATE_LIMITED)
                || sample.status.contains(StatusBits::TRAVEL_CLAMPED)
                || sample.status.contains(StatusBits::SAFE_STOP),
        });
        if !output.skew_displacement_m.is_finite() {
            // A diverged law is started again from its configuration rather
            // than left to command NaN for ever.
            self.law_resets += 1;
            if let Ok(law) = Law::build(&self.config) {
                self.law = law;
            }
            return Err(SampleRejection::LawDiverged);
        }
        if let Some(p) = self.predictor.as_mut() {
            p.sent(sample.sample_time_ns, output.skew_displacement_m);
        }
        self.last_output = Some(output);
        self.last_state_seq = sample.seq;
        self.last_sample_time_ns = sample.sample_time_ns;
        let command = ActuatorCommand {
            crane_id: self.crane_id,
            seq: self.next_command_seq,
            answers_state_seq: sample.seq,
            state_receive_unix_ns: receive_unix_ns,
            publish_unix_ns: 0,
            skew_displacement_m: output.skew_displacement_m,
            mode: CommandMode::Track,
        };
        self.next_command_seq += 1;
        Ok(Step {
            command,
            output,
            dt_s,
        })
    }

    /// The law's internals.
    pub fn law_state(&self) -> LawState {
        self.law.state()
    }

    /// Telemetry for the last sample, with the caller's timing figures.
    pub fn telemetry(
        &mut self,
        publish_unix_ns: u64,
        step_time_ns: u32,
        residence_ns: u32,
    ) -> ControllerTelemetry {
        let s = self.law.state();
        let seq = self.next_telemetry_seq;
        self.next_telemetry_seq += 1;
        ControllerTelemetry {
            crane_id: self.crane_id,
            seq,
            answers_state_seq: self.last_state_seq,
            sample_time_ns: self.last_sample_time_ns,
            publish_unix_ns,
            law: s.law,
            feedback_gain_f: s.feedback_gain_f,
            feedforward_gain_g: s.feedforward_gain_g,
            lyapunov_p: s.lyapunov_p,
            irl_updates_accepted: s.irl_updates_accepted,
            irl_updates_rejected: s.irl_updates_rejected,
            irl_last_outcome: s.irl_last_outcome,
            saturated: self.last_output.is_some_and(|o| o.saturated),
            step_time_ns,
            residence_ns,
        }
    }

    /// Samples whose dt differed from the nominal period by more than 1 %.
    pub fn period_mismatches(&self) -> u64 {
        self.period_mismatches
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::StatusBits;

    fn controller() -> CraneController {
        let table: toml::Table = include_str!("../../scenarios/ci-short.toml")
            .parse()
            .unwrap();
        CraneController::new(7, &ControllerConfig::from_table(&table).unwrap()).unwrap()
    }

    fn sample(seq: u64) -> StateSample {
        StateSample {
            crane_id: 7,
            seq,
            sample_time_ns: seq * 10_000_000,
            publish_unix_ns: 0,
            twist_angle_rad: 0.01,
            twist_rate_rad_s: 0.0,
            rope_length_m: 20.0,
            skew_position_1_m: 0.0,
            skew_position_2_m: 0.0,
            status: StatusBits::empty(),
        }
    }

    #[test]
    fn an_absurd_sample_is_refused_and_a_long_gap_is_not_integrated_over() {
        let mut c = controller();
        c.on_sample(&sample(0), 0).unwrap();
        let absurd = StateSample {
            twist_angle_rad: -1e300,
            ..sample(1)
        };
        assert!(matches!(
            c.on_sample(&absurd, 0),
            Err(SampleRejection::InvalidValue {
                field: "twist_angle_rad",
                ..
            })
        ));
        let far = StateSample {
            rope_length_m: 1e6,
            ..sample(1)
        };
        assert!(c.on_sample(&far, 0).is_err());
        // An hour later: a new stream, one nominal period of dt.
        let later = StateSample {
            sample_time_ns: 3_600_000_000_000,
            ..sample(2)
        };
        let step = c.on_sample(&later, 0).unwrap();
        assert_eq!(step.dt_s, 0.01);
        assert!(step.command.skew_displacement_m.is_finite());
    }

    #[test]
    fn one_sample_far_ahead_does_not_blind_the_controller_for_good() {
        let mut c = controller();
        for seq in 0..5 {
            c.on_sample(&sample(seq), 0).unwrap();
        }
        // A corrupted or forged sample, far ahead: taken (it is newer).
        c.on_sample(&sample(1 << 30), 0).unwrap();
        // The real stream is behind it: refused, until it has been behind
        // for RESYNC_AFTER_SAMPLES samples in a row; then followed.
        for seq in 5..5 + u64::from(RESYNC_AFTER_SAMPLES) - 1 {
            assert!(matches!(
                c.on_sample(&sample(seq), 0),
                Err(SampleRejection::OutOfOrder { .. })
            ));
        }
        let resumed = 5 + u64::from(RESYNC_AFTER_SAMPLES) - 1;
        let step = c.on_sample(&sample(resumed), 0).unwrap();
        assert_eq!(step.command.answers_state_seq, resumed);
        assert_eq!(c.resyncs(), 1);
        // From there on, the ordinary rules.
        c.on_sample(&sample(resumed + 1), 0).unwrap();
        assert!(c.on_sample(&sample(resumed), 0).is_err());
    }

    #[test]
    fn replays_of_one_old_sample_never_take_the_stream_over() {
        let mut c = controller();
        for seq in 0..50 {
            c.on_sample(&sample(seq), 0).unwrap();
        }
        // A rogue replays sample 0 many times between two real samples.
        for _ in 0..3 * RESYNC_AFTER_SAMPLES {
            assert!(c.on_sample(&sample(0), 0).is_err());
        }
        assert_eq!(c.resyncs(), 0);
        c.on_sample(&sample(50), 0).unwrap();
        // Replays interleaved with a restarted plant's advancing stream do
        // not hold it back either.
        let mut stream = BehindStream::default();
        let mut followed = None;
        for seq in 1..=u64::from(RESYNC_AFTER_SAMPLES) {
            if stream.behind(seq) {
                followed = Some(seq);
            }
            assert!(!stream.behind(0));
        }
        assert_eq!(followed, Some(u64::from(RESYNC_AFTER_SAMPLES)));
        // Nor does a forged seq far ahead among them.
        let mut stream = BehindStream::default();
        let resynced = (100..100 + u64::from(RESYNC_AFTER_SAMPLES))
            .flat_map(|seq| [seq, 1 << 39])
            .filter(|&seq| stream.behind(seq))
            .count();
        assert_eq!(resynced, 1);
    }
}
