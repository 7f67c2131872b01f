//! `rtg-plant-sim serve`: the simulated crane as a Zenoh service, in
//! lockstep or in real time, behind a direct or an impaired network: the
//! loop matrix of [`plant_edge::matrix`], which the gateway runs too, with
//! the crane as its edge (`SimEdge`: its physics steps).
//!
//! In lockstep the plant publishes sample k on `rtg/<crane>/state` and
//! waits for the command that answers it on `rtg/<crane>/cmd`, up to a
//! deadline. Every command that arrives goes through the acceptance gate
//! (via [`DirectEdge`]), exactly as in the in-process harness, so a
//! lockstep run reproduces the in-process run bit for bit. A missed
//! deadline holds the last accepted command, is counted, and makes the run
//! non-deterministic (reported); after `watchdog_periods` misses the gate's
//! watchdog ramps the trolleys to zero and a fault is published.
//!
//! Threads: Zenoh's receive thread runs the command callback, which only
//! copies the payload into a bounded channel (never blocks: a full channel
//! counts an overflow); the plant loop runs on the calling thread. Loop
//! telemetry and health are published from the loop at a low rate.
//!
//! Start-up waits for an explicit readiness signal, never a sleep: the
//! controller's liveliness token, then its subscriber matching the state
//! publisher.

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use net::zenoh::Wait;
use net::{percentiles, Flow, ZenohArgs};
use protocol::record::{RecordClock, RecordWriter, RunHeader};
use protocol::{keys, CraneId, NodeState, Role, StatusBits};

use net::health::Health;
use plant_edge::impairment::ImpairedNetwork;
use plant_edge::matrix::{
    self, EdgeIo, LoopEdge, LoopFlags, Payload, PeriodOutcome, Record, Taken,
};
use plant_edge::on_receive::{self, OwnedIo};
use plant_edge::period::Steps;
use plant_edge::service::{Accounting, CommandInbox};

use crate::config::PlantScenario;
use crate::edge::DirectEdge;

/// `rtg-plant-sim serve` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// The crane this plant answers to (the `<crane>` of its keys).
    /// Repeatable: one process then simulates a fleet, each crane on its
    /// own thread with its own loop and accounting, all sharing one Zenoh
    /// session (one connection to the router instead of one per crane).
    #[arg(long = "crane", required = true)]
    pub cranes: Vec<CraneId>,
    /// Lockstep deadline: how long to wait for the command answering a
    /// sample, ms.
    #[arg(long, default_value_t = 1000)]
    pub deadline_ms: u64,
    /// Give up (exit with an error) after this long without an accepted
    /// command, s: a plant whose controller never comes back does not run
    /// its whole scenario at one deadline per sample.
    #[arg(long, default_value_t = 10.0)]
    pub give_up_after_s: f64,
    /// How long to wait for a controller at start-up, s.
    #[arg(long, default_value_t = 30.0)]
    pub ready_timeout_s: f64,
    /// Write the run record here; with several cranes the path must hold
    /// `{crane}`, replaced by each crane's id.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Run on the wall clock instead of in lockstep: samples on the
    /// scenario's period, commands applied when they arrive.
    #[arg(long)]
    pub realtime: bool,
    /// Real time: busy-poll this long before each sample is due, µs, so
    /// that it leaves on time rather than a scheduler wake-up late. Off by
    /// default: on a 2-core machine the spinning core is one that Zenoh's
    /// own threads need, and it doubled the loop's p99 (BENCHMARKS.md).
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
    /// Real time: run each crane's loop thread under SCHED_FIFO at this
    /// priority (1-99) and lock the process's memory (mlockall), where the
    /// kernel allows it, as the gateway does (in commissioning the plant
    /// stands in for it); refused, the loop runs with a warning.
    #[arg(long, value_name = "PRIORITY", requires = "realtime")]
    pub realtime_priority: Option<i32>,
    /// With --realtime-priority or alone: the loop's threads (its
    /// control thread, Zenoh's receive and transmit threads) on these CPUs
    /// (`1`, `0,2`, `2-3`) and every other thread of the process on the
    /// others (docs/realtime.md measures both ways).
    #[arg(long, value_name = "CPUS", requires = "realtime")]
    pub loop_cpus: Option<net::systemd::CpuList>,
    /// Lockstep on a direct network: run each period on Zenoh's receive
    /// thread, begun by the command that ends the one before, so that no
    /// thread is woken per step (plant_edge::on_receive; lab's launcher
    /// passes it in lockstep). Under `[impairment]` the loop keeps its
    /// thread: its links hold what the network has not delivered yet.
    #[arg(long, conflicts_with = "realtime")]
    pub period_on_receive: bool,
    /// Zenoh flags.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

pub use plant_edge::summary::EdgeSummary as ServeSummary;

/// The token a record path holds when several cranes share it.
const CRANE_IN_PATH: &str = "{crane}";

/// Runs the scenario for each crane as a Zenoh service until its last
/// sample; one summary per crane, in the order given.
pub fn serve(args: &ServeArgs) -> anyhow::Result<Vec<ServeSummary>> {
    let text = std::fs::read_to_string(&args.scenario)
        .with_context(|| format!("reading scenario {}", args.scenario.display()))?;
    let scenario = PlantScenario::from_toml_str(&text)
        .with_context(|| format!("in scenario {}", args.scenario.display()))?;
    if !(args.give_up_after_s > 0.0 && args.ready_timeout_s > 0.0) {
        bail!("--give-up-after-s and --ready-timeout-s must be positive");
    }
    let mut distinct = args.cranes.clone();
    distinct.sort_unstable();
    distinct.dedup();
    if distinct.len() != args.cranes.len() {
        bail!("--crane: a crane is given twice in {:?}", args.cranes);
    }
    let record_of = |crane: CraneId| -> anyhow::Result<Option<PathBuf>> {
        let Some(path) = &args.record else {
            return Ok(None);
        };
        let text = path.to_string_lossy();
        if args.cranes.len() > 1 && !text.contains(CRANE_IN_PATH) {
            bail!(
                "--record {}: with several cranes the path must hold {CRANE_IN_PATH}",
                path.display()
            );
        }
        Ok(Some(PathBuf::from(
            text.replace(CRANE_IN_PATH, &crane.to_string()),
        )))
    };
    let records = args
        .cranes
        .iter()
        .map(|c| record_of(*c))
        .collect::<anyhow::Result<Vec<_>>>()?;
    // Each crane's plant before any Zenoh: an FMU that is wrong for the
    // scenario (or allows one instance per process, and a fleet is asked
    // for) fails here, before the crane is announced.
    let edges = args
        .cranes
        .iter()
        .map(|&crane| {
            DirectEdge::new(&scenario, crane)
                .with_context(|| format!("crane {crane}: in scenario {}", args.scenario.display()))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let session = net::open(&args.zenoh).context("opening the Zenoh session")?;
    net::systemd::lock_memory_or_warn(args.realtime_priority.is_some(), "the plant");
    // The sample and the command pass through Zenoh's receive and
    // transmit threads: at the loop's priority too, or a loaded IPC starves
    // them (docs/realtime.md).
    net::systemd::loop_threads_or_warn(
        args.realtime_priority,
        args.loop_cpus.as_ref(),
        "the plant",
    );
    let outcomes: Vec<anyhow::Result<ServeSummary>> = std::thread::scope(|scope| {
        let threads: Vec<_> = args
            .cranes
            .iter()
            .zip(records)
            .zip(edges)
            .map(|((crane, record), edge)| {
                let (session, text, scenario) = (&session, &text, &scenario);
                std::thread::Builder::new()
                    .name(format!("plant-{crane}"))
                    .spawn_scoped(scope, move || {
                        net::systemd::realtime_thread_or_warn(
                            args.realtime_priority,
                            args.loop_cpus.as_ref(),
                            &format!("the plant's loop of crane {crane}"),
                        );
                        serve_crane(args, session, text, scenario, edge, record)
                    })
            })
            .collect();
        threads
            .into_iter()
            .zip(&args.cranes)
            .map(|(t, crane)| {
                match t {
                    Ok(t) => t
                        .join()
                        .unwrap_or_else(|_| Err(anyhow::anyhow!("the loop panicked"))),
                    Err(e) => Err(anyhow::anyhow!("starting its thread: {e}")),
                }
                .with_context(|| format!("crane {crane}"))
            })
            .collect()
    });
    outcomes.into_iter().collect()
}

/// One crane's plant on a shared session.
fn serve_crane(
    args: &ServeArgs,
    session: &net::zenoh::Session,
    text: &str,
    scenario: &PlantScenario,
    mut edge: DirectEdge,
    record: Option<PathBuf>,
) -> anyhow::Result<ServeSummary> {
    let crane = edge.crane_id();
    let state_pub = net::publisher(session, keys::state(crane), Flow::Loop)?;
    let loop_pub = net::publisher(session, keys::loop_telemetry(crane), Flow::Telemetry)?;
    let mut health = Health::new(
        net::publisher(session, keys::health(crane), Flow::Event)?,
        crane,
        Role::PlantSim,
        protocol::config_hash(text.as_bytes()),
    );
    let _token = session
        .liveliness()
        .declare_token(keys::alive(crane, keys::PLANT_EDGE))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the liveliness token: {e}"))?;

    // Zenoh's receive thread -> the plant loop (the callback never blocks),
    // or the loop on that thread (--period-on-receive).
    let CommandInbox {
        subscriber: _commands,
        rx,
        overflowed,
        hook,
    } = plant_edge::service::command_inbox(session, crane)?;

    health.publish(NodeState::Starting, None);
    // Readiness: the controller's liveliness token (its hello: not a
    // monitor's or a test's subscriber), then its state subscriber known
    // here, so that sample 0 reaches it.
    let ready = Duration::from_secs_f64(args.ready_timeout_s);
    net::wait_for_liveliness(session, &keys::alive(crane, "controller"), ready)
        .context("waiting for a controller")?;
    net::wait_for_subscriber(&state_pub, ready)
        .context("waiting for the controller's subscription")?;
    health.publish(NodeState::Running, None);
    tracing::info!(crane, scenario = %args.scenario.display(), "controller found, running in lockstep");

    let record = match &record {
        Some(path) => {
            let file =
                File::create(path).with_context(|| format!("creating {}", path.display()))?;
            let header = RunHeader {
                writer: format!("rtg-plant-sim {}", env!("CARGO_PKG_VERSION")),
                scenario: args.scenario.display().to_string(),
                started_unix_ns: protocol::unix_now_ns(),
                clock: RecordClock::UnixWall,
                note: format!("serve, lockstep, crane {crane}"),
            };
            Some(RecordWriter::new(BufWriter::new(file), &header)?)
        }
        None => None,
    };

    if !args.realtime {
        edge = edge.with_status(StatusBits::LOCKSTEP);
    }
    let run = Accounting::new(crane, record);
    let impairment = scenario.impairment.as_ref().filter(|l| !l.is_perfect());
    let flags = LoopFlags {
        lockstep: !args.realtime,
        deadline: Duration::from_millis(args.deadline_ms),
        give_up_after_s: Some(args.give_up_after_s),
        last_period: scenario.sample_count(),
        answer_last: false,
        start_delay: Duration::from_millis(10),
        record: Record::Wire,
        spin: Duration::from_micros(args.spin_us),
    };
    let edge = SimEdge {
        edge,
        rx,
        stepped: args.realtime || impairment.is_some(),
    };
    let io = OwnedIo {
        run,
        health,
        state_pub,
        loop_pub,
    };
    let (edge, io, outcome) = match impairment {
        None if args.period_on_receive => on_receive::run(edge, io, flags, &hook),
        _ => run_on_thread(edge, io, &flags, impairment.map(ImpairedNetwork::new)),
    };
    let OwnedIo {
        mut run,
        mut health,
        loop_pub,
        ..
    } = io;
    if outcome.is_err() {
        health.publish(NodeState::Stopping, None);
    }
    outcome?;
    run.flush_window(&loop_pub);
    if let Some(r) = run.record.take() {
        r.finish()?;
    }
    let mut summary = run.summary;
    summary.commands_overflowed = overflowed.load(Ordering::Relaxed);
    summary.setpoints_outside_travel = edge.edge.simulation().setpoints_outside_travel();
    summary.round_trip = percentiles(&run.rtt);
    summary.controller_residence = percentiles(&run.residence);
    summary.fmu_step = edge.edge.simulation().fmu_step_times().map(percentiles);
    health.publish(NodeState::Stopping, None);
    Ok(summary)
}

/// The loop on the crane's own thread ([`matrix::run`]): real time, an
/// impaired network, or lockstep without `--period-on-receive`.
fn run_on_thread(
    mut edge: SimEdge,
    mut owned: OwnedIo,
    flags: &LoopFlags,
    network: Option<ImpairedNetwork>,
) -> (SimEdge, OwnedIo, anyhow::Result<()>) {
    let report = matrix::run(&mut edge, flags, network, &mut owned.io());
    let outcome = report.map(|r| r.map_or((), |r| take_report(&mut owned.run, r)));
    (edge, owned, outcome)
}

/// The simulated crane as the loop matrix drives it. `stepped`: in real
/// time and behind impaired links a command acts from the physics step it
/// arrives in; in direct lockstep from the period's start, as in the
/// in-process run.
struct SimEdge {
    edge: DirectEdge,
    rx: Receiver<Payload>,
    stepped: bool,
}

impl Steps for SimEdge {
    type Error = anyhow::Error;

    fn offer(&mut self, cmd: &protocol::ActuatorCommand) -> plant_edge::acceptance::Verdict {
        self.edge.offer(cmd)
    }

    fn steps_per_period(&self) -> u32 {
        self.edge.simulation().substeps()
    }

    fn next_step_ns(&self) -> Option<u64> {
        self.edge.next_step_ns()
    }

    fn step(&mut self) -> anyhow::Result<()> {
        Ok(self.edge.step()?)
    }
}

impl LoopEdge for SimEdge {
    fn sample(
        &mut self,
        _k: u64,
        previous: &PeriodOutcome,
        _io: &mut EdgeIo<'_, '_>,
    ) -> anyhow::Result<Taken> {
        let mut sample = self.edge.state_sample(0);
        sample
            .status
            .set(StatusBits::DEADLINE_MISSED, previous.missed);
        Ok(Taken {
            sample: Some(sample),
            watchdog_tripped: false,
        })
    }

    fn next_payload(
        &mut self,
        until: Instant,
        _io: &mut EdgeIo<'_, '_>,
    ) -> anyhow::Result<Option<Payload>> {
        match self
            .rx
            .recv_timeout(until.saturating_duration_since(Instant::now()))
        {
            Ok(payload) => Ok(Some(payload)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => bail!("the command subscription closed"),
        }
    }

    fn advance(
        &mut self,
        k: u64,
        _outcome: &PeriodOutcome,
        _io: &mut EdgeIo<'_, '_>,
    ) -> anyhow::Result<bool> {
        let tick = match self.stepped {
            true => self.edge.finish_steps(),
            false => self.edge.advance(),
        };
        let tick = tick.with_context(|| format!("simulating period {k}"))?;
        Ok(tick.watchdog_tripped)
    }

    fn period_ns(&self) -> u64 {
        self.edge.simulation().period_ns()
    }
}

/// Under `[impairment]` the gate's verdicts are counted by the links'
/// report: the summary takes them from there.
fn take_report(run: &mut Accounting, report: plant_edge::impairment::ImpairmentReport) {
    run.summary.commands_accepted = report.accepted;
    run.summary.commands_rejected = report.rejected.values().sum();
    run.summary.commands_rejected_by_reason = report.rejected.clone();
    run.summary.commands_clamped = report.clamped;
    run.summary.impairment = Some(report);
}
