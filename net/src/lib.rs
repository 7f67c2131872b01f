//! The Zenoh layer every RTG service shares: how a session is configured
//! from the common flags, the QoS of each kind of flow, and the
//! latest-value subscription that keeps stale samples off the control path.
//!
//! Zenoh is the only transport: peers on loopback for a laptop, clients of a
//! router on a crane. Nothing here knows about the messages beyond the key
//! expressions of [`protocol::keys`]; payloads are protocol's envelopes.
//!
//! The API is synchronous (`zenoh::Wait`): the services run their loops on
//! plain threads, which Zenoh's own runtime serves, so no service needs an
//! async runtime of its own.

pub mod edge;
mod latest;
mod session;
pub mod systemd;
mod timing;

pub use latest::{LatestSlot, SlotStats};
pub use session::{
    open, open_config, publisher, wait_for_liveliness, wait_for_subscriber, Flow, NetError,
    ZenohArgs,
};
pub use timing::{latency_histogram, percentiles};

pub use zenoh;

/// Logging for every binary of the project, set up once: tracing's fmt
/// subscriber on standard error (the journal, under systemd), filtered by
/// `RUST_LOG` (tracing-subscriber's EnvFilter syntax: `RUST_LOG=info`,
/// `RUST_LOG=gateway=debug`).
pub fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
}

/// This build's version: the workspace version and the commit it was built
/// from (`0.1.0+a1b2c3d4e5`, `-dirty` for uncommitted changes), as health
/// events and status answers carry it.
pub const VERSION: &str = env!("RTG_BUILD_VERSION");
