//! One control period at the plant edge, as every edge runs it: the small
//! trait an edge implements for the loop matrix (offer a command to its
//! gate, run its next step), and the period behind `[impairment]` in
//! simulated time, which the in-process harness and both lockstep services
//! share so that their runs agree bit for bit.
//!
//! An edge with steps (the simulated crane: its physics steps) applies
//! what its gate accepted from the next step on, so whatever the network
//! delivers is handled at the first step at or after its delivery; an edge
//! without steps (the gateway: its cycle sends what it accepted at the
//! next SYNC) handles each delivery at its own instant.

use protocol::ActuatorCommand;

use crate::acceptance::Verdict;
use crate::impairment::{DeliveredState, ImpairedNetwork};

/// What the loop matrix asks of a plant edge within a period.
pub trait Steps {
    /// What a step can fail with.
    type Error;

    /// Offers a command to the edge's gate now; the period's sample is the
    /// newest one a command may answer.
    fn offer(&mut self, cmd: &ActuatorCommand) -> Verdict;

    /// Steps per period (0: an edge without steps).
    fn steps_per_period(&self) -> u32;

    /// The next step's start, ns after the period's start; `None` once
    /// every step of the period ran (always, for an edge without steps).
    fn next_step_ns(&self) -> Option<u64>;

    /// Runs the period's next step.
    fn step(&mut self) -> Result<(), Self::Error>;
}

/// What became of a period's commands at the gate.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Offered {
    /// The gate accepted a command.
    pub accepted_any: bool,
    /// The gate accepted the answer to the period's sample.
    pub accepted_answer: bool,
}

impl Offered {
    /// Takes in one verdict on `cmd`, the answer if it answers `sample`.
    pub fn count(&mut self, cmd: &ActuatorCommand, verdict: &Verdict, sample: u64) {
        if verdict.is_ok() {
            self.accepted_any = true;
            self.accepted_answer |= cmd.answers_state_seq == sample;
        }
    }
}

/// Runs the edge's steps that start before `t_ns` (ns after the period's
/// start).
pub fn step_until<E: Steps>(edge: &mut E, t_ns: u64) -> Result<(), E::Error> {
    while edge.next_step_ns().is_some_and(|s| s < t_ns) {
        edge.step()?;
    }
    Ok(())
}

/// Where the edge handles a message the link delivers at `due_ns`: the
/// first step at or after it on the period's grid (an edge with steps;
/// past the last step, the next period's start), else `due_ns` itself.
fn handled_at<E: Steps>(edge: &E, due_ns: u64, (t0_ns, period_ns): (u64, u64)) -> u64 {
    match edge.steps_per_period() {
        0 => due_ns.max(t0_ns),
        steps => {
            let h = period_ns / u64::from(steps);
            t0_ns + due_ns.saturating_sub(t0_ns).div_ceil(h) * h
        }
    }
}

/// The controller's side of an impaired lockstep period, and how the
/// edge takes the commands its link delivers.
pub trait ImpairedSide<E: Steps> {
    /// What the side can fail with (a step's failure among them).
    type Error: From<E::Error>;

    /// A state the link delivers: for a fresh one (the only kind the
    /// controller's seq filter lets through) the controller's answer, or
    /// `None` if none came in time. Any other command that reached the
    /// edge meanwhile (a late answer, another publisher's) goes into
    /// `late`; those and the answer enter the command link then.
    fn state(
        &mut self,
        edge: &mut E,
        delivered: &DeliveredState,
        late: &mut Vec<ActuatorCommand>,
    ) -> Result<Option<ActuatorCommand>, Self::Error>;

    /// A command the link delivers: offered to the edge's gate (and
    /// counted or recorded as the edge does); the gate's verdict.
    fn deliver(&mut self, edge: &mut E, command: &ActuatorCommand) -> Result<Verdict, Self::Error>;
}

/// One lockstep period behind `[impairment]`, in simulated time from
/// `t0_ns` for `period_ns` (the period's sample, seq `sample`, already
/// sent into the state link): each message the links deliver is handled
/// at the instant the edge takes it ([`Steps`]), the states by `side`'s
/// controller, the commands by the gate; the edge's steps run between, so
/// that each delivery acts from the step at or after it. The network
/// counts the gate's verdicts.
pub fn impaired_lockstep<E: Steps, S: ImpairedSide<E>>(
    edge: &mut E,
    network: &mut ImpairedNetwork,
    (t0_ns, period_ns, sample): (u64, u64, u64),
    side: &mut S,
) -> Result<Offered, S::Error> {
    let end_ns = t0_ns + period_ns;
    let mut offered = Offered::default();
    let mut late = Vec::new();
    while let Some(at) = network
        .next_due_ns()
        .map(|due| handled_at(edge, due, (t0_ns, period_ns)))
        .filter(|&at| at < end_ns)
    {
        step_until(edge, at - t0_ns)?;
        for delivered in network.deliver_states(at) {
            let answer = side.state(edge, &delivered, &mut late)?;
            for command in late.drain(..) {
                network.send_command(at, command);
            }
            if delivered.fresh {
                network.answer(at, answer);
            }
        }
        for command in network.deliver_commands(at) {
            let verdict = side.deliver(edge, &command)?;
            offered.count(&command, &verdict, sample);
            network.count_offer(verdict);
        }
    }
    step_until(edge, period_ns)?;
    Ok(offered)
}
