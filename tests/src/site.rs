//! A deployment's site made at test time (router::site: CA, router
//! certificate, one password per role, every config) and its router
//! process started from the shipped templates, for the tests that run
//! services through a real router with authentication and access control.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::Context;
use monitor::recording::RecordingSummary;
use router::site::{make_site, Site, SiteSpec};

use lab::distributed::Children;
use protocol::CraneId;

/// A throw-away site on loopback (removed when dropped).
pub struct TestSite {
    /// The site's files and endpoint.
    pub site: Site,
    _dir: tempfile::TempDir,
}

/// A port on loopback free for both TCP (a site router's TLS) and UDP
/// (its QUIC): bound, read, released, so a router started right after
/// takes it.
pub fn free_port() -> std::io::Result<u16> {
    for _ in 0..50 {
        let tcp = std::net::TcpListener::bind("127.0.0.1:0")?;
        let port = tcp.local_addr()?.port();
        if std::net::UdpSocket::bind(("127.0.0.1", port)).is_ok() {
            return Ok(port);
        }
    }
    Err(std::io::Error::new(
        std::io::ErrorKind::AddrInUse,
        "no loopback port free for both TCP and UDP in 50 tries",
    ))
}

/// Runs `router run --config CONFIG` on `program` (a prepared command:
/// the test binary, or it inside a namespace), logging as its unit does,
/// and waits until it runs; its index in `children`, under `name`.
pub fn start_router(
    children: &mut Children,
    mut program: Command,
    (name, config): (&str, &Path),
) -> anyhow::Result<usize> {
    let child = program
        .args(["router", "run", "--config"])
        .arg(config)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {name}"))?;
    let index = children.push(name, child);
    children.wait_for_stderr_line(index, "router ", Duration::from_secs(30))?;
    Ok(index)
}

impl TestSite {
    /// Makes a site named after the test, one user per role for every
    /// crane.
    pub fn new(name: &str) -> anyhow::Result<Self> {
        Self::for_cranes(name, &[])
    }

    /// Makes a site named after the test for `cranes`, as deployed: a
    /// gateway and a controller user per crane.
    pub fn for_cranes(name: &str, cranes: &[protocol::CraneId]) -> anyhow::Result<Self> {
        Self::with_operators(name, cranes, &[])
    }

    /// Makes a site named after the test for `cranes` and the named
    /// `operators` (none: the one default operator).
    pub fn with_operators(
        name: &str,
        cranes: &[protocol::CraneId],
        operators: &[&str],
    ) -> anyhow::Result<Self> {
        Self::with_members(name, cranes, operators, &[])
    }

    /// A site with these operators and commissioning consoles
    /// (`--commissioner`).
    pub fn with_members(
        name: &str,
        cranes: &[protocol::CraneId],
        operators: &[&str],
        commissioners: &[&str],
    ) -> anyhow::Result<Self> {
        let dir = tempfile::Builder::new()
            .prefix(&format!("rtg-site-{name}-"))
            .tempdir()?;
        let site = make_site(&SiteSpec {
            dir: dir.path().join("site"),
            host: "127.0.0.1".into(),
            port: free_port()?,
            listen_address: "127.0.0.1".into(),
            force: false,
            cranes: cranes.to_vec(),
            runtime_dir: None,
            ca_key_out: None,
            operators: operators.iter().map(|o| o.to_string()).collect(),
            commissioners: commissioners.iter().map(|c| c.to_string()).collect(),
            crane_routers: None,
        })?;
        Ok(TestSite { site, _dir: dir })
    }

    /// The router (`program router run`), logging as its unit does (the
    /// audit trail: denials and failed logins).
    pub fn spawn_router(&self, program: &Path) -> std::io::Result<Child> {
        self.spawn_router_with(program, &[])
    }

    /// The router with more flags (`--realtime-priority 50`).
    pub fn spawn_router_with(&self, program: &Path, extra: &[String]) -> std::io::Result<Child> {
        Command::new(program)
            .args(["router", "run", "--config"])
            .arg(self.site.router_config())
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
    }

    /// Starts the router and waits until it listens.
    pub fn start_router(&self, children: &mut Children, program: &Path) -> anyhow::Result<usize> {
        self.start_router_with(children, program, &[])
    }

    /// Starts the router with more flags and waits until it listens.
    pub fn start_router_with(
        &self,
        children: &mut Children,
        program: &Path,
        extra: &[String],
    ) -> anyhow::Result<usize> {
        let index = children.push("router", self.spawn_router_with(program, extra)?);
        children.wait_for_stderr_line(index, "router ", Duration::from_secs(20))?;
        Ok(index)
    }

    /// Starts `program monitor record ARGS --out OUT` with the monitor's
    /// credentials and waits until it subscribes; returns its index and
    /// pid (it stops on SIGTERM, see [`terminate`]).
    pub fn start_recorder(
        &self,
        children: &mut Children,
        program: &Path,
        args: &[&str],
        out: &Path,
    ) -> anyhow::Result<(usize, u32)> {
        start_recorder(children, program, (&self.client("monitor"), args), out)
    }

    /// Stops a recorder started by [`TestSite::start_recorder`] as systemd
    /// does (SIGTERM) and reads the summary it prints.
    pub fn stop_recorder(
        &self,
        children: &mut Children,
        recorder: (usize, u32),
    ) -> anyhow::Result<RecorderSummary> {
        stop_recorder(children, recorder)
    }

    /// Starts `program monitor web ARGS --bind 127.0.0.1:0` with the
    /// monitor's credentials and waits until it listens; returns its index
    /// and the page's address (`http://127.0.0.1:PORT/`).
    pub fn start_dashboard(
        &self,
        children: &mut Children,
        program: &Path,
        args: &[&str],
    ) -> anyhow::Result<(usize, String)> {
        let child = Command::new(program)
            .args(["monitor", "web", "--bind", "127.0.0.1:0"])
            .args(args)
            .arg("--zenoh-config")
            .arg(self.client("monitor"))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?;
        let index = children.push("dashboard", child);
        let url = children.wait_for_stderr_line(index, "dashboard at ", Duration::from_secs(20))?;
        Ok((index, url))
    }

    /// Starts a simulated crane in real time on the site: `plant-sim serve
    /// --realtime` under the gateway's credentials and an IRL controller
    /// under the controller's, on `scenario`; returns their indices.
    pub fn start_realtime_crane(
        &self,
        children: &mut Children,
        program: &Path,
        crane: CraneId,
        scenario: &Path,
    ) -> anyhow::Result<(usize, usize)> {
        let (crane, scenario) = (crane.to_string(), scenario.display().to_string());
        let plant = self.start_service(
            children,
            program,
            "gateway",
            &[
                "plant-sim",
                "serve",
                "--realtime",
                "--crane",
                &crane,
                "--scenario",
                &scenario,
            ],
        )?;
        let controller = self.start_service(
            children,
            program,
            "controller",
            &[
                "controller",
                "--crane",
                &crane,
                "--law",
                "irl",
                "--until-plants-leave",
                "--config",
                &scenario,
            ],
        )?;
        Ok((plant, controller))
    }

    /// Starts `program ARGS --zenoh-config <role's client config>`: one of
    /// the site's services (`plant-sim serve ...` as the gateway,
    /// `controller ...`) under that role's credentials, its output
    /// captured; returns its index, named after its first argument.
    pub fn start_service<S: AsRef<std::ffi::OsStr>>(
        &self,
        children: &mut Children,
        program: &Path,
        role: &str,
        args: &[S],
    ) -> anyhow::Result<usize> {
        let child = Command::new(program)
            .args(args)
            .arg("--zenoh-config")
            .arg(self.client(role))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?;
        let name = args
            .first()
            .map_or("service".into(), |a| a.as_ref().to_string_lossy());
        Ok(children.push(&name, child))
    }

    /// A role's client config.
    pub fn client(&self, role: &str) -> std::path::PathBuf {
        self.site.client_config(role)
    }
}

/// What `rtg-monitor record` prints when it stops.
#[derive(Debug)]
pub struct RecorderSummary {
    /// The recording's channels and counts.
    pub recording: RecordingSummary,
    /// Messages the full queue dropped before the writer saw them.
    pub dropped: u64,
}

/// Starts `program monitor record ARGS --out OUT` with the client config
/// `config` and waits until it subscribes; returns its index and pid (it
/// stops on SIGTERM, see [`terminate`]).
pub fn start_recorder(
    children: &mut Children,
    program: &Path,
    (config, args): (&Path, &[&str]),
    out: &Path,
) -> anyhow::Result<(usize, u32)> {
    let child = Command::new(program)
        .args(["monitor", "record"])
        .args(args)
        .arg("--zenoh-config")
        .arg(config)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    let pid = child.id();
    let index = children.push("monitor", child);
    children.wait_for_stderr_line(index, "recording ", Duration::from_secs(20))?;
    Ok((index, pid))
}

/// Stops a recorder started by [`start_recorder`] as systemd does
/// (SIGTERM) and reads the summary it prints.
pub fn stop_recorder(
    children: &mut Children,
    (index, pid): (usize, u32),
) -> anyhow::Result<RecorderSummary> {
    terminate(pid)?;
    let printed = children.wait_output(index, Duration::from_secs(20))?;
    let printed: serde_json::Value = serde_json::from_str(printed.trim())
        .with_context(|| format!("the recorder's summary: {printed}"))?;
    Ok(RecorderSummary {
        recording: serde_json::from_value(printed["recording"].clone())
            .context("the recorder's summary has no recording")?,
        dropped: printed["dropped"]
            .as_u64()
            .context("the recorder's summary has no dropped count")?,
    })
}

/// A process's CPU time so far (user + system), s (0 once it is gone).
pub fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // After the command's name in parentheses: utime and stime are the
    // 12th and 13th fields.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = [11, 12]
        .iter()
        .filter_map(|i| fields.get(*i).and_then(|f| f.parse::<f64>().ok()))
        .sum();
    ticks / 100.0
}

/// Asks a process to stop as systemd does (SIGTERM).
pub fn terminate(pid: u32) -> anyhow::Result<()> {
    let status = Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()?;
    anyhow::ensure!(status.success(), "kill -TERM {pid} failed");
    Ok(())
}
