//! Commissioning a crane from measurement (issue 31): the twist model of a
//! crane measured, not typed in, and the controller configured from it.
//! [`identify`] fits one test at a steady rope length, with its intervals,
//! validation and residual tests; [`record`] reads such a test from a run
//! record; [`design`] writes the crane's `[controller]` from the
//! identifications and predicts each law's closed loop on the identified
//! model and the corners of its confidence box; [`check`] judges the CAN
//! file's wiring from a small couple test and what the operator measured;
//! [`verify`] judges a
//! closed-loop release on the crane against that prediction, and
//! [`figure`] draws the two over each other.
//!
//! A crate of its own, above protocol and the controller, because
//! commissioning composes the layers (it designs with the controller's
//! laws) and the gateway, which runs the tests on the crane, must not
//! depend on the controller.

pub mod check;
pub mod design;
pub mod figure;
pub mod identify;
pub mod record;
pub mod verify;

pub use identify::{identify, Identification, IdentifyError, Options, Trace};
