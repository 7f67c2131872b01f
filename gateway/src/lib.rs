//! The gateway: the one process that touches the crane's hardware. It
//! bridges the skew drives and the twist encoder on CAN (CANopen) to Zenoh,
//! with its own safety watchdog.
//!
//! - [`bus`]: the `canbus` crate, CAN transports behind one small trait:
//!   SocketCAN for the real bus, a socketcand client for a remote interface
//!   (and for plant-sim's virtual bus, where this kernel has no SocketCAN);
//! - [`config`]: the crane's CAN file (devices, loop, safety limits);
//! - [`link`]: the one path to the bus, recording every frame (candump -l);
//! - [`master`]: the CANopen master's start-up (NMT, SDO configuration, the
//!   CiA 402 state machine to Operation enabled);
//! - [`cycle`]: the pure SYNC cycle with its safety latches;
//! - [`heartbeat`]: the gateway's own heartbeat on a thread of its own,
//!   withheld when the loop stalls;
//! - `service`, `operator`, `status`, `replay`, `ctl` (with the `service`
//!   feature): `rtg-gateway run`, its check of operator commands (signed by
//!   the site's operators), the status a console reads, the replay of its
//!   CAN log, and `rtg-ctl`.

pub use canbus as bus;
pub mod config;
#[cfg(feature = "service")]
pub mod ctl;
pub mod cycle;
pub mod heartbeat;
pub mod link;
pub mod master;
#[cfg(feature = "service")]
pub mod operator;
#[cfg(feature = "service")]
pub mod replay;
#[cfg(feature = "service")]
pub mod service;
#[cfg(feature = "service")]
pub mod status;
