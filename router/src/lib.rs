//! The site's Zenoh router, and the command that makes a site.
//!
//! The router is Zenoh's own router mode (`zenoh::open` with a router
//! config), run from the same JSON5 file zenohd would take: where zenohd is
//! installed it can replace this binary with no change to the config.
//! Building zenohd costs about six minutes; this costs nothing extra.
//!
//! A site is a directory with the site's CA, the router's TLS certificate,
//! a password per user (a gateway and a controller user per crane, an
//! operator and a monitor), the router's user dictionary, and a Zenoh
//! config for the router and for each user's client, rendered from the
//! commented templates in deploy/zenoh/. Nothing secret is committed:
//! every site makes its own.

pub mod audit;
pub mod site;
pub mod site_link;
pub mod trust;

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context};
use net::zenoh::Wait;

/// `rtg-router` commands (also `rtg-demo router ...`).
#[derive(Debug, Clone, clap::Subcommand)]
pub enum Command {
    /// Run the router from a Zenoh config (JSON5, mode "router").
    Run {
        /// The router's config (a site's router.json5).
        #[arg(long)]
        config: std::path::PathBuf,
        /// Run a config without access control (every authenticated
        /// session may put on any key, commands included): refused
        /// unless this is given.
        #[arg(long)]
        allow_no_access_control: bool,
        /// Zenoh's threads that carry the loop's messages (every pool
        /// Zenoh runs: net::systemd::ZENOH_PATH_THREADS) under SCHED_FIFO at this priority (1-99), and the process's
        /// memory locked, where the kernel allows it; refused, it routes
        /// with a warning. On the IPC every sample and command of the
        /// loop passes through the router: at normal priority a loaded
        /// IPC starves it however high the loop's own priority
        /// (docs/realtime.md). The unit gives it 60, below the controller
        /// (70) and the gateway (80), whose loops it serves.
        #[arg(long, value_name = "PRIORITY")]
        realtime_priority: Option<i32>,
        /// Those threads on these CPUs (`1`, `0,2`) and every other
        /// thread of the router on the others.
        #[arg(long, value_name = "CPUS")]
        loop_cpus: Option<net::systemd::CpuList>,
    },
    /// Make a site: CA, the router's certificate, a password per user, and
    /// the Zenoh configs of the router and of each user's client.
    MakeSite {
        /// The site's directory (created, mode 0711: services read its
        /// public files by name; every secret in it is 0600).
        #[arg(long)]
        dir: std::path::PathBuf,
        /// The router's host name or IP address, as clients reach it.
        #[arg(long)]
        host: String,
        /// The router's port.
        #[arg(long, default_value_t = 7447)]
        port: u16,
        /// The address the router listens on.
        #[arg(long, default_value = "0.0.0.0")]
        listen_address: String,
        /// Replace an existing site's files (new passwords and keys).
        #[arg(long)]
        force: bool,
        /// A crane the site serves (repeat for each): it gets a gateway and
        /// a controller user of its own, allowed on its keys only. Without
        /// any, one user per role serves every crane.
        #[arg(long = "crane")]
        cranes: Vec<protocol::CraneId>,
        /// Where the router makes its Unix socket, for the IPC's services:
        /// the router unit's RuntimeDirectory (/run/rtg) when it runs under
        /// systemd, whose sandbox keeps the site directory read-only.
        /// Default: the site directory.
        #[arg(long)]
        runtime_dir: Option<std::path::PathBuf>,
        /// Where to write the CA's private key, off the crane's PC
        /// (removable media): whoever holds it can make a router
        /// certificate every client trusts. renew-certificate --ca-key
        /// takes it from there. Default: ca.key in the site directory.
        #[arg(long, value_name = "PATH")]
        ca_key: Option<std::path::PathBuf>,
        /// An operator (repeat for each): a user `operator-NAME` of the
        /// operator role and a signing key `operator-NAME.key`, whose
        /// public half goes in the roster (operators.toml) the gateways
        /// check every operator command against. Without any, one operator
        /// named `operator`.
        #[arg(long = "operator", value_name = "NAME")]
        operators: Vec<String>,
        /// A commissioning console (repeat for each): a user
        /// `commissioner-NAME` and a signing key `commissioner-NAME.key`,
        /// listed in the roster as a commissioner: the gateways take from
        /// it a twist test with its free decay (`rtg-ctl test`) and a
        /// disable, never an acknowledge, an enable or a release.
        #[arg(long = "commissioner", value_name = "NAME")]
        commissioners: Vec<String>,
        /// The two-level layout (a terminal's): each crane's PC runs a
        /// router of its own, written into crane-N/ (copy it to the
        /// crane's PC), which its loop's services reach by its Unix socket
        /// and which links to this site's router over TLS; monitors and
        /// consoles connect to the site router only. Needs --crane.
        #[arg(long, requires = "cranes")]
        crane_routers: bool,
        /// With --crane-routers: the rate each crane's state and controller
        /// telemetry cross the site link at, Hz (Zenoh's downsampling on
        /// the crane router's TLS link).
        #[arg(long, default_value_t = site::DEFAULT_MONITOR_HZ, requires = "crane_routers")]
        monitor_hz: f64,
        /// With --crane-routers: where each crane's directory is installed
        /// on its PC (its configs name their files there; the units look
        /// in /etc/rtg/site). Default: where it is made.
        #[arg(long, value_name = "DIR", requires = "crane_routers")]
        crane_install_dir: Option<std::path::PathBuf>,
        /// With --crane-routers: the site link's transport (for QUIC the
        /// site router listens on UDP, same port, beside its TLS listener;
        /// deploy/README.md says why QUIC is the default).
        #[arg(long, value_enum, default_value_t = site::SiteLink::Quic, requires = "crane_routers")]
        site_link: site::SiteLink,
    },
    /// Renew the router's TLS certificate (two years from today) with the
    /// site's CA: clients keep their ca.crt and configs; restart the
    /// router for it to take the new one.
    RenewCertificate {
        /// The site's directory.
        #[arg(long)]
        dir: std::path::PathBuf,
        /// The CA's key, where it is kept off the crane's PC (default: the
        /// site's ca.key).
        #[arg(long)]
        ca_key: Option<std::path::PathBuf>,
    },
    /// Add a crane to a site made with --crane: its users, configs and
    /// the router's rules for it; every other password stays. Restart the
    /// router for it to take the new dictionary and rules.
    AddCrane {
        /// The site's directory.
        #[arg(long)]
        dir: std::path::PathBuf,
        /// The crane.
        #[arg(long)]
        crane: protocol::CraneId,
    },
}

/// Carries out a command.
pub fn execute(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Run {
            config,
            allow_no_access_control,
            realtime_priority,
            loop_cpus,
        } => run(
            &config,
            allow_no_access_control,
            realtime_priority,
            loop_cpus.as_ref(),
        ),
        Command::MakeSite {
            dir,
            host,
            port,
            listen_address,
            force,
            cranes,
            runtime_dir,
            ca_key,
            operators,
            commissioners,
            crane_routers,
            monitor_hz,
            crane_install_dir,
            site_link,
        } => {
            let kept_here = ca_key.is_none();
            let site = site::make_site(&site::SiteSpec {
                dir,
                host,
                port,
                listen_address,
                force,
                cranes,
                runtime_dir,
                ca_key_out: ca_key,
                operators,
                commissioners,
                crane_routers: crane_routers.then_some(site::CraneRouters {
                    monitor_hz,
                    installed_at: crane_install_dir,
                    site_link,
                }),
            })?;
            if kept_here {
                eprintln!(
                    "the CA's key is in {}/ca.key: move it off this machine (or make the site with --ca-key on removable media); renew-certificate --ca-key takes it from there",
                    site.dir.display()
                );
            }
            println!(
                "site in {}: router at {} and {} (router.json5); clients: {}; operators' and commissioning consoles' keys: {} (each goes with its client config to that console, and off this machine); the gateways' roster: {}",
                site.dir.display(),
                site.endpoint,
                site.local_endpoint,
                clients(&site),
                site.operators
                    .iter()
                    .map(|o| format!("{}.key", site.operator_user(o)))
                    .chain(
                        site.commissioners
                            .iter()
                            .map(|c| format!("{}.key", site.commissioner_user(c)))
                    )
                    .collect::<Vec<_>>()
                    .join(", "),
                site.operator_roster().display()
            );
            Ok(())
        }
        Command::RenewCertificate { dir, ca_key } => {
            let until = site::renew_router_certificate(&dir, ca_key.as_deref())?;
            println!(
                "router certificate in {} renewed, valid until {until}; restart the router (systemctl restart rtg-router) for it to take it",
                dir.display()
            );
            Ok(())
        }
        Command::AddCrane { dir, crane } => {
            let site = site::add_crane(&dir, crane)?;
            let clients = site::CRANE_ROLES
                .map(|r| {
                    let config = site.crane_client_config(r, crane);
                    config.display().to_string()
                })
                .join(", ");
            match site.crane_routers {
                Some(_) => println!(
                    "crane {crane} added to the site in {}: its router {} and clients {clients} (copy {} to the crane's PC); restart the site router (systemctl restart rtg-router) for its new rules",
                    site.dir.display(),
                    site.crane_router_config(crane).display(),
                    site.crane_dir(crane).display(),
                ),
                None => println!(
                    "crane {crane} added to the site in {}: clients {clients}; restart the router (systemctl restart rtg-router) for its new rules",
                    site.dir.display(),
                ),
            }
            Ok(())
        }
    }
}

fn clients(site: &site::Site) -> String {
    let mut clients: Vec<String> = site
        .users()
        .iter()
        .filter(|u| !u.starts_with("crane-router-"))
        .map(|u| format!("{u}.json5"))
        .collect();
    if site.crane_routers.is_some() {
        for crane in &site.cranes {
            clients.push(format!(
                "crane-{crane}/ (its router and services: copy it to the crane's PC)"
            ));
        }
    }
    clients.join(", ")
}

/// Runs the router from `config` until SIGINT or SIGTERM. The config and
/// its user dictionary must be writable by their owner only (crate::trust),
/// and the config must enable access control unless
/// `allow_no_access_control`. With `realtime_priority` (and `loop_cpus`)
/// its Zenoh threads on the loop's path are real-time (and placed).
pub fn run(
    config: &Path,
    allow_no_access_control: bool,
    realtime_priority: Option<i32>,
    loop_cpus: Option<&net::systemd::CpuList>,
) -> anyhow::Result<()> {
    let caller = trust::caller_uid();
    trust::check_router_file(config, caller)?;
    let cfg = net::zenoh::Config::from_file(config)
        .map_err(|e| anyhow::anyhow!("{}: {e}", config.display()))?;
    if let Some(dictionary) = net::config_string(&cfg, "transport/auth/usrpwd/dictionary_file") {
        trust::check_router_file(Path::new(&dictionary), caller)?;
    }
    let access_control = cfg
        .get_json("access_control/enabled")
        .map(|v| v.trim() == "true")
        .unwrap_or(false);
    if !access_control && !allow_no_access_control {
        bail!(
            "{}: access control is off (access_control.enabled is not true): every authenticated session could command every crane; refused (pass --allow-no-access-control to run it anyway)",
            config.display()
        );
    }
    if !access_control {
        tracing::warn!("access control is off: every authenticated session may put on any key");
    }
    let mode = cfg
        .get_json("mode")
        .map_err(|e| anyhow::anyhow!("{}: {e}", config.display()))?;
    if mode.trim_matches('"') != "router" {
        bail!(
            "{}: mode is {mode}, not \"router\": rtg-router runs the site's router only",
            config.display()
        );
    }
    let listen = cfg.get_json("listen/endpoints").unwrap_or_default();
    let crane = site_link::crane_of_config(&cfg);
    check_socket_dirs(config, &net::config_strings(&cfg, "listen/endpoints"))?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;
    // Before the session, so its runtime's threads are locked as they start.
    net::systemd::lock_memory_or_warn(realtime_priority.is_some(), "the router");
    let session = net::zenoh::open(cfg)
        .wait()
        .map_err(|e| anyhow::anyhow!("starting the router from {}: {e}", config.display()))?;
    net::systemd::loop_threads_or_warn(realtime_priority, loop_cpus, "the router");
    tracing::info!(zid = %session.zid(), endpoints = %listen, "router running");
    eprintln!("router {} listening on {listen}", session.zid());
    net::systemd::ready(&format!("routing on {listen}"));
    let mut watchdog = net::systemd::Watchdog::from_env();
    // A crane's router accounts for its site link; a failed report is
    // logged, not fatal: the router carries the crane's loop.
    let mut reporter = crane.and_then(|c| {
        site_link::Reporter::new(&session, c)
            .map_err(|e| tracing::warn!("the site link will not be reported: {e:#}"))
            .ok()
    });
    while !stop.load(Ordering::SeqCst) {
        if let Some(r) = reporter.as_mut() {
            r.tick(&session);
        }
        // Listing its sessions goes through the transport manager (and
        // Zenoh's runtime): a router stuck there stops feeding the watchdog.
        let _sessions = session.info().peers_zid().wait().count();
        watchdog.feed();
        std::thread::sleep(Duration::from_millis(50));
    }
    net::systemd::stopping();
    session
        .close()
        .wait()
        .map_err(|e| anyhow::anyhow!("closing the router: {e}"))?;
    Ok(())
}

/// Each Unix socket the router is to listen on must have its directory:
/// under systemd the unit's `RuntimeDirectory=` makes it at each start, so
/// a missing one is a config made for another layout (Zenoh would say
/// only that it cannot bind).
fn check_socket_dirs(config: &Path, endpoints: &[String]) -> anyhow::Result<()> {
    for endpoint in endpoints {
        let Some(path) = endpoint.strip_prefix("unixsock-stream/") else {
            continue;
        };
        let path = path.split(['?', '#']).next().unwrap_or(path);
        let Some(dir) = Path::new(path).parent() else {
            continue;
        };
        if !dir.is_dir() {
            bail!(
                "{}: listens on {endpoint}, but {} does not exist (under systemd the router unit's RuntimeDirectory=rtg makes /run/rtg; make-site --runtime-dir names the directory)",
                config.display(),
                dir.display()
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt;

    /// A router config without access control is refused unless asked for
    /// explicitly, and so is one that others may write; both before
    /// anything listens.
    #[test]
    fn a_config_without_access_control_or_writable_by_others_is_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let config = tmp.path().join("router.json5");
        std::fs::write(
            &config,
            r#"{ mode: "router", listen: { endpoints: [] }, scouting: { multicast: { enabled: false } } }"#,
        )
        .unwrap();
        std::fs::set_permissions(&config, std::fs::Permissions::from_mode(0o600)).unwrap();
        let e = super::run(&config, false, None, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("access control is off"), "{e}");
        std::fs::set_permissions(&config, std::fs::Permissions::from_mode(0o666)).unwrap();
        let e = super::run(&config, true, None, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("may be written by others"), "{e}");
    }
}
