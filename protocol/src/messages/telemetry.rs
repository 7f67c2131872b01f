//! Low-rate telemetry for monitors: controller internals and loop timing.

use serde::{Deserialize, Serialize};

use super::CraneId;
use crate::wire::{MessageKind, WireMessage};

/// Which control law produced a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum LawKind {
    /// No control (u = 0).
    None,
    /// LQR on the nominal model.
    Lqr,
    /// Classical Lyapunov model-reference adaptive control (paper section 3.1).
    Adaptive,
    /// IRL-based adaptive control (paper section 3.2).
    Irl,
    /// Vrabie's IRL policy iteration.
    IrlPi,
}

/// Outcome of the last IRL policy-evaluation attempt (step iii of the
/// paper's procedure).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum IrlOutcome {
    /// No attempt yet, or the law has no IRL.
    NoAttempt,
    /// P_i accepted and in use.
    Accepted,
    /// The least-squares P_i was not positive definite.
    NotPositiveDefinite,
    /// The regression was ill conditioned.
    IllConditioned,
    /// The state carried too little excitation to identify P.
    LowExcitation,
    /// P_i passed the guards, but the law it leads to is not certified
    /// (outside the certified gain set, or P_i is not a Lyapunov matrix of
    /// the reference model): the law kept its P.
    Uncertified,
}

/// Controller internals for one crane, published on `rtg/<crane>/telemetry`.
/// Also enough to restore a law's adaptive state after a restart.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ControllerTelemetry {
    /// The crane.
    pub crane_id: CraneId,
    /// Telemetry number, increasing per controller run.
    pub seq: u64,
    /// The state sample the values below were computed on.
    pub answers_state_seq: u64,
    /// That sample's plant time, ns.
    pub sample_time_ns: u64,
    /// Wall clock at publication, ns since the epoch.
    pub publish_unix_ns: u64,
    /// The law in use.
    pub law: LawKind,
    /// Feedback gain F = [F_phi, F_rate] (eq. 23), metres per rad and per rad/s.
    pub feedback_gain_f: [f64; 2],
    /// Feedforward gain G (eq. 23).
    pub feedforward_gain_g: f64,
    /// The Lyapunov matrix P in use, upper triangle [p11, p12, p22].
    pub lyapunov_p: [f64; 3],
    /// IRL updates of P accepted since start.
    pub irl_updates_accepted: u32,
    /// IRL updates refused since start (not PD, ill conditioned, no excitation).
    pub irl_updates_rejected: u32,
    /// Outcome of the last IRL attempt.
    pub irl_last_outcome: IrlOutcome,
    /// The command was saturated at the travel limit (adaptation frozen).
    pub saturated: bool,
    /// Time spent in the law's update for this sample, ns.
    pub step_time_ns: u32,
    /// Sample received -> command published, ns (the controller's residence).
    pub residence_ns: u32,
}

impl WireMessage for ControllerTelemetry {
    const KIND: MessageKind = MessageKind::ControllerTelemetry;
}

/// Summary of a latency distribution, nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Percentiles {
    /// Smallest value.
    pub min_ns: u64,
    /// Median.
    pub p50_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// Largest value.
    pub max_ns: u64,
}

/// Plant-side loop timing, published at a low rate (e.g. 1 Hz) on
/// `rtg/<crane>/loop` by plant-sim and by the gateway.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct LoopTelemetry {
    /// The crane.
    pub crane_id: CraneId,
    /// Report number, contiguous from 0.
    pub seq: u64,
    /// Wall clock at publication, ns since the epoch.
    pub publish_unix_ns: u64,
    /// First state `seq` covered by this report.
    pub first_state_seq: u64,
    /// Samples published in this report's window.
    pub samples: u32,
    /// State published -> answering command received, over the window.
    pub round_trip: Percentiles,
    /// The controller's residence (its sample received -> command
    /// published, from the command's own two timestamps), over the window.
    pub controller_residence: Percentiles,
    /// Samples whose command had not arrived when the next sample was due.
    pub missed_deadlines: u32,
    /// Commands refused by the acceptance rules in the window.
    pub commands_rejected: u32,
    /// Payloads on the command key that did not decode, in the window.
    pub commands_malformed: u32,
}

impl WireMessage for LoopTelemetry {
    const KIND: MessageKind = MessageKind::LoopTelemetry;
}

/// A crane's router's account of its site link, in the two-level layout
/// (deploy/README.md, section 8), once a second on `rtg/<crane>/site_link`:
/// what the crane's services put on each stream that crosses to the site,
/// and what the site link's downsampling rule dropped, both counted by
/// Zenoh itself in the crane's router (its `stats`), cumulative since the
/// router started. A monitor at the site holds what it received against
/// them: what is neither received nor dropped by the rule was lost on the
/// way (a cut link, a restarted site router, a queue that overflowed),
/// counted apart from what the rule dropped by design.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct SiteLinkTelemetry {
    /// The crane.
    pub crane_id: CraneId,
    /// Report number, contiguous from 0 (from the router's start).
    pub seq: u64,
    /// Wall clock at publication, ns since the epoch.
    pub publish_unix_ns: u64,
    /// State samples the router received from the crane's gateway.
    pub state_from_crane: u64,
    /// Controller telemetry the router received from the controller.
    pub telemetry_from_crane: u64,
    /// Loop telemetry the router received from the gateway.
    pub loop_from_crane: u64,
    /// Health events the router received from the crane's services.
    pub health_from_crane: u64,
    /// Puts the site link's downsampling rule dropped (its streams, state
    /// and controller telemetry, together: Zenoh counts them per link).
    pub rule_dropped: u64,
    /// Puts the router queued to the site link and then dropped (its
    /// congestion control, or no link left to send on).
    pub queue_dropped: u64,
    /// Whether a link to the site router is open now.
    pub site_link_up: bool,
}

impl WireMessage for SiteLinkTelemetry {
    const KIND: MessageKind = MessageKind::SiteLink;
}
