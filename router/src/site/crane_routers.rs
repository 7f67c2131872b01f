//! The two-level layout (`make-site --crane-routers`): what a site's
//! router is told of each crane's own router, and the crane's directory
//! that goes to its PC.

use super::*;

/// A crane's own router's template, in the two-level layout
/// (deploy/zenoh/crane-router.json5).
pub const CRANE_ROUTER_TEMPLATE: &str = include_str!("../../../deploy/zenoh/crane-router.json5");

/// The rate a crane's state and telemetry cross the site link at, in the
/// two-level layout, Hz (monitoring, not control: a tenth of a 100 Hz
/// loop).
pub const DEFAULT_MONITOR_HZ: f64 = 10.0;

/// The downsampling rule's rate over the monitoring rate. Zenoh's rule
/// passes a message if at least 1/freq has gone since the last one it
/// passed; at freq = the monitoring rate, a stream published at exactly
/// that rate (the controller's 10 Hz telemetry) lost every message that
/// came a little early (measured: 6.4 of 10 Hz crossed, bench site_scale),
/// and a 100 Hz state crossed every 10th or 11th sample (9.5 Hz). A tenth
/// above it, a stream at the monitoring rate crosses whole unless it is
/// 9 ms early, and a faster one at the monitoring rate.
pub const RULE_OVER_MONITOR_HZ: f64 = 1.1;

/// The two-level layout's choices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CraneRouters {
    /// The rate each crane's state and telemetry cross the site link at,
    /// Hz (Zenoh's downsampling on the crane router's TLS link); its
    /// health, loop telemetry, queries and operator commands pass whole.
    pub monitor_hz: f64,
    /// Where a crane's directory is installed on its PC (the configs name
    /// their files there: `/etc/rtg/site`, where the units look); none:
    /// where it is made (a try on one machine, the tests).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub installed_at: Option<PathBuf>,
    /// The site link's transport.
    #[serde(default)]
    pub site_link: SiteLink,
}

/// The transport a crane's router links to the site's with.
///
/// Chosen: QUIC. The crane's router carries the crane's loop on its Unix
/// socket in the same process as the site link, and zenoh 1.10's TLS link
/// reads and writes one rustls connection from two tasks
/// (eclipse-zenoh/zenoh#2557, open; an abort was seen here under two-way
/// traffic): an abort there would take the loop's router down with the
/// site link. Zenoh's QUIC link is other code (quinn), and measured on the
/// mesh it costs what the run-to-run noise does (BENCHMARKS.md, "The site
/// link": p50 0.65-1.04 ms against 0.63-0.83 ms, the site router's CPU
/// 4.5-6.9 % against 4.0-5.0 % for two cranes' every sample).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SiteLink {
    /// Zenoh's TLS link (TCP, rustls), where UDP cannot pass.
    Tls,
    /// Zenoh's QUIC link (UDP, quinn; TLS 1.3 inside), on the site
    /// router's port.
    #[default]
    Quic,
}

/// The user a crane's router is to the site's router: `crane-router-41`.
pub fn crane_router_user(crane: CraneId) -> String {
    format!("crane-router-{crane}")
}

/// A crane's directory in the two-level layout: its router's config and
/// dictionary, its services' and a local monitor's client configs (its
/// router's Unix socket),
/// and copies of the site's CA (which identifies the site router to the
/// crane's) and operator roster (which its gateway checks operator
/// commands against). Its services keep their passwords when it is
/// written again (add-crane).
pub(super) fn write_crane_dir(
    site_dir: &Path,
    params: &SiteParams,
    crane: CraneId,
    (site_endpoint, router_password): (&str, &str),
    layout: &CraneRouters,
) -> Result<(), SiteError> {
    use std::os::unix::fs::DirBuilderExt;
    let dir = site_dir.join(format!("crane-{crane}"));
    if !dir.exists() {
        fs::DirBuilder::new()
            .mode(SITE_DIR_MODE)
            .create(&dir)
            .map_err(|source| SiteError::Io {
                path: dir.clone(),
                source,
            })?;
    }
    let crane_dir = layout
        .installed_at
        .as_ref()
        .unwrap_or(&dir)
        .display()
        .to_string();
    let socket_dir = params
        .runtime_dir
        .as_ref()
        .map_or_else(|| crane_dir.clone(), |d| d.display().to_string());
    let local_endpoint = format!("unixsock-stream/{socket_dir}/router.sock");
    for file in ["ca.crt", ROSTER_FILE] {
        let from = site_dir.join(file);
        let text = fs::read_to_string(&from).map_err(|source| SiteError::Io {
            path: from.clone(),
            source,
        })?;
        write(&dir.join(file), &text, 0o644)?;
    }
    let kept = read_dictionary(&dir.join("users.txt")).unwrap_or_default();
    // Its loop's services, and a monitor on its PC (full rate, read-only).
    let passwords: Vec<(String, String)> = CRANE_ROLES
        .iter()
        .chain(&["monitor"])
        .map(|role| {
            let user = crane_user(role, crane);
            let pw = kept
                .iter()
                .find(|(u, _)| *u == user)
                .map_or_else(password, |(_, pw)| pw.clone());
            (user, pw)
        })
        .collect();
    let users: String = passwords
        .iter()
        .map(|(user, pw)| format!("{user}:{pw}\n"))
        .collect();
    write(&dir.join("users.txt"), &users, 0o600)?;
    let crane_text = crane.to_string();
    let monitor_hz = format!("{:?}", layout.monitor_hz);
    let rule_hz = format!(
        "{:?}",
        (layout.monitor_hz * RULE_OVER_MONITOR_HZ * 1000.0).round() / 1000.0
    );
    let router_text = render(
        "crane router",
        CRANE_ROUTER_TEMPLATE,
        &[
            ("LOCAL_ENDPOINT", &local_endpoint),
            ("SITE_ENDPOINT", site_endpoint),
            ("CRANE_DIR", &crane_dir),
            ("CRANE", &crane_text),
            ("CRANE_ROUTER_PASSWORD", router_password),
            ("MONITOR_HZ", &monitor_hz),
            ("RULE_HZ", &rule_hz),
        ],
    )?;
    write(&dir.join("router.json5"), &router_text, 0o600)?;
    for (user, pw) in &passwords {
        let text = render(
            "client",
            CLIENT_TEMPLATE,
            &[
                ("ROUTER_ENDPOINT", &local_endpoint),
                ("SITE_DIR", &crane_dir),
                ("USER", user),
                ("PASSWORD", pw),
            ],
        )?;
        write(&dir.join(format!("{user}.json5")), &text, 0o600)?;
    }
    Ok(())
}
