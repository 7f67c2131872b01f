//! Health, faults and operator commands.

use serde::{Deserialize, Serialize};

use super::CraneId;
use crate::wire::{MessageKind, WireMessage};

/// The kind of node an event comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum Role {
    /// The simulated crane (direct mode or emulated CAN devices).
    PlantSim,
    /// The controller service.
    Controller,
    /// The CAN gateway.
    Gateway,
    /// A skew trolley servo drive (CiA 402).
    Drive,
    /// The twist-angle encoder (CiA 406).
    Encoder,
    /// The hoist's rope-length measurement.
    Hoist,
    /// A monitor (never publishes commands).
    Monitor,
    /// An operator console.
    Operator,
}

/// A node: its role, and its CANopen node id where it has one (1..=127).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct NodeRef {
    /// What the node is.
    pub role: Role,
    /// CANopen node id for bus devices; `None` for processes.
    pub canopen_node_id: Option<u8>,
}

/// A service's lifecycle state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum NodeState {
    /// Bringing up (configuring drives, waiting for peers).
    Starting,
    /// In the loop.
    Running,
    /// In (or ramping to) the safe state because of a fault.
    SafeStop,
    /// Shutting down cleanly.
    Stopping,
}

/// What went wrong. Payloads carry the device's own codes where there are any.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum FaultCode {
    /// No valid fresh command for k control periods.
    CommandTimeout,
    /// A servo drive reported a fault (CiA 402 statusword bit 3).
    DriveFault,
    /// A node's heartbeat (or its SYNC-driven PDOs) stopped.
    NodeLost,
    /// The encoder stopped sending, or its value froze.
    EncoderSilent,
    /// An EMCY frame: CiA 301 error code and error register.
    Emergency {
        /// Emergency error code (CiA 301 table 21).
        error_code: u16,
        /// Error register, object 0x1001.
        error_register: u8,
    },
    /// A drive could not be brought to Operation Enabled in its budget.
    BringUpFailed,
    /// The measured trolley position left the configured travel.
    TravelExceeded,
    /// A control-loop deadline was missed.
    DeadlineMissed,
    /// The controller refuses every sample its plant sends (a twist or
    /// position no crane can have, time not increasing): it cannot control
    /// the crane and has stopped commanding it, and the plant edge's
    /// watchdog holds the trolleys. Raised by the controller; clears when a
    /// sample is used again.
    StateRefused,
    /// A node rebooted mid-run (its boot-up message, or a heartbeat back in
    /// pre-operational): it is back with its defaults, unconfigured and not
    /// started. Latched; the acknowledge configures and starts it again.
    NodeRebooted,
    /// The gateway's own heartbeat was late or withheld (its loop
    /// stalled) for longer than the drives' consumer heartbeat time: a
    /// drive's heartbeat-error EMCY (0x8130) is then the gateway's own
    /// doing, not the drive's.
    GatewayHeartbeatLate,
    /// The gateway's frames could not be sent for the node loss time: the
    /// interface's transmit queue stayed full (ENOBUFS: no node
    /// acknowledging, a cable unplugged). Latched; an acknowledge clears it
    /// once frames go out again.
    TransmitFailed,
    /// The gateway's CAN controller reported bus-off (an error frame):
    /// it has left the bus, and nothing it sends reaches a node. Latched;
    /// an acknowledge clears it.
    BusOff,
    /// A drive stands outside the configured travel (its position actual,
    /// counts as it reported them): it is not enabled, since a target
    /// toward the travel would step it. Latched; cleared only by an
    /// operator's signed [`OperatorAction::BringInsideTravel`] (the gateway
    /// moves it inside alone, slowly) or once it stands inside again.
    OutsideTravel {
        /// Its position actual (0x6064), counts.
        position_counts: i32,
    },
    /// A drive came back from a reboot at another position than it stood
    /// at before it, by more than the crane file's tolerance: its position
    /// sensor lost its reference (an incremental encoder, a lost homing).
    /// Latched; cleared only by an operator's signed
    /// [`OperatorAction::ConfirmSensor`].
    PositionLost {
        /// Its last position actual before the reboot, counts.
        before_counts: i32,
        /// Its first one after it, counts.
        after_counts: i32,
    },
    /// A position sensor the loop closes on (the twist encoder, the
    /// hoist's rope length) read a value the crane could not have reached
    /// since its last good reading (after a reboot or a loss, or from one
    /// period to the next): a preset lost, an encoder changed, a glitch.
    /// Latched; cleared only by an operator's signed
    /// [`OperatorAction::ConfirmSensor`].
    SensorJump {
        /// The last good reading, counts.
        before_counts: u32,
        /// The reading the crane could not have reached, counts.
        after_counts: u32,
    },
    /// An operator's twist test was aborted: the twist passed the test's
    /// bound, or grew where it should have decayed. The couple is brought
    /// to rest at zero. Latched on the gateway; an acknowledge clears it.
    TestAborted,
}

impl FaultCode {
    /// The fault's kind, without its data: what a raise and its clear have
    /// in common (an EMCY's clear carries another error code than its
    /// raise), so that a view can track each node's faults one kind each.
    pub fn kind(&self) -> &'static str {
        match self {
            FaultCode::CommandTimeout => "CommandTimeout",
            FaultCode::DriveFault => "DriveFault",
            FaultCode::NodeLost => "NodeLost",
            FaultCode::EncoderSilent => "EncoderSilent",
            FaultCode::Emergency { .. } => "Emergency",
            FaultCode::BringUpFailed => "BringUpFailed",
            FaultCode::TravelExceeded => "TravelExceeded",
            FaultCode::DeadlineMissed => "DeadlineMissed",
            FaultCode::StateRefused => "StateRefused",
            FaultCode::NodeRebooted => "NodeRebooted",
            FaultCode::GatewayHeartbeatLate => "GatewayHeartbeatLate",
            FaultCode::TransmitFailed => "TransmitFailed",
            FaultCode::BusOff => "BusOff",
            FaultCode::OutsideTravel { .. } => "OutsideTravel",
            FaultCode::PositionLost { .. } => "PositionLost",
            FaultCode::SensorJump { .. } => "SensorJump",
            FaultCode::TestAborted => "TestAborted",
        }
    }

    /// Whether only an operator's signed confirmation clears it (a plain
    /// acknowledge is refused while it is latched): the sensor's reading
    /// itself is in doubt, so closing the loop on it needs a person who
    /// checked it.
    pub fn needs_confirmation(&self) -> bool {
        matches!(
            self,
            FaultCode::PositionLost { .. } | FaultCode::SensorJump { .. }
        )
    }
}

/// A fault attached to a health event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Fault {
    /// What went wrong.
    pub code: FaultCode,
    /// Latched faults stay until an operator acknowledges them; unlatched
    /// ones (controller silence) clear when the cause goes away.
    pub latched: bool,
    /// `true` when the fault is raised, `false` when it clears.
    pub active: bool,
}

/// A health report or fault event, published on `rtg/<crane>/health`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct HealthEvent {
    /// The crane.
    pub crane_id: CraneId,
    /// Event number, increasing per service run.
    pub seq: u64,
    /// Wall clock of the event, ns since the epoch.
    pub time_unix_ns: u64,
    /// The node the event is about (a drive, or the service itself).
    pub node: NodeRef,
    /// The reporting service's state.
    pub state: NodeState,
    /// The fault raised or cleared, if this event is about one.
    pub fault: Option<Fault>,
    /// The reporting service's version (its crate version and git hash).
    pub version: String,
    /// A hash of the reporting service's effective configuration, so that a
    /// monitor can tell two differently configured services apart.
    pub config_hash: u64,
}

impl WireMessage for HealthEvent {
    const KIND: MessageKind = MessageKind::Health;
}

/// What an operator asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum OperatorAction {
    /// Acknowledge latched faults; the drives may be enabled again.
    AcknowledgeFault,
    /// Enable the skew drives (after bring-up or an acknowledge).
    Enable,
    /// Disable: ramp to zero skew and hold with the drives disabled.
    Disable,
    /// The operator checked node `node_id`'s position sensor (a drive's
    /// position after it lost it, the twist encoder's or the hoist's zero
    /// after a jump): its [`FaultCode::PositionLost`] or
    /// [`FaultCode::SensorJump`] is cleared, its present reading becomes the
    /// reference, and the faults are acknowledged as by
    /// [`OperatorAction::AcknowledgeFault`].
    ConfirmSensor {
        /// The CANopen node id of the sensor checked.
        node_id: u8,
    },
    /// Drive `node_id` stands outside the travel
    /// ([`FaultCode::OutsideTravel`]): the gateway enables it where it
    /// stands and moves it alone, at the jog's reduced speed, until it is
    /// inside, then enables the couple. Acknowledges the other faults as
    /// [`OperatorAction::AcknowledgeFault`] does.
    BringInsideTravel {
        /// The CANopen node id of the drive.
        node_id: u8,
    },
    /// A commissioning test of the twist: the gateway excites the couple
    /// itself, refusing the controller's commands meanwhile, then observes
    /// the twist ([`crate::twist_test`]). Refused unless the crane is at
    /// rest with its drives enabled; aborted to a safe stop, latched as
    /// [`FaultCode::TestAborted`], if the twist passes the test's bound or
    /// grows where it should decay.
    StartTest {
        /// The test.
        test: crate::twist_test::TwistTest,
    },
}

/// An operator command, on `rtg/<crane>/operator` (allowed to the operator
/// role only, by the router's access control).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct OperatorCommand {
    /// The crane.
    pub crane_id: CraneId,
    /// Command number, increasing per console session.
    pub seq: u64,
    /// Wall clock when issued, ns since the epoch.
    pub time_unix_ns: u64,
    /// Who issued it: the operator's name in the site's roster (checked
    /// against [`OperatorCommand::signature`] by a gateway that has one).
    pub operator: String,
    /// What to do.
    pub action: OperatorAction,
    /// The operator's ed25519 signature (64 bytes) over every other field
    /// ([`crate::operator_auth`]); `None` from a console without a key,
    /// which only a gateway without a roster takes.
    pub signature: Option<Vec<u8>>,
}

impl WireMessage for OperatorCommand {
    const KIND: MessageKind = MessageKind::Operator;
}

/// The longest operator name a gateway takes, bytes.
pub const MAX_OPERATOR_NAME: usize = 64;

impl OperatorCommand {
    /// Whether [`OperatorCommand::operator`] is a name: 1 to
    /// [`MAX_OPERATOR_NAME`] ASCII letters, digits and `._@-`. A console
    /// could send anything (a 100 kB "name" once filled the gateway's
    /// log); the gateway ignores a command whose name is not one, without
    /// logging or recording the text.
    pub fn operator_name_is_valid(&self) -> bool {
        is_operator_name(&self.operator)
    }
}

/// Whether `name` can name an operator: 1 to [`MAX_OPERATOR_NAME`] ASCII
/// letters, digits and `._@-` (it becomes a Zenoh user name and a file
/// name on the site, and appears in logs).
pub fn is_operator_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= MAX_OPERATOR_NAME
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"._@-".contains(&b))
}

/// One bus node as the gateway sees it, in a [`GatewayStatus`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct NodeStatus {
    /// The node.
    pub node: NodeRef,
    /// Whether it is declared lost (no heartbeat, no TPDO for the loss time).
    pub lost: bool,
    /// A drive's CiA 402 statusword from its last TPDO; `None` for other
    /// nodes or before the first.
    pub statusword: Option<u16>,
}

/// The gateway's answer on `rtg/<crane>/status` (a Zenoh query, for
/// `rtg-ctl status` and monitors): what it is doing now.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct GatewayStatus {
    /// The crane.
    pub crane_id: CraneId,
    /// Wall clock of the answer, ns since the epoch.
    pub time_unix_ns: u64,
    /// The gateway's lifecycle state.
    pub state: NodeState,
    /// SYNCs produced so far.
    pub syncs: u64,
    /// Whether an operator disabled the drives.
    pub disabled: bool,
    /// The drives are being enabled, or a drive brought inside the
    /// travel, or they have not joined the couple yet: commands are
    /// refused until they have (an operator tool waits for it).
    pub enabling: bool,
    /// The applied couple setpoint x_s1 = -x_s2, metres.
    pub applied_skew_m: f64,
    /// The latched faults (each needs an acknowledge).
    pub latched: Vec<(NodeRef, FaultCode)>,
    /// The bus nodes.
    pub nodes: Vec<NodeStatus>,
    /// The gateway's version.
    pub version: String,
    /// Hash of the gateway's configuration file.
    pub config_hash: u64,
    /// Operator commands the gateway has taken (decoded, for this crane):
    /// an operator tool learns from it that its command was delivered,
    /// whatever its outcome.
    pub operator_commands: u64,
    /// What the last operator command did.
    pub last_operator_outcome: Option<OperatorOutcome>,
    /// What the bring-up found missing that a safe crane would have ("node
    /// 2: no RPDO timeout (0x1400:5): it will not stop by itself ...").
    pub warnings: Vec<String>,
    /// The operator's twist test running, or the last one (wire version
    /// 5).
    pub twist_test: Option<crate::twist_test::TestProgress>,
}

/// What the gateway did with an operator command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct OperatorOutcome {
    /// The command's action.
    pub action: OperatorAction,
    /// Taken (`true`), or refused touching nothing.
    pub taken: bool,
    /// In words: "2 faults cleared", or why it was refused.
    pub detail: String,
}

impl WireMessage for GatewayStatus {
    const KIND: MessageKind = MessageKind::Status;
}

#[cfg(test)]
mod operator_name_tests {
    use super::*;

    #[test]
    fn an_operator_name_is_short_and_plain() {
        let named = |operator: &str| OperatorCommand {
            crane_id: 1,
            seq: 0,
            time_unix_ns: 0,
            operator: operator.into(),
            action: OperatorAction::AcknowledgeFault,
            signature: None,
        };
        for ok in ["rtg-ctl", "j.smith@terminal", "OPS_2"] {
            assert!(named(ok).operator_name_is_valid(), "{ok}");
        }
        let long = "a".repeat(100_000);
        for bad in ["", "two words", "ops\n2026-12-18 INFO forged", &long, "é"] {
            assert!(!named(bad).operator_name_is_valid(), "{bad:.20}");
        }
    }
}
