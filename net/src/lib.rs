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

pub mod diagnose;
pub mod health;
mod latest;
mod session;
pub mod systemd;
mod timing;

/// The latency histogram's type ([`latency_histogram`]).
pub use hdrhistogram::Histogram;
pub use latest::{LatestSlot, SlotStats};
pub use session::{
    config_string, config_strings, open, open_config, publisher, wait_for_liveliness,
    wait_for_subscriber, Flow, NetError, ZenohArgs,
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

/// [`init_logging`] with a layer of the binary's own beside the printed
/// log, which sees what `own_filter` lets through whatever `RUST_LOG` says,
/// and the printed log never shows `hidden_target` (the layer speaks for it
/// instead: the router's audit trail, router::audit) and always shows
/// `always_target`'s warnings, whatever level `RUST_LOG` sets or when it is
/// unset (an audit trail no log level silences); only a `RUST_LOG` that
/// names `always_target` itself (`rtg_router::audit=off`) changes that.
pub fn init_logging_with<L>(
    layer: L,
    own_filter: tracing_subscriber::filter::Targets,
    (hidden_target, always_target): (&str, &str),
) where
    L: tracing_subscriber::Layer<tracing_subscriber::Registry> + Send + Sync + 'static,
{
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    use tracing_subscriber::Layer;
    let rust_log = std::env::var("RUST_LOG").unwrap_or_default();
    let printed = printed_filter(&rust_log, hidden_target, always_target);
    tracing_subscriber::registry()
        .with(layer.with_filter(own_filter))
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_filter(printed),
        )
        .init();
}

/// The printed log's filter of [`init_logging_with`]: `rust_log` (errors
/// only when empty, as tracing-subscriber's default), `hidden_target` off,
/// `always_target` at warn unless `rust_log` names it.
fn printed_filter(
    rust_log: &str,
    hidden_target: &str,
    always_target: &str,
) -> tracing_subscriber::EnvFilter {
    let directive = |d: String| d.parse().expect("a target name is a directive");
    let mut filter = tracing_subscriber::EnvFilter::builder()
        .with_default_directive(tracing::level_filters::LevelFilter::ERROR.into())
        .parse_lossy(rust_log)
        .add_directive(directive(format!("{hidden_target}=off")));
    if !rust_log.contains(always_target) {
        filter = filter.add_directive(directive(format!("{always_target}=warn")));
    }
    filter
}

/// This build's version: the workspace version and the commit it was built
/// from (`0.1.0+a1b2c3d4e5`, `-dirty` for uncommitted changes), as health
/// events and status answers carry it.
pub const VERSION: &str = env!("RTG_BUILD_VERSION");

#[cfg(test)]
mod logging_tests {
    use super::*;

    #[test]
    fn the_audit_target_is_printed_whatever_rust_log_says_unless_it_names_it() {
        for rust_log in ["", "error", "off", "info", "zenoh=debug"] {
            let f = printed_filter(rust_log, "hidden", "audit").to_string();
            assert!(f.contains("audit=warn"), "{rust_log:?}: {f}");
            assert!(f.contains("hidden=off"), "{rust_log:?}: {f}");
        }
        let f = printed_filter("info,audit=off", "hidden", "audit").to_string();
        assert!(f.contains("audit=off") && !f.contains("audit=warn"), "{f}");
    }
}
