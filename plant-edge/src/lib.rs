//! The plant's side of the wire: where the crane's state is sampled and the
//! controller's commands are judged and applied.
//!
//! Two processes stand at this edge, and they must behave alike: plant-sim's
//! direct mode (the simulated crane) and the gateway (the real one, over
//! CAN). What they share lives here, not in `protocol` (which keeps what
//! crosses the wire: messages, keys and codecs) nor in `net` (which keeps
//! the session and the transport):
//!
//! - [`acceptance`]: the command-acceptance gate (crane id, sequence,
//!   staleness, travel and rate clamps, the watchdog and its ramp to the
//!   safe state).
//! - [`impairment`]: the seeded network impairment model (`[impairment]`),
//!   applied at the edge in simulated time so that a run under impairment
//!   replays exactly.
//! - [`period`]: the small trait an edge implements for the loop matrix
//!   (offer a command, run a step) and the impaired period in simulated
//!   time that every lockstep run shares.
//! - `matrix` (feature `service`): the loop matrix (lockstep or real
//!   time, direct or impaired) written once, around any edge that
//!   implements its small trait; plant-sim and the gateway both run it.
//! - `on_receive` (feature `service`): the lockstep loop on a direct
//!   network run on Zenoh's receive thread, no thread woken per step.
//! - [`rate_estimator`]: the filter from quantized encoder angles to angle
//!   and angular rate that both edges publish.
//! - [`summary`]: what an edge tells of a run (its summary line, and what
//!   became of each payload on the command key).
//! - `service` (feature `service`, on by default): the edge as a Zenoh
//!   service, the accounting of every sample and command and the command
//!   inbox.
//!
//! Without its `service` feature the crate is pure (no Zenoh, no I/O, no
//! clock of its own), so the fuzz targets and firmware can use the gate.
//! The controller never depends on it: the controller does not judge its
//! own commands.

pub mod acceptance;
pub mod impairment;
#[cfg(feature = "service")]
pub mod matrix;
#[cfg(feature = "service")]
pub mod on_receive;
pub mod period;
pub mod rate_estimator;
#[cfg(feature = "service")]
pub mod service;
pub mod summary;
