//! CAN and CANopen, as pure codecs: the frame, its text forms (candump log
//! lines, the socketcand line protocol) and the CANopen services the
//! gateway and the emulated devices speak (CiA 301 NMT, SYNC, EMCY,
//! heartbeat, PDO mapping, SDO; CiA 402 drives; CiA 406 encoders).
//!
//! No I/O here: the transports live in the gateway, the emulated devices in
//! plant-sim; both use these codecs, and the tests check them against frame
//! examples from CANopenNode, python canopen, ros2_canopen and can-utils
//! (each test cites its source).

pub mod candump;
pub mod canopen;
pub mod cia402;
pub mod cia406;
pub mod crane;
pub mod error;
pub mod frame;
pub mod sdo;
pub mod socketcand;

pub use frame::{CanFrame, FrameError};
