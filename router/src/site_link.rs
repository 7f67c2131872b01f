//! A crane router's account of its site link (the two-level layout,
//! deploy/README.md section 8): once a second, the router reads Zenoh's own
//! counters from its admin space (`@/<zid>/router?_stats=true`, zenoh's
//! `stats` feature) and publishes them as a
//! [`protocol::SiteLinkTelemetry`] on `rtg/<crane>/site_link`, which
//! crosses the site link whole. The site's monitor holds what it received
//! against them (monitor::site_link): what the downsampling rule dropped
//! is counted apart from what was lost.
//!
//! What Zenoh counts, and so what this reports: per stream, the puts the
//! router received (the config's `stats.filters`, one per stream), whoever
//! sent them; per router, what its downsampling rules dropped (the crane
//! router has one, on the site link) and what its send queues dropped, on
//! any link. Zenoh's totals keep the counts of links that closed, so the
//! account survives a cut site link.

use std::time::Duration;

use anyhow::Context;
use net::zenoh::{Session, Wait};
use net::Flow;
use protocol::{keys, CraneId, SiteLinkTelemetry};
use serde_json::Value;

/// How often a crane's router reports its site link.
pub const REPORT_EVERY: Duration = Duration::from_secs(1);

/// The crane a router's config says it carries (`metadata.crane`, which
/// make-site writes into each crane router's config), if any: a crane
/// router reports its site link, the site router does not.
pub fn crane_of_config(config: &net::zenoh::Config) -> Option<CraneId> {
    // Zenoh's metadata is free JSON: its fields are not config keys.
    let metadata: Value = serde_json::from_str(&config.get_json("metadata").ok()?).ok()?;
    serde_json::from_value(metadata.get("crane")?.clone()).ok()
}

/// Reads a router's counters and publishes them, a report at a time.
pub struct Reporter {
    crane: CraneId,
    seq: u64,
    admin: String,
    publisher: net::zenoh::pubsub::Publisher<'static>,
    next_report: std::time::Instant,
    /// The error the last reports failed with, logged once.
    failing: Option<String>,
}

impl Reporter {
    /// A reporter for crane `crane`'s router, `session` (the router's own).
    pub fn new(session: &Session, crane: CraneId) -> anyhow::Result<Self> {
        Ok(Reporter {
            crane,
            seq: 0,
            admin: format!("@/{}/router?_stats=true", session.zid()),
            publisher: net::publisher(session, keys::site_link(crane), Flow::Telemetry)?,
            next_report: std::time::Instant::now() + REPORT_EVERY,
            failing: None,
        })
    }

    /// Reports if one is due ([`REPORT_EVERY`]). A failure is logged, not
    /// returned (the router carries the crane's loop), and once while it
    /// repeats the same way; the recovery is logged too.
    pub fn tick(&mut self, session: &Session) {
        if std::time::Instant::now() < self.next_report {
            return;
        }
        self.next_report += REPORT_EVERY;
        match self.report(session) {
            Ok(_) if self.failing.take().is_some() => {
                tracing::info!("the site link is reported again")
            }
            Ok(_) => {}
            Err(e) => {
                let e = format!("{e:#}");
                if self.failing.as_ref() != Some(&e) {
                    tracing::warn!("reporting the site link: {e}");
                    self.failing = Some(e);
                }
            }
        }
    }

    /// Reads the router's counters now and publishes them; the report.
    pub fn report(&mut self, session: &Session) -> anyhow::Result<SiteLinkTelemetry> {
        let replies = session
            .get(self.admin.as_str())
            .timeout(Duration::from_secs(1))
            .wait()
            .map_err(|e| anyhow::anyhow!("asking the router's admin space: {e}"))?;
        let reply = replies.recv().map_err(|_| {
            anyhow::anyhow!(
                "the router's admin space did not answer {} (is adminspace.enabled true in its config?)",
                self.admin
            )
        })?;
        let sample = reply.result().map_err(|e| {
            anyhow::anyhow!("the router's admin space refused {}: {e:?}", self.admin)
        })?;
        let json: Value = serde_json::from_slice(&sample.payload().to_bytes())
            .context("the router's admin space answered something else than JSON")?;
        let report = telemetry_from_stats(self.crane, self.seq, &json)?;
        self.publisher
            .put(protocol::encode(&report))
            .wait()
            .map_err(|e| anyhow::anyhow!("publishing the site link's report: {e}"))?;
        self.seq += 1;
        Ok(report)
    }
}

/// A report from a router's admin-space JSON (with `_stats=true`), stamped
/// now.
pub fn telemetry_from_stats(
    crane: CraneId,
    seq: u64,
    json: &Value,
) -> anyhow::Result<SiteLinkTelemetry> {
    let stats = json
        .get("stats")
        .context("no stats in the router's admin space: is zenoh built with its stats feature?")?;
    let counter = |stats: &Value, field: &str| -> anyhow::Result<u64> {
        let v = stats
            .get(field)
            .with_context(|| format!("no {field} in the router's stats"))?;
        // Put counts are split by space (the admin space's own and the
        // user's); only the user's are the crane's.
        v.get("user")
            .unwrap_or(v)
            .as_u64()
            .with_context(|| format!("{field} is not a count: {v}"))
    };
    let from_crane = |topic: &str| -> anyhow::Result<u64> {
        let key = format!("{}/{crane}/{topic}", keys::ROOT);
        let entry = json
            .get("stats_filtered")
            .and_then(Value::as_array)
            .and_then(|f| {
                f.iter()
                    .find(|e| e.get("key").and_then(Value::as_str) == Some(&key))
            })
            .with_context(|| {
                format!("the router counts no {key}: its config's stats.filters lacks it")
            })?;
        counter(&entry["stats"], "rx_z_put_msgs")
    };
    let site_link_up = json
        .get("sessions")
        .and_then(Value::as_array)
        .is_some_and(|s| {
            s.iter()
                .any(|t| t.get("whatami").and_then(Value::as_str) == Some("router"))
        });
    Ok(SiteLinkTelemetry {
        crane_id: crane,
        seq,
        publish_unix_ns: protocol::unix_now_ns(),
        state_from_crane: from_crane(keys::STATE)?,
        telemetry_from_crane: from_crane(keys::TELEMETRY)?,
        loop_from_crane: from_crane(keys::LOOP)?,
        health_from_crane: from_crane(keys::HEALTH)?,
        rule_dropped: counter(stats, "tx_downsampler_dropped_msgs")?,
        queue_dropped: counter(stats, "tx_n_dropped")?,
        site_link_up,
    })
}
