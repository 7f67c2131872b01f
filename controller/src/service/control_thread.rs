//! A crane's control thread and its recorder: the sample from the slot,
//! the law, the command published at once, then the telemetry; the
//! record written on a thread of its own, off the control path.

use super::*;

/// Where a crane's results go.
pub(super) struct Outputs {
    pub(super) command: Publisher<'static>,
    pub(super) telemetry: Publisher<'static>,
    pub(super) recorder: Option<RecorderInput>,
    pub(super) telemetry_every: u64,
    pub(super) spin: Duration,
    pub(super) period: Duration,
    /// The service's start, the origin of [`Counters::alive_ns`].
    pub(super) epoch: Instant,
    /// `--inject-loop-hang-after`.
    pub(super) hang_after: Option<u64>,
}

/// The recorder's thread: its result says whether the record is whole.
pub(super) type RecorderThread = std::thread::JoinHandle<anyhow::Result<()>>;

/// How often the recorder drains what the control thread sent it: the
/// record trails the loop by this much at most (a `BufWriter` holds more).
const RECORDER_DRAIN_EVERY: Duration = Duration::from_millis(10);

/// What the control thread sends its recorder: receive time and payload.
type RecorderInput = Sender<(u64, Vec<u8>)>;

/// A thread that writes what it is sent into DIR/crane-<id>.rtgrun, so
/// that file I/O never sits on the control path.
pub(super) fn spawn_recorder(
    dir: &std::path::Path,
    crane: CraneId,
    config: &ControllerConfig,
) -> anyhow::Result<(RecorderInput, RecorderThread)> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(format!("crane-{crane}.rtgrun"));
    let file =
        std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    let header = RunHeader {
        writer: format!("rtg-controller {}", env!("CARGO_PKG_VERSION")),
        scenario: String::new(),
        started_unix_ns: protocol::unix_now_ns(),
        clock: RecordClock::UnixWall,
        note: format!("crane {crane}, law {}", config.law.key()),
    };
    let mut writer = RecordWriter::new(std::io::BufWriter::new(file), &header)?;
    let (tx, rx) = channel::<(u64, Vec<u8>)>();
    let thread = std::thread::Builder::new()
        .name(format!("record-{crane}"))
        .spawn(move || {
            // Drained on a timer, not woken per message: a sender wakes a
            // blocked receiver (a system call on the control path, and a
            // thread that takes a core mid-step, in lockstep 10^4 times a
            // second on a 2-core machine); one that is asleep it does not.
            loop {
                match rx.try_recv() {
                    Ok((time, bytes)) => writer.append(time, &bytes)?,
                    Err(TryRecvError::Empty) => std::thread::sleep(RECORDER_DRAIN_EVERY),
                    Err(TryRecvError::Disconnected) => break,
                }
            }
            writer.finish()?;
            Ok(())
        })
        .context("spawning the recorder")?;
    Ok((tx, thread))
}

/// One crane's law with what it answers through: the sample's checks,
/// the law, the command published at once, then the telemetry and the
/// record. The crane's control thread runs it, or, with
/// `--law-on-receive`, Zenoh's receive thread once the first command is
/// out ([`OnReceive`]).
pub(super) struct CraneLoop {
    pub(super) crane: CraneId,
    pub(super) controller: CraneController,
    pub(super) out: Outputs,
    pub(super) counters: Arc<Counters>,
    residence: net::Histogram<u64>,
    /// The plant's command subscriber is known (the first command may go).
    ready: bool,
}

impl CraneLoop {
    pub(super) fn new(
        crane: CraneId,
        controller: CraneController,
        out: Outputs,
        counters: Arc<Counters>,
    ) -> Self {
        CraneLoop {
            crane,
            controller,
            out,
            counters,
            residence: net::latency_histogram(),
            ready: false,
        }
    }

    /// One sample, received at `received` (`received_unix_ns` on the wall
    /// clock): its checks, the law, the command, the telemetry.
    pub(super) fn on_sample(
        &mut self,
        sample: &StateSample,
        received_unix_ns: u64,
        received: Instant,
    ) -> anyhow::Result<()> {
        let (crane, counters, out) = (self.crane, &*self.counters, &self.out);
        if out
            .hang_after
            .is_some_and(|n| counters.sent.load(Ordering::Relaxed) >= n)
        {
            // A plain line (not a log record) that a test waits for.
            eprintln!("loop hangs here (--inject-loop-hang-after, crane {crane})");
            loop {
                std::thread::sleep(Duration::from_secs(3600));
            }
        }
        counters.sample_ns.store(
            received.duration_since(out.epoch).as_nanos() as u64,
            Ordering::Relaxed,
        );
        if !self.ready {
            // The plant's command subscriber must be known before the first
            // command, or Zenoh drops it at the source.
            net::wait_for_subscriber(&out.command, Duration::from_secs(5)).with_context(|| {
                // The plant is there (its sample came): what hides its
                // subscriber is most likely the router's access control.
                format!(
                    "crane {crane}: the plant sends samples but no subscriber to its commands \
                         reached this session: through a router, most likely its access control \
                         does not let this user command crane {crane} (another crane's controller \
                         user?): the router's audit trail names it (journalctl -u rtg-router -g \
                         unauthorized)"
                )
            })?;
            self.ready = true;
        }
        let started = Instant::now();
        let step = match self.controller.on_sample(sample, received_unix_ns) {
            Ok(step) => step,
            Err(refused) => {
                tracing::debug!(crane, %refused, "sample refused");
                counters.rejected.fetch_add(1, Ordering::Relaxed);
                counters.refused_in_a_row.fetch_add(1, Ordering::Relaxed);
                return Ok(());
            }
        };
        counters.refused_in_a_row.store(0, Ordering::Relaxed);
        let step_ns = started.elapsed().as_nanos() as u32;
        let mut command = step.command;
        command.publish_unix_ns = protocol::unix_now_ns();
        let command_bytes = encode(&command);
        out.command
            .put(command_bytes.clone())
            .wait()
            .map_err(|e| anyhow!("publishing the command: {e}"))?;
        // Everything below happens after the command has left.
        let residence_ns = received.elapsed().as_nanos() as u32;
        self.residence.saturating_record(u64::from(residence_ns));
        let used = counters.used.fetch_add(1, Ordering::Relaxed) + 1;
        counters.sent.fetch_add(1, Ordering::Relaxed);
        if let Some(r) = &out.recorder {
            // A closed recorder (its thread failed) surfaces at join.
            let _ = r.send((command.publish_unix_ns, command_bytes));
        }
        if (used - 1).is_multiple_of(out.telemetry_every) {
            let telemetry =
                self.controller
                    .telemetry(protocol::unix_now_ns(), step_ns, residence_ns);
            let bytes = encode(&telemetry);
            if let Err(e) = out.telemetry.put(bytes.clone()).wait() {
                tracing::warn!(crane, error = %e, "telemetry not published");
            }
            if let Some(r) = &out.recorder {
                let _ = r.send((telemetry.publish_unix_ns, bytes));
            }
        }
        Ok(())
    }

    /// What the crane's loop did.
    pub(super) fn summary(&self) -> CraneSummary {
        let c = &self.counters;
        CraneSummary {
            crane_id: self.crane,
            samples_used: c.used.load(Ordering::Relaxed),
            commands_sent: c.sent.load(Ordering::Relaxed),
            samples_malformed: c.malformed.load(Ordering::Relaxed),
            samples_rejected: c.rejected.load(Ordering::Relaxed),
            samples_overwritten: 0,
            period_mismatches: self.controller.period_mismatches(),
            residence: net::percentiles(&self.residence),
        }
    }
}

/// `--law-on-receive`: where the state callback finds its crane's loop.
/// Until the first command is out (the wait for the plant's subscriber
/// must not block Zenoh's receive thread) samples go through the slot to
/// the control thread; from then on the callback runs the loop itself,
/// one thread wake-up less per sample. The control thread keeps the
/// systemd watchdog's account: it takes the lock every round, so a law
/// hung on the receive thread stalls it too.
#[derive(Default)]
pub(super) struct OnReceive {
    ready: AtomicBool,
    crane_loop: std::sync::Mutex<Option<CraneLoop>>,
    failed: std::sync::Mutex<Option<anyhow::Error>>,
}

impl OnReceive {
    fn lock(&self) -> std::sync::MutexGuard<'_, Option<CraneLoop>> {
        self.crane_loop.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// From the state callback: whether it took the sample (else it goes
    /// to the slot).
    pub(super) fn take(&self, sample: &StateSample, received_unix_ns: u64) -> bool {
        if !self.ready.load(Ordering::Acquire) {
            return false;
        }
        let received = Instant::now();
        if let Some(l) = self.lock().as_mut() {
            if let Err(e) = l.on_sample(sample, received_unix_ns, received) {
                self.failed
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .get_or_insert(e);
            }
        }
        true
    }
}

/// The crane's control thread: samples from the slot into the loop, and,
/// with `on_receive`, the hand-over of the loop to the receive thread
/// after the first command.
pub(super) fn control_loop(
    crane_loop: CraneLoop,
    slot: &LatestSlot<(StateSample, u64)>,
    on_receive: Option<&OnReceive>,
    stop: &AtomicBool,
) -> anyhow::Result<CraneSummary> {
    let (counters, epoch, spin, period) = (
        crane_loop.counters.clone(),
        crane_loop.out.epoch,
        crane_loop.out.spin,
        crane_loop.out.period,
    );
    let mut owned = Some(crane_loop);
    if let Some(r) = on_receive {
        *r.lock() = owned.take();
    }
    let mut last_received: Option<Instant> = None;
    while !stop.load(Ordering::SeqCst) {
        if let Some(r) = on_receive {
            // A law hung on the receive thread holds this lock.
            drop(r.lock());
            if let Some(e) = r.failed.lock().unwrap_or_else(|e| e.into_inner()).take() {
                return Err(e);
            }
        }
        counters
            .alive_ns
            .store(epoch.elapsed().as_nanos() as u64, Ordering::Relaxed);
        let next = match (last_received, spin.is_zero()) {
            // Block until shortly before the next sample is due, then spin
            // through its expected arrival.
            (Some(last), false) => {
                let expected = last + period;
                let early = expected.checked_sub(spin).unwrap_or(expected);
                slot.take_timeout(early.saturating_duration_since(Instant::now()))
                    .or_else(|| slot.take_spinning(expected + spin, Duration::from_millis(100)))
            }
            _ => slot.take_timeout(Duration::from_millis(100)),
        };
        let Some((sample, received_unix_ns)) = next else {
            continue;
        };
        // One clock reading for the loop's pacing, the plant-lost rule and
        // the residence time.
        let received = Instant::now();
        last_received = Some(received);
        match (&mut owned, on_receive) {
            (Some(l), _) => l.on_sample(&sample, received_unix_ns, received)?,
            (None, Some(r)) => {
                let mut guard = r.lock();
                let l = guard.as_mut().expect("the loop is shared while it runs");
                l.on_sample(&sample, received_unix_ns, received)?;
                if l.ready {
                    r.ready.store(true, Ordering::Release);
                }
            }
            (None, None) => unreachable!("a loop is owned or shared"),
        }
    }
    let summary = match (owned, on_receive) {
        (Some(l), _) => l.summary(),
        (None, Some(r)) => {
            r.ready.store(false, Ordering::Release);
            // Taken out, so that its outputs close here (the recorder's
            // channel among them), not when the subscription goes.
            let taken = r.lock().take();
            taken.as_ref().map(CraneLoop::summary).unwrap_or_default()
        }
        (None, None) => unreachable!("a loop is owned or shared"),
    };
    Ok(summary)
}
