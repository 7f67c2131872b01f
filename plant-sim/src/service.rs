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
use std::sync::mpsc::{sync_channel, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use hdrhistogram::Histogram;
use net::zenoh::pubsub::Publisher;
use net::zenoh::Wait;
use net::{Flow, ZenohArgs};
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
    /// Wall time from the first sample published to the last, s.
    pub loop_wall_s: f64,
}

/// Percentiles of a histogram of nanoseconds.
pub fn percentiles(h: &Histogram<u64>) -> Percentiles {
    if h.is_empty() {
        return Percentiles::default();
    }
    Percentiles {
        min_ns: h.min(),
        p50_ns: h.value_at_quantile(0.5),
        p99_ns: h.value_at_quantile(0.99),
        p999_ns: h.value_at_quantile(0.999),
        max_ns: h.max(),
    }
}

fn histogram() -> Histogram<u64> {
    // 1 ns .. 100 s at 3 significant digits; the bounds are valid constants.
    Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid histogram bounds")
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

    let mut record = match &args.record {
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

    let mut edge = DirectEdge::new(&scenario, crane).with_status(StatusBits::LOCKSTEP);
    let deadline = Duration::from_millis(args.deadline_ms);
    let samples = scenario.sample_count();
    let mut summary = ServeSummary {
        crane_id: crane,
        samples: 0,
        commands_accepted: 0,
        commands_rejected: 0,
        commands_malformed: 0,
        commands_overflowed: 0,
        missed_deadlines: 0,
        watchdog_trips: 0,
        deterministic: true,
        round_trip: Percentiles::default(),
        loop_wall_s: 0.0,
    };
    let loop_started = Instant::now();
    let mut rtt = histogram();
    let mut window = histogram();
    let mut window_counts = (0u32, 0u32, 0u32, 0u32); // samples, missed, rejected, malformed
    let mut window_first = 0u64;
    let mut loop_seq = 0u64;
    let mut last_report = Instant::now();
    let mut last_accepted = Instant::now();
    let mut missed_last = false;

    for k in 0..=samples {
        let mut sample = edge.state_sample(0);
        sample.status.set(StatusBits::DEADLINE_MISSED, missed_last);
        sample.publish_unix_ns = protocol::unix_now_ns();
        let published = Instant::now();
        let bytes = encode(&sample);
        if let Some(r) = record.as_mut() {
            r.append(sample.publish_unix_ns, &bytes)?;
        }
        state_pub
            .put(bytes)
            .wait()
            .map_err(|e| anyhow::anyhow!("publishing state {k}: {e}"))?;
        summary.samples += 1;
        window_counts.0 += 1;
        if k == samples {
            break;
        }

        // Wait for the command that answers sample k.
        let until = published + deadline;
        let mut answered = false;
        while !answered {
            let left = until.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok((bytes, received_unix_ns)) => match decode::<ActuatorCommand>(&bytes) {
                    Err(e) => {
                        summary.commands_malformed += 1;
                        window_counts.3 += 1;
                        tracing::debug!(error = %e, "malformed command ignored");
                    }
                    Ok(cmd) => match edge.offer(&cmd) {
                        Ok(accepted) => {
                            if let Some(r) = record.as_mut() {
                                r.append(received_unix_ns, &bytes)?;
                            }
                            summary.commands_accepted += 1;
                            last_accepted = Instant::now();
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
                            if cmd.answers_state_seq == k {
                                let ns = published.elapsed().as_nanos() as u64;
                                rtt.saturating_record(ns);
                                window.saturating_record(ns);
                                answered = true;
                            }
                        }
                        Err(rejection) => {
                            summary.commands_rejected += 1;
                            window_counts.2 += 1;
                            tracing::debug!(%rejection, "command refused");
                        }
                    },
                },
                Err(RecvTimeoutError::Timeout) => break,
                Err(RecvTimeoutError::Disconnected) => bail!("the command subscription closed"),
            }
        }
        missed_last = !answered;
        if !answered {
            summary.missed_deadlines += 1;
            summary.deterministic = false;
            window_counts.1 += 1;
            if last_accepted.elapsed().as_secs_f64() > args.give_up_after_s {
                health.publish(NodeState::Stopping, None);
                bail!(
                    "no accepted command for {:.1} s (sample {k}): giving up",
                    last_accepted.elapsed().as_secs_f64()
                );
            }
        }

        let tick = edge
            .advance()
            .with_context(|| format!("simulating period {k}"))?;
        if tick.watchdog_tripped {
            summary.watchdog_trips += 1;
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

        if last_report.elapsed() >= Duration::from_secs(1) {
            publish_loop_telemetry(
                &loop_pub,
                crane,
                &mut loop_seq,
                window_first,
                window_counts,
                &window,
            );
            window.reset();
            window_counts = (0, 0, 0, 0);
            window_first = k + 1;
            last_report = Instant::now();
        }
    }
    publish_loop_telemetry(
        &loop_pub,
        crane,
        &mut loop_seq,
        window_first,
        window_counts,
        &window,
    );
    if let Some(r) = record {
        r.finish()?;
    }
    summary.commands_overflowed = overflowed.load(Ordering::Relaxed);
    summary.round_trip = percentiles(&rtt);
    summary.loop_wall_s = loop_started.elapsed().as_secs_f64();
    health.publish(NodeState::Stopping, None);
    Ok(summary)
}

fn publish_loop_telemetry(
    publisher: &Publisher<'_>,
    crane_id: CraneId,
    seq: &mut u64,
    first_state_seq: u64,
    (samples, missed, rejected, malformed): (u32, u32, u32, u32),
    window: &Histogram<u64>,
) {
    let msg = LoopTelemetry {
        crane_id,
        seq: *seq,
        publish_unix_ns: protocol::unix_now_ns(),
        first_state_seq,
        samples,
        round_trip: percentiles(window),
        missed_deadlines: missed,
        commands_rejected: rejected,
        commands_malformed: malformed,
    };
    *seq += 1;
    if let Err(e) = publisher.put(encode(&msg)).wait() {
        tracing::warn!(error = %e, "loop telemetry not published");
    }
}
