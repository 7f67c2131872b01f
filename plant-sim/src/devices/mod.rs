//! Emulated CANopen devices on the virtual bus, strict like real hardware:
//! the CiA 402 skew trolley drives and the CiA 406 position nodes (the twist
//! encoder, the hoist's rope length).

pub mod cia402_drive;
pub mod cia406_encoder;
pub mod crane;
pub mod fault;
pub mod pdo;

use protocol::can::CanFrame;

/// A device attached to the virtual bus: it sees every frame others send
/// and answers with frames of its own; `poll` runs its timers (heartbeat,
/// watchdogs).
pub trait BusDevice: Send {
    /// A frame seen on the bus at `now_ns` (bus clock); returns the frames
    /// to send in answer.
    fn on_frame(&mut self, frame: &CanFrame, now_ns: u64) -> Vec<CanFrame>;
    /// Timers at `now_ns`; returns frames to send (heartbeats, EMCY).
    fn poll(&mut self, now_ns: u64) -> Vec<CanFrame>;
    /// When `poll` must run next, if ever.
    fn next_poll_ns(&self) -> Option<u64>;
}
