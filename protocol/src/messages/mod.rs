//! The messages that cross process boundaries, grouped by direction of flow.
//!
//! Field order is wire order (postcard is positional). Physical values are
//! `f64` so that a lockstep run over the network reproduces the in-process run
//! to 1e-12; counters and times are unsigned integers, which postcard writes
//! as varints (small values cost few bytes).

mod command;
mod health;
mod state;
mod telemetry;

pub use command::{ActuatorCommand, CommandMode};
pub use health::{
    is_operator_name, Fault, FaultCode, GatewayStatus, HealthEvent, NodeRef, NodeState, NodeStatus,
    OperatorAction, OperatorCommand, OperatorOutcome, Role, MAX_OPERATOR_NAME,
};
pub use state::{StateSample, StatusBits};
pub use telemetry::{
    ControllerTelemetry, IrlOutcome, LawKind, LoopTelemetry, Percentiles, SiteLinkTelemetry,
};

use crate::wire::{decode, encode, peek_kind, DecodeError, MessageKind};

/// Identifies one crane of a fleet; it is also the `<crane>` segment of every
/// key expression (see [`crate::keys`]).
pub type CraneId = u32;

/// Any protocol message, for recorders and monitors that take every key.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    /// A plant state sample.
    State(StateSample),
    /// An actuator command.
    Command(ActuatorCommand),
    /// Controller internals.
    ControllerTelemetry(ControllerTelemetry),
    /// Plant-side loop timing.
    LoopTelemetry(LoopTelemetry),
    /// A health or fault event.
    Health(HealthEvent),
    /// An operator command.
    Operator(OperatorCommand),
    /// A gateway's status (a query's answer).
    Status(GatewayStatus),
    /// A crane router's account of its site link.
    SiteLink(SiteLinkTelemetry),
}

impl Message {
    /// Decodes whichever message the envelope says it holds.
    pub fn decode_any(bytes: &[u8]) -> Result<Message, DecodeError> {
        Ok(match peek_kind(bytes)? {
            MessageKind::State => Message::State(decode(bytes)?),
            MessageKind::Command => Message::Command(decode(bytes)?),
            MessageKind::ControllerTelemetry => Message::ControllerTelemetry(decode(bytes)?),
            MessageKind::LoopTelemetry => Message::LoopTelemetry(decode(bytes)?),
            MessageKind::Health => Message::Health(decode(bytes)?),
            MessageKind::Operator => Message::Operator(decode(bytes)?),
            MessageKind::Status => Message::Status(decode(bytes)?),
            MessageKind::SiteLink => Message::SiteLink(decode(bytes)?),
        })
    }

    /// Encodes the message in its envelope (as [`crate::encode`] would).
    pub fn encode(&self) -> Vec<u8> {
        match self {
            Message::State(m) => encode(m),
            Message::Command(m) => encode(m),
            Message::ControllerTelemetry(m) => encode(m),
            Message::LoopTelemetry(m) => encode(m),
            Message::Health(m) => encode(m),
            Message::Operator(m) => encode(m),
            Message::Status(m) => encode(m),
            Message::SiteLink(m) => encode(m),
        }
    }

    /// The crane the message belongs to.
    pub fn crane_id(&self) -> CraneId {
        match self {
            Message::State(m) => m.crane_id,
            Message::Command(m) => m.crane_id,
            Message::ControllerTelemetry(m) => m.crane_id,
            Message::LoopTelemetry(m) => m.crane_id,
            Message::Health(m) => m.crane_id,
            Message::Operator(m) => m.crane_id,
            Message::Status(m) => m.crane_id,
            Message::SiteLink(m) => m.crane_id,
        }
    }

    /// The message's kind tag.
    pub fn kind(&self) -> MessageKind {
        match self {
            Message::State(_) => MessageKind::State,
            Message::Command(_) => MessageKind::Command,
            Message::ControllerTelemetry(_) => MessageKind::ControllerTelemetry,
            Message::LoopTelemetry(_) => MessageKind::LoopTelemetry,
            Message::Health(_) => MessageKind::Health,
            Message::Operator(_) => MessageKind::Operator,
            Message::Status(_) => MessageKind::Status,
            Message::SiteLink(_) => MessageKind::SiteLink,
        }
    }
}
