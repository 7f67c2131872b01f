//! The site's Zenoh router, and the command that makes a site.
//!
//! The router is Zenoh's own router mode (`zenoh::open` with a router
//! config), run from the same JSON5 file zenohd would take: where zenohd is
//! installed it can replace this binary with no change to the config.
//! Building zenohd costs about six minutes; this costs nothing extra.
//!
//! A site is a directory with the site's CA, the router's TLS certificate,
//! one password per role, the router's user dictionary, and a Zenoh config
//! for the router and for each role's client, rendered from the commented
//! templates in deploy/zenoh/. Nothing secret is committed: every site
//! makes its own.

pub mod site;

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
    },
    /// Make a site: CA, the router's certificate, one password per role,
    /// and the Zenoh configs of the router and of each role's client.
    MakeSite {
        /// The site's directory (created, mode 0700).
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
    },
}

/// Carries out a command.
pub fn execute(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Run { config } => run(&config),
        Command::MakeSite {
            dir,
            host,
            port,
            listen_address,
            force,
        } => {
            let site = site::make_site(&site::SiteSpec {
                dir,
                host,
                port,
                listen_address,
                force,
            })?;
            println!(
                "site in {}: router at {} and {} (router.json5); clients: {}",
                site.dir.display(),
                site.endpoint,
                site.local_endpoint,
                site::ROLES.map(|r| format!("{r}.json5")).join(", ")
            );
            Ok(())
        }
    }
}

/// Runs the router from `config` until SIGINT or SIGTERM.
pub fn run(config: &Path) -> anyhow::Result<()> {
    let cfg = net::zenoh::Config::from_file(config)
        .map_err(|e| anyhow::anyhow!("{}: {e}", config.display()))?;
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
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;
    let session = net::zenoh::open(cfg)
        .wait()
        .map_err(|e| anyhow::anyhow!("starting the router from {}: {e}", config.display()))?;
    tracing::info!(zid = %session.zid(), endpoints = %listen, "router running");
    eprintln!("router {} listening on {listen}", session.zid());
    net::systemd::ready(&format!("routing on {listen}"));
    let mut watchdog = net::systemd::Watchdog::from_env();
    while !stop.load(Ordering::SeqCst) {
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
