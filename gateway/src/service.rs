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
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{bail, Context};
use net::health::Health;
use net::zenoh::Wait;
use net::{percentiles, Flow, ZenohArgs};
use plant_edge::impairment::ImpairedNetwork;
use plant_edge::service::{Accounting, CommandInbox};
use plant_edge::summary::EdgeSummary;
use protocol::record::{RecordClock, RecordWriter, RunHeader};
use protocol::{keys, ActuatorCommand, Fault, NodeState, OperatorAction, Role, StatusBits};
use serde::Serialize;

use crate::bus::{socketcan::SocketCanBus, socketcand::SocketcandBus, CanBus};
use crate::config::GatewayConfig;
use crate::cycle::{Cycle, FrameCounts, SafetyEvent};
use crate::heartbeat::{HeartbeatProducer, Progress};
use crate::link::{log_time_ns, Link};
use crate::master::Master;
use crate::operator::{OperatorInbox, Received};
use crate::status::StatusBoard;

mod period;
use period::{run_loop, LoopContext, Tally};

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
    /// With --realtime-priority or alone: the loop's threads (its
    /// control thread, Zenoh's receive and transmit threads) on these CPUs
    /// (`1`, `0,2`, `2-3`) and every other thread of the process on the
    /// others (docs/realtime.md measures both ways).
    #[arg(long, value_name = "CPUS")]
    pub loop_cpus: Option<net::systemd::CpuList>,
    /// The site's roster of operators (operators.toml, made by
    /// `rtg-router make-site`): operator commands are taken only when
    /// signed by one of them. Without it, unsigned commands are taken
    /// under the name they give (a test bench), with a warning at start.
    #[arg(long, value_name = "FILE")]
    pub operators: Option<PathBuf>,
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
    let (text, config) = read_config(args)?;
    let crane = config.gateway.crane;
    // The network before the bus: every file the Zenoh config names is
    // checked, and the router must answer, before a frame is sent, so a
    // config that points nowhere or lacks a certificate leaves the drives
    // as they are (not enabled) and says why.
    let zenoh_config = args.zenoh.to_config().context("the Zenoh config")?;
    // Before the session, so its runtime's threads are locked as they start.
    net::systemd::lock_memory_or_warn(args.realtime_priority.is_some(), "the gateway");
    let session = net::open_config(zenoh_config).context("opening the Zenoh session")?;
    // The sample and the command pass through Zenoh's receive and
    // transmit threads: at the loop's priority too, or a loaded IPC starves
    // them (docs/realtime.md).
    net::systemd::loop_threads_or_warn(
        args.realtime_priority,
        args.loop_cpus.as_ref(),
        "the gateway",
    );
    let mut link = Link::new(open_bus(&args.bus)?);
    let progress = Progress::new();
    progress.mark();
    let heartbeat = start_heartbeat(args, &config, &progress)?;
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
        // The gateway's loop keeps its thread: its CAN cycle is its own.
        hook: _,
    } = plant_edge::service::command_inbox(&session, crane)?;
    let (_operator, mut operators) =
        OperatorInbox::subscribe(&session, crane, args.operators.as_deref())?;

    // The status query's answer: a snapshot the loop refreshes each period.
    let status = StatusBoard::new(crane, protocol::config_hash(text.as_bytes()));
    let _status = status.declare_queryable(&session)?;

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
    let report = bring_up(
        &mut link,
        &config,
        &progress,
        &heartbeat,
        &mut health,
        &status,
        &mut operators,
    )?;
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
    status.lock().warnings = warnings;

    health.publish(NodeState::Running, None);
    status.lock().state = NodeState::Running;
    net::systemd::status(&format!("crane {crane}: running"));

    let mut run = Accounting::new(crane, open_record(args, crane)?);
    let mut cycle = Cycle::new(config.clone(), report.drive_positions);
    if args.lockstep {
        cycle = cycle.in_lockstep();
    }
    let mut tally = Tally::default();
    // A drive the bring-up left not enabled (outside the travel) is latched
    // from the start, and said.
    for e in cycle.latched() {
        tracing::warn!(node = ?e.node, code = ?e.code, detail = cycle.fault_detail(e.node, e.code), "fault at start");
        tally.faults.push(format!("{:?} {:?}", e.node, e.code));
        health.publish_about(e.node, NodeState::SafeStop, Some(event_fault(e)));
    }
    status.show_period(&cycle, None);
    let outcome = run_loop(
        LoopContext {
            args,
            rx: &rx,
            operators: &mut operators,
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

/// The crane's CAN file, read and checked, and its text (hashed into the
/// health events and the status); refused if it is not the crane
/// `--crane` names.
fn read_config(args: &RunArgs) -> anyhow::Result<(String, GatewayConfig)> {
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
    Ok((text, config))
}

/// The gateway's heartbeat on a thread and a bus connection of its own: it
/// never waits on an SDO transfer, and it stops when the loop stops
/// marking `progress`. The drives' sign of life from the gateway: starved
/// by a loaded IPC it is late and the drives stop (EMCY 0x8130) for a
/// fault the gateway caused itself, so it runs at the loop's priority.
fn start_heartbeat(
    args: &RunArgs,
    config: &GatewayConfig,
    progress: &std::sync::Arc<Progress>,
) -> anyhow::Result<HeartbeatProducer> {
    let own = protocol::can::canopen::NodeId::new(config.gateway.node_id).expect("validated");
    let priority = args.realtime_priority;
    let heartbeat = HeartbeatProducer::spawn(
        open_bus(&args.bus)
            .context("a second connection to the bus, for the gateway's heartbeat")?,
        protocol::can::canopen::heartbeat(own, protocol::can::canopen::NmtState::Operational),
        (
            Duration::from_millis(u64::from(config.gateway.heartbeat_ms)),
            Duration::from_millis(u64::from(config.gateway.drive_consumer_heartbeat_ms)),
        ),
        progress.clone(),
        move || {
            net::systemd::realtime_thread_or_warn(priority, None, "the gateway's heartbeat");
        },
    )
    .context("starting the heartbeat thread")?;
    Ok(heartbeat)
}

/// The run record (`--record`), its header saying the clock mode the
/// replay reads back.
fn open_record(
    args: &RunArgs,
    crane: protocol::CraneId,
) -> anyhow::Result<Option<RecordWriter<BufWriter<File>>>> {
    let Some(path) = &args.record else {
        return Ok(None);
    };
    let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let header = RunHeader {
        writer: format!("rtg-gateway {}", env!("CARGO_PKG_VERSION")),
        scenario: args.config.display().to_string(),
        started_unix_ns: protocol::unix_now_ns(),
        clock: RecordClock::UnixWall,
        note: crate::replay::record_note(args.lockstep, crane, &args.bus),
    };
    Ok(Some(RecordWriter::new(BufWriter::new(file), &header)?))
}

/// The master's bring-up to Operation enabled. A drive found in Fault (a
/// gateway that died, a drive that tripped while nobody watched) is not
/// reset without an operator: the gateway says so, waits for an
/// acknowledge, then brings the drives up again resetting it.
fn bring_up(
    link: &mut Link,
    config: &GatewayConfig,
    progress: &std::sync::Arc<Progress>,
    heartbeat: &HeartbeatProducer,
    health: &mut Health<'_>,
    status: &StatusBoard,
    operators: &mut OperatorInbox,
) -> anyhow::Result<crate::master::BringUpReport> {
    let crane = config.gateway.crane;
    let consumer = Duration::from_millis(u64::from(config.gateway.drive_consumer_heartbeat_ms));
    let mut reset_fault = false;
    loop {
        let attempt = Master::new(link, config)
            .with_progress(progress.clone())
            .bring_up_resetting(reset_fault);
        match attempt {
            Ok(r) => return Ok(r),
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
                status.show_fault_at_start(faulted, protocol::FaultCode::DriveFault);
                net::systemd::status(&format!(
                    "crane {crane}: drive {node} in Fault at start-up, waiting for an operator acknowledge"
                ));
                wait_for_acknowledge(operators, link, status, progress)?;
                reset_fault = true;
                status.lock().latched.clear();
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
    }
}

/// Blocks until an operator acknowledges (other operator commands are
/// answered in the log: nothing else can be done before the bring-up),
/// draining the bus meanwhile.
fn wait_for_acknowledge(
    operators: &mut OperatorInbox,
    link: &mut Link,
    status: &StatusBoard,
    progress: &Progress,
) -> anyhow::Result<()> {
    let taken = |action, taken, detail| status.answer_operator(action, taken, detail, None);
    let mut watchdog = net::systemd::Watchdog::from_env();
    loop {
        watchdog.feed();
        progress.mark();
        while link.recv(Duration::ZERO)?.is_some() {}
        match operators.recv(Duration::from_millis(20))? {
            Some(Received::Taken { command: op, .. })
                if op.action == OperatorAction::AcknowledgeFault =>
            {
                tracing::info!(operator = op.operator, "fault acknowledged before bring-up");
                taken(
                    op.action,
                    true,
                    "the bring-up resets the drive in Fault".to_owned(),
                );
                return Ok(());
            }
            Some(Received::Taken { command: op, .. }) => {
                tracing::warn!(action = ?op.action, "ignored before the bring-up: acknowledge the fault first");
                taken(
                    op.action,
                    false,
                    "a drive was in Fault at start-up: acknowledge it first".to_owned(),
                );
            }
            Some(Received::Refused { action, reason }) => taken(action, false, reason),
            None => {}
        }
    }
}
