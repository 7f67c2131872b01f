//! The hardware-in-the-loop chain as three processes: plant-sim's emulated
//! crane on a virtual CAN bus (`serve-can`), the gateway (CANopen master,
//! Zenoh bridge, safety) and the controller, in lockstep: the gateway's
//! SYNC steps the physics, so a run is deterministic and fast.
//!
//! Readiness is explicit: the virtual bus prints its address (it listens
//! on a port the OS picks, so parallel runs never race for one), the
//! gateway's Unix socket exists before the controller starts.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use controller::service::CraneSummary;
use controller::LawName;
use gateway::service::GatewaySummary;
use plant_sim::can_service::ServeCanSummary;

use crate::distributed::{interrupted, Children};

/// How to start the three services.
#[derive(Debug, Clone)]
pub struct HilLauncher {
    /// Program and leading arguments of `rtg-plant-sim serve-can`.
    pub emulated_crane: (PathBuf, Vec<String>),
    /// Program and leading arguments of `rtg-gateway run`.
    pub gateway: (PathBuf, Vec<String>),
    /// Program and leading arguments of `rtg-controller`.
    pub controller: (PathBuf, Vec<String>),
}

impl HilLauncher {
    /// The services as subcommands of the running executable (`rtg-demo`).
    pub fn this_executable() -> anyhow::Result<Self> {
        let me = std::env::current_exe().context("locating the running executable")?;
        Ok(Self::demo(&me))
    }

    /// The services as subcommands of an `rtg-demo` executable (a test's
    /// `CARGO_BIN_EXE_rtg-testbed`, which cargo builds before the test).
    pub fn demo(me: &Path) -> Self {
        let me = me.to_path_buf();
        HilLauncher {
            emulated_crane: (me.clone(), vec!["plant-sim".into(), "serve-can".into()]),
            gateway: (me.clone(), vec!["gateway".into(), "run".into()]),
            controller: (me, vec!["controller".into()]),
        }
    }
}

/// One HIL run.
#[derive(Debug, Clone)]
pub struct HilSpec {
    /// The scenario (the physics and the controller's section).
    pub scenario: PathBuf,
    /// The crane's CAN file (deploy/can/*.toml): the emulated devices and
    /// the gateway read the same one.
    pub can_config: PathBuf,
    /// The law.
    pub law: LawName,
    /// The periods of the scenario (its sample count).
    pub periods: u64,
    /// A private directory for the socket, the records and the CAN log.
    pub work_dir: PathBuf,
    /// Faults injected on the emulated crane, `SYNC:FAULT`.
    pub inject: Vec<String>,
    /// The gateway's lockstep deadline, ms.
    pub deadline_ms: u64,
    /// Real time (SYNC on the period) instead of lockstep.
    pub realtime: bool,
    /// The emulated crane and the gateway meet on this SocketCAN interface
    /// (vcan0: the kernel's own CAN stack) instead of the emulated crane's
    /// socketcand bus.
    pub can_interface: Option<String>,
    /// Real time: the gateway's and the controller's
    /// `--realtime-priority` (as their units run them).
    pub realtime_priority: Option<i32>,
    /// Real time: their `--loop-cpus`.
    pub loop_cpus: Option<String>,
    /// Through a site's router (the deployed path: each service a client
    /// of rtg-router's Unix socket, as the units run them) instead of the
    /// controller connecting to the gateway's own socket.
    pub via_router: Option<HilRouterClients>,
}

/// The client configs of a HIL run through a router.
#[derive(Debug, Clone)]
pub struct HilRouterClients {
    /// The gateway's (a site's gateway.json5).
    pub gateway: PathBuf,
    /// The controller's.
    pub controller: PathBuf,
}

impl HilSpec {
    /// A lockstep run of `law` on `scenario` and the crane of `can_config`
    /// over the emulated crane's socketcand bus, for `periods` periods, in
    /// `work_dir`: the gateway's deadline 1 s, no faults, no router, no
    /// real-time flags (set the fields for the rest).
    pub fn lockstep(
        scenario: PathBuf,
        can_config: PathBuf,
        law: LawName,
        periods: u64,
        work_dir: PathBuf,
    ) -> Self {
        HilSpec {
            scenario,
            can_config,
            law,
            periods,
            work_dir,
            inject: Vec::new(),
            deadline_ms: 1000,
            realtime: false,
            can_interface: None,
            realtime_priority: None,
            loop_cpus: None,
            via_router: None,
        }
    }

    /// The real-time flags the gateway and the controller share.
    fn realtime_flags(&self) -> Vec<String> {
        crate::distributed::realtime_flags(self.realtime_priority, self.loop_cpus.as_deref())
    }

    /// The gateway's run record.
    pub fn gateway_record(&self) -> PathBuf {
        self.work_dir.join("gateway.rtgrun")
    }

    /// The gateway's candump log.
    pub fn candump(&self) -> PathBuf {
        self.work_dir.join("bus.log")
    }

    /// The virtual bus's own candump log (every frame on the bus, written
    /// by the emulated crane: it outlives a killed gateway).
    pub fn bus_log(&self) -> PathBuf {
        self.work_dir.join("vbus.log")
    }

    /// The controller's record of crane `crane`.
    pub fn controller_record(&self, crane: u32) -> PathBuf {
        self.work_dir
            .join("controller")
            .join(format!("crane-{crane}.rtgrun"))
    }
}

/// What a HIL run produced.
#[derive(Debug, Clone)]
pub struct HilOutcome {
    /// The emulated crane's summary.
    pub emulated_crane: ServeCanSummary,
    /// The gateway's summary (none if it was killed).
    pub gateway: Option<GatewaySummary>,
    /// The controller's summary (empty if it was killed).
    pub controller: Vec<CraneSummary>,
}

/// A service of the chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HilService {
    /// `rtg-gateway run`.
    Gateway,
    /// `rtg-controller`.
    Controller,
}

/// The chain while it runs, for a test to act on: kill a service, reach
/// the gateway's Zenoh endpoint.
pub struct HilRunning<'a> {
    children: &'a mut Children,
    gateway: usize,
    controller: usize,
    killed: Vec<HilService>,
    /// The gateway's Zenoh endpoint (the controller connects to it).
    pub endpoint: String,
    /// The crane's id.
    pub crane: protocol::CraneId,
}

impl HilRunning<'_> {
    /// Kills a service now (SIGKILL: no clean-up of its own).
    pub fn kill(&mut self, service: HilService) {
        let index = match service {
            HilService::Gateway => self.gateway,
            HilService::Controller => self.controller,
        };
        self.children.kill(index);
        self.killed.push(service);
    }

    /// Fails if a service failed.
    pub fn check_running(&mut self) -> anyhow::Result<()> {
        self.children.check_running()
    }
}

/// Runs the chain to the end of the scenario.
pub fn run_hil(l: &HilLauncher, spec: &HilSpec, timeout: Duration) -> anyhow::Result<HilOutcome> {
    run_hil_with(l, spec, timeout, |_| Ok(()))
}

/// Runs the chain, calling `during` once all three services are up.
pub fn run_hil_with(
    l: &HilLauncher,
    spec: &HilSpec,
    timeout: Duration,
    during: impl FnOnce(&mut HilRunning<'_>) -> anyhow::Result<()>,
) -> anyhow::Result<HilOutcome> {
    std::fs::create_dir_all(&spec.work_dir)?;
    let mut children = Children::default();
    let mut crane_cmd = Command::new(&l.emulated_crane.0);
    crane_cmd
        .args(&l.emulated_crane.1)
        .arg("--scenario")
        .arg(&spec.scenario)
        .arg("--can-config")
        .arg(&spec.can_config);
    match &spec.can_interface {
        Some(iface) => crane_cmd.args(["--can-interface", iface]),
        None => crane_cmd.args(["--listen", "127.0.0.1:0"]),
    };
    crane_cmd
        .arg("--candump")
        .arg(spec.bus_log())
        .arg("--until-master-leaves");
    for i in &spec.inject {
        crane_cmd.args(["--inject", i]);
    }
    let crane = crane_cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {}", l.emulated_crane.0.display()))?;
    let crane_index = children.push("plant-sim serve-can", crane);
    // Readiness: a line names the bus.
    let url = children.wait_for_stderr_line(
        crane_index,
        "emulated crane on ",
        Duration::from_secs(20),
    )?;
    let socket = spec.work_dir.join("gateway.sock");
    let endpoint = format!("unixsock-stream/{}", socket.display());
    // The gateway's Zenoh, and the controller's: the gateway's own socket,
    // or the router's clients.
    let (gateway_zenoh, controller_zenoh) = match &spec.via_router {
        Some(r) => (
            vec!["--zenoh-config".into(), r.gateway.display().to_string()],
            vec!["--zenoh-config".into(), r.controller.display().to_string()],
        ),
        None => (
            vec!["--listen".to_owned(), endpoint.clone()],
            vec!["--connect".to_owned(), endpoint.clone()],
        ),
    };
    let mut gateway_cmd = Command::new(&l.gateway.0);
    gateway_cmd
        .args(&l.gateway.1)
        .arg("--config")
        .arg(&spec.can_config)
        .args(["--bus", &url])
        .args(["--periods", &spec.periods.to_string()]);
    if !spec.realtime {
        gateway_cmd.arg("--lockstep");
    }
    let gateway = gateway_cmd
        .args(["--deadline-ms", &spec.deadline_ms.to_string()])
        .arg("--record")
        .arg(spec.gateway_record())
        .arg("--candump")
        .arg(spec.candump())
        .args(&gateway_zenoh)
        .args(spec.realtime_flags())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {}", l.gateway.0.display()))?;
    let gateway_index = children.push("gateway", gateway);
    // Through a router there is no socket to wait for: the gateway waits
    // for its controller by liveliness.
    let deadline = Instant::now() + Duration::from_secs(20);
    while spec.via_router.is_none() && !socket.exists() {
        children.check_running()?;
        interrupted()?;
        if Instant::now() > deadline {
            bail!("the gateway did not open {}", socket.display());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let crane_id =
        gateway::config::GatewayConfig::from_toml_str(&std::fs::read_to_string(&spec.can_config)?)?
            .gateway
            .crane;
    let controller = Command::new(&l.controller.0)
        .args(&l.controller.1)
        .arg("--config")
        .arg(&spec.scenario)
        .args(["--law", spec.law.key()])
        .args(["--telemetry-every", "1", "--until-plants-leave"])
        .arg("--record-dir")
        .arg(spec.work_dir.join("controller"))
        .args(["--crane", &crane_id.to_string()])
        .args(&controller_zenoh)
        .args(spec.realtime_flags())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {}", l.controller.0.display()))?;
    let controller_index = children.push("controller", controller);
    let mut running = HilRunning {
        children: &mut children,
        gateway: gateway_index,
        controller: controller_index,
        killed: Vec::new(),
        endpoint: endpoint.clone(),
        crane: crane_id,
    };
    during(&mut running)?;
    let killed = running.killed;
    let gateway = if killed.contains(&HilService::Gateway) {
        None
    } else {
        let out = children.wait_output(gateway_index, timeout)?;
        Some(serde_json::from_str(out.trim()).context("reading the gateway's summary")?)
    };
    let out = children.wait_output(crane_index, timeout)?;
    let emulated_crane: ServeCanSummary =
        serde_json::from_str(out.trim()).context("reading the emulated crane's summary")?;
    // What the gateway commanded, not where the clamped trolleys went: a
    // target outside a drive's software limits fails every HIL run.
    anyhow::ensure!(
        emulated_crane.targets_outside_limits == 0,
        "the gateway sent {} targets outside the drives' software limits (0x607D), which a drive clamps by jumping to its limit",
        emulated_crane.targets_outside_limits
    );
    let controller = if killed.contains(&HilService::Controller) {
        Vec::new()
    } else {
        let out = children.wait_output(controller_index, Duration::from_secs(20))?;
        out.lines()
            .map(serde_json::from_str)
            .collect::<Result<Vec<CraneSummary>, _>>()
            .context("reading the controller's summary")?
    };
    Ok(HilOutcome {
        emulated_crane,
        gateway,
        controller,
    })
}
