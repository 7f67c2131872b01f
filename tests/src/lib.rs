//! The test bench: composes plant-sim and the controller.
//!
//! - [`scenario`]: a whole scenario file with `--set` overrides;
//! - [`experiment`]: the in-process, deterministic loop of one law on one
//!   scenario;
//! - [`metrics`]: Table 1's figures of merit, overshoot, IAE and the
//!   time-optimal bound;
//! - [`plot`]: the paper's Figures 6 and 7 (and the gains and P).
//!
//! `rtg-experiment` runs them from the command line.

pub mod distributed;
pub mod experiment;
pub mod external;
pub mod floor;
pub mod hil;
pub mod metrics;
pub mod plot;
pub mod presets;
pub mod proxy;
pub mod robustness;
pub mod scenario;
pub mod site;
pub mod sweep;
