//! The gateway's loop, one period after another: the operator commands
//! taken between periods, the SYNC and its RPDOs on the bus, the TPDOs
//! collected into the state sample, the wait for the command that answers
//! it (directly, or through `[impairment]`'s links; with the RPDOs
//! repeated in lockstep), the safety events reported and the status shown.

use super::*;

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
    health: &mut Health<'_>,
    faults: &mut Vec<String>,
) {
    let config = cycle.config().clone();
    let every = Duration::from_millis(u64::from(config.gateway.drive_rpdo_timeout_ms)) / 2;
    // The RPDOs only: a SYNC sent meanwhile would step the crane.
    let keepalive: Vec<protocol::can::CanFrame> = last_frames
        .iter()
        .filter(|f| f.id() != protocol::can::canopen::SYNC_COB)
        .copied()
        .collect();
    for node in cycle.rebooted_nodes() {
        link.capture();
        let started = Instant::now();
        let result = Master::new(link, &config)
            .with_progress(progress.clone())
            .with_keepalive(keepalive.clone(), every)
            .reconfigure_node(node);
        for r in link.take_captured() {
            let events = cycle.on_frame(&r.frame, log_time_ns(r.time));
            report(health, events, faults);
        }
        match result {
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

/// The period's RPDOs, sent again while a lockstep loop waits for a slow
/// controller (see [`GatewaySummary::rpdo_repeats`]).
struct RpdoRepeat<'a> {
    frames: &'a [protocol::can::CanFrame],
    every: Duration,
    at: Instant,
    count: &'a mut u64,
    refused: &'a mut u64,
}

/// Where the loop waits for commands after a sample: the bus drained, the
/// gateway's heartbeat and the systemd watchdog fed, the RPDOs repeated in
/// lockstep; the command payloads handled as the loop's network says
/// (directly, or through `[impairment]`'s links).
struct CommandWait<'a, 'h> {
    link: &'a mut Link,
    cycle: &'a mut Cycle,
    rx: &'a Receiver<(Vec<u8>, u64)>,
    run: &'a mut Accounting,
    health: &'a mut Health<'h>,
    faults: &'a mut Vec<String>,
    progress: &'a Progress,
    watchdog: &'a mut net::systemd::Watchdog,
    repeat: Option<RpdoRepeat<'a>>,
    drain_pending: bool,
}

impl CommandWait<'_, '_> {
    /// The next payload on the command key, or `None` once `until` has
    /// passed. The bus is read after each payload is handled, as before.
    fn next_payload(&mut self, until: Instant) -> anyhow::Result<Option<(Vec<u8>, u64)>> {
        loop {
            if self.drain_pending {
                self.finish()?;
            }
            if let Some(r) = self.repeat.as_mut() {
                if Instant::now() >= r.at {
                    for f in r
                        .frames
                        .iter()
                        .filter(|f| f.id() != protocol::can::canopen::SYNC_COB)
                    {
                        if send_or_drop(self.link, f, SystemTime::now(), r.refused)? {
                            *r.count += 1;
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

    /// Reads what the bus holds (after the last payload handled).
    fn finish(&mut self) -> anyhow::Result<()> {
        self.drain_pending = false;
        while let Some(r) = self.link.recv(Duration::ZERO)? {
            let events = self.cycle.on_frame(&r.frame, log_time_ns(r.time));
            report(self.health, events, self.faults);
        }
        Ok(())
    }

    /// No impairment: each payload goes to the gate as it arrives, until
    /// `until` or, in lockstep, the answer to sample `k` (a SYNC without a
    /// sample, its TPDOs incomplete, has none to wait for). Returns whether
    /// sample k was answered, and whether its answer was accepted.
    fn direct(
        &mut self,
        lockstep: bool,
        k: u64,
        published: bool,
        until: Instant,
    ) -> anyhow::Result<(bool, bool)> {
        let mut answered = lockstep && !published;
        let mut accepted_answer = false;
        while !(lockstep && answered) {
            let Some((bytes, received)) = self.next_payload(until)? else {
                break;
            };
            let cycle = &mut *self.cycle;
            let answers = self
                .run
                .command(&bytes, received, self.health, |c| cycle.offer(c, k))?;
            answered |= answers.answers() == Some(k);
            accepted_answer |= answers == Handled::Accepted { answers: k };
        }
        Ok((answered, accepted_answer))
    }

    /// A command the link delivers now, to the gate; whether it was
    /// accepted, and whether it answers sample `k`.
    fn deliver(
        &mut self,
        network: &mut ImpairedNetwork,
        command: &ActuatorCommand,
        k: u64,
    ) -> anyhow::Result<(bool, bool)> {
        let cycle = &mut *self.cycle;
        let handled = self.run.delivered(command, self.health, |c| {
            let verdict = cycle.offer(c, k);
            network.count_offer(verdict);
            verdict
        })?;
        let accepted = matches!(handled, Handled::Accepted { .. });
        Ok((accepted, handled == Handled::Accepted { answers: k }))
    }

    /// Lockstep behind `[impairment]`: simulated time runs from SYNC k to
    /// SYNC k + 1 by the links' own delivery times. Each state delivered is
    /// published; a fresh one's answer is waited for (up to `deadline`,
    /// else a missed deadline) and sent into the command link at the
    /// state's delivery time (the controller takes no simulated time); any
    /// other command that arrives enters the link then too. The commands
    /// delivered before SYNC k + 1 meet the gate and act from that SYNC,
    /// as on the crane. Returns whether sample k's answer was accepted.
    fn impaired_lockstep(
        &mut self,
        network: &mut ImpairedNetwork,
        state_pub: &net::zenoh::pubsub::Publisher<'_>,
        k: u64,
        period_ns: u64,
        deadline: Duration,
        give_up_after_s: f64,
    ) -> anyhow::Result<bool> {
        let next_sync_ns = (k + 1) * period_ns;
        let mut accepted_answer = false;
        while let Some(at) = network.next_due_ns().filter(|&t| t < next_sync_ns) {
            for delivered in network.deliver_states(at) {
                self.run.publish_copy(delivered.state, state_pub)?;
                if !delivered.fresh {
                    continue;
                }
                let until = Instant::now() + deadline;
                let answer = loop {
                    let Some((bytes, _)) = self.next_payload(until)? else {
                        self.run
                            .missed(delivered.state.seq, give_up_after_s, self.health)?;
                        break None;
                    };
                    match self.run.decode_command(&bytes) {
                        Some(c) if c.answers_state_seq == delivered.state.seq => break Some(c),
                        // A late answer, or another publisher's: it crosses
                        // the network as well, and the gate judges it.
                        Some(c) => {
                            network.send_command(at, c);
                        }
                        None => {}
                    }
                };
                network.answer(at, answer);
            }
            for command in network.deliver_commands(at) {
                accepted_answer |= self.deliver(network, &command, k)?.1;
            }
        }
        Ok(accepted_answer)
    }

    /// Real time behind `[impairment]`: the links run on the wall clock
    /// since the loop's start; until `until` (the next SYNC), each command
    /// that arrives enters the command link, and states and commands are
    /// delivered at their due instants (the wait wakes for each). Returns
    /// whether the gate accepted any command, and whether sample k's answer.
    fn impaired_realtime(
        &mut self,
        network: &mut ImpairedNetwork,
        state_pub: &net::zenoh::pubsub::Publisher<'_>,
        started: Instant,
        k: u64,
        until: Instant,
    ) -> anyhow::Result<(bool, bool)> {
        let now_ns = || started.elapsed().as_nanos() as u64;
        let (mut accepted_any, mut accepted_answer) = (false, false);
        loop {
            let due = network
                .next_due_ns()
                .map_or(until, |t| until.min(started + Duration::from_nanos(t)));
            if let Some((bytes, _)) = self.next_payload(due)? {
                if let Some(c) = self.run.decode_command(&bytes) {
                    network.send_command(now_ns(), c);
                }
            }
            let now = now_ns();
            for delivered in network.deliver_states(now) {
                self.run.publish_copy(delivered.state, state_pub)?;
            }
            for command in network.deliver_commands(now) {
                let (accepted, answer) = self.deliver(network, &command, k)?;
                accepted_any |= accepted;
                accepted_answer |= answer;
            }
            if Instant::now() >= until {
                return Ok((accepted_any, accepted_answer));
            }
        }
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
            OperatorAction::AcknowledgeFault => {
                *acknowledges += 1;
                reconfigure_rebooted(link, cycle, last_frames, progress, health, faults);
                match cycle.acknowledge() {
                    Ok(cleared) => {
                        let n = cleared.len();
                        report(health, cleared, faults);
                        (
                            true,
                            format!("{n} faults cleared, drives re-enabled from where they stand"),
                        )
                    }
                    Err(refused) => {
                        tracing::warn!(operator = op.operator, %refused, "acknowledge refused");
                        (false, refused.to_string())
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

/// The loop: one SYNC per period (on the clock, or on the answer in
/// lockstep). Each step of a period is a function of its own but the wait
/// for the answer, which is the loop matrix (lockstep or real time, direct
/// or impaired) that plant-sim's service writes again: it stays here, in
/// order, until the plant edge's crate writes it once for both (issue 19).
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
    let faults = &mut tally.faults;
    let config = cycle.config().clone();
    let crane = config.gateway.crane;
    let period = Duration::from_nanos(config.period_ns());
    // How long a wait on the bus lasts before the loop marks its progress.
    let heartbeat = Duration::from_millis(u64::from(config.gateway.heartbeat_ms));
    let consumer = Duration::from_millis(u64::from(config.gateway.drive_consumer_heartbeat_ms));
    let mut diagnosed_own_fault = false;
    let started = Instant::now();
    let mut k: u64 = 0;
    let mut missed_last = false;
    let mut network = impaired_network(&config);
    // The loop itself feeds the systemd watchdog: a hung loop is restarted
    // (and, while it hangs, the drives' RPDO timeout has stopped them).
    let mut watchdog = net::systemd::Watchdog::from_env();
    net::systemd::realtime_thread_or_warn(
        args.realtime_priority,
        args.loop_cpus.as_ref(),
        "the gateway's loop",
    );
    // The latest period's frames: its RPDOs are kept going while a rebooted
    // node is configured again between periods.
    let mut last_frames: Vec<protocol::can::CanFrame> = Vec::new();
    // The error-frame text the status shows.
    let mut shown_bus_error: Option<String> = None;
    loop {
        if args.periods.is_some_and(|n| k > n) {
            break;
        }
        if args.inject_loop_hang_at == Some(k) {
            hang_for_the_watchdog_test();
        }
        watchdog.feed();
        let sync_at = started + period * (k as u32);
        if !args.lockstep {
            let now = Instant::now();
            if sync_at > now {
                std::thread::sleep(sync_at - now);
            }
        }
        take_operator_commands(
            operators,
            run,
            link,
            cycle,
            &last_frames,
            progress,
            health,
            (&mut tally.acknowledges, faults),
            status,
        )?;
        let now = SystemTime::now();
        let (frames, events) = cycle.next_sync(log_time_ns(now));
        let tripped = events
            .iter()
            .any(|e| e.code == protocol::FaultCode::CommandTimeout);
        if tripped {
            run.tripped(crane, k, health);
        }
        let mut all_sent = true;
        for f in &frames {
            all_sent &= send_or_drop(link, f, now, &mut tally.refused_by_interface)?;
        }
        let events = cycle.transmitted(all_sent);
        report(health, events, faults);
        // The drives' RPDO timeout runs from here: the repeats below are
        // timed from this send, not from when the wait for a command
        // starts (on a slow machine the collection and the publication
        // took longer than the timeout, and the drives faulted).
        let rpdos_sent = Instant::now();
        // Collect this SYNC's TPDOs until all are in or the window ends.
        // The window is judged by each frame's logged time, as the replay
        // judges it: a frame received before the window's end counts even
        // if the loop reads it after its wait timed out, and one received
        // after it goes to the cycle after the sample, or a replay would
        // put it on the other side of the sample (a real-time run on a
        // loaded machine once diverged there).
        let rpdo_timeout = Duration::from_millis(u64::from(config.gateway.drive_rpdo_timeout_ms));
        let window = config.collection_window(args.lockstep);
        let window_end_ns = log_time_ns(now) + window.as_nanos() as u64;
        let collect_until = Instant::now() + window;
        let after_window = collect_tpdos(
            link,
            cycle,
            (health, faults),
            progress,
            (window_end_ns, collect_until),
            heartbeat,
        )?;
        let end = cycle.collection_end_ns(window.as_nanos() as u64);
        let (sample, events) = cycle.sample(end);
        report(health, events, faults);
        let published = sample.is_some();
        let latched_at_sample = !cycle.latched().is_empty();
        if let Some((frame, received_ns)) = after_window {
            let events = cycle.on_frame(&frame, received_ns);
            report(health, events, faults);
        }
        let sample = sample.map(|mut sample| {
            sample.status.set(StatusBits::DEADLINE_MISSED, missed_last);
            if args.lockstep {
                sample.status = sample.status | StatusBits::LOCKSTEP;
            }
            sample
        });
        // The network's clock: the SYNC count in lockstep (so that a run
        // repeats), the wall clock since the loop's start in real time.
        let net_now_ns = if args.lockstep {
            k * config.period_ns()
        } else {
            started.elapsed().as_nanos() as u64
        };
        match (sample, network.as_mut()) {
            (Some(sample), None) => run.publish(sample, state_pub)?,
            (Some(mut sample), Some(network)) => {
                // Recorded as taken (the replay needs every sample the
                // cycle produced); published as the link delivers it.
                sample.publish_unix_ns = protocol::unix_now_ns();
                run.record_sample(&sample)?;
                network.send_state(net_now_ns, sample);
            }
            (None, _) => {}
        }
        let mut wait = CommandWait {
            link,
            cycle,
            rx,
            run,
            health,
            faults,
            progress,
            watchdog: &mut watchdog,
            repeat: args.lockstep.then(|| RpdoRepeat {
                frames: &frames,
                every: rpdo_timeout / 2,
                at: rpdos_sent + rpdo_timeout / 2,
                count: &mut tally.rpdo_repeats,
                refused: &mut tally.refused_by_interface,
            }),
            drain_pending: false,
        };
        // Commands: in lockstep until the one answering this sample, else
        // until the next SYNC is due. `missed`: the sample's deadline was
        // missed and is still to be counted.
        let (missed, accepted_answer) = match network.as_mut() {
            None => {
                let until = if args.lockstep {
                    Instant::now() + Duration::from_millis(args.deadline_ms)
                } else {
                    started + period * (k as u32 + 1)
                };
                let (answered, accepted_answer) =
                    wait.direct(args.lockstep, k, published, until)?;
                (published && !answered, accepted_answer)
            }
            Some(network) if args.lockstep => {
                let accepted_answer = wait.impaired_lockstep(
                    network,
                    state_pub,
                    k,
                    config.period_ns(),
                    Duration::from_millis(args.deadline_ms),
                    args.give_up_after_s,
                )?;
                // Each fresh state's deadline was counted where it was due.
                (false, accepted_answer)
            }
            Some(network) => {
                let until = started + period * (k as u32 + 1);
                let (accepted_any, accepted_answer) =
                    wait.impaired_realtime(network, state_pub, started, k, until)?;
                (published && !accepted_any, accepted_answer)
            }
        };
        wait.finish()?;
        // Lockstep runs as fast as the chain answers; with no node left to
        // answer, at the crane's period, or its SYNCs would pile up faster
        // than the bus carries them. (After the sample, as the wait for a
        // command is: the replay sees the same order.)
        if args.lockstep && !cycle.awaits_a_node() {
            let due = started + period * (k as u32 + 1);
            read_bus_until(link, cycle, (health, faults), progress, due, heartbeat)?;
        }
        // The status bit of the next sample: this one's answer was not
        // accepted in time. Not judged while a fault is latched (commands
        // are refused then), and decided from what the run record keeps,
        // so that a replay sets it alike.
        missed_last = published && !accepted_answer && !latched_at_sample;
        if missed && args.lockstep {
            run.missed(k, args.give_up_after_s, health)?;
        } else if missed {
            run.summary.missed_deadlines += 1;
            run.summary.deterministic = false;
        }
        name_own_heartbeat_fault(
            cycle,
            (own_heartbeat, consumer),
            &mut diagnosed_own_fault,
            health,
            faults,
        );
        // The bus's error frames only when they say something new: no
        // string work in the loop otherwise.
        let bus_error_changed = link.last_bus_error != shown_bus_error;
        if bus_error_changed {
            shown_bus_error.clone_from(&link.last_bus_error);
        }
        status.show_period(
            cycle,
            bus_error_changed.then_some(shown_bus_error.as_deref()),
        );
        // Once a period, so that a killed gateway's record is complete up
        // to its last period, as its CAN log is up to its last frame.
        if let Some(r) = run.record.as_mut() {
            r.flush()?;
        }
        run.maybe_report(k + 1, loop_pub);
        last_frames = frames;
        k += 1;
    }
    run.summary.loop_wall_s = started.elapsed().as_secs_f64();
    run.summary.impairment = network.map(|n| n.report());
    Ok(())
}
