//! The plant edge as a Zenoh service (feature `service`): the accounting
//! every edge (plant-sim's direct mode, the gateway) does around its loop,
//! so both count, record and report alike (round trips, controller
//! residence, misses, refusals, the run record, loop telemetry once a
//! second) and the command inbox. The loop around them is
//! [`crate::matrix`].

use std::fs::File;
use std::io::BufWriter;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::bail;
use hdrhistogram::Histogram;
use net::health::Health;
use net::{latency_histogram as histogram, percentiles};
use protocol::record::RecordWriter;
use protocol::{
    decode, encode, ActuatorCommand, CraneId, Fault, FaultCode, LoopTelemetry, NodeState,
    Percentiles, StateSample,
};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::{Session, Wait};

use crate::acceptance::Verdict;
use crate::matrix::Payload;
use crate::summary::{EdgeSummary, Handled};

/// Everything a run counts and records, shared by both clocks.
pub struct Accounting {
    /// The run's counts so far.
    pub summary: EdgeSummary,
    /// The run record, if one is written.
    pub record: Option<RecordWriter<BufWriter<File>>>,
    /// State published -> accepted command received, ns.
    pub rtt: Histogram<u64>,
    /// The controller's residence, ns.
    pub residence: Histogram<u64>,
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
    /// Nothing counted yet.
    pub fn new(crane_id: CraneId, record: Option<RecordWriter<BufWriter<File>>>) -> Self {
        Accounting {
            summary: EdgeSummary {
                crane_id,
                samples: 0,
                commands_accepted: 0,
                commands_rejected: 0,
                commands_rejected_by_reason: Default::default(),
                commands_clamped: 0,
                setpoints_outside_travel: 0,
                commands_malformed: 0,
                commands_overflowed: 0,
                missed_deadlines: 0,
                watchdog_trips: 0,
                deterministic: true,
                round_trip: Percentiles::default(),
                controller_residence: Percentiles::default(),
                loop_wall_s: 0.0,
                overruns: 0,
                impairment: None,
                fmu_step: None,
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

    /// Publishes (and records) a sample, stamping its publication time.
    pub fn publish(
        &mut self,
        mut sample: StateSample,
        publisher: &Publisher<'_>,
    ) -> anyhow::Result<()> {
        sample.publish_unix_ns = protocol::unix_now_ns();
        // Encoded once, for the record and the wire.
        let bytes = encode(&sample);
        if let Some(r) = self.record.as_mut() {
            r.append(sample.publish_unix_ns, &bytes)?;
        }
        self.put_sample(sample.seq, bytes, publisher)
    }

    /// Records a sample without publishing it: under `[impairment]` the
    /// gateway records each sample it takes (its replay needs all of them)
    /// and publishes the copies its state link delivers
    /// ([`Accounting::publish_copy`]).
    pub fn record_sample(&mut self, sample: &StateSample) -> anyhow::Result<()> {
        if let Some(r) = self.record.as_mut() {
            r.append(sample.publish_unix_ns, &encode(sample))?;
        }
        Ok(())
    }

    /// Publishes a copy of a recorded sample, stamped now, without
    /// recording it again.
    pub fn publish_copy(
        &mut self,
        mut sample: StateSample,
        publisher: &Publisher<'_>,
    ) -> anyhow::Result<()> {
        sample.publish_unix_ns = protocol::unix_now_ns();
        self.put_sample(sample.seq, encode(&sample), publisher)
    }

    fn put_sample(
        &mut self,
        seq: u64,
        bytes: Vec<u8>,
        publisher: &Publisher<'_>,
    ) -> anyhow::Result<()> {
        self.published[(seq % 8) as usize] = (seq, Some(Instant::now()));
        publisher
            .put(bytes)
            .wait()
            .map_err(|e| anyhow::anyhow!("publishing state {seq}: {e}"))?;
        self.summary.samples += 1;
        self.window.0 += 1;
        Ok(())
    }

    /// Handles one payload from the command key through `offer`.
    pub fn command(
        &mut self,
        bytes: &[u8],
        received_unix_ns: u64,
        health: &mut Health<'_>,
        offer: impl FnOnce(&ActuatorCommand) -> Verdict,
    ) -> anyhow::Result<Handled> {
        match self.decode_command(bytes) {
            Some(cmd) => self.judge(&cmd, bytes, received_unix_ns, health, offer),
            None => Ok(Handled::Malformed),
        }
    }

    /// A command an impaired link delivers to the gate now: offered,
    /// counted and recorded as [`Accounting::command`] does a payload that
    /// just arrived (the record keeps it at the time the gate judged it).
    pub fn delivered(
        &mut self,
        cmd: &ActuatorCommand,
        health: &mut Health<'_>,
        offer: impl FnOnce(&ActuatorCommand) -> Verdict,
    ) -> anyhow::Result<Handled> {
        self.judge(cmd, &encode(cmd), protocol::unix_now_ns(), health, offer)
    }

    /// Decodes a payload from the command key; one that is not a command
    /// is counted as malformed.
    pub fn decode_command(&mut self, bytes: &[u8]) -> Option<ActuatorCommand> {
        match decode::<ActuatorCommand>(bytes) {
            Ok(cmd) => Some(cmd),
            Err(e) => {
                self.summary.commands_malformed += 1;
                self.window.3 += 1;
                tracing::debug!(error = %e, "malformed command ignored");
                None
            }
        }
    }

    fn judge(
        &mut self,
        cmd: &ActuatorCommand,
        bytes: &[u8],
        received_unix_ns: u64,
        health: &mut Health<'_>,
        offer: impl FnOnce(&ActuatorCommand) -> Verdict,
    ) -> anyhow::Result<Handled> {
        match offer(cmd) {
            Ok(accepted) => {
                self.summary.commands_accepted += 1;
                self.summary.commands_clamped += u64::from(accepted.clamped);
                self.answered(cmd, bytes, received_unix_ns)?;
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
                Ok(Handled::Accepted {
                    answers: cmd.answers_state_seq,
                })
            }
            Err(rejection) => {
                self.summary.commands_rejected += 1;
                *self
                    .summary
                    .commands_rejected_by_reason
                    .entry(rejection.reason().to_owned())
                    .or_default() += 1;
                self.window.2 += 1;
                tracing::debug!(%rejection, "command refused");
                Ok(Handled::Refused {
                    answers: cmd.answers_state_seq,
                    rejection,
                })
            }
        }
    }

    /// Under `[impairment]`: a payload from the command key decoded and
    /// recorded, its round trip measured, but not offered to the gate: the
    /// impaired link delivers it later in simulated time, and the gate's
    /// verdicts are counted there. `None` for a payload that is not a
    /// command (counted as malformed).
    pub fn arrived(
        &mut self,
        bytes: &[u8],
        received_unix_ns: u64,
    ) -> anyhow::Result<Option<ActuatorCommand>> {
        let Some(cmd) = self.decode_command(bytes) else {
            return Ok(None);
        };
        self.answered(&cmd, bytes, received_unix_ns)?;
        Ok(Some(cmd))
    }

    /// A command that answers the loop: recorded, its round trip and the
    /// controller's residence measured.
    fn answered(
        &mut self,
        cmd: &ActuatorCommand,
        bytes: &[u8],
        received_unix_ns: u64,
    ) -> anyhow::Result<()> {
        if let Some(r) = self.record.as_mut() {
            r.append(received_unix_ns, bytes)?;
        }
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
        Ok(())
    }

    /// Counts a missed deadline; fails once no command was accepted for
    /// `give_up_after_s`.
    pub fn missed(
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

    /// Counts and reports a watchdog trip.
    pub fn tripped(&mut self, crane: CraneId, k: u64, health: &mut Health<'_>) {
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
    pub fn maybe_report(&mut self, next_seq: u64, publisher: &Publisher<'_>) {
        if self.last_report.elapsed() >= Duration::from_secs(1) {
            self.flush_window(publisher);
            self.window_first = next_seq;
        }
    }

    /// Publishes the current window's loop telemetry.
    pub fn flush_window(&mut self, publisher: &Publisher<'_>) {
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

/// The commands of `crane` as a plant edge takes them: Zenoh's receive
/// thread copies each payload, with its receive time, into a bounded
/// channel and never blocks (a full channel counts an overflow), or, while
/// a loop runs on the receive thread ([`crate::on_receive`]), hands it to
/// the loop's [`ReceiveHook`]. Keep the subscriber alive as long as the
/// channel is read.
pub struct CommandInbox {
    /// The subscription.
    pub subscriber: Subscriber<()>,
    /// Payloads and their receive times (Unix ns), in arrival order.
    pub rx: Receiver<Payload>,
    /// Payloads dropped because the channel was full.
    pub overflowed: Arc<AtomicU64>,
    /// Where payloads go instead of the channel while it is set.
    pub hook: ReceiveHook,
}

/// A loop that takes each payload on Zenoh's receive thread, as it arrives.
pub type ReceiveHook = Arc<Mutex<Option<Box<dyn FnMut(Payload) + Send>>>>;

/// Subscribes to `rtg/<crane>/cmd` into a [`CommandInbox`].
pub fn command_inbox(session: &Session, crane: CraneId) -> anyhow::Result<CommandInbox> {
    let (tx, rx) = sync_channel::<Payload>(4096);
    let overflowed = Arc::new(AtomicU64::new(0));
    let overflow_count = overflowed.clone();
    let hook: ReceiveHook = Arc::default();
    let receiving = hook.clone();
    let subscriber = session
        .declare_subscriber(protocol::keys::command(crane))
        .callback(move |sample| {
            let payload = (
                sample.payload().to_bytes().into_owned(),
                protocol::unix_now_ns(),
            );
            match receiving.lock().unwrap_or_else(|e| e.into_inner()).as_mut() {
                Some(take) => take(payload),
                None => {
                    if tx.try_send(payload).is_err() {
                        overflow_count.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to commands: {e}"))?;
    Ok(CommandInbox {
        subscriber,
        rx,
        overflowed,
        hook,
    })
}
