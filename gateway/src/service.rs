//! `rtg-gateway run`: the crane's drives and encoder on Zenoh. After the
//! master's bring-up, every period: the cycle's RPDOs and SYNC on the bus,
//! the SYNC's TPDOs collected into state sample k on `rtg/<crane>/state`
//! (the same message and key as plant-sim's direct mode), commands from
//! `rtg/<crane>/cmd` through the cycle's gate, safety events on
//! `rtg/<crane>/health`, operator acknowledges from `rtg/<crane>/operator`,
//! the gateway's heartbeat on the bus. Every frame goes to the candump log
//! when one is asked for.
//!
//! Two clocks, as plant-sim's direct mode has: real time (SYNC on the
//! period, the crane's mode; the gateway runs whether a controller is there
//! or not, its watchdog holding the trolleys) and lockstep (the next SYNC
//! when the command answering the last sample has arrived: with
//! plant-sim's emulated crane stepping its physics per SYNC, a HIL run is
//! deterministic and as fast as the chain allows).

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{bail, Context};
use net::edge::{Accounting, CommandInbox, EdgeSummary, Handled, Health};
use net::zenoh::Wait;
use net::{percentiles, Flow, ZenohArgs};
use protocol::impairment::ImpairedNetwork;
use protocol::record::{RecordClock, RecordWriter, RunHeader};
use protocol::{
    decode, encode, keys, ActuatorCommand, Fault, GatewayStatus, NodeState, OperatorAction,
    OperatorCommand, Role, StatusBits,
};
use serde::Serialize;

use crate::bus::{socketcan::SocketCanBus, socketcand::SocketcandBus, CanBus};
use crate::config::GatewayConfig;
use crate::cycle::{Cycle, FrameCounts, SafetyEvent};
use crate::heartbeat::{HeartbeatProducer, Progress};
use crate::link::{log_time_ns, Link};
use crate::master::Master;

/// `rtg-gateway run` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// The crane's CAN file (deploy/can/*.toml).
    #[arg(long)]
    pub config: PathBuf,
    /// The bus: `socketcan://can0` on a crane, `socketcand://HOST:PORT/can0`
    /// for a remote interface or plant-sim's emulated crane.
    #[arg(long)]
    pub bus: String,
    /// Lockstep: the next SYNC when the last sample's command has arrived
    /// (HIL runs against plant-sim); otherwise SYNC on the period.
    #[arg(long)]
    pub lockstep: bool,
    /// Stop after this many periods (default: run until stopped).
    #[arg(long)]
    pub periods: Option<u64>,
    /// Lockstep: how long to wait for a sample's command, ms.
    #[arg(long, default_value_t = 1000)]
    pub deadline_ms: u64,
    /// Lockstep: stop with an error once no command was accepted for this
    /// long, s (a controller that died does not leave the run waiting one
    /// deadline per period to its end).
    #[arg(long, default_value_t = 10.0)]
    pub give_up_after_s: f64,
    /// Lockstep: how long to wait for a controller at start-up, s.
    #[arg(long, default_value_t = 30.0)]
    pub ready_timeout_s: f64,
    /// Record every CAN frame to this candump -l log.
    #[arg(long)]
    pub candump: Option<PathBuf>,
    /// Write the run record (every sample published, every command
    /// accepted) here.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// The crane this instance is for (a systemd unit's instance name): the
    /// config's `crane` must be this one, or nothing starts.
    #[arg(long)]
    pub crane: Option<protocol::CraneId>,
    /// Run the loop under SCHED_FIFO at this priority (1-99), and lock
    /// the process's memory (mlockall), where the kernel allows it;
    /// refused, the loop runs with a warning.
    #[arg(long, value_name = "PRIORITY")]
    pub realtime_priority: Option<i32>,
    /// Testing the systemd watchdog: the loop hangs at this period.
    #[arg(long, hide = true, value_name = "PERIOD")]
    pub inject_loop_hang_at: Option<u64>,
    /// Zenoh flags.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// What a run did, printed as one JSON line at the end.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct GatewaySummary {
    /// The loop's counts, as every plant edge reports them.
    pub edge: EdgeSummary,
    /// Everything the cycle saw on the bus.
    pub frames: FrameCounts,
    /// Frames sent and received on the bus, and lines in the candump log.
    pub bus_sent: u64,
    /// Frames received.
    pub bus_received: u64,
    /// Lines written to the candump log.
    pub candump_lines: u64,
    /// Each drive's bring-up time, ms.
    pub bring_up_ms: [f64; 2],
    /// Faults raised during the run.
    pub faults: Vec<String>,
    /// Operator acknowledges handled.
    pub acknowledges: u64,
    /// Lockstep: RPDOs sent again while waiting for a slow controller,
    /// so that the drives' RPDO timeout measures the gateway's liveness,
    /// not the controller's speed (the drives latch targets only at SYNC,
    /// so a repeat changes nothing else).
    pub rpdo_repeats: u64,
    /// Frames the interface refused (its transmit queue full: ENOBUFS),
    /// dropped and not sent again.
    #[serde(default)]
    pub frames_refused_by_interface: u64,
}

/// Sends `frame`; one the interface refuses (its transmit queue full) is
/// dropped and counted, `false`. Any other failure ends the loop.
fn send_or_drop(
    link: &mut Link,
    frame: &protocol::can::CanFrame,
    at: SystemTime,
    refused: &mut u64,
) -> anyhow::Result<bool> {
    match link.send_at(frame, at) {
        Ok(()) => Ok(true),
        Err(crate::bus::BusError::TransmitQueueFull(iface)) => {
            if *refused == 0 {
                tracing::warn!(
                    %iface,
                    "the CAN interface refuses frames (transmit queue full): dropped and counted"
                );
            }
            *refused += 1;
            Ok(false)
        }
        Err(e) => Err(e.into()),
    }
}

/// Opens the bus a URL names.
pub fn open_bus(url: &str) -> anyhow::Result<Box<dyn CanBus>> {
    if let Some(iface) = url.strip_prefix("socketcan://") {
        return Ok(Box::new(
            SocketCanBus::open(iface).with_context(|| format!("opening {url}"))?,
        ));
    }
    if let Some(rest) = url.strip_prefix("socketcand://") {
        let (addr, bus) = rest
            .split_once('/')
            .with_context(|| format!("{url}: expected socketcand://HOST:PORT/BUS"))?;
        return Ok(Box::new(
            SocketcandBus::connect(addr, bus, Duration::from_secs(5))
                .with_context(|| format!("connecting to {url}"))?,
        ));
    }
    bail!("bus {url:?}: expected socketcan://IFACE or socketcand://HOST:PORT/BUS")
}

fn event_fault(e: &SafetyEvent) -> Fault {
    Fault {
        code: e.code,
        latched: e.latched,
        active: e.active,
    }
}

/// Brings the crane up and runs the loop.
pub fn run(args: &RunArgs) -> anyhow::Result<GatewaySummary> {
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("reading {}", args.config.display()))?;
    let config = GatewayConfig::from_toml_str(&text)
        .with_context(|| format!("in {}", args.config.display()))?;
    let crane = config.gateway.crane;
    if let Some(expected) = args.crane {
        if expected != crane {
            bail!(
                "crane id mismatch: this gateway is for crane {expected} (--crane), but {} is crane {crane}'s file; nothing was started",
                args.config.display()
            );
        }
    }
    // The network before the bus: every file the Zenoh config names is
    // checked, and the router must answer, before a frame is sent, so a
    // config that points nowhere or lacks a certificate leaves the drives
    // as they are (not enabled) and says why.
    let zenoh_config = args.zenoh.to_config().context("the Zenoh config")?;
    // Before the session, so its runtime's threads are locked as they start.
    net::systemd::lock_memory_or_warn(args.realtime_priority.is_some(), "the gateway");
    let session = net::open_config(zenoh_config).context("opening the Zenoh session")?;
    let mut link = Link::new(open_bus(&args.bus)?);
    // The gateway's heartbeat on a thread and a connection of its own: it
    // never waits on an SDO transfer, and stops when the loop stops.
    let progress = Progress::new();
    progress.mark();
    let own = protocol::can::canopen::NodeId::new(config.gateway.node_id).expect("validated");
    let heartbeat = HeartbeatProducer::spawn(
        open_bus(&args.bus)
            .context("a second connection to the bus, for the gateway's heartbeat")?,
        protocol::can::canopen::heartbeat(own, protocol::can::canopen::NmtState::Operational),
        Duration::from_millis(u64::from(config.gateway.heartbeat_ms)),
        Duration::from_millis(u64::from(config.gateway.drive_consumer_heartbeat_ms)),
        progress.clone(),
    )
    .context("starting the heartbeat thread")?;
    let consumer = Duration::from_millis(u64::from(config.gateway.drive_consumer_heartbeat_ms));
    if let Some(path) = &args.candump {
        let file = File::create(path)
            .with_context(|| format!("creating candump log {}", path.display()))?;
        let interface = args.bus.rsplit('/').next().unwrap_or("can0").to_owned();
        // Unbuffered: a killed gateway leaves a log complete to its last frame.
        link.record(Box::new(file), &interface);
    }

    let state_pub = net::publisher(&session, keys::state(crane), Flow::Loop)?;
    let loop_pub = net::publisher(&session, keys::loop_telemetry(crane), Flow::Telemetry)?;
    let mut health = Health::new(
        net::publisher(&session, keys::health(crane), Flow::Event)?,
        crane,
        Role::Gateway,
        protocol::config_hash(text.as_bytes()),
    );
    // Its own role, and the plant edge's that the controller watches.
    let _tokens = [
        keys::alive(crane, "gateway"),
        keys::alive(crane, keys::PLANT_EDGE),
    ]
    .into_iter()
    .map(|key| session.liveliness().declare_token(key).wait())
    .collect::<Result<Vec<_>, _>>()
    .map_err(|e| anyhow::anyhow!("declaring the liveliness tokens: {e}"))?;
    let CommandInbox {
        subscriber: _commands,
        rx,
        overflowed,
    } = net::edge::command_inbox(&session, crane)?;
    let (op_tx, op_rx) = sync_channel::<Vec<u8>>(64);
    let _operator = session
        .declare_subscriber(keys::operator(crane))
        .callback(move |sample| {
            let _ = op_tx.try_send(sample.payload().to_bytes().into_owned());
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to operator commands: {e}"))?;

    // The status query's answer: a snapshot the loop refreshes each period.
    let status = std::sync::Arc::new(std::sync::Mutex::new(GatewayStatus {
        crane_id: crane,
        time_unix_ns: protocol::unix_now_ns(),
        state: NodeState::Starting,
        syncs: 0,
        disabled: false,
        applied_skew_m: 0.0,
        latched: Vec::new(),
        nodes: Vec::new(),
        version: net::VERSION.to_owned(),
        config_hash: protocol::config_hash(text.as_bytes()),
        operator_commands: 0,
        last_operator_outcome: None,
        warnings: Vec::new(),
    }));
    let answer = status.clone();
    let _status = session
        .declare_queryable(keys::status(crane))
        .callback(move |query| {
            let mut s = answer.lock().unwrap_or_else(|e| e.into_inner()).clone();
            s.time_unix_ns = protocol::unix_now_ns();
            let _ = query.reply(query.key_expr().clone(), encode(&s)).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the status queryable: {e}"))?;

    health.publish(NodeState::Starting, None);
    net::systemd::ready(&format!("crane {crane}: bringing up the drives"));
    // Lockstep waits for its controller before the bring-up: from the
    // drives' enable on, the gateway's heartbeat and RPDOs must keep
    // coming, or the drives fault by themselves (as they should).
    if args.lockstep {
        let ready = Duration::from_secs_f64(args.ready_timeout_s);
        net::wait_for_liveliness(&session, &keys::alive(crane, "controller"), ready)
            .context("waiting for a controller")?;
        net::wait_for_subscriber(&state_pub, ready)
            .context("waiting for the controller's subscription")?;
    }
    // A drive found in Fault (a gateway that died, a drive that tripped
    // while nobody watched) is not reset without an operator: the gateway
    // waits for an acknowledge, then brings the drives up resetting it.
    let mut reset_fault = false;
    let report = loop {
        let attempt = Master::new(&mut link, &config)
            .with_progress(progress.clone())
            .bring_up_resetting(reset_fault);
        match attempt {
            Ok(r) => break r,
            Err(crate::master::MasterError::DriveInFault { node }) => {
                match heartbeat.late_beyond(consumer) {
                    // The gateway's own heartbeat was late during this
                    // bring-up: the drive's consumer heartbeat tripped on
                    // it, and the fault is the gateway's, not the drive's.
                    Some(gap_ms) => {
                        tracing::error!(
                            node,
                            gap_ms,
                            "a drive went to Fault during the bring-up because the gateway's own heartbeat was late (its loop stalled): waiting for an operator acknowledge"
                        );
                        health.publish(
                            NodeState::SafeStop,
                            Some(Fault {
                                code: protocol::FaultCode::GatewayHeartbeatLate,
                                latched: false,
                                active: true,
                            }),
                        );
                    }
                    None => tracing::warn!(
                        node,
                        "a drive is in Fault at start-up: waiting for an operator acknowledge"
                    ),
                }
                let faulted = protocol::NodeRef {
                    role: Role::Drive,
                    canopen_node_id: Some(node),
                };
                let fault = Fault {
                    code: protocol::FaultCode::DriveFault,
                    latched: true,
                    active: true,
                };
                health.publish_about(faulted, NodeState::SafeStop, Some(fault));
                {
                    let mut s = status.lock().unwrap_or_else(|e| e.into_inner());
                    s.state = NodeState::SafeStop;
                    s.latched = vec![(faulted, protocol::FaultCode::DriveFault)];
                }
                net::systemd::status(&format!(
                    "crane {crane}: drive {node} in Fault at start-up, waiting for an operator acknowledge"
                ));
                wait_for_acknowledge(&op_rx, crane, &mut link, &status, &progress)?;
                reset_fault = true;
                status
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .latched
                    .clear();
            }
            Err(e) => {
                health.publish(
                    NodeState::SafeStop,
                    Some(Fault {
                        code: protocol::FaultCode::BringUpFailed,
                        latched: true,
                        active: true,
                    }),
                );
                link.flush()?;
                return Err(e).context("bringing up the drives");
            }
        }
    };
    tracing::info!(crane, times = ?report.drive_times, "drives in Operation enabled");
    // What a node lacks is said at start and stays in the status.
    let warnings: Vec<String> = report
        .missing
        .iter()
        .map(|(node, what)| format!("node {node}: {}", what.consequence()))
        .collect();
    for w in &warnings {
        tracing::warn!("{w}");
    }
    status.lock().unwrap_or_else(|e| e.into_inner()).warnings = warnings;

    health.publish(NodeState::Running, None);
    status.lock().unwrap_or_else(|e| e.into_inner()).state = NodeState::Running;
    net::systemd::status(&format!("crane {crane}: running"));

    let record = match &args.record {
        Some(path) => {
            let file =
                File::create(path).with_context(|| format!("creating {}", path.display()))?;
            let header = RunHeader {
                writer: format!("rtg-gateway {}", env!("CARGO_PKG_VERSION")),
                scenario: args.config.display().to_string(),
                started_unix_ns: protocol::unix_now_ns(),
                clock: RecordClock::UnixWall,
                note: crate::replay::record_note(args.lockstep, crane, &args.bus),
            };
            Some(RecordWriter::new(BufWriter::new(file), &header)?)
        }
        None => None,
    };
    let mut run = Accounting::new(crane, record);
    let mut cycle = Cycle::new(config.clone(), report.drive_positions);
    if args.lockstep {
        cycle = cycle.in_lockstep();
    }
    let mut tally = Tally::default();
    let outcome = run_loop(
        LoopContext {
            args,
            rx: &rx,
            op_rx: &op_rx,
            state_pub: &state_pub,
            loop_pub: &loop_pub,
            health: &mut health,
            run: &mut run,
            tally: &mut tally,
            status: &status,
            progress: &progress,
            heartbeat: &heartbeat,
        },
        &mut link,
        &mut cycle,
    );
    link.flush()?;
    net::systemd::stopping();
    if outcome.is_err() {
        health.publish(NodeState::Stopping, None);
    }
    outcome?;
    run.flush_window(&loop_pub);
    if let Some(r) = run.record.take() {
        r.finish()?;
    }
    let mut edge = run.summary.clone();
    edge.commands_overflowed = overflowed.load(Ordering::Relaxed);
    edge.round_trip = percentiles(&run.rtt);
    edge.controller_residence = percentiles(&run.residence);
    health.publish(NodeState::Stopping, None);
    Ok(GatewaySummary {
        edge,
        frames: cycle.counts(),
        bus_sent: link.sent,
        bus_received: link.received,
        candump_lines: link.logged,
        bring_up_ms: report.drive_times.map(|d| d.as_secs_f64() * 1e3),
        faults: tally.faults,
        acknowledges: tally.acknowledges,
        rpdo_repeats: tally.rpdo_repeats,
        frames_refused_by_interface: tally.refused_by_interface,
    })
}

/// Blocks until an operator acknowledges (other operator commands are
/// answered in the log: nothing else can be done before the bring-up),
/// draining the bus meanwhile.
fn wait_for_acknowledge(
    op_rx: &Receiver<Vec<u8>>,
    crane: protocol::CraneId,
    link: &mut Link,
    status: &std::sync::Mutex<GatewayStatus>,
    progress: &Progress,
) -> anyhow::Result<()> {
    let taken = |action, taken, detail: String| {
        let mut s = status.lock().unwrap_or_else(|e| e.into_inner());
        s.operator_commands += 1;
        s.last_operator_outcome = Some(protocol::OperatorOutcome {
            action,
            taken,
            detail,
        });
    };
    let mut watchdog = net::systemd::Watchdog::from_env();
    loop {
        watchdog.feed();
        progress.mark();
        while link.recv(Duration::ZERO)?.is_some() {}
        match op_rx.recv_timeout(Duration::from_millis(20)) {
            Ok(bytes) => match decode::<OperatorCommand>(&bytes) {
                Ok(op) if op.crane_id == crane && op.action == OperatorAction::AcknowledgeFault => {
                    tracing::info!(operator = op.operator, "fault acknowledged before bring-up");
                    taken(
                        op.action,
                        true,
                        "the bring-up resets the drive in Fault".to_owned(),
                    );
                    return Ok(());
                }
                Ok(op) => {
                    tracing::warn!(action = ?op.action, "ignored before the bring-up: acknowledge the fault first");
                    taken(
                        op.action,
                        false,
                        "a drive was in Fault at start-up: acknowledge it first".to_owned(),
                    );
                }
                Err(e) => tracing::warn!(error = %e, "malformed operator command ignored"),
            },
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => bail!("the operator subscription closed"),
        }
    }
}

/// `--inject-loop-hang-at`: the loop stops making progress (its bus, its
/// heartbeat and its watchdog kicks stop with it), as a deadlocked loop
/// would.
fn hang_for_the_watchdog_test() -> ! {
    // A plain line (not a log record) that a test waits for.
    eprintln!("loop hangs here (--inject-loop-hang-at)");
    loop {
        std::thread::sleep(Duration::from_secs(3600));
    }
}

/// What the loop counts besides the edge's accounting.
#[derive(Debug, Default)]
struct Tally {
    faults: Vec<String>,
    acknowledges: u64,
    rpdo_repeats: u64,
    refused_by_interface: u64,
}

/// How long the loop collects a SYNC's TPDOs. Real time: the period.
/// Lockstep: long enough that a loaded machine does not turn a late TPDO
/// into a lost sample (the run must repeat exactly), and no longer than
/// half the drives' RPDO timeout, or waiting for a silent node would fault
/// the drives; a node already lost is not waited for.
pub fn collection_window(lockstep: bool, config: &GatewayConfig) -> Duration {
    let period = Duration::from_nanos(config.period_ns());
    if lockstep {
        let rpdo_timeout = Duration::from_millis(u64::from(config.gateway.drive_rpdo_timeout_ms));
        (rpdo_timeout / 2).max(period)
    } else {
        period
    }
}

/// Before an acknowledge: each node that rebooted is configured and started
/// again by the master (as at the bring-up, without enabling a drive: the
/// cycle's re-enable does that toward its fresh position), the loop's last
/// RPDOs repeated meanwhile so that the other drive's RPDO timeout holds
/// off. Every frame received meanwhile goes to the cycle afterwards, in
/// order, so that the cycle (and a replay of the CAN log) sees the whole
/// bus. A node that cannot be configured stays rebooted, and the
/// acknowledge is refused naming it.
fn reconfigure_rebooted(
    link: &mut Link,
    cycle: &mut Cycle,
    last_frames: &[protocol::can::CanFrame],
    progress: &std::sync::Arc<Progress>,
    health: &mut Health<'_>,
    faults: &mut Vec<String>,
) {
    let config = cycle.config().clone();
    let every = Duration::from_millis(u64::from(config.gateway.drive_rpdo_timeout_ms)) / 2;
    // The RPDOs only: a SYNC sent meanwhile would step the crane.
    let keepalive: Vec<protocol::can::CanFrame> = last_frames
        .iter()
        .filter(|f| f.id() != protocol::can::canopen::SYNC_COB)
        .copied()
        .collect();
    for node in cycle.rebooted_nodes() {
        link.capture();
        let started = Instant::now();
        let result = Master::new(link, &config)
            .with_progress(progress.clone())
            .with_keepalive(keepalive.clone(), every)
            .reconfigure_node(node);
        for r in link.take_captured() {
            let events = cycle.on_frame(&r.frame, log_time_ns(r.time));
            report(health, events, faults);
        }
        match result {
            Ok(()) => {
                tracing::info!(
                    node,
                    took_ms = started.elapsed().as_secs_f64() * 1e3,
                    "rebooted node configured and started again"
                );
                cycle.reconfigured(node);
            }
            Err(e) => tracing::warn!(node, error = %e, "configuring a rebooted node failed"),
        }
    }
}

/// Publishes safety events on the health key and lists the faults raised.
fn report(health: &mut Health<'_>, events: Vec<SafetyEvent>, faults: &mut Vec<String>) {
    for e in events {
        if e.active {
            tracing::warn!(node = ?e.node, code = ?e.code, "fault");
            faults.push(format!("{:?} {:?}", e.node, e.code));
        }
        let state = if e.active {
            NodeState::SafeStop
        } else {
            NodeState::Running
        };
        health.publish_about(e.node, state, Some(event_fault(&e)));
    }
}

/// The period's RPDOs, sent again while a lockstep loop waits for a slow
/// controller (see [`GatewaySummary::rpdo_repeats`]).
struct RpdoRepeat<'a> {
    frames: &'a [protocol::can::CanFrame],
    every: Duration,
    at: Instant,
    count: &'a mut u64,
    refused: &'a mut u64,
}

/// Where the loop waits for commands after a sample: the bus drained, the
/// gateway's heartbeat and the systemd watchdog fed, the RPDOs repeated in
/// lockstep; the command payloads handled as the loop's network says
/// (directly, or through `[impairment]`'s links).
struct CommandWait<'a, 'h> {
    link: &'a mut Link,
    cycle: &'a mut Cycle,
    rx: &'a Receiver<(Vec<u8>, u64)>,
    run: &'a mut Accounting,
    health: &'a mut Health<'h>,
    faults: &'a mut Vec<String>,
    progress: &'a Progress,
    watchdog: &'a mut net::systemd::Watchdog,
    repeat: Option<RpdoRepeat<'a>>,
    drain_pending: bool,
}

impl CommandWait<'_, '_> {
    /// The next payload on the command key, or `None` once `until` has
    /// passed. The bus is read after each payload is handled, as before.
    fn next_payload(&mut self, until: Instant) -> anyhow::Result<Option<(Vec<u8>, u64)>> {
        loop {
            if self.drain_pending {
                self.finish()?;
            }
            if let Some(r) = self.repeat.as_mut() {
                if Instant::now() >= r.at {
                    for f in r
                        .frames
                        .iter()
                        .filter(|f| f.id() != protocol::can::canopen::SYNC_COB)
                    {
                        if send_or_drop(self.link, f, SystemTime::now(), r.refused)? {
                            *r.count += 1;
                        }
                    }
                    r.at = Instant::now() + r.every;
                }
            }
            self.progress.mark();
            self.watchdog.feed();
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            self.drain_pending = true;
            match self.rx.recv_timeout(left.min(Duration::from_millis(2))) {
                Ok(payload) => return Ok(Some(payload)),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => bail!("the command subscription closed"),
            }
        }
    }

    /// Reads what the bus holds (after the last payload handled).
    fn finish(&mut self) -> anyhow::Result<()> {
        self.drain_pending = false;
        while let Some(r) = self.link.recv(Duration::ZERO)? {
            let events = self.cycle.on_frame(&r.frame, log_time_ns(r.time));
            report(self.health, events, self.faults);
        }
        Ok(())
    }

    /// No impairment: each payload goes to the gate as it arrives, until
    /// `until` or, in lockstep, the answer to sample `k` (a SYNC without a
    /// sample, its TPDOs incomplete, has none to wait for). Returns whether
    /// sample k was answered, and whether its answer was accepted.
    fn direct(
        &mut self,
        lockstep: bool,
        k: u64,
        published: bool,
        until: Instant,
    ) -> anyhow::Result<(bool, bool)> {
        let mut answered = lockstep && !published;
        let mut accepted_answer = false;
        while !(lockstep && answered) {
            let Some((bytes, received)) = self.next_payload(until)? else {
                break;
            };
            let cycle = &mut *self.cycle;
            let answers = self
                .run
                .command(&bytes, received, self.health, |c| cycle.offer(c, k))?;
            answered |= answers.answers() == Some(k);
            accepted_answer |= answers == Handled::Accepted { answers: k };
        }
        Ok((answered, accepted_answer))
    }

    /// A command the link delivers now, to the gate; whether it was
    /// accepted, and whether it answers sample `k`.
    fn deliver(
        &mut self,
        network: &mut ImpairedNetwork,
        command: &ActuatorCommand,
        k: u64,
    ) -> anyhow::Result<(bool, bool)> {
        let cycle = &mut *self.cycle;
        let handled = self.run.delivered(command, self.health, |c| {
            let verdict = cycle.offer(c, k);
            network.count_offer(verdict);
            verdict
        })?;
        let accepted = matches!(handled, Handled::Accepted { .. });
        Ok((accepted, handled == Handled::Accepted { answers: k }))
    }

    /// Lockstep behind `[impairment]`: simulated time runs from SYNC k to
    /// SYNC k + 1 by the links' own delivery times. Each state delivered is
    /// published; a fresh one's answer is waited for (up to `deadline`,
    /// else a missed deadline) and sent into the command link at the
    /// state's delivery time (the controller takes no simulated time); any
    /// other command that arrives enters the link then too. The commands
    /// delivered before SYNC k + 1 meet the gate and act from that SYNC,
    /// as on the crane. Returns whether sample k's answer was accepted.
    fn impaired_lockstep(
        &mut self,
        network: &mut ImpairedNetwork,
        state_pub: &net::zenoh::pubsub::Publisher<'_>,
        k: u64,
        period_ns: u64,
        deadline: Duration,
        give_up_after_s: f64,
    ) -> anyhow::Result<bool> {
        let next_sync_ns = (k + 1) * period_ns;
        let mut accepted_answer = false;
        while let Some(at) = network.next_due_ns().filter(|&t| t < next_sync_ns) {
            for delivered in network.deliver_states(at) {
                self.run.publish_copy(delivered.state, state_pub)?;
                if !delivered.fresh {
                    continue;
                }
                let until = Instant::now() + deadline;
                let answer = loop {
                    let Some((bytes, _)) = self.next_payload(until)? else {
                        self.run
                            .missed(delivered.state.seq, give_up_after_s, self.health)?;
                        break None;
                    };
                    match self.run.decode_command(&bytes) {
                        Some(c) if c.answers_state_seq == delivered.state.seq => break Some(c),
                        // A late answer, or another publisher's: it crosses
                        // the network as well, and the gate judges it.
                        Some(c) => {
                            network.send_command(at, c);
                        }
                        None => {}
                    }
                };
                network.answer(at, answer);
            }
            for command in network.deliver_commands(at) {
                accepted_answer |= self.deliver(network, &command, k)?.1;
            }
        }
        Ok(accepted_answer)
    }

    /// Real time behind `[impairment]`: the links run on the wall clock
    /// since the loop's start; until `until` (the next SYNC), each command
    /// that arrives enters the command link, and states and commands are
    /// delivered at their due instants (the wait wakes for each). Returns
    /// whether the gate accepted any command, and whether sample k's answer.
    fn impaired_realtime(
        &mut self,
        network: &mut ImpairedNetwork,
        state_pub: &net::zenoh::pubsub::Publisher<'_>,
        started: Instant,
        k: u64,
        until: Instant,
    ) -> anyhow::Result<(bool, bool)> {
        let now_ns = || started.elapsed().as_nanos() as u64;
        let (mut accepted_any, mut accepted_answer) = (false, false);
        loop {
            let due = network
                .next_due_ns()
                .map_or(until, |t| until.min(started + Duration::from_nanos(t)));
            if let Some((bytes, _)) = self.next_payload(due)? {
                if let Some(c) = self.run.decode_command(&bytes) {
                    network.send_command(now_ns(), c);
                }
            }
            let now = now_ns();
            for delivered in network.deliver_states(now) {
                self.run.publish_copy(delivered.state, state_pub)?;
            }
            for command in network.deliver_commands(now) {
                let (accepted, answer) = self.deliver(network, &command, k)?;
                accepted_any |= accepted;
                accepted_answer |= answer;
            }
            if Instant::now() >= until {
                return Ok((accepted_any, accepted_answer));
            }
        }
    }
}

/// What the loop works with besides the bus and the cycle: its flags, the
/// command and operator channels, the publishers, the health reporter,
/// the run's accounting and tally, and the status `rtg-ctl` reads.
struct LoopContext<'a, 'z> {
    args: &'a RunArgs,
    rx: &'a Receiver<(Vec<u8>, u64)>,
    op_rx: &'a Receiver<Vec<u8>>,
    state_pub: &'a net::zenoh::pubsub::Publisher<'z>,
    loop_pub: &'a net::zenoh::pubsub::Publisher<'z>,
    health: &'a mut Health<'z>,
    run: &'a mut Accounting,
    tally: &'a mut Tally,
    status: &'a std::sync::Mutex<GatewayStatus>,
    progress: &'a std::sync::Arc<Progress>,
    heartbeat: &'a HeartbeatProducer,
}

/// The loop: one SYNC per period (on the clock, or on the answer in
/// lockstep).
fn run_loop(cx: LoopContext<'_, '_>, link: &mut Link, cycle: &mut Cycle) -> anyhow::Result<()> {
    let LoopContext {
        args,
        rx,
        op_rx,
        state_pub,
        loop_pub,
        health,
        run,
        tally,
        status,
        progress,
        heartbeat: own_heartbeat,
    } = cx;
    let faults = &mut tally.faults;
    let config = cycle.config().clone();
    let crane = config.gateway.crane;
    let period = Duration::from_nanos(config.period_ns());
    // How long a wait on the bus lasts before the loop marks its progress.
    let heartbeat = Duration::from_millis(u64::from(config.gateway.heartbeat_ms));
    let consumer = Duration::from_millis(u64::from(config.gateway.drive_consumer_heartbeat_ms));
    let mut diagnosed_own_fault = false;
    let started = Instant::now();
    let mut k: u64 = 0;
    let mut missed_last = false;
    // `[impairment]`: the network at the gateway's Zenoh edge.
    let mut network = config
        .impairment
        .as_ref()
        .filter(|l| !l.is_perfect())
        .map(ImpairedNetwork::new);
    if let Some(link) = config.impairment.as_ref().filter(|l| !l.is_perfect()) {
        // A test's section left in a crane's file would degrade its loop on
        // purpose: say so where the operator looks.
        tracing::warn!(
            ?link,
            "[impairment] is on: states and commands cross a simulated bad network (for tests, not a crane)"
        );
    }
    // The loop itself feeds the systemd watchdog: a hung loop is restarted
    // (and, while it hangs, the drives' RPDO timeout has stopped them).
    let mut watchdog = net::systemd::Watchdog::from_env();
    net::systemd::realtime_thread_or_warn(args.realtime_priority, "the gateway's loop");
    // The latest period's frames: its RPDOs are kept going while a rebooted
    // node is configured again between periods.
    let mut last_frames: Vec<protocol::can::CanFrame> = Vec::new();
    // The error-frame text the status shows.
    let mut shown_bus_error: Option<String> = None;
    loop {
        if args.periods.is_some_and(|n| k > n) {
            break;
        }
        if args.inject_loop_hang_at == Some(k) {
            hang_for_the_watchdog_test();
        }
        watchdog.feed();
        let sync_at = started + period * (k as u32);
        if !args.lockstep {
            let now = Instant::now();
            if sync_at > now {
                std::thread::sleep(sync_at - now);
            }
        }
        // Operator commands are taken between periods, and recorded with
        // the time they took effect, for the replay.
        while let Ok(bytes) = op_rx.try_recv() {
            let op = match decode::<OperatorCommand>(&bytes) {
                Ok(op) if !op.operator_name_is_valid() => {
                    // Not recorded (the replay never sees it) and its text
                    // never logged.
                    tracing::warn!(
                        bytes = op.operator.len(),
                        "operator command ignored: its operator name is not a name \
                         (1-64 letters, digits, ._@-)"
                    );
                    continue;
                }
                Ok(op) if op.crane_id == crane => op,
                Ok(op) => {
                    tracing::warn!(
                        crane = op.crane_id,
                        "operator command for another crane ignored"
                    );
                    continue;
                }
                Err(e) => {
                    tracing::warn!(error = %e, "malformed operator command ignored");
                    continue;
                }
            };
            if let Some(r) = run.record.as_mut() {
                r.append(protocol::unix_now_ns(), &bytes)?;
            }
            tracing::info!(operator = op.operator, action = ?op.action, "operator command");
            let (taken, detail) = match op.action {
                OperatorAction::AcknowledgeFault => {
                    tally.acknowledges += 1;
                    reconfigure_rebooted(link, cycle, &last_frames, progress, health, faults);
                    match cycle.acknowledge() {
                        Ok(cleared) => {
                            let n = cleared.len();
                            report(health, cleared, faults);
                            (
                                true,
                                format!(
                                    "{n} faults cleared, drives re-enabled from where they stand"
                                ),
                            )
                        }
                        Err(refused) => {
                            tracing::warn!(operator = op.operator, %refused, "acknowledge refused");
                            (false, refused.to_string())
                        }
                    }
                }
                OperatorAction::Disable => {
                    cycle.disable();
                    health.publish(NodeState::SafeStop, None);
                    (
                        true,
                        "the couple ramps to zero, then the drives switch off".to_owned(),
                    )
                }
                OperatorAction::Enable => match cycle.enable() {
                    Ok(()) => {
                        health.publish(NodeState::Running, None);
                        (true, "drives re-enabled from where they stand".to_owned())
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "enable refused");
                        (false, e.to_string())
                    }
                },
            };
            let outcome = protocol::OperatorOutcome {
                action: op.action,
                taken,
                detail,
            };
            let mut s = status.lock().unwrap_or_else(|e| e.into_inner());
            s.operator_commands += 1;
            s.last_operator_outcome = Some(outcome);
        }
        let now = SystemTime::now();
        let (frames, events) = cycle.next_sync(log_time_ns(now));
        let tripped = events
            .iter()
            .any(|e| e.code == protocol::FaultCode::CommandTimeout);
        if tripped {
            run.tripped(crane, k, health);
        }
        let mut all_sent = true;
        for f in &frames {
            all_sent &= send_or_drop(link, f, now, &mut tally.refused_by_interface)?;
        }
        let events = cycle.transmitted(all_sent);
        report(health, events, faults);
        // The drives' RPDO timeout runs from here: the repeats below are
        // timed from this send, not from when the wait for a command
        // starts (on a slow machine the collection and the publication
        // took longer than the timeout, and the drives faulted).
        let rpdos_sent = Instant::now();
        // Collect this SYNC's TPDOs until all are in or the window ends.
        // The window is judged by each frame's logged time, as the replay
        // judges it: a frame received before the window's end counts even
        // if the loop reads it after its wait timed out, and one received
        // after it goes to the cycle after the sample, or a replay would
        // put it on the other side of the sample (a real-time run on a
        // loaded machine once diverged there).
        let rpdo_timeout = Duration::from_millis(u64::from(config.gateway.drive_rpdo_timeout_ms));
        let window = collection_window(args.lockstep, &config);
        let window_end_ns = log_time_ns(now) + window.as_nanos() as u64;
        let collect_until = Instant::now() + window;
        let mut after_window = None;
        loop {
            progress.mark();
            if cycle.complete() {
                break;
            }
            let left = collect_until.saturating_duration_since(Instant::now());
            let Some(r) = link.recv(left.min(heartbeat))? else {
                if left.is_zero() {
                    break;
                }
                continue;
            };
            let received_ns = log_time_ns(r.time);
            if received_ns >= window_end_ns {
                after_window = Some((r.frame, received_ns));
                break;
            }
            let events = cycle.on_frame(&r.frame, received_ns);
            report(health, events, faults);
        }
        let end = cycle.collection_end_ns(window.as_nanos() as u64);
        let (sample, events) = cycle.sample(end);
        report(health, events, faults);
        let published = sample.is_some();
        let latched_at_sample = !cycle.latched().is_empty();
        if let Some((frame, received_ns)) = after_window {
            let events = cycle.on_frame(&frame, received_ns);
            report(health, events, faults);
        }
        let sample = sample.map(|mut sample| {
            sample.status.set(StatusBits::DEADLINE_MISSED, missed_last);
            if args.lockstep {
                sample.status = sample.status | StatusBits::LOCKSTEP;
            }
            sample
        });
        // The network's clock: the SYNC count in lockstep (so that a run
        // repeats), the wall clock since the loop's start in real time.
        let net_now_ns = if args.lockstep {
            k * config.period_ns()
        } else {
            started.elapsed().as_nanos() as u64
        };
        match (sample, network.as_mut()) {
            (Some(sample), None) => run.publish(sample, state_pub)?,
            (Some(mut sample), Some(network)) => {
                // Recorded as taken (the replay needs every sample the
                // cycle produced); published as the link delivers it.
                sample.publish_unix_ns = protocol::unix_now_ns();
                run.record_sample(&sample)?;
                network.send_state(net_now_ns, sample);
            }
            (None, _) => {}
        }
        let mut wait = CommandWait {
            link,
            cycle,
            rx,
            run,
            health,
            faults,
            progress,
            watchdog: &mut watchdog,
            repeat: args.lockstep.then(|| RpdoRepeat {
                frames: &frames,
                every: rpdo_timeout / 2,
                at: rpdos_sent + rpdo_timeout / 2,
                count: &mut tally.rpdo_repeats,
                refused: &mut tally.refused_by_interface,
            }),
            drain_pending: false,
        };
        // Commands: in lockstep until the one answering this sample, else
        // until the next SYNC is due. `missed`: the sample's deadline was
        // missed and is still to be counted.
        let (missed, accepted_answer) = match network.as_mut() {
            None => {
                let until = if args.lockstep {
                    Instant::now() + Duration::from_millis(args.deadline_ms)
                } else {
                    started + period * (k as u32 + 1)
                };
                let (answered, accepted_answer) =
                    wait.direct(args.lockstep, k, published, until)?;
                (published && !answered, accepted_answer)
            }
            Some(network) if args.lockstep => {
                let accepted_answer = wait.impaired_lockstep(
                    network,
                    state_pub,
                    k,
                    config.period_ns(),
                    Duration::from_millis(args.deadline_ms),
                    args.give_up_after_s,
                )?;
                // Each fresh state's deadline was counted where it was due.
                (false, accepted_answer)
            }
            Some(network) => {
                let until = started + period * (k as u32 + 1);
                let (accepted_any, accepted_answer) =
                    wait.impaired_realtime(network, state_pub, started, k, until)?;
                (published && !accepted_any, accepted_answer)
            }
        };
        wait.finish()?;
        // Lockstep runs as fast as the chain answers; with no node left to
        // answer, at the crane's period, or its SYNCs would pile up faster
        // than the bus carries them. (After the sample, as the wait for a
        // command is: the replay sees the same order.)
        if args.lockstep && !cycle.awaits_a_node() {
            let due = started + period * (k as u32 + 1);
            loop {
                let left = due.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    break;
                }
                // The bus is read all the while: nothing it carries is lost.
                if let Some(r) = link.recv(left.min(heartbeat))? {
                    let events = cycle.on_frame(&r.frame, log_time_ns(r.time));
                    report(health, events, faults);
                }
                progress.mark();
            }
        }
        // The status bit of the next sample: this one's answer was not
        // accepted in time. Not judged while a fault is latched (commands
        // are refused then), and decided from what the run record keeps,
        // so that a replay sets it alike.
        missed_last = published && !accepted_answer && !latched_at_sample;
        if missed && args.lockstep {
            run.missed(k, args.give_up_after_s, health)?;
        } else if missed {
            run.summary.missed_deadlines += 1;
            run.summary.deterministic = false;
        }
        // A drive's heartbeat-error EMCY (CiA 301: 0x8130) while the
        // gateway's own heartbeat was late: named as the gateway's doing.
        let heartbeat_tripped = cycle.latched().iter().any(|e| {
            matches!(
                e.code,
                protocol::FaultCode::Emergency {
                    error_code: 0x8130,
                    ..
                }
            )
        });
        if !heartbeat_tripped {
            diagnosed_own_fault = false;
        } else if !diagnosed_own_fault {
            diagnosed_own_fault = true;
            if let Some(gap_ms) = own_heartbeat.late_beyond(consumer) {
                tracing::error!(
                    gap_ms,
                    "a drive's consumer heartbeat tripped because the gateway's own heartbeat was late (its loop stalled): the fault is the gateway's"
                );
                faults.push(format!("gateway heartbeat late by {gap_ms:.0} ms"));
                health.publish(
                    NodeState::SafeStop,
                    Some(protocol::Fault {
                        code: protocol::FaultCode::GatewayHeartbeatLate,
                        latched: false,
                        active: true,
                    }),
                );
            }
        }
        {
            let mut s = status.lock().unwrap_or_else(|e| e.into_inner());
            s.syncs = cycle.syncs();
            s.disabled = cycle.disabled();
            s.applied_skew_m = cycle.gate().applied_m();
            s.latched = cycle.latched().iter().map(|e| (e.node, e.code)).collect();
            s.nodes = cycle.node_statuses();
            // Only when the error frames say something new: no string
            // work in the loop otherwise.
            if link.last_bus_error.as_deref() != shown_bus_error.as_deref() {
                shown_bus_error.clone_from(&link.last_bus_error);
                s.warnings.retain(|w| !w.starts_with("bus: "));
                if let Some(e) = &shown_bus_error {
                    s.warnings
                        .push(format!("bus: the latest error frame said {e}"));
                }
            }
            s.state = if s.latched.is_empty() && !s.disabled {
                NodeState::Running
            } else {
                NodeState::SafeStop
            };
        }
        // Once a period, so that a killed gateway's record is complete up
        // to its last period, as its CAN log is up to its last frame.
        if let Some(r) = run.record.as_mut() {
            r.flush()?;
        }
        run.maybe_report(k + 1, loop_pub);
        last_frames = frames;
        k += 1;
    }
    run.summary.loop_wall_s = started.elapsed().as_secs_f64();
    run.summary.impairment = network.map(|n| n.report());
    Ok(())
}
