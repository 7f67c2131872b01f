//! The monitor: watches cranes without ever commanding them.
//!
//! - [`recording`]: MCAP (JSON messages with a JSON schema per channel,
//!   opened by Foxglove) and CSV (for MATLAB and Python), rotated by size
//!   or time, every message and every sequence gap counted;
//! - [`subscribe`]: `rtg-monitor record`, live from Zenoh;
//! - [`export`]: `rtg-monitor export`, from a service's run record;
//! - [`live`] and [`tui`]: `rtg-monitor live`, the terminal view;
//! - [`web`]: `rtg-monitor web`, the dashboard in a browser;
//! - [`foxglove`]: `rtg-monitor foxglove`, the cranes live in the Foxglove
//!   app (its WebSocket protocol, read-only);
//! - [`site_link`]: what crossed each crane's site link, against what its
//!   router put and its downsampling rule dropped;
//! - [`channel`]: channels, schemas and CSV columns.
//!
//! It runs with the deployment's monitor credentials: the router lets that
//! role subscribe and query, nothing else.

pub mod channel;
pub mod cli;
pub mod export;
#[cfg(test)]
mod fixtures;
pub mod foxglove;
pub mod layout;
pub mod live;
pub mod recording;
pub mod site_link;
pub mod subscribe;
pub mod tui;
pub mod web;
