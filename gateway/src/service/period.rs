//! The gateway's loop, one period after another: the operator commands
//! taken between periods, the SYNC and its RPDOs on the bus, the TPDOs
//! collected into the state sample, the wait for the command that answers
//! it (directly, or through `[impairment]`'s links; with the RPDOs
//! repeated in lockstep), the safety events reported and the status shown.

use super::*;
use plant_edge::matrix::{self, EdgeIo, LoopEdge, LoopFlags, PeriodOutcome, Record, Taken};
use plant_edge::period::Steps;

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
pub(super) struct Tally {
    pub(super) faults: Vec<String>,
    pub(super) acknowledges: u64,
    pub(super) rpdo_repeats: u64,
    pub(super) refused_by_interface: u64,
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
    (health, faults): (&mut Health<'_>, &mut Vec<String>),
) {
    for node in cycle.rebooted_nodes() {
        let started = Instant::now();
        let between = (last_frames, progress, &mut *health, &mut *faults);
        match with_master_between_periods(link, cycle, between, |m| m.reconfigure_node(node)) {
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

/// Runs `work` with the master between two periods: the loop's last RPDOs
/// repeated meanwhile, so that the drives' RPDO timeout holds off (a SYNC
/// would step the crane: none is sent), and every frame received
/// meanwhile handed to the cycle afterwards, in order, so that the cycle
/// (and a replay of the CAN log) sees the whole bus.
fn with_master_between_periods<T>(
    link: &mut Link,
    cycle: &mut Cycle,
    (last_frames, progress, health, faults): (
        &[protocol::can::CanFrame],
        &std::sync::Arc<Progress>,
        &mut Health<'_>,
        &mut Vec<String>,
    ),
    work: impl FnOnce(&mut Master<'_>) -> T,
) -> T {
    let config = cycle.config().clone();
    let every = Duration::from_millis(u64::from(config.gateway.drive_rpdo_timeout_ms)) / 2;
    let keepalive: Vec<protocol::can::CanFrame> = last_frames
        .iter()
        .filter(|f| f.id() != protocol::can::canopen::SYNC_COB)
        .copied()
        .collect();
    link.capture();
    let result = {
        let mut master = Master::new(link, &config)
            .with_progress(progress.clone())
            .with_keepalive(keepalive, every);
        work(&mut master)
    };
    for r in link.take_captured() {
        let events = cycle.on_frame(&r.frame, log_time_ns(r.time));
        report(health, events, faults);
    }
    result
}

/// A drive brought inside the travel by an operator's bring-inside gets
/// its software limits (0x607D) back to the travel.
fn restore_software_limits(
    link: &mut Link,
    cycle: &mut Cycle,
    last_frames: &[protocol::can::CanFrame],
    progress: &std::sync::Arc<Progress>,
    (health, faults): (&mut Health<'_>, &mut Vec<String>),
) {
    let Some(i) = cycle.take_brought_inside() else {
        return;
    };
    let travel = cycle.config().can.drive_limits_counts(i);
    let between = (last_frames, progress, &mut *health, &mut *faults);
    match with_master_between_periods(link, cycle, between, |m| m.set_software_limits(i, travel)) {
        Ok(()) => tracing::info!(drive = i + 1, ?travel, "software limits back to the travel"),
        Err(e) => {
            tracing::error!(drive = i + 1, error = %e, "restoring the software limits failed: the drive's own limits stay widened");
            faults.push(format!(
                "drive {}: software limits not restored: {e}",
                i + 1
            ));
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

/// What the loop works with besides the bus and the cycle: its flags, the
/// command and operator channels, the publishers, the health reporter,
/// the run's accounting and tally, and the status `rtg-ctl` reads.
pub(super) struct LoopContext<'a, 'z> {
    pub(super) args: &'a RunArgs,
    pub(super) rx: &'a Receiver<(Vec<u8>, u64)>,
    pub(super) operators: &'a mut OperatorInbox,
    pub(super) state_pub: &'a net::zenoh::pubsub::Publisher<'z>,
    pub(super) loop_pub: &'a net::zenoh::pubsub::Publisher<'z>,
    pub(super) health: &'a mut Health<'z>,
    pub(super) run: &'a mut Accounting,
    pub(super) tally: &'a mut Tally,
    pub(super) status: &'a StatusBoard,
    pub(super) progress: &'a std::sync::Arc<Progress>,
    pub(super) heartbeat: &'a HeartbeatProducer,
}

/// The operator commands that came since the last period, taken between
/// periods and recorded with the time they took effect, for the replay;
/// each one's outcome shown in the status with the cycle's state it made.
#[allow(clippy::too_many_arguments)]
fn take_operator_commands(
    operators: &mut OperatorInbox,
    run: &mut Accounting,
    link: &mut Link,
    cycle: &mut Cycle,
    last_frames: &[protocol::can::CanFrame],
    progress: &std::sync::Arc<Progress>,
    health: &mut Health<'_>,
    (acknowledges, faults): (&mut u64, &mut Vec<String>),
    status: &StatusBoard,
) -> anyhow::Result<()> {
    let answer = |action, taken, detail, cycle: &Cycle| {
        status.answer_operator(action, taken, detail, Some(cycle));
    };
    restore_software_limits(link, cycle, last_frames, progress, (health, faults));
    while let Some(received) = operators.recv(Duration::ZERO)? {
        let (op, bytes) = match received {
            Received::Taken { command, bytes } => (command, bytes),
            Received::Refused { action, reason } => {
                answer(action, false, reason, cycle);
                continue;
            }
        };
        if let Some(r) = run.record.as_mut() {
            r.append(protocol::unix_now_ns(), &bytes)?;
        }
        tracing::info!(operator = op.operator, action = ?op.action, "operator command");
        let (taken, detail) = match op.action {
            OperatorAction::AcknowledgeFault
            | OperatorAction::ConfirmSensor { .. }
            | OperatorAction::BringInsideTravel { .. } => {
                *acknowledges += 1;
                reconfigure_rebooted(link, cycle, last_frames, progress, (health, faults));
                let widened = match op.action {
                    OperatorAction::BringInsideTravel { node_id } => {
                        let between = (last_frames, progress, &mut *health, &mut *faults);
                        widen_software_limits(link, cycle, node_id, between)
                    }
                    _ => Ok(None),
                };
                match widened.map(|w| (w, cycle.acknowledging(op.action))) {
                    Ok((_, Some(Ok(cleared)))) => {
                        let n = cleared.len();
                        report(health, cleared, faults);
                        (true, acknowledged_words(op.action, n, cycle))
                    }
                    Ok((widened, Some(Err(refused)))) => {
                        tracing::warn!(operator = op.operator, %refused, "acknowledge refused");
                        if let Some((i, Some(had))) = widened {
                            // Nothing moves: the drive's limits back as they
                            // were (widened still, for a drive an earlier
                            // bring-inside left outside).
                            let between = (last_frames, progress, &mut *health, &mut *faults);
                            let _ = with_master_between_periods(link, cycle, between, |m| {
                                m.set_software_limits(i, had)
                            });
                        }
                        (false, refused.to_string())
                    }
                    Ok((_, None)) => unreachable!("an acknowledging action"),
                    Err(e) => {
                        tracing::warn!(operator = op.operator, error = %e, "bring-inside refused");
                        (false, e)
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
            OperatorAction::StartTest { test } => match cycle.start_test(test) {
                Ok(()) => (
                    true,
                    format!(
                        "twist test started: {:?}, {} mm at {} mm/s for {:.1} s, then {:?} for {:.1} s, aborted past ±{:.2} deg; the controller's commands are refused meanwhile",
                        test.signal,
                        test.amplitude_mm,
                        test.rate_mm_s,
                        test.excite_s(),
                        test.after,
                        test.duration_s() - test.excite_s(),
                        test.twist_bound_rad().to_degrees()
                    ),
                ),
                Err(e) => {
                    tracing::warn!(error = %e, "twist test refused");
                    (false, e.to_string())
                }
            },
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
        answer(op.action, taken, detail, cycle);
    }
    Ok(())
}

/// Before a bring-inside of drive `node_id`: its software limits (0x607D)
/// widened to take in where it stands, or a CSP drive clamps its first
/// target to them and jumps to the end of its travel. Returns the drive
/// widened with the limits it had (`None`: not a drive standing outside,
/// which the cycle then refuses by name; a drive without limits has
/// `None` for them), or why the drive's limits could not be written.
fn widen_software_limits(
    link: &mut Link,
    cycle: &mut Cycle,
    node_id: u8,
    between: (
        &[protocol::can::CanFrame],
        &std::sync::Arc<Progress>,
        &mut Health<'_>,
        &mut Vec<String>,
    ),
) -> Result<Option<(usize, Option<crate::master::LimitsCounts>)>, String> {
    let Some((i, _)) = cycle.drive_outside_travel(node_id) else {
        return Ok(None);
    };
    // Beyond where it stands by a period at the rate limit: a trolley
    // switched on may creep that much before its enable.
    let margin = cycle.step_counts();
    with_master_between_periods(link, cycle, between, |m| {
        m.widen_software_limits_to_stand(i, margin)
    })
    .map(|(had, widened)| {
        tracing::info!(node_id, ?had, ?widened, "software limits widened for the bring-inside");
        Some((i, had))
    })
        .map_err(|e| format!("drive node {node_id}'s software limits (0x607D) could not be widened to where it stands ({e}): nothing was moved, nothing was reset"))
}

/// What an acknowledging action that was taken did, in words.
fn acknowledged_words(action: OperatorAction, cleared: usize, cycle: &Cycle) -> String {
    match action {
        OperatorAction::ConfirmSensor { node_id } => format!(
            "node {node_id}'s reading confirmed as its new reference; {cleared} faults cleared, drives re-enabled from where they stand"
        ),
        OperatorAction::BringInsideTravel { node_id } => {
            let g = &cycle.config().gateway;
            format!(
                "{cleared} faults cleared; drive node {node_id} is enabled where it stands and moves alone at {:.3} m/s to the travel, then the couple is enabled",
                g.skew_rate_limit_m_s * crate::config::JOG_RATE_SHARE
            )
        }
        _ => format!("{cleared} faults cleared, drives re-enabled from where they stand"),
    }
}

/// Collects a SYNC's TPDOs into the cycle until all are in or the window
/// ends (`window_end_ns` by the frames' logged times, `collect_until` by
/// the loop's clock), marking progress and reading at least every
/// `heartbeat`. Returns the first frame received after the window, for the
/// cycle after the sample.
fn collect_tpdos(
    link: &mut Link,
    cycle: &mut Cycle,
    (health, faults): (&mut Health<'_>, &mut Vec<String>),
    progress: &Progress,
    (window_end_ns, collect_until): (u64, Instant),
    heartbeat: Duration,
) -> anyhow::Result<Option<(protocol::can::CanFrame, u64)>> {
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
            return Ok(Some((r.frame, received_ns)));
        }
        let events = cycle.on_frame(&r.frame, received_ns);
        report(health, events, faults);
    }
    Ok(None)
}

/// Reads the bus into the cycle until `due` (nothing it carries is
/// lost), marking progress at least every `heartbeat`.
fn read_bus_until(
    link: &mut Link,
    cycle: &mut Cycle,
    (health, faults): (&mut Health<'_>, &mut Vec<String>),
    progress: &Progress,
    due: Instant,
    heartbeat: Duration,
) -> anyhow::Result<()> {
    loop {
        let left = due.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(());
        }
        if let Some(r) = link.recv(left.min(heartbeat))? {
            let events = cycle.on_frame(&r.frame, log_time_ns(r.time));
            report(health, events, faults);
        }
        progress.mark();
    }
}

/// A drive's heartbeat-error EMCY (CiA 301: 0x8130) while the gateway's
/// own heartbeat was late (by more than the drives' `consumer` time) is
/// named as the gateway's doing, once per such fault (`diagnosed`).
fn name_own_heartbeat_fault(
    cycle: &Cycle,
    (own_heartbeat, consumer): (&HeartbeatProducer, Duration),
    diagnosed: &mut bool,
    health: &mut Health<'_>,
    faults: &mut Vec<String>,
) {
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
        *diagnosed = false;
    } else if !*diagnosed {
        *diagnosed = true;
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
}

/// `[impairment]`: the network at the gateway's Zenoh edge, if the crane's
/// file has one that is not perfect. A test's section left in a crane's
/// file would degrade its loop on purpose: said where the operator looks.
fn impaired_network(config: &GatewayConfig) -> Option<ImpairedNetwork> {
    let link = config.impairment.as_ref().filter(|l| !l.is_perfect())?;
    tracing::warn!(
        ?link,
        "[impairment] is on: states and commands cross a simulated bad network (for tests, not a crane)"
    );
    Some(ImpairedNetwork::new(link))
}

/// The period's RPDOs, sent again while a lockstep loop waits for a slow
/// controller (see [`GatewaySummary::rpdo_repeats`]): from `at`, every
/// `every`.
struct RpdoRepeat {
    every: Duration,
    at: Instant,
}

/// The gateway's CAN cycle as the loop matrix drives it
/// ([`plant_edge::matrix`]): a period begins with the operator commands,
/// the SYNC and its RPDOs, and the TPDOs collected into the sample; while
/// it waits for commands the bus is drained, the gateway's heartbeat and
/// the systemd watchdog fed and (in lockstep) the RPDOs repeated; it ends
/// with the bus read, the deadline bit judged and the status shown. The
/// cycle's gate takes a command whenever it comes, and its next SYNC
/// applies it: an edge without steps.
struct CanEdge<'a, 'c> {
    args: &'a RunArgs,
    config: GatewayConfig,
    link: &'c mut Link,
    cycle: &'c mut Cycle,
    rx: &'a Receiver<(Vec<u8>, u64)>,
    operators: &'a mut OperatorInbox,
    tally: &'a mut Tally,
    status: &'a StatusBoard,
    progress: &'a std::sync::Arc<Progress>,
    own_heartbeat: &'a HeartbeatProducer,
    /// The loop feeds the systemd watchdog: a hung loop is restarted (and,
    /// while it hangs, the drives' RPDO timeout has stopped them).
    watchdog: net::systemd::Watchdog,
    started: Instant,
    /// The newest sample's k: what a command may answer.
    k: u64,
    /// The latest period's frames: its RPDOs are repeated in lockstep, and
    /// kept going while a rebooted node is configured between periods.
    frames: Vec<protocol::can::CanFrame>,
    repeat: Option<RpdoRepeat>,
    drain_pending: bool,
    missed_last: bool,
    latched_at_sample: bool,
    diagnosed_own_fault: bool,
    /// The error-frame text the status shows.
    shown_bus_error: Option<String>,
    /// Set by SIGTERM or SIGINT: the loop ends before the next period.
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl CanEdge<'_, '_> {
    /// Reads what the bus holds (after the last payload handled).
    fn drain(&mut self, health: &mut Health<'_>) -> anyhow::Result<()> {
        self.drain_pending = false;
        while let Some(r) = self.link.recv(Duration::ZERO)? {
            let events = self.cycle.on_frame(&r.frame, log_time_ns(r.time));
            report(health, events, &mut self.tally.faults);
        }
        Ok(())
    }

    /// The heartbeat: how long a wait on the bus lasts before the loop
    /// marks its progress.
    fn heartbeat(&self) -> Duration {
        Duration::from_millis(u64::from(self.config.gateway.heartbeat_ms))
    }
}

impl Steps for CanEdge<'_, '_> {
    type Error = anyhow::Error;

    fn offer(&mut self, cmd: &ActuatorCommand) -> plant_edge::acceptance::Verdict {
        self.cycle.offer(cmd, self.k)
    }

    fn steps_per_period(&self) -> u32 {
        0
    }

    fn next_step_ns(&self) -> Option<u64> {
        None
    }

    fn step(&mut self) -> anyhow::Result<()> {
        Ok(())
    }
}

impl LoopEdge for CanEdge<'_, '_> {
    fn sample(
        &mut self,
        k: u64,
        _previous: &PeriodOutcome,
        io: &mut EdgeIo<'_, '_>,
    ) -> anyhow::Result<Taken> {
        if self.args.inject_loop_hang_at == Some(k) {
            hang_for_the_watchdog_test();
        }
        self.watchdog.feed();
        let faults = &mut self.tally.faults;
        take_operator_commands(
            self.operators,
            io.run,
            self.link,
            self.cycle,
            &self.frames,
            self.progress,
            io.health,
            (&mut self.tally.acknowledges, faults),
            self.status,
        )?;
        let now = SystemTime::now();
        let (frames, events) = self.cycle.next_sync(log_time_ns(now));
        let watchdog_tripped = events
            .iter()
            .any(|e| e.code == protocol::FaultCode::CommandTimeout);
        let mut all_sent = true;
        for f in &frames {
            all_sent &= send_or_drop(self.link, f, now, &mut self.tally.refused_by_interface)?;
        }
        let events = self.cycle.transmitted(all_sent);
        report(io.health, events, &mut self.tally.faults);
        // The drives' RPDO timeout runs from here: the repeats are timed
        // from this send, not from when the wait for a command starts (on
        // a slow machine the collection and the publication took longer
        // than the timeout, and the drives faulted).
        let rpdo_timeout =
            Duration::from_millis(u64::from(self.config.gateway.drive_rpdo_timeout_ms));
        self.repeat = self.args.lockstep.then(|| RpdoRepeat {
            every: rpdo_timeout / 2,
            at: Instant::now() + rpdo_timeout / 2,
        });
        self.frames = frames;
        // Collect this SYNC's TPDOs until all are in or the window ends.
        // The window is judged by each frame's logged time, as the replay
        // judges it: a frame received before the window's end counts even
        // if the loop reads it after its wait timed out, and one received
        // after it goes to the cycle after the sample, or a replay would
        // put it on the other side of the sample (a real-time run on a
        // loaded machine once diverged there).
        let window = self.config.collection_window(self.args.lockstep);
        let window_end_ns = log_time_ns(now) + window.as_nanos() as u64;
        let collect_until = Instant::now() + window;
        let heartbeat = self.heartbeat();
        let after_window = collect_tpdos(
            self.link,
            self.cycle,
            (io.health, &mut self.tally.faults),
            self.progress,
            (window_end_ns, collect_until),
            heartbeat,
        )?;
        let end = self.cycle.collection_end_ns(window.as_nanos() as u64);
        let (sample, events) = self.cycle.sample(end);
        report(io.health, events, &mut self.tally.faults);
        // Commands are not expected while a fault is latched or a twist
        // test has the couple: no deadline is judged then.
        self.latched_at_sample =
            !self.cycle.latched().is_empty() || self.cycle.test_refuses_commands();
        if let Some((frame, received_ns)) = after_window {
            let events = self.cycle.on_frame(&frame, received_ns);
            report(io.health, events, &mut self.tally.faults);
        }
        self.k = k;
        let sample = sample.map(|mut sample| {
            sample
                .status
                .set(StatusBits::DEADLINE_MISSED, self.missed_last);
            if self.args.lockstep {
                sample.status = sample.status | StatusBits::LOCKSTEP;
            }
            sample
        });
        Ok(Taken {
            sample,
            watchdog_tripped,
        })
    }

    /// The next payload on the command key, or `None` once `until` has
    /// passed. The bus is read after each payload is handled.
    fn next_payload(
        &mut self,
        until: Instant,
        io: &mut EdgeIo<'_, '_>,
    ) -> anyhow::Result<Option<(Vec<u8>, u64)>> {
        loop {
            if self.drain_pending {
                self.drain(io.health)?;
            }
            if let Some(r) = self.repeat.as_mut() {
                if Instant::now() >= r.at {
                    for f in self
                        .frames
                        .iter()
                        .filter(|f| f.id() != protocol::can::canopen::SYNC_COB)
                    {
                        let refused = &mut self.tally.refused_by_interface;
                        if send_or_drop(self.link, f, SystemTime::now(), refused)? {
                            self.tally.rpdo_repeats += 1;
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

    fn advance(
        &mut self,
        k: u64,
        outcome: &PeriodOutcome,
        io: &mut EdgeIo<'_, '_>,
    ) -> anyhow::Result<bool> {
        self.drain(io.health)?;
        // Lockstep runs as fast as the chain answers; with no node left to
        // answer, at the crane's period, or its SYNCs would pile up faster
        // than the bus carries them. (After the sample, as the wait for a
        // command is: the replay sees the same order.)
        if self.args.lockstep && !self.cycle.awaits_a_node() {
            let due = self.started + Duration::from_nanos(self.config.period_ns()) * (k as u32 + 1);
            let heartbeat = self.heartbeat();
            read_bus_until(
                self.link,
                self.cycle,
                (io.health, &mut self.tally.faults),
                self.progress,
                due,
                heartbeat,
            )?;
        }
        // The status bit of the next sample: this one's answer was not
        // accepted in time. Not judged while a fault is latched (commands
        // are refused then), and decided from what the run record keeps,
        // so that a replay sets it alike.
        self.missed_last =
            outcome.published && !outcome.offered.accepted_answer && !self.latched_at_sample;
        let consumer =
            Duration::from_millis(u64::from(self.config.gateway.drive_consumer_heartbeat_ms));
        name_own_heartbeat_fault(
            self.cycle,
            (self.own_heartbeat, consumer),
            &mut self.diagnosed_own_fault,
            io.health,
            &mut self.tally.faults,
        );
        // The bus's error frames only when they say something new: no
        // string work in the loop otherwise.
        let bus_error_changed = self.link.last_bus_error != self.shown_bus_error;
        if bus_error_changed {
            self.shown_bus_error.clone_from(&self.link.last_bus_error);
        }
        self.status.show_period(
            self.cycle,
            bus_error_changed.then_some(self.shown_bus_error.as_deref()),
        );
        // Once a period, so that a killed gateway's record is complete up
        // to its last period, as its CAN log is up to its last frame.
        if let Some(r) = io.run.record.as_mut() {
            r.flush()?;
        }
        Ok(false)
    }

    fn period_ns(&self) -> u64 {
        self.config.period_ns()
    }

    fn stop_requested(&self) -> bool {
        self.stop.load(std::sync::atomic::Ordering::Relaxed)
    }
}

/// A flag SIGTERM (systemd's stop) and SIGINT set: the loop ends between
/// periods, its summary and record written, as when its periods run out
/// (the drives then stop by their own consumer heartbeat and RPDO
/// timeout, as for a gateway that ends).
fn stop_on_signal() -> anyhow::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(signal, stop.clone())
            .with_context(|| format!("handling signal {signal}"))?;
    }
    Ok(stop)
}

/// The loop: one SYNC per period (on the clock, or on the answer in
/// lockstep), through the loop matrix that plant-sim's crane runs too.
pub(super) fn run_loop(
    cx: LoopContext<'_, '_>,
    link: &mut Link,
    cycle: &mut Cycle,
) -> anyhow::Result<()> {
    let LoopContext {
        args,
        rx,
        operators,
        state_pub,
        loop_pub,
        health,
        run,
        tally,
        status,
        progress,
        heartbeat: own_heartbeat,
    } = cx;
    let config = cycle.config().clone();
    let network = impaired_network(&config);
    net::systemd::realtime_thread_or_warn(
        args.realtime_priority,
        args.loop_cpus.as_ref(),
        "the gateway's loop",
    );
    let flags = LoopFlags {
        lockstep: args.lockstep,
        deadline: Duration::from_millis(args.deadline_ms),
        // In real time the gateway never gives up: its watchdog holds the
        // trolleys until a controller answers again.
        give_up_after_s: args.lockstep.then_some(args.give_up_after_s),
        last_period: args.periods.unwrap_or(u64::MAX),
        answer_last: true,
        start_delay: Duration::ZERO,
        record: Record::Edge,
        spin: Duration::ZERO,
    };
    let mut edge = CanEdge {
        args,
        config,
        link,
        cycle,
        rx,
        operators,
        tally,
        status,
        progress,
        own_heartbeat,
        watchdog: net::systemd::Watchdog::from_env(),
        started: Instant::now(),
        k: 0,
        frames: Vec::new(),
        repeat: None,
        drain_pending: false,
        missed_last: false,
        latched_at_sample: false,
        diagnosed_own_fault: false,
        shown_bus_error: None,
        stop: stop_on_signal()?,
    };
    let mut io = EdgeIo {
        run: &mut *run,
        health,
        state_pub,
        loop_pub,
    };
    let report = matrix::run(&mut edge, &flags, network, &mut io)?;
    run.summary.impairment = report;
    Ok(())
}
