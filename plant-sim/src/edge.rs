//! The direct-mode plant edge: the simulated crane as the network sees it.
//!
//! It wraps the [`Simulation`] with protocol's [`CommandGate`], so that the
//! in-process harness, plant-sim's Zenoh service and (with the same gate) the
//! gateway all apply commands by the same rules, and it turns plant samples
//! into wire [`StateSample`]s. One control period is:
//!
//! 1. [`DirectEdge::state_sample`]: publish sample k;
//! 2. [`DirectEdge::offer`]: zero or more commands arrive (each accepted or
//!    refused by the gate, refusals counted);
//! 3. [`DirectEdge::advance`]: the gate's watchdog and ramp run, the applied
//!    setpoint drives the trolleys for one period, sample k+1 is taken.

use plant_edge::acceptance::{AcceptanceConfig, Accepted, CommandGate, Rejection, Tick};
use protocol::{ActuatorCommand, CraneId, StateSample, StatusBits};

use crate::config::PlantScenario;
use crate::sim::{LoadError, PlantSample, SimError, Simulation};

/// The simulated crane behind the acceptance rules.
#[derive(Debug)]
pub struct DirectEdge {
    sim: Simulation,
    gate: CommandGate,
    crane_id: CraneId,
    extra_status: StatusBits,
    rejected: u64,
    watchdog_trips: u64,
    /// The setpoints on their way to the servos, one per physics step
    /// (`actuation_delay_periods` periods of them); empty without a delay.
    in_flight: std::collections::VecDeque<f64>,
}

impl DirectEdge {
    /// The crane `crane_id` in the scenario's initial state (its FMU
    /// loaded, for an FMU plant).
    pub fn new(scenario: &PlantScenario, crane_id: CraneId) -> Result<Self, LoadError> {
        let actuator = &scenario.plant.actuator;
        let gate = CommandGate::new(AcceptanceConfig {
            crane_id,
            travel_limit_m: actuator.travel_limit_m,
            rate_limit_m_s: actuator.speed_limit_m_s,
            max_age_samples: scenario.simulation.command_max_age_samples,
            watchdog_periods: scenario.simulation.watchdog_periods,
        });
        let sim = Simulation::new(scenario)?;
        let delay_steps = scenario.simulation.actuation_delay_periods * sim.substeps();
        Ok(DirectEdge {
            sim,
            gate,
            crane_id,
            extra_status: StatusBits::SIMULATED,
            rejected: 0,
            watchdog_trips: 0,
            in_flight: std::iter::repeat_n(0.0, delay_steps as usize).collect(),
        })
    }

    /// The crane this edge is.
    pub fn crane_id(&self) -> CraneId {
        self.crane_id
    }

    /// Adds status flags to every published sample (e.g. LOCKSTEP).
    pub fn with_status(mut self, flags: StatusBits) -> Self {
        self.extra_status = self.extra_status | flags;
        self
    }

    /// The current plant sample, with the truth.
    pub fn plant_sample(&self) -> &PlantSample {
        self.sim.sample()
    }

    /// The current sample as it goes on the wire.
    pub fn state_sample(&self, publish_unix_ns: u64) -> StateSample {
        let status = self.extra_status | self.gate.status();
        StateSample {
            publish_unix_ns,
            ..self.sim.sample().state(self.crane_id, status)
        }
    }

    /// Offers a command received during the current period.
    pub fn offer(&mut self, cmd: &ActuatorCommand) -> Result<Accepted, Rejection> {
        let result = self.gate.offer(cmd, self.sim.sample().seq);
        if result.is_err() {
            self.rejected += 1;
        }
        result
    }

    /// Ends the period: watchdog and ramp, then one period of physics.
    pub fn advance(&mut self) -> Result<Tick, SimError> {
        let tick = self.gate.tick(self.sim.period_s());
        if tick.watchdog_tripped {
            self.watchdog_trips += 1;
        }
        if self.in_flight.is_empty() {
            self.sim.advance(tick.applied_m)?;
        } else {
            let in_flight = &mut self.in_flight;
            self.sim.advance_with(|_| {
                in_flight.push_back(tick.applied_m);
                let u = in_flight.pop_front().expect("a delay line is never empty");
                [u, -u]
            })?;
        }
        Ok(tick)
    }

    /// A period stepped one physics step at a time (real time, and behind
    /// impaired links): the next step's start, ns after the period's
    /// start, `None` once every step ran. A command offered before a step
    /// ([`DirectEdge::offer`]) acts from that step.
    pub fn next_step_ns(&self) -> Option<u64> {
        let step_ns = self.sim.period_ns() / u64::from(self.sim.substeps());
        self.sim.next_step().map(|i| u64::from(i) * step_ns)
    }

    /// Runs the period's next physics step: the gate ramps for one step
    /// toward what it accepted, through the actuation delay line.
    pub fn step(&mut self) -> Result<(), SimError> {
        if self.sim.next_step().is_none() {
            return Ok(());
        }
        let h = self.sim.period_s() / f64::from(self.sim.substeps());
        let mut u = self.gate.ramp(h);
        if !self.in_flight.is_empty() {
            self.in_flight.push_back(u);
            u = self
                .in_flight
                .pop_front()
                .expect("a delay line is never empty");
        }
        self.sim.step([u, -u])
    }

    /// Ends a stepped period: the steps not yet run, then the watchdog
    /// (at the period's end, as in [`DirectEdge::advance`]); sample k + 1
    /// is taken.
    pub fn finish_steps(&mut self) -> Result<Tick, SimError> {
        while self.sim.next_step().is_some() {
            self.step()?;
        }
        self.sim.finish_period()?;
        let watchdog_tripped = self.gate.end_period();
        if watchdog_tripped {
            self.watchdog_trips += 1;
        }
        Ok(Tick {
            applied_m: self.gate.applied_m(),
            watchdog_tripped,
        })
    }

    /// The period as one call, a closure before each physics step (what
    /// [`DirectEdge::step`] does a step at a time): the reference the
    /// stepped period is tested against.
    #[cfg(test)]
    pub(crate) fn advance_live(
        &mut self,
        mut at_step: impl FnMut(u32, &mut CommandGate, u64),
    ) -> Result<Tick, SimError> {
        let h = self.sim.period_s() / f64::from(self.sim.substeps());
        let latest = self.sim.sample().seq;
        let gate = &mut self.gate;
        let in_flight = &mut self.in_flight;
        self.sim.advance_with(|i| {
            at_step(i, gate, latest);
            let mut u = gate.ramp(h);
            if !in_flight.is_empty() {
                in_flight.push_back(u);
                u = in_flight.pop_front().expect("a delay line is never empty");
            }
            [u, -u]
        })?;
        let watchdog_tripped = self.gate.end_period();
        Ok(Tick {
            applied_m: self.gate.applied_m(),
            watchdog_tripped,
        })
    }

    /// The acceptance gate, to offer commands between periods in real time
    /// (the caller counts refusals).
    pub fn gate_mut(&mut self) -> &mut CommandGate {
        &mut self.gate
    }

    /// The acceptance gate (applied setpoint, watchdog state).
    pub fn gate(&self) -> &CommandGate {
        &self.gate
    }

    /// The simulation.
    pub fn simulation(&self) -> &Simulation {
        &self.sim
    }

    /// Commands refused so far.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Watchdog trips so far.
    pub fn watchdog_trips(&self) -> u64 {
        self.watchdog_trips
    }
}

/// The loop matrix's view of the simulated crane: its gate, and its
/// physics steps within a period.
impl plant_edge::period::Steps for DirectEdge {
    type Error = SimError;

    fn offer(&mut self, cmd: &ActuatorCommand) -> plant_edge::acceptance::Verdict {
        DirectEdge::offer(self, cmd)
    }

    fn steps_per_period(&self) -> u32 {
        self.sim.substeps()
    }

    fn next_step_ns(&self) -> Option<u64> {
        DirectEdge::next_step_ns(self)
    }

    fn step(&mut self) -> Result<(), SimError> {
        DirectEdge::step(self)
    }
}
