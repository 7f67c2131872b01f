//! The versioned envelope and the one strict encode/decode pair.
//!
//! Layout of every payload on the wire and in run records:
//!
//! | byte | content                                              |
//! |------|------------------------------------------------------|
//! | 0    | [`WIRE_VERSION`]                                     |
//! | 1    | [`MessageKind`] tag (which message type follows)     |
//! | 2..  | the message, postcard-encoded (positional, varints)  |
//!
//! The kind tag costs one byte and buys two things: a state sample published
//! by mistake on a command key is rejected with a clear error instead of being
//! decoded as garbage, and a recorder can store raw payloads and still know
//! what each one is.

use serde::{de::DeserializeOwned, Serialize};
use thiserror::Error;

/// Version of the envelope and of every message layout. Bump on any change to
/// a message's fields or their order (the golden vectors will tell you).
///
/// History: 1, the first layout; 2, `LoopTelemetry` gained
/// `controller_residence`; 3, `OperatorCommand` gained `signature`; 4,
/// `OperatorAction` gained `ConfirmSensor` and `BringInsideTravel`,
/// `FaultCode` gained `OutsideTravel`, `PositionLost` and `SensorJump`,
/// `GatewayStatus` gained `enabling`; 5, `OperatorAction` gained
/// `StartTest`, `FaultCode` gained `TestAborted`, `StatusBits` gained
/// `TWIST_TEST`.
pub const WIRE_VERSION: u8 = 5;

/// Bytes taken by the envelope header (version and kind).
pub const HEADER_LEN: usize = 2;

/// Which message follows the header. The discriminants are wire values,
/// and their order is the kinds' order (recordings sort channels by it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[repr(u8)]
pub enum MessageKind {
    /// [`crate::StateSample`], plant -> controller.
    State = 1,
    /// [`crate::ActuatorCommand`], controller -> plant.
    Command = 2,
    /// [`crate::ControllerTelemetry`], controller -> monitors.
    ControllerTelemetry = 3,
    /// [`crate::LoopTelemetry`], plant edge -> monitors.
    LoopTelemetry = 4,
    /// [`crate::HealthEvent`], any service -> monitors.
    Health = 5,
    /// [`crate::OperatorCommand`], operator console -> gateway / plant.
    Operator = 6,
    /// [`crate::GatewayStatus`], gateway -> `rtg-ctl status` (a query's
    /// answer).
    Status = 7,
    /// [`crate::SiteLinkTelemetry`], a crane's router -> the site's
    /// monitors.
    SiteLink = 8,
}

impl MessageKind {
    /// All kinds, in tag order.
    pub const ALL: [MessageKind; 8] = [
        MessageKind::State,
        MessageKind::Command,
        MessageKind::ControllerTelemetry,
        MessageKind::LoopTelemetry,
        MessageKind::Health,
        MessageKind::Operator,
        MessageKind::Status,
        MessageKind::SiteLink,
    ];

    /// The kind for a tag byte, if it is one.
    pub fn from_tag(tag: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|k| *k as u8 == tag)
    }

    /// A short lowercase name, for logs and file channels.
    pub fn name(self) -> &'static str {
        match self {
            MessageKind::State => "state",
            MessageKind::Command => "cmd",
            MessageKind::ControllerTelemetry => "telemetry",
            MessageKind::LoopTelemetry => "loop",
            MessageKind::Health => "health",
            MessageKind::Operator => "operator",
            MessageKind::Status => "status",
            MessageKind::SiteLink => "site_link",
        }
    }
}

/// A message type that can cross a process boundary.
pub trait WireMessage: Serialize + DeserializeOwned {
    /// The tag written in byte 1 of the envelope.
    const KIND: MessageKind;
}

/// Why a byte string is not a valid message of the expected type.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DecodeError {
    /// Fewer bytes than the two-byte envelope header.
    #[error("payload of {len} bytes is shorter than the {HEADER_LEN}-byte envelope header")]
    TooShort {
        /// Length of the payload received.
        len: usize,
    },
    /// The peer speaks another wire version; upgrade one side.
    #[error("wire version {found} received, this build speaks version {expected}: upgrade the older peer")]
    Version {
        /// Version byte found in the payload.
        found: u8,
        /// Version this build speaks.
        expected: u8,
    },
    /// The kind tag is not a known message type.
    #[error("unknown message kind tag {0}")]
    UnknownKind(u8),
    /// A valid message, but not the type this key carries.
    #[error("expected a {expected} message, got a {found} message")]
    WrongKind {
        /// The kind the caller asked for.
        expected: &'static str,
        /// The kind found in the envelope.
        found: &'static str,
    },
    /// The body does not decode as the expected message.
    #[error("malformed {kind} message body: {reason}")]
    Body {
        /// The kind being decoded.
        kind: &'static str,
        /// Postcard's description of the failure.
        reason: String,
    },
    /// A complete message followed by extra bytes: refused, since a frame with
    /// a tail is not the frame that was sent.
    #[error("{count} trailing bytes after a complete {kind} message")]
    TrailingBytes {
        /// The kind decoded.
        kind: &'static str,
        /// Number of bytes left over.
        count: usize,
    },
}

/// Encodes `msg` in the versioned envelope.
///
/// Serialization of these plain structs cannot fail (postcard only fails on
/// unsupported serde features such as maps of unknown length, which no
/// message uses), so this returns the bytes directly.
pub fn encode<T: WireMessage>(msg: &T) -> Vec<u8> {
    let mut out = Vec::with_capacity(96);
    out.push(WIRE_VERSION);
    out.push(T::KIND as u8);
    postcard::to_io(msg, &mut out).expect("postcard serializes every protocol message");
    out
}

/// Reads the envelope header and returns the message kind, without decoding
/// the body.
pub fn peek_kind(bytes: &[u8]) -> Result<MessageKind, DecodeError> {
    if bytes.len() < HEADER_LEN {
        return Err(DecodeError::TooShort { len: bytes.len() });
    }
    if bytes[0] != WIRE_VERSION {
        return Err(DecodeError::Version {
            found: bytes[0],
            expected: WIRE_VERSION,
        });
    }
    MessageKind::from_tag(bytes[1]).ok_or(DecodeError::UnknownKind(bytes[1]))
}

/// Decodes a message of type `T`, strictly: right version, right kind, a
/// complete body and not one byte more. Never panics, whatever the input.
pub fn decode<T: WireMessage>(bytes: &[u8]) -> Result<T, DecodeError> {
    let kind = peek_kind(bytes)?;
    if kind != T::KIND {
        return Err(DecodeError::WrongKind {
            expected: T::KIND.name(),
            found: kind.name(),
        });
    }
    let (msg, rest) =
        postcard::take_from_bytes::<T>(&bytes[HEADER_LEN..]).map_err(|e| DecodeError::Body {
            kind: kind.name(),
            reason: e.to_string(),
        })?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes {
            kind: kind.name(),
            count: rest.len(),
        });
    }
    Ok(msg)
}
