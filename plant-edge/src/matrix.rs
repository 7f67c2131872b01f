//! The loop matrix, written once for every plant edge: lockstep or real
//! time, a direct or an impaired network (`[impairment]`), around an edge
//! that takes a sample, offers commands to its gate and advances one
//! period ([`LoopEdge`]). plant-sim's simulated crane and the gateway's
//! CAN cycle both run through [`run`]; what differs between them is said
//! by the edge (its steps, its wait, its end of period) and by its
//! [`LoopFlags`], not by a loop of its own.
//!
//! One period k:
//! 1. in real time, the wait until the period's instant (the previous
//!    period's tail);
//! 2. [`LoopEdge::sample`]: sample k is taken (none, if the edge has none
//!    this period);
//! 3. it goes out: published (direct), or sent into the state link;
//! 4. the wait for commands, as the matrix says: in lockstep until the
//!    answer to sample k or the deadline, in real time until the next
//!    period's instant; each command offered to the gate as it arrives
//!    (direct) or sent into the command link and offered when the link
//!    delivers it (impaired); the edge's steps run meanwhile;
//! 5. a missed deadline counted, [`LoopEdge::advance`] ends the period,
//!    the loop telemetry reported once a second.

use std::time::{Duration, Instant};

use net::health::Health;
use protocol::{ActuatorCommand, StateSample};
use zenoh::pubsub::Publisher;

use crate::acceptance::Verdict;
use crate::impairment::{DeliveredState, ImpairedNetwork, ImpairmentReport};
use crate::period::{self, ImpairedSide, Offered, Steps};
use crate::service::Accounting;
use crate::summary::Handled;

/// A payload from the command key, with its receive time (Unix ns).
pub type Payload = (Vec<u8>, u64);

/// What a run's record keeps of an impaired network, and what the edge
/// publishes of it: the one place the two edges differ in what they
/// record, each for a reason of its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Record {
    /// What crossed the Zenoh edge (plant-sim): each state as it is
    /// published, each command as it arrives; the gate's verdicts on
    /// delivered commands are the network's report. In lockstep only the
    /// fresh states are published (the ones the in-process controller is
    /// asked about), so that the record is the in-process run's.
    Wire,
    /// What the edge took and judged (the gateway, whose replay re-runs
    /// its cycle from the record): each state as it is taken, before the
    /// link; each delivered command as the gate judges it. Every copy the
    /// state link delivers is published.
    Edge,
}

/// The flags every edge's loop shares.
#[derive(Debug, Clone, Copy)]
pub struct LoopFlags {
    /// Lockstep (each period waits for its answer) or real time.
    pub lockstep: bool,
    /// Lockstep: how long an answer is waited for.
    pub deadline: Duration,
    /// Fail once no command was accepted for this long after a missed
    /// deadline; `None`: never (an edge that must keep its crane safe
    /// whatever the controller does counts the miss and goes on).
    pub give_up_after_s: Option<f64>,
    /// The last period's k (its sample is the run's last).
    pub last_period: u64,
    /// Whether the last sample's answer is waited for (the gateway: its
    /// crane goes on after the run; plant-sim: the scenario ends with its
    /// last sample, which no physics follows).
    pub answer_last: bool,
    /// Real time: when period 0 begins, after the loop starts.
    pub start_delay: Duration,
    /// What the record keeps under `[impairment]`.
    pub record: Record,
    /// Real time: the last stretch before each period's instant polled,
    /// not slept.
    pub spin: Duration,
}

/// Where the loop reports: the run's accounting, the health key, the
/// state and loop-telemetry publishers.
pub struct EdgeIo<'a, 'z> {
    /// The run's counts and record.
    pub run: &'a mut Accounting,
    /// The health key.
    pub health: &'a mut Health<'z>,
    /// The state key.
    pub state_pub: &'a Publisher<'z>,
    /// The loop-telemetry key.
    pub loop_pub: &'a Publisher<'z>,
}

/// The sample a period begins with.
#[derive(Debug, Clone, Copy)]
pub struct Taken {
    /// Sample k (`None`: the edge has none this period, e.g. the gateway's
    /// TPDOs incomplete).
    pub sample: Option<StateSample>,
    /// The edge's watchdog tripped as the period began.
    pub watchdog_tripped: bool,
}

/// What became of a period.
#[derive(Debug, Clone, Copy, Default)]
pub struct PeriodOutcome {
    /// Its sample went out.
    pub published: bool,
    /// A command answering its sample arrived (direct network).
    pub answered: bool,
    /// The gate's verdicts on the period's commands.
    pub offered: Offered,
    /// Its deadline was missed (counted by the loop; under impaired
    /// lockstep each fresh state's deadline is counted where it was due).
    pub missed: bool,
}

/// A plant edge as the loop matrix drives it: [`Steps`] (offer a command,
/// run a step) plus the period's beginning, its wait and its end.
pub trait LoopEdge: Steps<Error = anyhow::Error> {
    /// Takes sample k; `previous` is what became of period k - 1 (the
    /// sample's deadline bit).
    fn sample(
        &mut self,
        k: u64,
        previous: &PeriodOutcome,
        io: &mut EdgeIo<'_, '_>,
    ) -> anyhow::Result<Taken>;

    /// The next payload on the command key, or `None` once `until` has
    /// passed; the edge keeps itself going meanwhile (its bus read, its
    /// watchdogs fed).
    fn next_payload(
        &mut self,
        until: Instant,
        io: &mut EdgeIo<'_, '_>,
    ) -> anyhow::Result<Option<Payload>>;

    /// Whether the edge was asked to stop (a signal): the loop ends before
    /// the next period as it ends after its last, its summary written.
    fn stop_requested(&self) -> bool {
        false
    }

    /// Ends period k; whether the edge's watchdog tripped.
    fn advance(
        &mut self,
        k: u64,
        outcome: &PeriodOutcome,
        io: &mut EdgeIo<'_, '_>,
    ) -> anyhow::Result<bool>;

    /// The period, ns.
    fn period_ns(&self) -> u64;
}

/// Runs the loop from period 0 to `flags.last_period`, behind `network` if
/// the crane's file has one; the network's report at the end.
pub fn run<E: LoopEdge>(
    edge: &mut E,
    flags: &LoopFlags,
    mut network: Option<ImpairedNetwork>,
    io: &mut EdgeIo<'_, '_>,
) -> anyhow::Result<Option<ImpairmentReport>> {
    let period = Duration::from_nanos(edge.period_ns());
    let delay = if flags.lockstep {
        Duration::ZERO
    } else {
        flags.start_delay
    };
    let started = Instant::now() + delay;
    let mut previous = PeriodOutcome::default();
    for k in 0..=flags.last_period {
        if edge.stop_requested() {
            tracing::info!(period = k, "stop requested: the loop ends here");
            break;
        }
        let mut wait = Wait {
            edge: &mut *edge,
            io: &mut *io,
            flags,
            started,
            at: started + period * (k as u32),
        };
        if !flags.lockstep {
            // Up to the period's instant (the previous period's wait ended
            // there: this is period 0's start, or the time its end took).
            // What arrives meanwhile waits for the sample to go out, so
            // that it counts toward this period, as a replay counts it.
            pace_until(wait.at, flags.spin);
            let overrun_after = period / wait.edge.steps_per_period().max(1);
            if Instant::now() > wait.at + overrun_after {
                wait.io.run.summary.overruns += 1;
            }
        }
        let sample = take_sample(wait.edge, wait.io, k, &previous)?;
        let published = sample.is_some();
        if let Some(sample) = sample {
            wait.send(sample, network.as_mut(), k)?;
        }
        if k == flags.last_period && !flags.answer_last {
            break;
        }
        let outcome = wait.commands(k, published, network.as_mut())?;
        end_period(edge, io, flags, k, &outcome)?;
        previous = outcome;
    }
    io.run.summary.loop_wall_s = started.elapsed().as_secs_f64();
    Ok(network.map(|n| n.report()))
}

/// Sample k taken (`None`: the edge has none this period), a watchdog
/// trip as the period began counted.
pub(crate) fn take_sample<E: LoopEdge>(
    edge: &mut E,
    io: &mut EdgeIo<'_, '_>,
    k: u64,
    previous: &PeriodOutcome,
) -> anyhow::Result<Option<StateSample>> {
    let taken = edge.sample(k, previous, io)?;
    if taken.watchdog_tripped {
        io.run.tripped(io.run.summary.crane_id, k, io.health);
    }
    Ok(taken.sample)
}

/// Period k's end: its missed deadline counted (the run given up on, if
/// the flags say so), the edge advanced, the loop telemetry reported.
pub(crate) fn end_period<E: LoopEdge>(
    edge: &mut E,
    io: &mut EdgeIo<'_, '_>,
    flags: &LoopFlags,
    k: u64,
    outcome: &PeriodOutcome,
) -> anyhow::Result<()> {
    if outcome.missed {
        match flags.give_up_after_s {
            Some(give_up) => io.run.missed(k, give_up, io.health)?,
            None => {
                io.run.summary.missed_deadlines += 1;
                io.run.summary.deterministic = false;
            }
        }
    }
    if edge.advance(k, outcome, io)? {
        io.run.tripped(io.run.summary.crane_id, k, io.health);
    }
    io.run.maybe_report(k + 1, io.loop_pub);
    Ok(())
}

/// A payload to the gate at once, counted toward sample k's answer.
pub(crate) fn offer_direct<E: LoopEdge>(
    edge: &mut E,
    io: &mut EdgeIo<'_, '_>,
    (bytes, received): Payload,
    k: u64,
    outcome: &mut PeriodOutcome,
) -> anyhow::Result<()> {
    let handled = io
        .run
        .command(&bytes, received, io.health, |c| edge.offer(c))?;
    outcome.answered |= handled.answers() == Some(k);
    if let Handled::Accepted { answers } = handled {
        outcome.offered.accepted_any = true;
        outcome.offered.accepted_answer |= answers == k;
    }
    Ok(())
}

/// Sleeps until `spin` before `at`, then polls the clock to it (a thread
/// woken from sleep at the period boundary would start the period a
/// scheduler tick late).
fn pace_until(at: Instant, spin: Duration) {
    let sleep_until = at.checked_sub(spin).unwrap_or(at);
    let now = Instant::now();
    if sleep_until > now {
        std::thread::sleep(sleep_until - now);
    }
    while Instant::now() < at {
        std::hint::spin_loop();
    }
}

/// One period's traffic between the edge and the network.
struct Wait<'w, 'a, 'z, E> {
    edge: &'w mut E,
    io: &'w mut EdgeIo<'a, 'z>,
    flags: &'w LoopFlags,
    /// The loop's start: the real-time network's clock runs from it.
    started: Instant,
    /// The period's instant on the wall clock (real time).
    at: Instant,
}

impl<E: LoopEdge> Wait<'_, '_, '_, E> {
    /// The network's clock: the period count in lockstep (so that a run
    /// repeats), the wall clock since the loop's start in real time.
    fn network_now_ns(&self, k: u64) -> u64 {
        if self.flags.lockstep {
            k * self.edge.period_ns()
        } else {
            self.started.elapsed().as_nanos() as u64
        }
    }

    /// Sample k goes out: published, or into the state link.
    fn send(
        &mut self,
        mut sample: StateSample,
        network: Option<&mut ImpairedNetwork>,
        k: u64,
    ) -> anyhow::Result<()> {
        let last = k == self.flags.last_period && !self.flags.answer_last;
        let Some(network) = network.filter(|_| !(self.flags.lockstep && last)) else {
            // Direct; or the last sample of an impaired lockstep run, as
            // the direct loop ends: published, not waited for.
            return self.io.run.publish(sample, self.io.state_pub);
        };
        if self.flags.record == Record::Edge {
            sample.publish_unix_ns = protocol::unix_now_ns();
            self.io.run.record_sample(&sample)?;
        }
        network.send_state(self.network_now_ns(k), sample);
        if !self.flags.lockstep {
            for delivered in network.deliver_states(self.network_now_ns(k)) {
                publish_delivered(self.io, self.flags.record, &delivered)?;
            }
        }
        Ok(())
    }

    /// The commands of period k, as the matrix says.
    fn commands(
        &mut self,
        k: u64,
        published: bool,
        network: Option<&mut ImpairedNetwork>,
    ) -> anyhow::Result<PeriodOutcome> {
        let mut outcome = PeriodOutcome {
            published,
            ..PeriodOutcome::default()
        };
        // Real time: until the next period's instant, less the stretch
        // the loop polls the clock through before it.
        let next = self.at + Duration::from_nanos(self.edge.period_ns());
        let next = next.checked_sub(self.flags.spin).unwrap_or(next);
        match (network, self.flags.lockstep) {
            (None, true) => {
                // A period without a sample has no answer to wait for.
                let until = Instant::now() + self.flags.deadline;
                while published && !outcome.answered {
                    let Some(payload) = self.edge.next_payload(until, self.io)? else {
                        break;
                    };
                    offer_direct(self.edge, self.io, payload, k, &mut outcome)?;
                }
                outcome.missed = published && !outcome.answered;
            }
            (None, false) => {
                self.until(next, None, k, &mut outcome)?;
                outcome.missed = published && !outcome.answered;
            }
            (Some(network), true) => {
                let period_ns = self.edge.period_ns();
                let mut side = LockstepSide {
                    io: &mut *self.io,
                    flags: self.flags,
                };
                outcome.offered = period::impaired_lockstep(
                    &mut *self.edge,
                    network,
                    (k * period_ns, period_ns, k),
                    &mut side,
                )?;
            }
            (Some(network), false) => {
                self.until(next, Some(network), k, &mut outcome)?;
                outcome.missed = published && !outcome.offered.accepted_any;
            }
        }
        Ok(outcome)
    }

    /// Real time until `until`, the edge's steps on the wall clock. On a
    /// direct network
    /// each payload goes to the gate as it arrives; behind an impaired
    /// one each command enters the command link at its arrival, and
    /// states and commands are delivered at their instants (the commands
    /// at the edge's next step, for an edge with steps).
    fn until(
        &mut self,
        until: Instant,
        mut network: Option<&mut ImpairedNetwork>,
        k: u64,
        outcome: &mut PeriodOutcome,
    ) -> anyhow::Result<()> {
        let stepped = self.edge.steps_per_period() > 0;
        loop {
            let step_at = self
                .edge
                .next_step_ns()
                .map(|s| self.at + Duration::from_nanos(s));
            let due = network.as_ref().and_then(|n| match stepped {
                true => n.next_state_due_ns(),
                false => n.next_due_ns(),
            });
            let wake = [
                Some(until),
                step_at,
                due.map(|ns| self.started + Duration::from_nanos(ns)),
            ]
            .into_iter()
            .flatten()
            .min()
            .unwrap_or(until);
            if let Some(payload) = self.edge.next_payload(wake, self.io)? {
                match network.as_deref_mut() {
                    None => offer_direct(self.edge, self.io, payload, k, outcome)?,
                    Some(network) => {
                        if let Some(command) = arrived(self.io, self.flags.record, payload)? {
                            network.send_command(self.network_now_ns(k), command);
                        }
                    }
                }
                continue;
            }
            let step_due = step_at.filter(|s| Instant::now() >= *s);
            if let Some(network) = network.as_deref_mut() {
                let now_ns = self.network_now_ns(k);
                for delivered in network.deliver_states(now_ns) {
                    publish_delivered(self.io, self.flags.record, &delivered)?;
                }
                // Commands meet the gate at the next step (or at once).
                let gate_ns = match (stepped, step_due) {
                    (false, _) => Some(now_ns),
                    (true, Some(s)) => {
                        Some(s.saturating_duration_since(self.started).as_nanos() as u64)
                    }
                    (true, None) => None,
                };
                for command in gate_ns
                    .map(|t| network.deliver_commands(t))
                    .unwrap_or_default()
                {
                    let verdict = judge(&mut *self.edge, self.io, self.flags.record, &command)?;
                    outcome.offered.count(&command, &verdict, k);
                    network.count_offer(verdict);
                }
            }
            if step_due.is_some() {
                self.edge.step()?;
            } else if Instant::now() >= until {
                return Ok(());
            }
        }
    }
}

/// A state the link delivered, published as the record says.
fn publish_delivered(
    io: &mut EdgeIo<'_, '_>,
    record: Record,
    delivered: &DeliveredState,
) -> anyhow::Result<()> {
    match record {
        Record::Wire => io.run.publish(delivered.state, io.state_pub),
        Record::Edge => io.run.publish_copy(delivered.state, io.state_pub),
    }
}

/// A payload that arrived while the network is impaired: the command it
/// carries, for the command link (recorded now, or when the gate judges
/// it, as the record says).
fn arrived(
    io: &mut EdgeIo<'_, '_>,
    record: Record,
    (bytes, received): Payload,
) -> anyhow::Result<Option<ActuatorCommand>> {
    match record {
        Record::Wire => io.run.arrived(&bytes, received),
        Record::Edge => Ok(io.run.decode_command(&bytes)),
    }
}

/// The gate's verdict on a command the link delivered, counted and
/// recorded as the record says.
fn judge<E: Steps>(
    edge: &mut E,
    io: &mut EdgeIo<'_, '_>,
    record: Record,
    command: &ActuatorCommand,
) -> anyhow::Result<Verdict> {
    match record {
        Record::Wire => Ok(edge.offer(command)),
        Record::Edge => {
            let mut verdict = None;
            io.run.delivered(command, io.health, |c| {
                let v = edge.offer(c);
                verdict = Some(v);
                v
            })?;
            verdict.ok_or_else(|| anyhow::anyhow!("the gate did not judge a delivered command"))
        }
    }
}

/// The controller's side of an impaired lockstep period over Zenoh: each
/// delivered state published as the record says, a fresh one's answer
/// waited for up to the deadline (a miss counted where it was due).
struct LockstepSide<'s, 'a, 'z> {
    io: &'s mut EdgeIo<'a, 'z>,
    flags: &'s LoopFlags,
}

impl<E: LoopEdge> ImpairedSide<E> for LockstepSide<'_, '_, '_> {
    type Error = anyhow::Error;

    fn state(
        &mut self,
        edge: &mut E,
        delivered: &DeliveredState,
        late: &mut Vec<ActuatorCommand>,
    ) -> anyhow::Result<Option<ActuatorCommand>> {
        if self.flags.record == Record::Wire && !delivered.fresh {
            return Ok(None);
        }
        publish_delivered(self.io, self.flags.record, delivered)?;
        if !delivered.fresh {
            return Ok(None);
        }
        let seq = delivered.state.seq;
        let until = Instant::now() + self.flags.deadline;
        loop {
            let Some(payload) = edge.next_payload(until, self.io)? else {
                let give_up = self.flags.give_up_after_s.unwrap_or(f64::INFINITY);
                self.io.run.missed(seq, give_up, self.io.health)?;
                return Ok(None);
            };
            match arrived(self.io, self.flags.record, payload)? {
                Some(c) if c.answers_state_seq == seq => return Ok(Some(c)),
                // A late answer, or another publisher's: it crosses the
                // network as well, and the gate judges it.
                Some(c) => late.push(c),
                None => {}
            }
        }
    }

    fn deliver(&mut self, edge: &mut E, command: &ActuatorCommand) -> anyhow::Result<Verdict> {
        judge(edge, self.io, self.flags.record, command)
    }
}
