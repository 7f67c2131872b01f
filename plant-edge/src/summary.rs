//! What a plant edge tells of a run: its summary, printed as one JSON line
//! at the end of a served run, and what became of each payload on the
//! command key. Pure, so the harness and the tests read them without Zenoh.

use protocol::{CraneId, Percentiles};
use serde::Serialize;

/// What a served run did, printed as one JSON line at the end.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct EdgeSummary {
    /// The crane.
    pub crane_id: CraneId,
    /// State samples published.
    pub samples: u64,
    /// Commands accepted by the gate.
    pub commands_accepted: u64,
    /// Commands refused by the gate (wrong crane, stale, out of order, ...).
    pub commands_rejected: u64,
    /// The same, by reason ([`crate::acceptance::Rejection::reason`]).
    #[serde(default)]
    pub commands_rejected_by_reason: std::collections::BTreeMap<String, u64>,
    /// Accepted commands whose setpoint the travel clamp changed.
    #[serde(default)]
    pub commands_clamped: u64,
    /// Physics steps run toward a setpoint outside the travel (the plant's
    /// servo clamped it, so the trolleys' positions cannot show it): a
    /// simulated plant counts them behind its gate, which must pass none.
    /// A gateway's drives count theirs in serve-can's summary instead.
    #[serde(default)]
    pub setpoints_outside_travel: u64,
    /// Payloads on the command key that did not decode.
    pub commands_malformed: u64,
    /// Payloads dropped because the command channel was full.
    pub commands_overflowed: u64,
    /// Samples whose command missed the deadline.
    pub missed_deadlines: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
    /// No deadline was missed: the run equals the in-process one.
    pub deterministic: bool,
    /// State published -> answering command received, ns.
    pub round_trip: Percentiles,
    /// The controller's residence per accepted command, ns.
    pub controller_residence: Percentiles,
    /// Wall time from the first sample published to the last, s.
    pub loop_wall_s: f64,
    /// Real time: samples published more than one physics step late.
    pub overruns: u64,
    /// Under `[impairment]`: what the impaired links did to every state
    /// and command, and the gate's verdict on each command delivered.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub impairment: Option<crate::impairment::ImpairmentReport>,
    /// An FMU plant: the wall time of each of its communication steps
    /// (fmi2DoStep), ns: in real time the FMU keeps up while its p99 stays
    /// well under the physics step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fmu_step: Option<Percentiles>,
}

/// What became of one payload on the command key.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Handled {
    /// Not a command (bad encoding): counted, no answer.
    Malformed,
    /// Accepted: it answers state `answers`.
    Accepted {
        /// The state sample it answers.
        answers: u64,
    },
    /// A well-formed command the gate refused (stale, another crane, a
    /// latched fault): counted.
    Refused {
        /// The state sample it claims to answer.
        answers: u64,
        /// Why.
        rejection: crate::acceptance::Rejection,
    },
}

impl Handled {
    /// The sample this payload answers, for a lockstep edge waiting for
    /// the controller's answer: an accepted command, or one refused only
    /// because the edge holds (a latched fault, drives disabled, a twist
    /// test: the controller did answer; waiting the deadline out every
    /// period of such a run would stall it). Any other refusal (stale, another crane's id)
    /// is not an answer.
    pub fn answers(&self) -> Option<u64> {
        use crate::acceptance::Rejection;
        match *self {
            Handled::Accepted { answers } => Some(answers),
            Handled::Refused {
                answers,
                rejection:
                    Rejection::FaultLatched
                    | Rejection::Disabled
                    | Rejection::Enabling
                    | Rejection::Testing,
            } => Some(answers),
            _ => None,
        }
    }
}
