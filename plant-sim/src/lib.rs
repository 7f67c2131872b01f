//! plant-sim: the RTG crane's twist about the vertical axis, substituting for
//! the hardware.
//!
//! The library is pure and steppable by an explicit clock: no I/O, no wall
//! clock, seeded noise, so a run replays exactly. The `rtg-plant-sim` binary
//! on top of it runs a scenario alone (`simulate`) and, in later issues, as a
//! Zenoh service and as emulated CAN devices.
//!
//! - [`config`]: the `[plant]`, `[profile]`, `[disturbance]`, `[simulation]`
//!   sections of a scenario file;
//! - [`suspension`]: the four-rope geometry and its torque (with the
//!   derivation of the gravity restoring term the paper drops);
//! - [`model`]: the paper's eq. 17 model and the physical model;
//! - [`actuator`], [`encoder`], [`disturbance`], [`profile`]: the skew servos,
//!   the twist encoder, the wind, the rope length l(t);
//! - [`sim`]: fixed-step RK4 with separate physics step and sample period;
//! - [`edge`]: the simulated crane behind protocol's command-acceptance
//!   rules, as the network sees it.
//!
//! State is in SI units and radians; degrees appear only in configuration
//! and output.

pub mod actuator;
pub mod can_service;
pub mod config;
pub mod devices;
pub mod disturbance;
pub mod edge;
pub mod encoder;
pub mod impaired;
pub mod model;
pub mod profile;
#[cfg(feature = "service")]
pub mod service;
pub mod sim;
pub mod simulate;
pub mod suspension;
pub mod vbus;

pub use config::{PlantScenario, ScenarioError};
pub use edge::DirectEdge;
pub use impaired::{ImpairedEdge, ImpairmentReport};
pub use sim::{PlantSample, SimError, Simulation};
