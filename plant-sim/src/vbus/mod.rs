//! A virtual CAN bus with a real bus's timing, served over the socketcand
//! protocol, for the emulated drives and encoder and for anyone's tools.

pub mod core;
pub mod server;
pub mod timing;

pub use server::{BusStats, VirtualBus};
