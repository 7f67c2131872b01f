//! Controller -> plant: the skew displacement setpoint.

use serde::{Deserialize, Serialize};

use super::CraneId;
use crate::wire::{MessageKind, WireMessage};

/// A skew displacement setpoint, published on `rtg/<crane>/cmd` in answer to
/// one state sample. The plant edge applies it through
/// `plant_edge::acceptance::CommandGate` as the couple x_s1 = u, x_s2 = -u.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ActuatorCommand {
    /// The crane this command is meant for; any other crane rejects it.
    pub crane_id: CraneId,
    /// Command number, strictly increasing per controller run.
    pub seq: u64,
    /// The `seq` of the state sample this command answers.
    pub answers_state_seq: u64,
    /// Wall clock when the controller received that sample, ns since the epoch.
    pub state_receive_unix_ns: u64,
    /// Wall clock when the controller published this command, ns since the epoch.
    pub publish_unix_ns: u64,
    /// Skew displacement setpoint u = x_s1 (eq. 21), metres.
    pub skew_displacement_m: f64,
    /// What the plant should do with the setpoint.
    pub mode: CommandMode,
}

impl WireMessage for ActuatorCommand {
    const KIND: MessageKind = MessageKind::Command;
}

/// How the plant edge treats a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum CommandMode {
    /// Track `skew_displacement_m`.
    Track,
    /// The controller is up but not controlling (disabled, or warming up):
    /// ramp to zero skew and hold there. Not a fault.
    Neutral,
}
