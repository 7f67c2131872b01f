//! The lab: what a user runs to reproduce the paper and try the loop,
//! composing plant-sim, the controller and the gateway. Every shipped
//! scenario and crane CAN file is built in and chosen by name.
//!
//! - [`scenario`]: a whole scenario file with `--set` overrides, and
//!   [`presets`]: the shipped ones by name;
//! - [`experiment`]: the in-process, deterministic loop of one law on one
//!   scenario; [`metrics`]: Table 1's figures of merit, overshoot, IAE and
//!   the time-optimal bound; [`plot`]: Figures 6 and 7 (and the gains, P,
//!   the transient and the rope length);
//! - [`distributed`]: the loop as separate processes over Zenoh (plant-sim
//!   and the controller), in lockstep or real time, and [`hil`]: the chain
//!   with the gateway and the emulated CAN crane; [`floor`]: the
//!   transport's own round trip, to compare the loop against;
//! - [`robustness`]: the matrix of networks, parameter errors, gusts and
//!   noise; [`sweep`]: the laws' settling time against the rope length and
//!   the adaptation gain;
//! - [`demo`]: the `rtg-demo` command line.
//!
//! The binaries: `rtg-demo`, `rtg-experiment`, `rtg-robustness`,
//! `rtg-sweep` and `rtg-learning`. The project's tests live in `tests/`.

pub mod demo;
pub mod distributed;
pub mod experiment;
pub mod floor;
pub mod hil;
pub mod metrics;
pub mod plot;
pub mod presets;
pub mod robustness;
pub mod scenario;
pub mod sweep;
