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
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use net::zenoh::pubsub::Publisher;
use net::zenoh::Wait;
use net::{percentiles, Flow, ZenohArgs};
use protocol::record::{RecordClock, RecordWriter, RunHeader};
use protocol::{keys, CraneId, NodeState, Role, StatusBits};

use net::health::Health;
use plant_edge::service::{wait_handling, Accounting, CommandInbox};

use crate::config::PlantScenario;
use crate::edge::DirectEdge;
use crate::impaired::ImpairedEdge;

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
            .map(|(crane, record)| {
                let (session, text, scenario) = (&session, &text, &scenario);
                std::thread::Builder::new()
                    .name(format!("plant-{crane}"))
                    .spawn_scoped(scope, move || {
                        net::systemd::realtime_thread_or_warn(
                            args.realtime_priority,
                            args.loop_cpus.as_ref(),
                            &format!("the plant's loop of crane {crane}"),
                        );
                        serve_crane(args, session, text, scenario, *crane, record)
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
    crane: CraneId,
    record: Option<PathBuf>,
) -> anyhow::Result<ServeSummary> {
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

    // Zenoh's receive thread -> the plant loop. The callback never blocks.
    let CommandInbox {
        subscriber: _commands,
        rx,
        overflowed,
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

    let mut edge = DirectEdge::new(scenario, crane);
    if !args.realtime {
        edge = edge.with_status(StatusBits::LOCKSTEP);
    }
    let mut run = Accounting::new(crane, record);
    let impairment = scenario.impairment.as_ref().filter(|l| !l.is_perfect());
    let cx = LoopContext {
        args,
        scenario,
        rx: &rx,
        state_pub: &state_pub,
        loop_pub: &loop_pub,
        health: &mut health,
        run: &mut run,
    };
    let outcome = if let (Some(link), true) = (impairment, args.realtime) {
        realtime_impaired_loop(cx, &mut edge, link).map(|report| take_report(&mut run, report))
    } else if let Some(link) = impairment {
        impaired_lockstep_loop(cx, edge.clone(), link).map(|report| take_report(&mut run, report))
    } else if args.realtime {
        realtime_loop(cx, &mut edge)
    } else {
        lockstep_loop(cx, &mut edge)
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

/// What every serve loop works with: its flags and scenario, the command
/// channel, the publishers, the health reporter and the run's accounting.
struct LoopContext<'a, 'z> {
    args: &'a ServeArgs,
    scenario: &'a PlantScenario,
    rx: &'a Receiver<(Vec<u8>, u64)>,
    state_pub: &'a Publisher<'z>,
    loop_pub: &'a Publisher<'z>,
    health: &'a mut Health<'z>,
    run: &'a mut Accounting,
}

/// The edge's current sample, flagged when the last deadline was missed.
fn sample_of(edge: &DirectEdge, missed_last: bool) -> protocol::StateSample {
    let mut sample = edge.state_sample(0);
    sample.status.set(StatusBits::DEADLINE_MISSED, missed_last);
    sample
}

/// Lockstep: publish sample k, wait for the command answering it (up to the
/// deadline), then one period of physics.
fn lockstep_loop(cx: LoopContext<'_, '_>, edge: &mut DirectEdge) -> anyhow::Result<()> {
    let LoopContext {
        args,
        scenario,
        rx,
        state_pub,
        loop_pub,
        health,
        run,
    } = cx;
    let deadline = Duration::from_millis(args.deadline_ms);
    let samples = scenario.sample_count();
    let started = Instant::now();
    let mut missed_last = false;
    for k in 0..=samples {
        run.publish(sample_of(edge, missed_last), state_pub)?;
        if k == samples {
            break;
        }
        let until = Instant::now() + deadline;
        let mut answered = false;
        while !answered {
            match rx.recv_timeout(until.saturating_duration_since(Instant::now())) {
                Ok((bytes, received)) => {
                    let answers = run.command(&bytes, received, health, |c| edge.offer(c))?;
                    answered = answers.answers() == Some(k);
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
            run.tripped(run.summary.crane_id, k, health);
        }
        run.maybe_report(k + 1, loop_pub);
    }
    run.summary.loop_wall_s = started.elapsed().as_secs_f64();
    Ok(())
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

/// Lockstep behind `[impairment]` ([`ImpairedEdge`]): each state the
/// impaired link delivers (at its simulated instant) is published and its
/// answer waited for, up to the deadline; the answer then crosses the
/// command link and meets the gate when simulated time says. The
/// controller sees the states the in-process run's controller sees, at the
/// same instants, so the two runs agree bit for bit.
fn impaired_lockstep_loop(
    cx: LoopContext<'_, '_>,
    edge: DirectEdge,
    link: &plant_edge::impairment::LinkImpairment,
) -> anyhow::Result<plant_edge::impairment::ImpairmentReport> {
    let LoopContext {
        args,
        scenario,
        rx,
        state_pub,
        loop_pub,
        health,
        run,
    } = cx;
    let deadline = Duration::from_millis(args.deadline_ms);
    let samples = scenario.sample_count();
    let mut edge = ImpairedEdge::new(edge, link);
    let started = Instant::now();
    for k in 0..samples {
        let tick = edge
            .period(
                |state| -> anyhow::Result<Option<protocol::ActuatorCommand>> {
                    run.publish(*state, state_pub)?;
                    let until = Instant::now() + deadline;
                    loop {
                        match rx.recv_timeout(until.saturating_duration_since(Instant::now())) {
                            Ok((bytes, received)) => match run.arrived(&bytes, received)? {
                                Some(cmd) if cmd.answers_state_seq == state.seq => {
                                    return Ok(Some(cmd))
                                }
                                // An answer after its deadline, or not a
                                // command: counted, not waited for.
                                _ => {}
                            },
                            Err(RecvTimeoutError::Timeout) => {
                                run.missed(state.seq, args.give_up_after_s, health)?;
                                return Ok(None);
                            }
                            Err(RecvTimeoutError::Disconnected) => {
                                bail!("the command subscription closed")
                            }
                        }
                    }
                },
            )
            .with_context(|| format!("period {k}"))?;
        if tick.watchdog_tripped {
            run.tripped(run.summary.crane_id, k, health);
        }
        run.maybe_report(k + 1, loop_pub);
    }
    // The last sample, as the unimpaired loop ends: published, not waited
    // for.
    run.publish(edge.edge().state_sample(0), state_pub)?;
    run.summary.loop_wall_s = started.elapsed().as_secs_f64();
    Ok(edge.report())
}

/// Real time behind `[impairment]`: the links run on the plant's simulated
/// clock, which the wall clock paces (sample k at t_k, physics step i at
/// t_k + i h). Each sample enters the state link when taken and is
/// published at the instant the link delivers it; each command that
/// arrives enters the command link at the instant it arrived and meets the
/// gate at the first physics step at or after its delivery (the gate, like
/// the physics, is stepped). A period whose gate accepted no command is a missed
/// deadline. Seeded like the lockstep path, but the arrival times are the
/// network's, so a real-time run does not repeat exactly. Which delivered
/// state a command answers is the gate's business here, so the report's
/// answered count stays 0; its unanswered count is the stale copies
/// (duplicates, overtaken states), published all the same, that the
/// controller's seq filter drops.
fn realtime_impaired_loop(
    cx: LoopContext<'_, '_>,
    edge: &mut DirectEdge,
    link: &plant_edge::impairment::LinkImpairment,
) -> anyhow::Result<plant_edge::impairment::ImpairmentReport> {
    let LoopContext {
        args,
        scenario,
        rx,
        state_pub,
        loop_pub,
        health,
        run,
    } = cx;
    use plant_edge::impairment::ImpairedNetwork;
    let samples = scenario.sample_count();
    let period = Duration::from_nanos(edge.simulation().period_ns());
    let substeps = edge.simulation().substeps();
    let step = period / substeps;
    let step_ns = edge.simulation().period_ns() / u64::from(substeps);
    let spin = Duration::from_micros(args.spin_us);
    let mut net = ImpairedNetwork::new(link);
    let start = Instant::now() + Duration::from_millis(10);
    for k in 0..=samples {
        let due = start + period * (k as u32);
        let t0 = edge.simulation().sample().sample_time_ns;
        // The simulated instant of a wall-clock one (t0 at `due`): a command
        // enters the link when it arrived, a state is published when due,
        // not at the next physics step (which only the gate waits for).
        let sim_ns = |at: Instant| match at.checked_duration_since(due) {
            Some(after) => t0 + after.as_nanos() as u64,
            None => t0.saturating_sub(due.duration_since(at).as_nanos() as u64),
        };
        let wall = |ns: u64| due + Duration::from_nanos(ns.saturating_sub(t0));
        wait_handling(due, spin, rx, |bytes, received| {
            if let Some(cmd) = run.arrived(&bytes, received)? {
                net.send_command(sim_ns(Instant::now()).min(t0), cmd);
            }
            Ok(())
        })?;
        if Instant::now() > due + step {
            run.summary.overruns += 1;
        }
        net.send_state(t0, sample_of(edge, false));
        for delivered in net.deliver_states(t0) {
            run.publish(delivered.state, state_pub)?;
        }
        if k == samples {
            break;
        }
        let mut accepted_now = 0u64;
        let mut failure = None;
        let tick = edge.advance_live(|i, gate, latest| {
            if failure.is_some() {
                return;
            }
            let now = t0 + u64::from(i) * step_ns;
            if i > 0 {
                // Each state due before this step at its instant, then the
                // step itself; what arrives meanwhile enters the link.
                loop {
                    let next = net.next_state_due_ns().filter(|d| *d < now).unwrap_or(now);
                    let waited =
                        wait_handling(wall(next), Duration::ZERO, rx, |bytes, received| {
                            if let Some(cmd) = run.arrived(&bytes, received)? {
                                net.send_command(sim_ns(Instant::now()).min(next), cmd);
                            }
                            Ok(())
                        })
                        .and_then(|()| {
                            for delivered in net.deliver_states(next) {
                                run.publish(delivered.state, state_pub)?;
                            }
                            Ok(())
                        });
                    if let Err(e) = waited {
                        failure = Some(e);
                        return;
                    }
                    if next == now {
                        break;
                    }
                }
            }
            for command in net.deliver_commands(now) {
                accepted_now += u64::from(net.count_offer(gate.offer(&command, latest)));
            }
        });
        if let Some(e) = failure {
            return Err(e);
        }
        let tick = tick.with_context(|| format!("simulating period {k}"))?;
        if accepted_now == 0 {
            run.missed(k, args.give_up_after_s, health)?;
        }
        if tick.watchdog_tripped {
            run.tripped(run.summary.crane_id, k, health);
        }
        run.maybe_report(k + 1, loop_pub);
    }
    run.summary.loop_wall_s = start.elapsed().as_secs_f64();
    Ok(net.report())
}

/// Real time: samples published on the wall clock's period; physics stepped
/// on the wall clock too, each command taking effect at the first physics
/// step after it arrives; a command not arrived when the next sample is due
/// is a missed deadline, and the plant holds the last accepted command.
fn realtime_loop(cx: LoopContext<'_, '_>, edge: &mut DirectEdge) -> anyhow::Result<()> {
    let LoopContext {
        args,
        scenario,
        rx,
        state_pub,
        loop_pub,
        health,
        run,
    } = cx;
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
            answered |= answers.answers() == Some(k.wrapping_sub(1));
            Ok(())
        })?;
        if k > 0 && !(answered_previous || answered) {
            run.missed(k - 1, args.give_up_after_s, health)?;
        }
        if Instant::now() > due + step {
            run.summary.overruns += 1;
        }
        let missed = k > 0 && !(answered_previous || answered);
        run.publish(sample_of(edge, missed), state_pub)?;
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
                answered_now |= answers.answers() == Some(k);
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
            run.tripped(run.summary.crane_id, k, health);
        }
        answered_previous = answered_now;
        run.maybe_report(k + 1, loop_pub);
    }
    run.summary.loop_wall_s = start.elapsed().as_secs_f64();
    Ok(())
}
