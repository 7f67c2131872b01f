//! Session configuration and publishers.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Config, Session, Wait};

/// Why the Zenoh layer failed.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// The Zenoh configuration is invalid (bad file, key or value).
    #[error("zenoh configuration: {0}")]
    Config(String),
    /// Zenoh refused an operation (open, declare, put).
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// No liveliness token appeared within the timeout.
    #[error("no liveliness token on {key} within {timeout:?}")]
    NoPeer {
        /// The token's key.
        key: String,
        /// How long we waited.
        timeout: Duration,
    },
    /// No subscriber matched within the timeout.
    #[error("no subscriber on {key} within {timeout:?}")]
    NoSubscriber {
        /// The key published on.
        key: String,
        /// How long we waited.
        timeout: Duration,
    },
}

fn zerr(e: impl std::fmt::Display) -> NetError {
    NetError::Zenoh(e.to_string())
}

/// The Zenoh flags every binary shares (after zenoh's examples' CommonArgs).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// A Zenoh configuration file (JSON5). Without one, an embedded default
    /// is used: peer mode, multicast scouting off, only the endpoints below.
    #[arg(long = "zenoh-config", id = "zenoh_config", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Zenoh mode: peer, client or router.
    #[arg(long, value_name = "MODE")]
    pub mode: Option<String>,
    /// Endpoints to connect to, e.g. tcp/127.0.0.1:7447 or
    /// unixsock-stream//tmp/rtg.sock (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoints to listen on (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
}

impl ZenohArgs {
    /// Flags that make a peer listen on `endpoint`.
    pub fn listening(endpoint: &str) -> Self {
        ZenohArgs {
            listen: vec![endpoint.to_owned()],
            ..Default::default()
        }
    }

    /// Flags that make a peer connect to `endpoint`.
    pub fn connecting(endpoint: &str) -> Self {
        ZenohArgs {
            connect: vec![endpoint.to_owned()],
            ..Default::default()
        }
    }

    /// The flags as command-line arguments (to pass to a child process).
    pub fn to_args(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(c) = &self.config {
            out.extend(["--zenoh-config".to_owned(), c.display().to_string()]);
        }
        if let Some(m) = &self.mode {
            out.extend(["--mode".to_owned(), m.clone()]);
        }
        for e in &self.connect {
            out.extend(["--connect".to_owned(), e.clone()]);
        }
        for e in &self.listen {
            out.extend(["--listen".to_owned(), e.clone()]);
        }
        out
    }

    /// The Zenoh configuration these flags describe.
    ///
    /// The embedded default is a peer that does not scout (multicast
    /// scouting would let parallel tests, or two cranes' services on one
    /// network, find each other by accident), does not gossip, and listens
    /// and connects only where it is told: an explicit topology, on loopback
    /// out of the box. Flags override the file.
    pub fn to_config(&self) -> Result<Config, NetError> {
        let cfg_err = |e: Box<dyn std::error::Error + Send + Sync>| NetError::Config(e.to_string());
        let mut config = match &self.config {
            Some(path) => Config::from_file(path)
                .map_err(|e| NetError::Config(format!("{}: {e}", path.display())))?,
            None => {
                let mut c = Config::default();
                c.insert_json5("mode", r#""peer""#).map_err(cfg_err)?;
                c.insert_json5("scouting/multicast/enabled", "false")
                    .map_err(cfg_err)?;
                c.insert_json5("scouting/gossip/enabled", "false")
                    .map_err(cfg_err)?;
                c.insert_json5("listen/endpoints", "[]").map_err(cfg_err)?;
                c
            }
        };
        if let Some(mode) = &self.mode {
            config
                .insert_json5("mode", &format!("{mode:?}"))
                .map_err(|e| NetError::Config(format!("--mode {mode}: {e}")))?;
        }
        let list = |v: &[String]| {
            format!(
                "[{}]",
                v.iter()
                    .map(|e| format!("{e:?}"))
                    .collect::<Vec<_>>()
                    .join(",")
            )
        };
        if !self.connect.is_empty() {
            config
                .insert_json5("connect/endpoints", &list(&self.connect))
                .map_err(|e| NetError::Config(format!("--connect: {e}")))?;
        }
        if !self.listen.is_empty() {
            config
                .insert_json5("listen/endpoints", &list(&self.listen))
                .map_err(|e| NetError::Config(format!("--listen: {e}")))?;
        }
        check_files(&config)?;
        Ok(config)
    }
}

/// The config's keys that name a file (TLS identities and the user
/// dictionary).
const FILE_KEYS: [&str; 6] = [
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key",
    "transport/auth/usrpwd/dictionary_file",
];

/// Every file the config names must be readable now: zenoh would find out
/// only when a link opens, and a client would retry the router forever
/// with a certificate that is not there.
fn check_files(config: &Config) -> Result<(), NetError> {
    for key in FILE_KEYS {
        let Some(path) = config_string(config, key) else {
            continue;
        };
        if let Err(e) = std::fs::File::open(&path) {
            return Err(NetError::Config(format!("{key} names {path}: {e}")));
        }
    }
    Ok(())
}

/// A config key's string value: `None` when unset, null or not a string.
pub fn config_string(config: &Config, key: &str) -> Option<String> {
    let json = config.get_json(key).ok()?;
    serde_json::from_str::<Option<String>>(&json).ok().flatten()
}

/// Every string a config key holds, in order: the entries of a list, or of
/// each list of a mode-dependent map (`listen/endpoints`).
pub fn config_strings(config: &Config, key: &str) -> Vec<String> {
    fn collect(value: serde_json::Value, out: &mut Vec<String>) {
        match value {
            serde_json::Value::String(s) => out.push(s),
            serde_json::Value::Array(items) => items.into_iter().for_each(|v| collect(v, out)),
            serde_json::Value::Object(map) => map.into_iter().for_each(|(_, v)| collect(v, out)),
            _ => {}
        }
    }
    let mut out = Vec::new();
    if let Some(value) = config
        .get_json(key)
        .ok()
        .and_then(|j| serde_json::from_str(&j).ok())
    {
        collect(value, &mut out);
    }
    out
}

/// Opens a session from the flags.
pub fn open(args: &ZenohArgs) -> Result<Session, NetError> {
    open_config(args.to_config()?)
}

/// Opens a session from a config (e.g. [`ZenohArgs::to_config`]'s, checked
/// before anything else was started). A client that finds no router says
/// where it looked.
pub fn open_config(config: Config) -> Result<Session, NetError> {
    let client = config
        .get_json("mode")
        .is_ok_and(|m| m.trim_matches('"') == "client");
    let endpoints = config.get_json("connect/endpoints").unwrap_or_default();
    let timeout = config.get_json("connect/timeout_ms").unwrap_or_default();
    let probe_later = client.then(|| config.clone());
    zenoh::open(config).wait().map_err(|e| match probe_later {
        Some(config) => {
            let found = crate::diagnose::why_no_router(&config).join("; ");
            NetError::Zenoh(format!(
                "no router answered at {endpoints} (connect/timeout_ms {timeout}): {found} (zenoh said: {e})"
            ))
        }
        None => zerr(e),
    })
}

/// The kinds of flow, each with its QoS.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// State samples and commands: the control loop itself. Express (no
    /// batching: a sample leaves at once), RealTime priority (measured on
    /// this kind of machine under a background stream: p99 91 us against
    /// 1146 us at the default priority), congestion control Drop (Block can
    /// stall a publisher and, after its timeout, close the session; a lost
    /// sample is better than a late one, and sequence numbers detect it).
    Loop,
    /// Telemetry for monitors: a lower priority than the loop, so that a
    /// burst cannot delay it; batched; Drop.
    Telemetry,
    /// Health and fault events: rare, and each one matters, so above
    /// telemetry, express, still Drop (a stalled monitor must not stall a
    /// plant edge).
    Event,
    /// An operator's command from a console (rtg-ctl): as an event, but
    /// Block. Zenoh drops a Drop message that waits more than a
    /// millisecond for its priority's batch, at the publisher and at each
    /// router on the way; a loaded site lost an Enable so, and the
    /// operator was left to guess. The console waits instead (nothing of
    /// the loop publishes on this flow), and the routers forward it as it
    /// was sent.
    Operator,
}

/// Declares a publisher with the flow's QoS.
pub fn publisher(
    session: &Session,
    key: String,
    flow: Flow,
) -> Result<Publisher<'static>, NetError> {
    let (priority, express, congestion) = match flow {
        Flow::Loop => (Priority::RealTime, true, CongestionControl::Drop),
        Flow::Telemetry => (Priority::DataLow, false, CongestionControl::Drop),
        Flow::Event => (Priority::InteractiveHigh, true, CongestionControl::Drop),
        Flow::Operator => (Priority::InteractiveHigh, true, CongestionControl::Block),
    };
    session
        .declare_publisher(key)
        .priority(priority)
        .express(express)
        .congestion_control(congestion)
        .wait()
        .map_err(zerr)
}

/// Blocks until `publisher` has at least one matching subscriber: the
/// explicit readiness signal of a peer (never a sleep).
pub fn wait_for_subscriber(publisher: &Publisher<'_>, timeout: Duration) -> Result<(), NetError> {
    let listener = publisher.matching_listener().wait().map_err(zerr)?;
    if publisher.matching_status().wait().map_err(zerr)?.matching() {
        return Ok(());
    }
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match listener.recv_timeout(left).map_err(zerr)? {
            Some(status) if status.matching() => return Ok(()),
            Some(_) => {}
            None => {
                return Err(NetError::NoSubscriber {
                    key: publisher.key_expr().to_string(),
                    timeout,
                })
            }
        }
    }
}

/// Blocks until a liveliness token on `key` is alive (a peer's explicit
/// hello), or the timeout passes.
pub fn wait_for_liveliness(
    session: &Session,
    key: &str,
    timeout: Duration,
) -> Result<(), NetError> {
    let subscriber = session
        .liveliness()
        .declare_subscriber(key)
        .history(true)
        .wait()
        .map_err(zerr)?;
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match subscriber.recv_timeout(left).map_err(zerr)? {
            Some(sample) if sample.kind() == zenoh::sample::SampleKind::Put => return Ok(()),
            Some(_) => {}
            None => {
                return Err(NetError::NoPeer {
                    key: key.to_owned(),
                    timeout,
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sample_config_file_loads_and_flags_override_it() {
        let args = ZenohArgs {
            config: Some(
                concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/../deploy/zenoh/local-peer.json5"
                )
                .into(),
            ),
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..Default::default()
        };
        let config = args.to_config().unwrap();
        assert_eq!(config.get_json("mode").unwrap(), "\"peer\"");
        assert!(config
            .get_json("listen/endpoints")
            .unwrap()
            .contains("127.0.0.1"));
        assert_eq!(
            config.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
    }

    #[test]
    fn bad_flags_are_refused_with_the_flag_named() {
        let args = ZenohArgs {
            mode: Some("server".into()),
            ..Default::default()
        };
        let e = args.to_config().unwrap_err().to_string();
        assert!(e.contains("--mode server"), "{e}");
        let args = ZenohArgs {
            config: Some("/nonexistent/z.json5".into()),
            ..Default::default()
        };
        assert!(args
            .to_config()
            .unwrap_err()
            .to_string()
            .contains("/nonexistent/z.json5"));
    }
}
