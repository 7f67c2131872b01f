//! `rtg-controller`: the control laws as a Zenoh service, for one crane or
//! many (each with its own law state).
//!
//! Thread layout, per crane:
//! - Zenoh's receive thread runs the state callback, which decodes the
//!   payload (malformed ones are counted and dropped there, so garbage can
//!   never displace a real sample) and puts it into a [`LatestSlot`] (newest
//!   sample wins; an overwritten one is counted, never queued: a stale state
//!   is of no use to a controller);
//! - the crane's control thread waits on the slot, checks the
//!   sample ([`CraneController`]), runs the law, publishes the command at
//!   once, and only then builds and publishes telemetry. Refusals are
//!   counted in atomics; nothing on this path logs or blocks on I/O other
//!   than the command's own put;
//! - with `--law-on-receive` (lockstep), the receive thread runs the
//!   crane's loop itself once its first command is out, and the control
//!   thread only watches it ([`control_thread::OnReceive`]).
//!
//! On restart the controller starts from its configured initial gains, not
//! from its last telemetry: a restart is usually the answer to something
//! having gone wrong, and the adapted gains of the run that went wrong are
//! the last thing to trust; the configured F(0) is the reviewed design. The
//! plant edge's ramp makes the change bumpless at the actuator.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use net::health::Health;
use net::zenoh::pubsub::Publisher;
use net::zenoh::Wait;
use net::{Flow, LatestSlot, ZenohArgs};
use protocol::record::{RecordClock, RecordWriter, RunHeader};
use protocol::{
    decode, encode, keys, CraneId, Fault, FaultCode, NodeState, Percentiles, Role, StateSample,
};
use serde::Serialize;
use std::sync::mpsc::{channel, Sender, TryRecvError};

use crate::config::{ControllerConfig, LawName};
use crate::crane::CraneController;

mod control_thread;
use control_thread::{control_loop, spawn_recorder, CraneLoop, OnReceive, Outputs, RecorderThread};

/// How long a plant must have sent nothing before `--until-plants-leave`
/// asks whether it is gone.
const PLANT_SILENT: Duration = Duration::from_secs(1);

/// How often `--until-plants-leave` asks whether the plants are gone.
const GONE_CHECK_EVERY: Duration = Duration::from_millis(250);

/// How often the controller repeats its health event (version, config
/// hash) for monitors that joined later.
const HEALTH_EVERY: Duration = Duration::from_secs(5);

/// A crane's latest sample and its receive time, from the state callback
/// to the control thread.
type Slot = LatestSlot<(StateSample, u64)>;

/// `rtg-controller` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct ControllerArgs {
    /// A file with the `[controller]` section (a deployment config, or a
    /// scenario file: the other sections are left to their owners).
    #[arg(long)]
    pub config: PathBuf,
    /// The cranes to serve (repeatable; default: the config's `cranes`,
    /// which must agree when both are given).
    #[arg(long = "crane")]
    pub cranes: Vec<CraneId>,
    /// Run this law instead of the file's: none, lqr, adaptive, irl, irl_pi.
    #[arg(long)]
    pub law: Option<String>,
    /// Publish telemetry every this many samples.
    #[arg(long, default_value_t = 10)]
    pub telemetry_every: u64,
    /// Record every command and telemetry message into DIR/crane-<id>.rtgrun
    /// (written by a recorder thread, off the control path).
    #[arg(long, value_name = "DIR")]
    pub record_dir: Option<PathBuf>,
    /// Busy-poll for the next sample from this long before it is due until
    /// this long after, µs (0, the default: block). At low sample rates a
    /// blocked thread is descheduled and pays a wake-up on every sample;
    /// spinning keeps it hot at the cost of a core for 2 x spin per period,
    /// which on a 2-core machine doubled the loop's p99 (BENCHMARKS.md).
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
    /// Run each crane's law on Zenoh's receive thread as its sample
    /// arrives, instead of handing the sample to the crane's control
    /// thread: one thread wake-up less per sample. For lockstep, where
    /// nothing else waits on that thread (lab's launcher passes it there);
    /// in real time the hand-off keeps a slow law off Zenoh's receive
    /// path. The first sample still goes through the control thread,
    /// which waits for the plant's command subscriber.
    #[arg(long)]
    pub law_on_receive: bool,
    /// Exit once every served crane's plant has appeared and gone again
    /// (its liveliness token), as at the end of a simulated run.
    #[arg(long)]
    pub until_plants_leave: bool,
    /// Run each control thread under SCHED_FIFO at this priority (1-99),
    /// and lock the process's memory (mlockall), where the kernel allows
    /// it; refused, it runs with a warning.
    #[arg(long, value_name = "PRIORITY")]
    pub realtime_priority: Option<i32>,
    /// With --realtime-priority or alone: the loop's threads (its
    /// control thread, Zenoh's receive and transmit threads) on these CPUs
    /// (`1`, `0,2`, `2-3`) and every other thread of the process on the
    /// others (docs/realtime.md measures both ways).
    #[arg(long, value_name = "CPUS")]
    pub loop_cpus: Option<net::systemd::CpuList>,
    /// Testing the systemd watchdog: each control loop hangs after this
    /// many commands.
    #[arg(long, hide = true, value_name = "COMMANDS")]
    pub inject_loop_hang_after: Option<u64>,
    /// Zenoh flags.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// What one crane's controller did, printed as a JSON line at exit.
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize, PartialEq, Eq)]
pub struct CraneSummary {
    /// The crane.
    pub crane_id: CraneId,
    /// Samples the law ran on.
    pub samples_used: u64,
    /// Commands published.
    pub commands_sent: u64,
    /// Payloads on the state key that did not decode.
    pub samples_malformed: u64,
    /// Samples refused (wrong crane, out of order, invalid values).
    pub samples_rejected: u64,
    /// Samples overwritten by a newer one before the law took them.
    pub samples_overwritten: u64,
    /// Samples whose dt was not the nominal period.
    pub period_mismatches: u64,
    /// Sample taken from the slot -> command published, ns.
    pub residence: Percentiles,
}

#[derive(Default)]
struct Counters {
    used: AtomicU64,
    sent: AtomicU64,
    malformed: AtomicU64,
    rejected: AtomicU64,
    /// When the control loop last went round, ns since the service's start
    /// (the systemd watchdog is fed only while every loop goes round).
    alive_ns: AtomicU64,
    /// When the last sample was taken, ns since the service's start.
    sample_ns: AtomicU64,
    /// Samples the controller refused since it last used one.
    refused_in_a_row: AtomicU64,
}

/// Nominal periods without a sample after which the controller reports its
/// plant lost (a health event from the controller with an active NodeLost
/// fault). 2.5: past one late sample's jitter, and with the main thread's
/// 5 ms polling the report leaves within 3 periods of the first missing
/// sample's due time.
const PLANT_LOST_PERIODS: f64 = 2.5;

/// Samples refused in a row after which the controller reports that it
/// cannot use its plant's state (an active StateRefused fault). 3: one
/// sample refused is a glitch the loop rides through (the plant holds the
/// last command, its watchdog allows k = 3 periods); three in a row, and
/// the plant's watchdog is stopping the trolleys, so the operator must
/// learn why. Found by the million-payload run: a rogue's commands pumped
/// the paper model's twist past pi/2, and the controller, refusing every
/// real sample from then on, was blind without saying so.
const REFUSED_FAULT_SAMPLES: u64 = 3;

/// How long a control loop may go without a round before the service
/// stops feeding the systemd watchdog. A loop waits at most 100 ms for a
/// sample, so this is ten missed rounds.
const LOOP_STALL: Duration = Duration::from_secs(1);

/// The cranes to serve: the command line's, or the config's; both given,
/// they must be the same, since a controller serving another crane than
/// its deployment config was written for is a mistake to catch before
/// anything moves.
pub fn served_cranes(cli: &[CraneId], config: &[CraneId]) -> anyhow::Result<Vec<CraneId>> {
    let mut a = cli.to_vec();
    let mut b = config.to_vec();
    a.sort_unstable();
    b.sort_unstable();
    match (a.is_empty(), b.is_empty()) {
        (true, true) => bail!("no crane to serve: give --crane or the config's `cranes`"),
        (false, false) if a != b => bail!(
            "crane id mismatch: --crane {cli:?}, but the config's `cranes` is {config:?}; nothing was started"
        ),
        (false, _) => Ok(cli.to_vec()),
        (true, false) => Ok(config.to_vec()),
    }
}

/// Reads `[controller]` from a file, refusing unknown top-level sections.
pub fn load_config(path: &std::path::Path, law: Option<&str>) -> anyhow::Result<ControllerConfig> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| anyhow!("{}: not valid TOML: {e}", path.display()))?;
    protocol::sections::check_sections(table.keys().map(String::as_str))
        .with_context(|| format!("in {}", path.display()))?;
    let mut config =
        ControllerConfig::from_table(&table).with_context(|| format!("in {}", path.display()))?;
    if let Some(key) = law {
        config.law = LawName::from_key(key).ok_or_else(|| {
            anyhow!(
                "--law {key}: unknown; choose one of {}",
                LawName::ALL.map(|l| l.key()).join(", ")
            )
        })?;
    }
    Ok(config)
}

/// Serves the cranes until stopped (Ctrl-C / SIGTERM) or, with
/// `--until-plants-leave`, until their plants are gone.
pub fn run(args: &ControllerArgs) -> anyhow::Result<Vec<CraneSummary>> {
    let config = load_config(&args.config, args.law.as_deref())?;
    let cranes = served_cranes(&args.cranes, &config.cranes)?;
    let text = std::fs::read(&args.config)?;
    let config_hash = protocol::config_hash(&text);
    let zenoh_config = args.zenoh.to_config().context("the Zenoh config")?;
    // Before the session, so its runtime's threads are locked as they start.
    net::systemd::lock_memory_or_warn(args.realtime_priority.is_some(), "the controller");
    let epoch = Instant::now();
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second install (several runs in one process, as in tests) is
        // refused by ctrlc; the first handler still sets its own flag, so
        // only a standalone process relies on it.
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
    }
    let session = net::open_config(zenoh_config).context("opening the Zenoh session")?;
    // The sample and the command pass through Zenoh's receive and
    // transmit threads: at the loop's priority too, or a loaded IPC starves
    // them (docs/realtime.md).
    net::systemd::loop_threads_or_warn(
        args.realtime_priority,
        args.loop_cpus.as_ref(),
        "the controller",
    );
    let mut workers = Vec::new();
    let mut subscriptions = Vec::new();
    let mut slots = Vec::new();
    let mut all_counters: Vec<(CraneId, Arc<Counters>)> = Vec::new();
    let mut health = Vec::new();
    for &crane in &cranes {
        // The law first (its design and certification take a while in a
        // debug build): the subscription and the liveliness token below
        // tell the plant to start, and a plant that starts before the
        // law is ready trips its watchdog.
        let controller = CraneController::new(crane, &config)
            .with_context(|| format!("designing the law for crane {crane}"))?;
        let slot = Arc::new(LatestSlot::<(StateSample, u64)>::new());
        let counters = Arc::new(Counters::default());
        let on_receive = args.law_on_receive.then(|| Arc::new(OnReceive::default()));
        all_counters.push((crane, counters.clone()));
        subscriptions.push(subscribe_state(
            &session,
            crane,
            (slot.clone(), on_receive.clone()),
            counters.clone(),
        )?);
        let (worker, recorder_thread, crane_health) = start_crane(
            args,
            &config,
            &session,
            (crane, controller),
            (slot.clone(), counters, on_receive),
            config_hash,
            (epoch, stop.clone()),
        )?;
        health.push(crane_health);
        workers.push((crane, worker, slot.clone(), recorder_thread));
        slots.push(slot);
    }
    tracing::info!(
        ?cranes,
        law = config.law.key(),
        config_hash,
        "controller running"
    );
    for h in &mut health {
        h.publish(NodeState::Running, None);
    }
    net::systemd::ready(&format!(
        "serving cranes {cranes:?} with {}",
        config.law.key()
    ));
    let mut watchdog = net::systemd::Watchdog::from_env();
    let mut stall_reported = false;
    let mut last_gone_check = Instant::now();
    let mut last_health = Instant::now();
    // The main thread only watches: the stop flag, and once a second the
    // refusal counters, which it turns into warnings (logging never runs on
    // a control thread).
    let mut reported = vec![(0u64, 0u64); all_counters.len()];
    let mut last_report = Instant::now();
    // A plant that falls silent is reported within PLANT_LOST_PERIODS of
    // its last sample (watch_plant).
    let plant_lost_ns = (PLANT_LOST_PERIODS * config.nominal_period_s * 1e9) as u64;
    let mut watched = vec![Watched::default(); all_counters.len()];
    while !stop.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(5));
        let now_ns = epoch.elapsed().as_nanos() as u64;
        for ((i, (crane, c)), h) in all_counters.iter().enumerate().zip(health.iter_mut()) {
            watch_plant(*crane, c, h, now_ns, plant_lost_ns, &mut watched[i]);
        }
        let stalled = all_counters.iter().find(|(_, c)| {
            now_ns.saturating_sub(c.alive_ns.load(Ordering::Relaxed)) > LOOP_STALL.as_nanos() as u64
        });
        match stalled {
            None => {
                watchdog.feed();
                stall_reported = false;
            }
            Some((crane, _)) if watchdog.enabled() && !stall_reported => {
                tracing::error!(
                    crane,
                    "a control loop is stalled: the systemd watchdog is no longer fed"
                );
                stall_reported = true;
            }
            Some(_) => {}
        }
        if args.until_plants_leave && last_gone_check.elapsed() >= GONE_CHECK_EVERY {
            last_gone_check = Instant::now();
            if plants_gone(&session, &all_counters, epoch) {
                // The control threads stop on the flag, not on the break.
                stop.store(true, Ordering::SeqCst);
                break;
            }
        }
        // A monitor that joins later learns what runs here within seconds.
        if last_health.elapsed() >= HEALTH_EVERY {
            last_health = Instant::now();
            for h in &mut health {
                h.publish(NodeState::Running, None);
            }
        }
        if last_report.elapsed() >= Duration::from_secs(1) {
            last_report = Instant::now();
            report_ignored(&all_counters, &mut reported);
        }
    }
    net::systemd::stopping();
    for h in &mut health {
        h.publish(NodeState::Stopping, None);
    }
    for s in &slots {
        s.close();
    }
    let summaries = join_workers(workers)?;
    drop(subscriptions);
    session
        .close()
        .wait()
        .map_err(|e| anyhow!("closing the session: {e}"))?;
    Ok(summaries)
}

/// A crane's control thread (`crane-N`, at the loop's priority) with its
/// liveliness token (the plant's signal to start), its command, telemetry
/// and health publishers and its recorder; the law is designed before,
/// since a plant that starts before the law is ready trips its watchdog.
fn start_crane<'s>(
    args: &ControllerArgs,
    config: &ControllerConfig,
    session: &'s net::zenoh::Session,
    (crane, controller): (CraneId, CraneController),
    (slot, counters, on_receive): (Arc<Slot>, Arc<Counters>, Option<Arc<OnReceive>>),
    config_hash: u64,
    (epoch, stop): (Instant, Arc<AtomicBool>),
) -> anyhow::Result<(
    std::thread::JoinHandle<anyhow::Result<CraneSummary>>,
    Option<RecorderThread>,
    Health<'s>,
)> {
    let token = session
        .liveliness()
        .declare_token(keys::alive(crane, "controller"))
        .wait()
        .map_err(|e| anyhow!("declaring the liveliness token: {e}"))?;
    let command_pub = net::publisher(session, keys::command(crane), Flow::Loop)?;
    let telemetry_pub = net::publisher(session, keys::telemetry(crane), Flow::Telemetry)?;
    let health = Health::new(
        net::publisher(session, keys::health(crane), Flow::Event)?,
        crane,
        Role::Controller,
        config_hash,
    );
    let (recorder, recorder_thread) = match &args.record_dir {
        Some(dir) => {
            let (tx, thread) = spawn_recorder(dir, crane, config)?;
            (Some(tx), Some(thread))
        }
        None => (None, None),
    };
    let every = args.telemetry_every.max(1);
    let spin_us = args.spin_us;
    let period_s = config.nominal_period_s;
    let realtime_priority = args.realtime_priority;
    let loop_cpus = args.loop_cpus.clone();
    let hang_after = args.inject_loop_hang_after;
    let worker = std::thread::Builder::new()
        .name(format!("crane-{crane}"))
        .spawn(move || {
            let _token = token;
            net::systemd::realtime_thread_or_warn(
                realtime_priority,
                loop_cpus.as_ref(),
                &format!("crane {crane}'s control loop"),
            );
            let outputs = Outputs {
                command: command_pub,
                telemetry: telemetry_pub,
                recorder,
                telemetry_every: every,
                spin: Duration::from_micros(spin_us),
                period: Duration::from_secs_f64(period_s),
                epoch,
                hang_after,
            };
            let crane_loop = CraneLoop::new(crane, controller, outputs, counters);
            control_loop(crane_loop, &slot, on_receive.as_deref(), &stop)
        })
        .context("spawning a control thread")?;
    Ok((worker, recorder_thread, health))
}

/// The crane's state samples into its slot, from Zenoh's receive thread
/// (with `--law-on-receive`, once the loop runs there, into its loop).
/// Decoding there (about 50 ns) keeps garbage out of the slot: a malformed
/// payload never displaces a real sample. Samples for another crane, or
/// not newer than the newest one seen, are refused there for the same
/// reason; a stream that stays behind the newest seq for
/// RESYNC_AFTER_SAMPLES samples is followed (see there).
fn subscribe_state(
    session: &net::zenoh::Session,
    crane: CraneId,
    (slot, on_receive): (Arc<Slot>, Option<Arc<OnReceive>>),
    counters: Arc<Counters>,
) -> anyhow::Result<net::zenoh::pubsub::Subscriber<()>> {
    // Zenoh may call back from one receive thread per link at once: the
    // lock is held for a few comparisons.
    let filter = std::sync::Mutex::new(crate::crane::StateFilter::default());
    session
        .declare_subscriber(keys::state(crane))
        .callback(move |sample| {
            let received = protocol::unix_now_ns();
            match decode::<StateSample>(&sample.payload().to_bytes()) {
                Ok(state) if state.crane_id == crane => {
                    let admitted = filter
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .admit(state.seq);
                    let taken = || {
                        on_receive
                            .as_ref()
                            .is_some_and(|r| r.take(&state, received))
                    };
                    if admitted && !taken() {
                        slot.put((state, received))
                    } else if !admitted {
                        counters.rejected.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Ok(_) => {
                    counters.rejected.fetch_add(1, Ordering::Relaxed);
                }
                Err(_) => {
                    counters.malformed.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
        .wait()
        .map_err(|e| anyhow!("subscribing to {}: {e}", keys::state(crane)))
}

/// What the main thread last said of a crane's plant.
#[derive(Clone, Copy, Default)]
struct Watched {
    /// Reported lost (no sample for PLANT_LOST_PERIODS).
    plant_lost: bool,
    /// Reported refusing (REFUSED_FAULT_SAMPLES in a row refused).
    state_refused: bool,
}

/// A crane's plant as the main thread watches it: lost when it sent no
/// sample for PLANT_LOST_PERIODS (the control loop only commands on
/// samples, so it has stopped commanding already), refusing when the
/// last REFUSED_FAULT_SAMPLES were all refused; each change is logged and
/// said in a health event, and its end clears the fault.
fn watch_plant(
    crane: CraneId,
    c: &Counters,
    h: &mut Health<'_>,
    now_ns: u64,
    plant_lost_ns: u64,
    watched: &mut Watched,
) {
    let last = c.sample_ns.load(Ordering::Relaxed);
    let lost = last > 0 && now_ns.saturating_sub(last) > plant_lost_ns;
    if lost != watched.plant_lost {
        watched.plant_lost = lost;
        if lost {
            tracing::warn!(
                crane,
                "the plant sent no sample for {PLANT_LOST_PERIODS} periods: lost"
            );
        } else {
            tracing::info!(crane, "the plant's samples are back");
        }
        say_fault(h, FaultCode::NodeLost, lost);
    }
    let refusing = c.refused_in_a_row.load(Ordering::Relaxed) >= REFUSED_FAULT_SAMPLES;
    if refusing != watched.state_refused {
        watched.state_refused = refusing;
        if refusing {
            tracing::error!(
                crane,
                "every sample of the last {REFUSED_FAULT_SAMPLES} refused: not commanding"
            );
        } else {
            tracing::info!(crane, "the plant's samples are used again");
        }
        say_fault(h, FaultCode::StateRefused, refusing);
    }
}

/// A health event from the still running controller: `code` active or
/// cleared (never latched: it ends when its cause does).
fn say_fault(h: &mut Health<'_>, code: FaultCode, active: bool) {
    h.publish(
        NodeState::Running,
        Some(Fault {
            code,
            latched: false,
            active,
        }),
    );
}

/// Once a second, the samples each crane's subscriber ignored since the
/// last report, as warnings (logging never runs on a control thread).
fn report_ignored(all_counters: &[(CraneId, Arc<Counters>)], reported: &mut [(u64, u64)]) {
    for ((crane, c), seen) in all_counters.iter().zip(reported.iter_mut()) {
        let now = (
            c.malformed.load(Ordering::Relaxed),
            c.rejected.load(Ordering::Relaxed),
        );
        if now != *seen {
            tracing::warn!(
                crane,
                malformed = now.0 - seen.0,
                refused = now.1 - seen.1,
                "state samples ignored in the last second"
            );
            *seen = now;
        }
    }
}

/// A crane's control thread, its slot and its recorder thread.
type Worker = (
    CraneId,
    std::thread::JoinHandle<anyhow::Result<CraneSummary>>,
    Arc<LatestSlot<(StateSample, u64)>>,
    Option<RecorderThread>,
);

/// Each crane's summary once its control thread and its recorder are done
/// (the recorder's file complete).
fn join_workers(workers: Vec<Worker>) -> anyhow::Result<Vec<CraneSummary>> {
    let mut summaries = Vec::new();
    for (crane, worker, slot, recorder) in workers {
        let mut summary = worker
            .join()
            .map_err(|_| anyhow!("the control thread of crane {crane} panicked"))??;
        summary.samples_overwritten = slot.stats().overwritten;
        summaries.push(summary);
        if let Some(r) = recorder {
            r.join()
                .map_err(|_| anyhow!("the recorder of crane {crane} panicked"))??;
        }
    }
    Ok(summaries)
}

/// Whether every served crane's plant has appeared (its samples reached
/// the law), fallen silent (no sample for [`PLANT_SILENT`]) and gone (its
/// liveliness token is no longer there, asked of the tokens). Liveliness
/// alone is not trusted here: through a router, a client serving ten
/// cranes has been seen to get Deletes, and empty liveliness replies, for
/// plants that were still publishing (zenoh 1.10), so a plant that still
/// sends samples is never taken for gone.
fn plants_gone(
    session: &net::zenoh::Session,
    cranes: &[(CraneId, Arc<Counters>)],
    epoch: Instant,
) -> bool {
    let now_ns = epoch.elapsed().as_nanos() as u64;
    let silent = |c: &Counters| {
        c.used.load(Ordering::Relaxed) > 0
            && now_ns.saturating_sub(c.sample_ns.load(Ordering::Relaxed))
                >= PLANT_SILENT.as_nanos() as u64
    };
    cranes.iter().all(|(_, c)| silent(c))
        && cranes.iter().all(|(crane, _)| {
            let gone = token_gone(session, &keys::alive(*crane, keys::PLANT_EDGE));
            if !gone {
                tracing::debug!(crane, "the plant's liveliness token is still there");
            }
            gone
        })
}

/// Whether a liveliness query for `key` completed with no token. A query
/// that does not complete in time counts as "still there": the next check
/// asks again.
fn token_gone(session: &net::zenoh::Session, key: &str) -> bool {
    let Ok(replies) = session
        .liveliness()
        .get(key)
        .timeout(Duration::from_millis(300))
        .wait()
    else {
        return false;
    };
    let deadline = Instant::now() + Duration::from_millis(500);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match replies.recv_timeout(left) {
            Ok(Some(reply)) if reply.result().is_ok() => return false,
            Ok(Some(_)) => {}
            // The wait ran out before the query completed: unknown.
            Ok(None) => return false,
            // The query completed (its channel closed) without a token.
            Err(_) => return true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_deployment_config_loads_alone_and_designs_its_law() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/controller");
        let mut seen = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let config = load_config(&path, None).unwrap_or_else(|e| panic!("{e:#}"));
            let cranes = served_cranes(&[], &config.cranes).unwrap();
            for crane in cranes {
                CraneController::new(crane, &config)
                    .unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
            }
            seen += 1;
        }
        assert!(
            seen >= 2,
            "deploy/controller holds the lab rig's and a full-size crane's"
        );
    }

    #[test]
    fn the_cranes_come_from_either_side_and_must_agree_when_both_name_them() {
        assert_eq!(served_cranes(&[41], &[]).unwrap(), vec![41]);
        assert_eq!(served_cranes(&[], &[41, 42]).unwrap(), vec![41, 42]);
        assert_eq!(served_cranes(&[42, 41], &[41, 42]).unwrap(), vec![42, 41]);
        let e = served_cranes(&[41], &[42]).unwrap_err().to_string();
        assert!(
            e.contains("mismatch") && e.contains("41") && e.contains("42"),
            "{e}"
        );
        assert!(served_cranes(&[], &[]).is_err());
    }
}
