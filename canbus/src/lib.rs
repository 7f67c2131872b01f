//! CAN transports behind one small trait, with the real implementation and
//! the network one side by side (ros2_control's hardware interfaces are the
//! model): [`socketcan::SocketCanBus`] for the crane's interface,
//! [`socketcand::SocketcandBus`] for a CAN interface reached through a
//! socketcand server over TCP.
//!
//! Its own crate because both sides of the wire attach to a bus: the
//! gateway (the CANopen master) and plant-sim's emulated crane, which
//! serves its devices on a kernel interface as well as on its own virtual
//! bus.

pub mod socketcan;
pub mod socketcand;

use std::time::{Duration, SystemTime};

use protocol::can::CanFrame;
use thiserror::Error;

/// A frame with the time it was received (the transport's stamp where it
/// has one, else the receive time here).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Received {
    /// The frame (error frames included).
    pub frame: CanFrame,
    /// When it was received, wall clock.
    pub time: SystemTime,
}

/// Why a bus operation failed.
#[derive(Debug, Error)]
pub enum BusError {
    /// The kernel has no SocketCAN (AF_CAN): a container or a kernel
    /// without the can modules. Use a socketcand server instead.
    #[error("this kernel has no SocketCAN (creating an AF_CAN socket gives EAFNOSUPPORT); reach the bus through socketcand instead")]
    NoSocketCan,
    /// SocketCAN exists, but not this interface.
    #[error(
        "CAN interface {0:?} does not exist (ENODEV): check `ip link`, or create a vcan for tests"
    )]
    NoInterface(String),
    /// Not allowed to open the socket.
    #[error("no permission to open CAN interface {0:?} (EPERM/EACCES)")]
    Permission(String),
    /// The socketcand server answered something unexpected.
    #[error("socketcand protocol: {0}")]
    Protocol(String),
    /// The server reported an error.
    #[error("socketcand server error: {0}")]
    Remote(String),
    /// The connection closed.
    #[error("the bus connection closed")]
    Closed,
    /// The interface's transmit queue is full (ENOBUFS): no node
    /// acknowledges (a cable unplugged, nothing else on the bus), or a
    /// burst overran the queue. The frame was not sent; nothing else is
    /// wrong with the socket.
    #[error("CAN interface {0:?}: transmit queue full (ENOBUFS): the frame was not sent (no node acknowledging, or a burst overran the queue)")]
    TransmitQueueFull(String),
    /// Any other I/O failure.
    #[error("CAN I/O: {0}")]
    Io(#[from] std::io::Error),
    /// A frame the other side sent cannot be represented.
    #[error("invalid frame from the bus: {0}")]
    Frame(String),
}

/// A CAN bus: send frames, receive frames with timestamps (error frames
/// included, flagged as such).
pub trait CanBus: Send {
    /// Queues a frame for transmission.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError>;
    /// Waits up to `timeout` for a frame; `None` on timeout. A zero
    /// timeout polls: a frame already received, without waiting.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, BusError>;
}
