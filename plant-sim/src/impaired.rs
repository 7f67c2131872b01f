//! The plant edge behind an impaired network (`[impairment]`, see
//! [`plant_edge::impairment`]), in simulated time.
//!
//! One control period k runs at physics-step resolution:
//! 1. sample k is sent into the state link at its sample time t_k;
//! 2. at each physics step t_k + i h, the states due are delivered to the
//!    controller side (`answer`), whose command (if any) is sent into the
//!    command link at that instant; then the commands due are offered to the
//!    acceptance gate, and the gate ramps for one step;
//! 3. the watchdog runs at the period's end, as in real time.
//!
//! The controller side is a closure: the controller itself in-process, or
//! the lockstep service's publish-and-wait over Zenoh. Both see the same
//! states at the same simulated instants, so a lockstep run under
//! impairment reproduces the in-process one bit for bit.
//!
//! The controller only answers a state newer than every one it has had
//! (its seq filter): a duplicate or an overtaken state gets no answer, and
//! the lockstep service must not wait for one ([`plant_edge::impairment::DeliveredState`]).
//!
//! Chosen: with a perfect link (`is_perfect`) the caller uses the plain
//! [`DirectEdge`] path instead, whose commands act from the period's
//! start; the impaired path lets a command act from the physics step it
//! arrives in, as on a real network, so a zero-delay impaired run differs
//! from an unimpaired one by the ramp's discretisation only.

use plant_edge::acceptance::{Tick, Verdict};
pub use plant_edge::impairment::ImpairmentReport;
use plant_edge::impairment::{DeliveredState, ImpairedNetwork, LinkImpairment};
use plant_edge::period::ImpairedSide;
use protocol::{ActuatorCommand, StateSample};

use crate::edge::DirectEdge;
use crate::sim::SimError;

/// The direct edge behind an impaired network.
#[derive(Debug)]
pub struct ImpairedEdge {
    edge: DirectEdge,
    net: ImpairedNetwork,
}

impl ImpairedEdge {
    /// `edge` behind `link` (stream 0 for states, 1 for commands).
    pub fn new(edge: DirectEdge, link: &LinkImpairment) -> Self {
        ImpairedEdge {
            edge,
            net: ImpairedNetwork::new(link),
        }
    }

    /// The edge behind the links.
    pub fn edge(&self) -> &DirectEdge {
        &self.edge
    }

    /// The counts so far (the links' in-flight copies are neither lost nor
    /// delivered yet).
    pub fn report(&self) -> ImpairmentReport {
        self.net.report()
    }

    /// One control period: sample k goes out, states and commands cross
    /// the links at physics-step resolution, `answer` stands for the
    /// controller and is asked only about fresh states (the ones its seq
    /// filter lets through). Its error ends the period.
    pub fn period<E: From<SimError>>(
        &mut self,
        mut answer: impl FnMut(&StateSample) -> Result<Option<ActuatorCommand>, E>,
    ) -> Result<Tick, E> {
        let sample = self.edge.state_sample(0);
        let t0 = sample.sample_time_ns;
        self.net.send_state(t0, sample);
        let period_ns = self.edge.simulation().period_ns();
        plant_edge::period::impaired_lockstep(
            &mut self.edge,
            &mut self.net,
            (t0, period_ns, sample.seq),
            &mut InProcess(&mut answer, std::marker::PhantomData),
        )?;
        Ok(self.edge.finish_steps()?)
    }
}

/// The in-process controller as the impaired period's other side: asked
/// about fresh states only; the gate's verdicts are the network's count.
struct InProcess<F, E>(F, std::marker::PhantomData<E>);

impl<F, E> ImpairedSide<DirectEdge> for InProcess<F, E>
where
    F: FnMut(&StateSample) -> Result<Option<ActuatorCommand>, E>,
    E: From<SimError>,
{
    type Error = E;

    fn state(
        &mut self,
        _: &mut DirectEdge,
        delivered: &DeliveredState,
        _: &mut Vec<ActuatorCommand>,
    ) -> Result<Option<ActuatorCommand>, E> {
        match delivered.fresh {
            true => (self.0)(&delivered.state),
            false => Ok(None),
        }
    }

    fn deliver(&mut self, edge: &mut DirectEdge, command: &ActuatorCommand) -> Result<Verdict, E> {
        Ok(edge.offer(command))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PlantScenario;
    use protocol::CommandMode;
    use std::collections::BTreeMap;

    fn scenario() -> PlantScenario {
        PlantScenario::from_toml_str(crate::config::tests::MINIMAL).unwrap()
    }

    /// A controller that answers each state with a fixed setpoint.
    fn run(link: &LinkImpairment, periods: u64) -> (Vec<f64>, ImpairmentReport) {
        let s = scenario();
        let mut edge = ImpairedEdge::new(DirectEdge::new(&s, 1).unwrap(), link);
        let mut seq = 0;
        let mut applied = Vec::new();
        for _ in 0..periods {
            let tick = edge
                .period(|state| -> Result<_, SimError> {
                    seq += 1;
                    Ok(Some(ActuatorCommand {
                        crane_id: 1,
                        seq,
                        answers_state_seq: state.seq,
                        state_receive_unix_ns: 0,
                        publish_unix_ns: 0,
                        skew_displacement_m: 0.1,
                        mode: CommandMode::Track,
                    }))
                })
                .unwrap();
            applied.push(tick.applied_m);
        }
        (applied, edge.report())
    }

    /// The controller of [`stepped_period_is_the_physics_step_grid`]: a
    /// setpoint from the state it answers, so the physics feels each
    /// command's timing.
    fn answer_of(state: &StateSample) -> ActuatorCommand {
        ActuatorCommand {
            crane_id: 1,
            seq: state.seq + 1,
            answers_state_seq: state.seq,
            state_receive_unix_ns: 0,
            publish_unix_ns: 0,
            skew_displacement_m: (0.05 + 3.0 * state.twist_angle_rad).clamp(-0.3, 0.3),
            mode: CommandMode::Track,
        }
    }

    /// The period as it was written before the loop matrix (each physics
    /// step t_k + i h: the states due delivered and answered, the commands
    /// due offered, then the step), against which the stepped period
    /// ([`plant_edge::period::impaired_lockstep`]) must agree bit for bit.
    fn grid_period(edge: &mut DirectEdge, net: &mut ImpairedNetwork) -> Tick {
        let sample = edge.state_sample(0);
        let t0 = sample.sample_time_ns;
        net.send_state(t0, sample);
        let step_ns = edge.simulation().period_ns() / u64::from(edge.simulation().substeps());
        edge.advance_live(|i, gate, latest| {
            let now = t0 + u64::from(i) * step_ns;
            for delivered in net.deliver_states(now) {
                if delivered.fresh {
                    net.answer(now, Some(answer_of(&delivered.state)));
                }
            }
            for command in net.deliver_commands(now) {
                net.count_offer(gate.offer(&command, latest));
            }
        })
        .unwrap()
    }

    #[test]
    fn stepped_period_is_the_physics_step_grid() {
        let s = scenario();
        for seed in 0..8 {
            let link = LinkImpairment {
                seed,
                delay_ms: 2.0,
                jitter_ms: 3.0,
                loss: 0.05,
                duplicate: 0.05,
                reorder: 0.05,
                reorder_ms: 7.0,
                ..LinkImpairment::default()
            };
            let mut stepped = ImpairedEdge::new(DirectEdge::new(&s, 1).unwrap(), &link);
            let mut reference = DirectEdge::new(&s, 1).unwrap();
            let mut net = ImpairedNetwork::new(&link);
            for k in 0..300 {
                let a = stepped
                    .period(|state| -> Result<_, SimError> { Ok(Some(answer_of(state))) })
                    .unwrap();
                let b = grid_period(&mut reference, &mut net);
                assert_eq!(
                    a.applied_m.to_bits(),
                    b.applied_m.to_bits(),
                    "seed {seed}, period {k}"
                );
                assert_eq!(a.watchdog_tripped, b.watchdog_tripped);
                assert_eq!(stepped.edge().state_sample(0), reference.state_sample(0));
            }
            assert_eq!(stepped.report(), net.report(), "seed {seed}");
        }
    }

    #[test]
    fn a_delay_shows_in_when_the_trolleys_start_moving_and_stale_commands_are_refused() {
        let (prompt, _) = run(&LinkImpairment::default(), 10);
        let late = LinkImpairment {
            delay_ms: 6.0,
            ..LinkImpairment::default()
        };
        let (delayed, report) = run(&late, 10);
        // 6 ms each way: the answer to sample 0 arrives at 12 ms, in
        // period 1, two physics steps in.
        assert!(prompt[0] > 0.0);
        assert_eq!(delayed[0], 0.0, "{delayed:?}");
        assert!(delayed[1] > 0.0, "{delayed:?}");
        assert!(
            delayed[1] < prompt[1],
            "it ramps from 12 ms on: {delayed:?}"
        );
        assert_eq!(report.rejected, BTreeMap::new());
        assert_eq!(report.accepted, 9, "the last answer is still on its way");

        // 25 ms each way: every answer is 5 samples old when it arrives,
        // beyond the acceptance rules' 1: refused, and the trolleys stay.
        let too_late = LinkImpairment {
            delay_ms: 25.0,
            ..LinkImpairment::default()
        };
        let (stayed, report) = run(&too_late, 20);
        assert!(stayed.iter().all(|u| *u == 0.0), "{stayed:?}");
        assert_eq!(report.accepted, 0);
        assert_eq!(report.rejected["stale"], 15, "{report:?}");
    }

    #[test]
    fn every_state_and_command_is_accounted_for_under_loss() {
        let lossy = LinkImpairment {
            seed: 5,
            loss: 0.3,
            ..LinkImpairment::default()
        };
        let (_, r) = run(&lossy, 500);
        assert_eq!(r.states.sent, 500);
        let states_lost = r.states.lost_random + r.states.lost_burst;
        assert_eq!(r.answered + r.unanswered, r.states.delivered);
        assert_eq!(r.states.sent, states_lost + r.states.delivered);
        let commands_lost = r.commands.lost_random + r.commands.lost_burst;
        assert_eq!(r.commands.sent, r.answered);
        assert_eq!(
            r.commands.delivered,
            r.accepted + r.rejected.values().sum::<u64>()
        );
        assert_eq!(r.commands.sent, commands_lost + r.commands.delivered);
        assert!(states_lost > 100 && commands_lost > 50, "{r:?}");
    }

    #[test]
    fn duplicates_are_not_answered_twice_and_a_run_repeats_exactly() {
        let messy = LinkImpairment {
            seed: 9,
            jitter_ms: 30.0,
            duplicate: 0.2,
            ..LinkImpairment::default()
        };
        let (a, ra) = run(&messy, 300);
        let (b, rb) = run(&messy, 300);
        assert_eq!((a, &ra), (b, &rb));
        assert!(ra.unanswered > 0, "{ra:?}");
        assert!(
            ra.rejected.get("out_of_order").copied().unwrap_or(0) > 0,
            "reordered commands are refused by the gate: {ra:?}"
        );
    }
}
