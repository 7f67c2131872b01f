//! The anti-twist controller: control laws on the linear model of eq. 21
//! (LQR, the classical Lyapunov MRAC of section 3.1, the IRL-based adaptive
//! controller of section 3.2, Vrabie's IRL policy iteration) and the
//! `[controller]` configuration.
//!
//! - [`config`]: `[controller]` and `[controller.model]`, with the rules that
//!   fix the paper's open choices;
//! - [`design`]: the nominal model and the derived design (A_m, F_m, Q, R, P);
//! - [`certified`]: the gains certified stabilising, with margins, over the
//!   rope-length range; the adaptive laws are projected onto them;
//! - [`linalg`]: Lyapunov and Riccati solvers (design time);
//! - [`laws`]: the control laws behind one pure, allocation-free trait;
//! - [`crane`]: one crane's controller (sample checks, dt, command,
//!   telemetry), shared by the in-process harness and the Zenoh service.
//!
//! The state is in radians and rad/s; u is in metres.

pub mod certified;
pub mod config;
pub mod crane;
pub mod design;
pub mod laws;
pub mod linalg;
pub mod predictor;
#[cfg(feature = "service")]
pub mod service;

pub use config::{ControllerConfig, LawName, NominalModel};
pub use crane::{CraneController, SampleRejection, Step};
pub use laws::{ControlLaw, Law, LawInput, LawOutput, LawState};
