//! The anti-twist controller: control laws on the linear model of eq. 21
//! (LQR, the classical Lyapunov MRAC of section 3.1, the IRL-based adaptive
//! controller of section 3.2, Vrabie's IRL policy iteration) and the
//! `[controller]` configuration.
//!
//! The laws are pure and allocation-free on each sample; all I/O lives in the
//! service binary.

pub mod config;

pub use config::{ControllerConfig, LawName, NominalModel};
