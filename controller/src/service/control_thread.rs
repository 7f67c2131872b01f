//! A crane's control thread and its recorder: the sample from the slot,
//! the law, the command published at once, then the telemetry; the
//! record written on a thread of its own, off the control path.

use super::*;

/// Where a control thread's results go.
pub(super) struct Outputs<'a> {
    pub(super) command: &'a Publisher<'static>,
    pub(super) telemetry: &'a Publisher<'static>,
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
            for (time, bytes) in rx {
                writer.append(time, &bytes)?;
            }
            writer.finish()?;
            Ok(())
        })
        .context("spawning the recorder")?;
    Ok((tx, thread))
}

pub(super) fn control_loop(
    crane: CraneId,
    mut controller: CraneController,
    slot: &LatestSlot<(StateSample, u64)>,
    out: &Outputs<'_>,
    counters: &Counters,
    stop: &AtomicBool,
) -> anyhow::Result<CraneSummary> {
    let mut ready = false;
    let mut last_received: Option<Instant> = None;
    let mut residence = net::latency_histogram();
    while !stop.load(Ordering::SeqCst) {
        counters
            .alive_ns
            .store(out.epoch.elapsed().as_nanos() as u64, Ordering::Relaxed);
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
        let next = match (last_received, out.spin.is_zero()) {
            // Block until shortly before the next sample is due, then spin
            // through its expected arrival.
            (Some(last), false) => {
                let expected = last + out.period;
                let early = expected.checked_sub(out.spin).unwrap_or(expected);
                slot.take_timeout(early.saturating_duration_since(Instant::now()))
                    .or_else(|| slot.take_spinning(expected + out.spin, Duration::from_millis(100)))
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
        counters.sample_ns.store(
            received.duration_since(out.epoch).as_nanos() as u64,
            Ordering::Relaxed,
        );
        if !ready {
            // The plant's command subscriber must be known before the first
            // command, or Zenoh drops it at the source.
            net::wait_for_subscriber(out.command, Duration::from_secs(5)).with_context(|| {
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
            ready = true;
        }
        let started = Instant::now();
        let step = match controller.on_sample(&sample, received_unix_ns) {
            Ok(step) => step,
            Err(refused) => {
                tracing::debug!(crane, %refused, "sample refused");
                counters.rejected.fetch_add(1, Ordering::Relaxed);
                counters.refused_in_a_row.fetch_add(1, Ordering::Relaxed);
                continue;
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
        residence.saturating_record(u64::from(residence_ns));
        let used = counters.used.fetch_add(1, Ordering::Relaxed) + 1;
        counters.sent.fetch_add(1, Ordering::Relaxed);
        if let Some(r) = &out.recorder {
            // A closed recorder (its thread failed) surfaces at join.
            let _ = r.send((command.publish_unix_ns, command_bytes));
        }
        if (used - 1).is_multiple_of(out.telemetry_every) {
            let telemetry = controller.telemetry(protocol::unix_now_ns(), step_ns, residence_ns);
            let bytes = encode(&telemetry);
            if let Err(e) = out.telemetry.put(bytes.clone()).wait() {
                tracing::warn!(crane, error = %e, "telemetry not published");
            }
            if let Some(r) = &out.recorder {
                let _ = r.send((telemetry.publish_unix_ns, bytes));
            }
        }
    }
    Ok(CraneSummary {
        crane_id: crane,
        samples_used: counters.used.load(Ordering::Relaxed),
        commands_sent: counters.sent.load(Ordering::Relaxed),
        samples_malformed: counters.malformed.load(Ordering::Relaxed),
        samples_rejected: counters.rejected.load(Ordering::Relaxed),
        samples_overwritten: 0,
        period_mismatches: controller.period_mismatches(),
        residence: net::percentiles(&residence),
    })
}
