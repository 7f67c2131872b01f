//! plant-sim: the RTG crane's twist about the vertical axis, standing in
//! for the hardware.
//!
//! The model and its stepping are pure, driven by an explicit clock: no
//! wall clock, seeded noise, so a run replays exactly. Around them, the
//! crane as the network and the bus see it:
//!
//! - the physics: [`config`] (the `[plant]`, `[profile]`, `[disturbance]`,
//!   `[simulation]` sections of a scenario file); [`suspension`] (the
//!   four-rope geometry and its torque, with the derivation of the gravity
//!   restoring term the paper drops); [`model`] (the paper's eq. 17 model
//!   and the physical model); [`actuator`], [`encoder`], [`disturbance`],
//!   [`profile`] (the skew servos, the twist encoder, the wind, the rope
//!   length l(t)); [`sim`] (fixed-step RK4, physics step apart from the
//!   sample period);
//! - the plant edges, pure: [`edge`] (the simulated crane behind
//!   protocol's command-acceptance rules, as the network sees it) and
//!   [`impaired`] (the same behind the seeded network impairment, in
//!   simulated time);
//! - the crane on a CAN bus: [`devices`] (emulated CiA 402 drives and CiA
//!   406 encoders, strict like hardware, pure: frames in, frames out) and
//!   [`vbus`] (a virtual bus with a real bus's timing, served over TCP by
//!   the socketcand protocol: this module does I/O);
//! - the commands of the `rtg-plant-sim` binary: [`simulate`] (the plant
//!   alone), [`can_service`] (`serve-can`: the devices on the virtual bus or
//!   a kernel CAN interface, one period per SYNC) and, with the `service`
//!   feature, `service` (`serve`: the plant edge on Zenoh, lockstep or real
//!   time).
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
pub mod fmu_export;
#[cfg(feature = "fmu")]
pub mod fmu_plant;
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
pub use sim::{LoadError, PlantSample, SimError, Simulation};
