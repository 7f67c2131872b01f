//! The gateway: the one process that touches the crane's hardware. It
//! bridges the skew drives and the twist encoder on CAN (CANopen) to Zenoh,
//! with its own safety watchdog.
//!
//! - [`bus`]: CAN transports behind one small trait: SocketCAN for the real
//!   bus, a socketcand client for a remote interface (and for plant-sim's
//!   virtual bus, where this kernel has no SocketCAN).

pub mod bus;
