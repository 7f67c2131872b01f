//! One crane's controller: checks each incoming state sample, runs the law,
//! and builds the command and the telemetry. Pure (the caller supplies the
//! wall-clock times), so the in-process harness and the Zenoh service run the
//! very same code and a lockstep run reproduces an in-process one exactly.

use protocol::{
    ActuatorCommand, CommandMode, ControllerTelemetry, CraneId, StateSample, StatusBits,
};
use thiserror::Error;

use crate::config::ControllerConfig;
use crate::laws::{ControlLaw, Law, LawInput, LawOutput, LawState};
use crate::linalg::SolveError;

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
    /// A physical value is NaN or infinite, or the rope length not positive.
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

/// One crane's controller.
#[derive(Debug, Clone)]
pub struct CraneController {
    crane_id: CraneId,
    law: Law,
    nominal_period_ns: u64,
    last: Option<(u64, u64)>,
    next_command_seq: u64,
    next_telemetry_seq: u64,
    period_mismatches: u64,
    last_output: Option<LawOutput>,
    last_state_seq: u64,
    last_sample_time_ns: u64,
}

impl CraneController {
    /// A controller for `crane_id` running the configured law.
    pub fn new(crane_id: CraneId, config: &ControllerConfig) -> Result<Self, SolveError> {
        Ok(CraneController {
            crane_id,
            law: Law::build(config)?,
            nominal_period_ns: (config.nominal_period_s * 1e9).round() as u64,
            last: None,
            next_command_seq: 0,
            next_telemetry_seq: 0,
            period_mismatches: 0,
            last_output: None,
            last_state_seq: 0,
            last_sample_time_ns: 0,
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
        for (field, value) in [
            ("twist_angle_rad", sample.twist_angle_rad),
            ("twist_rate_rad_s", sample.twist_rate_rad_s),
            ("skew_position_1_m", sample.skew_position_1_m),
            ("skew_position_2_m", sample.skew_position_2_m),
        ] {
            if !value.is_finite() {
                return Err(SampleRejection::InvalidValue { field, value });
            }
        }
        if !(sample.rope_length_m.is_finite() && sample.rope_length_m > 0.0) {
            return Err(SampleRejection::InvalidValue {
                field: "rope_length_m",
                value: sample.rope_length_m,
            });
        }
        let dt_ns = match self.last {
            None => self.nominal_period_ns,
            Some((last_seq, last_ns)) => {
                if sample.seq <= last_seq {
                    return Err(SampleRejection::OutOfOrder {
                        last: last_seq,
                        got: sample.seq,
                    });
                }
                if sample.sample_time_ns <= last_ns {
                    return Err(SampleRejection::TimeNotIncreasing {
                        last_ns,
                        got_ns: sample.sample_time_ns,
                    });
                }
                sample.sample_time_ns - last_ns
            }
        };
        // A dt that is not the nominal period (a lost sample, another plant
        // rate) is used as measured, and counted.
        if dt_ns.abs_diff(self.nominal_period_ns) * 100 > self.nominal_period_ns {
            self.period_mismatches += 1;
        }
        self.last = Some((sample.seq, sample.sample_time_ns));
        let dt_s = dt_ns as f64 * 1e-9;
        let output = self.law.update(&LawInput {
            dt_s,
            twist_angle_rad: sample.twist_angle_rad,
            twist_rate_rad_s: sample.twist_rate_rad_s,
            rope_length_m: sample.rope_length_m,
            command_overridden: sample.status.contains(StatusBits::RATE_LIMITED)
                || sample.status.contains(StatusBits::TRAVEL_CLAMPED)
                || sample.status.contains(StatusBits::SAFE_STOP),
        });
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
