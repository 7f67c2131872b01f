//! Commissioning a crane from measurement (issue 31's identification):
//! the twist model of a crane measured, not typed in. [`identify`] fits one
//! test at a steady rope length, with its intervals, validation and
//! residual tests; [`record`] reads such a test from a run record.
//!
//! A crate of its own, above protocol, because commissioning composes the
//! layers (it will design with the controller's laws) and the gateway, which
//! runs the tests, must not depend on the controller.

pub mod design;
pub mod identify;
pub mod record;

pub use identify::{identify, Identification, IdentifyError, Options, Trace};
