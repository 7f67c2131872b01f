//! `rtg-plant-sim serve`: the simulated crane as a Zenoh service, in
//! lockstep.
//!
//! The plant publishes sample k on `rtg/<crane>/state` and waits for the
//! command that answers it on `rtg/<crane>/cmd`, up to a deadline. Every
//! command that arrives goes through protocol's acceptance gate (via
//! [`DirectEdge`]), exactly as in the in-process harness, so a lockstep run
//! reproduces the in-process run bit for bit. A missed deadline holds the
//! last accepted command, is counted, and makes the run non-deterministic
//! (reported); after `watchdog_periods` misses the gate's watchdog ramps the
//! trolleys to zero and a fault is published.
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
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, TryRecvError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use hdrhistogram::Histogram;
use net::zenoh::pubsub::Publisher;
use net::zenoh::Wait;
use net::{latency_histogram as histogram, percentiles, Flow, ZenohArgs};
use protocol::record::{RecordClock, RecordWriter, RunHeader};
use protocol::{
    decode, encode, keys, ActuatorCommand, CraneId, Fault, FaultCode, HealthEvent, LoopTelemetry,
    NodeRef, NodeState, Percentiles, Role, StatusBits,
};
use serde::Serialize;

use crate::config::PlantScenario;
use crate::edge::DirectEdge;

/// `rtg-plant-sim serve` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// The crane id this plant answers to (the `<crane>` of its keys).
    #[arg(long)]
    pub crane: CraneId,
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
    /// Write the run record here.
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
    /// Zenoh flags.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// What a served run did, printed as one JSON line at the end.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct ServeSummary {
    /// The crane.
    pub crane_id: CraneId,
    /// State samples published.
    pub samples: u64,
    /// Commands accepted by the gate.
    pub commands_accepted: u64,
    /// Commands refused by the gate (wrong crane, stale, out of order, ...).
    pub commands_rejected: u64,
    /// Payloads on the command key that did not decode.
    pub commands_malformed: u64,
    /// Payloads dropped because the command channel was full.
    pub commands_overflowed: u64,
    /// Samples whose command missed the deadline.
    pub missed_deadlines: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
    /// No deadline was missed: the run equals the in-process one.
    pub deterministic: bool,
    /// State published -> answering command received, ns.
    pub round_trip: Percentiles,
    /// The controller's residence per accepted command, ns.
    pub controller_residence: Percentiles,
    /// Wall time from the first sample published to the last, s.
    pub loop_wall_s: f64,
    /// Real time: samples published more than one physics step late.
    pub overruns: u64,
}

struct Health<'a> {
    publisher: Publisher<'a>,
    crane_id: CraneId,
    seq: u64,
    config_hash: u64,
}

impl Health<'_> {
    fn publish(&mut self, state: NodeState, fault: Option<Fault>) {
        let event = HealthEvent {
            crane_id: self.crane_id,
            seq: self.seq,
            time_unix_ns: protocol::unix_now_ns(),
            node: NodeRef {
                role: Role::PlantSim,
                canopen_node_id: None,
            },
            state,
            fault,
            version: env!("CARGO_PKG_VERSION").to_owned(),
            config_hash: self.config_hash,
        };
        self.seq += 1;
        if let Err(e) = self.publisher.put(encode(&event)).wait() {
            tracing::warn!(error = %e, "health event not published");
        }
    }
}

/// Runs the scenario as a Zenoh service until its last sample.
pub fn serve(args: &ServeArgs) -> anyhow::Result<ServeSummary> {
    let text = std::fs::read_to_string(&args.scenario)
        .with_context(|| format!("reading scenario {}", args.scenario.display()))?;
    let scenario = PlantScenario::from_toml_str(&text)
        .with_context(|| format!("in scenario {}", args.scenario.display()))?;
    if !(args.give_up_after_s > 0.0 && args.ready_timeout_s > 0.0) {
        bail!("--give-up-after-s and --ready-timeout-s must be positive");
    }
    let crane = args.crane;
    let session = net::open(&args.zenoh).context("opening the Zenoh session")?;
    let state_pub = net::publisher(&session, keys::state(crane), Flow::Loop)?;
    let loop_pub = net::publisher(&session, keys::loop_telemetry(crane), Flow::Telemetry)?;
    let mut health = Health {
        publisher: net::publisher(&session, keys::health(crane), Flow::Event)?,
        crane_id: crane,
        seq: 0,
        config_hash: protocol::config_hash(text.as_bytes()),
    };
    let _token = session
        .liveliness()
        .declare_token(keys::alive(crane, "plant-sim"))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the liveliness token: {e}"))?;

    // Zenoh's receive thread -> the plant loop. The callback never blocks.
    let (tx, rx) = sync_channel::<(Vec<u8>, u64)>(4096);
    let overflowed = Arc::new(AtomicU64::new(0));
    let overflow_count = overflowed.clone();
    let _commands = session
        .declare_subscriber(keys::command(crane))
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes().into_owned();
            if tx.try_send((bytes, protocol::unix_now_ns())).is_err() {
                overflow_count.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to commands: {e}"))?;

    health.publish(NodeState::Starting, None);
    // Readiness: the controller's liveliness token (its hello: not a
    // monitor's or a test's subscriber), then its state subscriber known
    // here, so that sample 0 reaches it.
    let ready = Duration::from_secs_f64(args.ready_timeout_s);
    net::wait_for_liveliness(&session, &keys::alive(crane, "controller"), ready)
        .context("waiting for a controller")?;
    net::wait_for_subscriber(&state_pub, ready)
        .context("waiting for the controller's subscription")?;
    health.publish(NodeState::Running, None);
    tracing::info!(crane, scenario = %args.scenario.display(), "controller found, running in lockstep");

    let record = match &args.record {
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

    let mut edge = DirectEdge::new(&scenario, crane);
    if !args.realtime {
        edge = edge.with_status(StatusBits::LOCKSTEP);
    }
    let mut run = Accounting::new(crane, record);
    let outcome = if args.realtime {
        realtime_loop(
            args,
            &scenario,
            &mut edge,
            &rx,
            &state_pub,
            &loop_pub,
            &mut health,
            &mut run,
        )
    } else {
        lockstep_loop(
            args,
            &scenario,
            &mut edge,
            &rx,
            &state_pub,
            &loop_pub,
            &mut health,
            &mut run,
        )
    };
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
    summary.round_trip = percentiles(&run.rtt);
    summary.controller_residence = percentiles(&run.residence);
    health.publish(NodeState::Stopping, None);
    Ok(summary)
}

/// Everything a run counts and records, shared by both clocks.
struct Accounting {
    summary: ServeSummary,
    record: Option<RecordWriter<BufWriter<File>>>,
    rtt: Histogram<u64>,
    residence: Histogram<u64>,
    window_rtt: Histogram<u64>,
    window_residence: Histogram<u64>,
    window: (u32, u32, u32, u32), // samples, missed, rejected, malformed
    window_first: u64,
    loop_seq: u64,
    last_report: Instant,
    last_accepted: Instant,
    published: [(u64, Option<Instant>); 8],
}

impl Accounting {
    fn new(crane_id: CraneId, record: Option<RecordWriter<BufWriter<File>>>) -> Self {
        Accounting {
            summary: ServeSummary {
                crane_id,
                samples: 0,
                commands_accepted: 0,
                commands_rejected: 0,
                commands_malformed: 0,
                commands_overflowed: 0,
                missed_deadlines: 0,
                watchdog_trips: 0,
                deterministic: true,
                round_trip: Percentiles::default(),
                controller_residence: Percentiles::default(),
                loop_wall_s: 0.0,
                overruns: 0,
            },
            record,
            rtt: histogram(),
            residence: histogram(),
            window_rtt: histogram(),
            window_residence: histogram(),
            window: (0, 0, 0, 0),
            window_first: 0,
            loop_seq: 0,
            last_report: Instant::now(),
            last_accepted: Instant::now(),
            published: [(u64::MAX, None); 8],
        }
    }

    /// Publishes (and records) sample k.
    fn publish(
        &mut self,
        edge: &DirectEdge,
        missed_last: bool,
        publisher: &Publisher<'_>,
    ) -> anyhow::Result<()> {
        let mut sample = edge.state_sample(0);
        sample.status.set(StatusBits::DEADLINE_MISSED, missed_last);
        sample.publish_unix_ns = protocol::unix_now_ns();
        let bytes = encode(&sample);
        if let Some(r) = self.record.as_mut() {
            r.append(sample.publish_unix_ns, &bytes)?;
        }
        self.published[(sample.seq % 8) as usize] = (sample.seq, Some(Instant::now()));
        publisher
            .put(bytes)
            .wait()
            .map_err(|e| anyhow::anyhow!("publishing state {}: {e}", sample.seq))?;
        self.summary.samples += 1;
        self.window.0 += 1;
        Ok(())
    }

    /// Handles one payload from the command key through `offer`; returns the
    /// state seq an accepted command answers.
    fn command(
        &mut self,
        bytes: &[u8],
        received_unix_ns: u64,
        health: &mut Health<'_>,
        offer: impl FnOnce(
            &ActuatorCommand,
        )
            -> Result<protocol::acceptance::Accepted, protocol::acceptance::Rejection>,
    ) -> anyhow::Result<Option<u64>> {
        let cmd = match decode::<ActuatorCommand>(bytes) {
            Ok(cmd) => cmd,
            Err(e) => {
                self.summary.commands_malformed += 1;
                self.window.3 += 1;
                tracing::debug!(error = %e, "malformed command ignored");
                return Ok(None);
            }
        };
        match offer(&cmd) {
            Ok(accepted) => {
                if let Some(r) = self.record.as_mut() {
                    r.append(received_unix_ns, bytes)?;
                }
                self.summary.commands_accepted += 1;
                self.last_accepted = Instant::now();
                if let (seq, Some(at)) = self.published[(cmd.answers_state_seq % 8) as usize] {
                    if seq == cmd.answers_state_seq {
                        let ns = at.elapsed().as_nanos() as u64;
                        self.rtt.saturating_record(ns);
                        self.window_rtt.saturating_record(ns);
                    }
                }
                let residence = cmd
                    .publish_unix_ns
                    .saturating_sub(cmd.state_receive_unix_ns);
                self.residence.saturating_record(residence);
                self.window_residence.saturating_record(residence);
                if accepted.resumed {
                    health.publish(
                        NodeState::Running,
                        Some(Fault {
                            code: FaultCode::CommandTimeout,
                            latched: false,
                            active: false,
                        }),
                    );
                }
                Ok(Some(cmd.answers_state_seq))
            }
            Err(rejection) => {
                self.summary.commands_rejected += 1;
                self.window.2 += 1;
                tracing::debug!(%rejection, "command refused");
                Ok(None)
            }
        }
    }

    fn missed(
        &mut self,
        k: u64,
        give_up_after_s: f64,
        health: &mut Health<'_>,
    ) -> anyhow::Result<()> {
        self.summary.missed_deadlines += 1;
        self.summary.deterministic = false;
        self.window.1 += 1;
        if self.last_accepted.elapsed().as_secs_f64() > give_up_after_s {
            health.publish(NodeState::Stopping, None);
            bail!(
                "no accepted command for {:.1} s (sample {k}): giving up",
                self.last_accepted.elapsed().as_secs_f64()
            );
        }
        Ok(())
    }

    fn tripped(&mut self, crane: CraneId, k: u64, health: &mut Health<'_>) {
        self.summary.watchdog_trips += 1;
        tracing::warn!(
            crane,
            sample = k,
            "no valid command for k periods: safe stop"
        );
        health.publish(
            NodeState::SafeStop,
            Some(Fault {
                code: FaultCode::CommandTimeout,
                latched: false,
                active: true,
            }),
        );
    }

    /// Publishes loop telemetry once a second of wall time.
    fn maybe_report(&mut self, next_seq: u64, publisher: &Publisher<'_>) {
        if self.last_report.elapsed() >= Duration::from_secs(1) {
            self.flush_window(publisher);
            self.window_first = next_seq;
        }
    }

    fn flush_window(&mut self, publisher: &Publisher<'_>) {
        let (samples, missed, rejected, malformed) = self.window;
        let msg = LoopTelemetry {
            crane_id: self.summary.crane_id,
            seq: self.loop_seq,
            publish_unix_ns: protocol::unix_now_ns(),
            first_state_seq: self.window_first,
            samples,
            round_trip: percentiles(&self.window_rtt),
            controller_residence: percentiles(&self.window_residence),
            missed_deadlines: missed,
            commands_rejected: rejected,
            commands_malformed: malformed,
        };
        self.loop_seq += 1;
        if let Err(e) = publisher.put(encode(&msg)).wait() {
            tracing::warn!(error = %e, "loop telemetry not published");
        }
        self.window_rtt.reset();
        self.window_residence.reset();
        self.window = (0, 0, 0, 0);
        self.last_report = Instant::now();
    }
}

/// Lockstep: publish sample k, wait for the command answering it (up to the
/// deadline), then one period of physics.
#[allow(clippy::too_many_arguments)]
fn lockstep_loop(
    args: &ServeArgs,
    scenario: &PlantScenario,
    edge: &mut DirectEdge,
    rx: &Receiver<(Vec<u8>, u64)>,
    state_pub: &Publisher<'_>,
    loop_pub: &Publisher<'_>,
    health: &mut Health<'_>,
    run: &mut Accounting,
) -> anyhow::Result<()> {
    let deadline = Duration::from_millis(args.deadline_ms);
    let samples = scenario.sample_count();
    let started = Instant::now();
    let mut missed_last = false;
    for k in 0..=samples {
        run.publish(edge, missed_last, state_pub)?;
        if k == samples {
            break;
        }
        let until = Instant::now() + deadline;
        let mut answered = false;
        while !answered {
            match rx.recv_timeout(until.saturating_duration_since(Instant::now())) {
                Ok((bytes, received)) => {
                    let answers = run.command(&bytes, received, health, |c| edge.offer(c))?;
                    answered = answers == Some(k);
                }
                Err(RecvTimeoutError::Timeout) => break,
                Err(RecvTimeoutError::Disconnected) => bail!("the command subscription closed"),
            }
        }
        missed_last = !answered;
        if !answered {
            run.missed(k, args.give_up_after_s, health)?;
        }
        let tick = edge
            .advance()
            .with_context(|| format!("simulating period {k}"))?;
        if tick.watchdog_tripped {
            run.tripped(args.crane, k, health);
        }
        run.maybe_report(k + 1, loop_pub);
    }
    run.summary.loop_wall_s = started.elapsed().as_secs_f64();
    Ok(())
}

/// Waits until `until`: blocks on the command channel until `spin` before
/// it, handling each command as it arrives, then busy-polls to `until` (a
/// thread woken from sleep at the period boundary would start the period a
/// scheduler tick late).
fn wait_handling(
    until: Instant,
    spin: Duration,
    rx: &Receiver<(Vec<u8>, u64)>,
    mut handle: impl FnMut(Vec<u8>, u64) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let block_until = until.checked_sub(spin).unwrap_or(until);
    loop {
        let now = Instant::now();
        if now >= block_until {
            break;
        }
        match rx.recv_timeout(block_until - now) {
            Ok((bytes, received)) => handle(bytes, received)?,
            Err(RecvTimeoutError::Timeout) => break,
            Err(RecvTimeoutError::Disconnected) => bail!("the command subscription closed"),
        }
    }
    while Instant::now() < until {
        match rx.try_recv() {
            Ok((bytes, received)) => handle(bytes, received)?,
            Err(TryRecvError::Empty) => std::hint::spin_loop(),
            Err(TryRecvError::Disconnected) => bail!("the command subscription closed"),
        }
    }
    Ok(())
}

/// Real time: samples published on the wall clock's period; physics stepped
/// on the wall clock too, each command taking effect at the first physics
/// step after it arrives; a command not arrived when the next sample is due
/// is a missed deadline, and the plant holds the last accepted command.
#[allow(clippy::too_many_arguments)]
fn realtime_loop(
    args: &ServeArgs,
    scenario: &PlantScenario,
    edge: &mut DirectEdge,
    rx: &Receiver<(Vec<u8>, u64)>,
    state_pub: &Publisher<'_>,
    loop_pub: &Publisher<'_>,
    health: &mut Health<'_>,
    run: &mut Accounting,
) -> anyhow::Result<()> {
    let samples = scenario.sample_count();
    let period = Duration::from_nanos(edge.simulation().period_ns());
    let substeps = edge.simulation().substeps();
    let step = period / substeps;
    let spin = Duration::from_micros(args.spin_us);
    let start = Instant::now() + Duration::from_millis(10);
    let mut answered_previous = true;
    for k in 0..=samples {
        let due = start + period * (k as u32);
        let mut answered = false;
        wait_handling(due, spin, rx, |bytes, received| {
            // The newest published sample is k - 1 until k leaves.
            let latest = k.saturating_sub(1);
            let answers = run.command(&bytes, received, health, |c| {
                edge.gate_mut().offer(c, latest)
            })?;
            answered |= answers == Some(k.wrapping_sub(1));
            Ok(())
        })?;
        if k > 0 && !(answered_previous || answered) {
            run.missed(k - 1, args.give_up_after_s, health)?;
        }
        if Instant::now() > due + step {
            run.summary.overruns += 1;
        }
        run.publish(edge, k > 0 && !(answered_previous || answered), state_pub)?;
        if k == samples {
            break;
        }
        // Physics on the wall clock: before each step, take what arrived.
        let mut answered_now = false;
        let mut failure = None;
        let tick = edge.advance_live(|i, gate, latest| {
            if failure.is_some() || i == 0 {
                return;
            }
            let at = due + step * i;
            if let Err(e) = wait_handling(at, Duration::ZERO, rx, |bytes, received| {
                let answers = run.command(&bytes, received, health, |c| gate.offer(c, latest))?;
                answered_now |= answers == Some(k);
                Ok(())
            }) {
                failure = Some(e);
            }
        });
        if let Some(e) = failure {
            return Err(e);
        }
        let tick = tick.with_context(|| format!("simulating period {k}"))?;
        if tick.watchdog_tripped {
            run.tripped(args.crane, k, health);
        }
        answered_previous = answered_now;
        run.maybe_report(k + 1, loop_pub);
    }
    run.summary.loop_wall_s = start.elapsed().as_secs_f64();
    Ok(())
}
