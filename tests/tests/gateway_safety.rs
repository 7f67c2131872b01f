//! The gateway's safety through every fault, acknowledge and reboot, as a
//! property over many seeded sequences, in-process and in simulated time:
//! the gateway's pure cycle and its CANopen master against plant-sim's
//! emulated crane (two CiA 402 drives, the CiA 406 encoder, the hoist's
//! node, its physics stepped per SYNC) on an in-memory bus.
//!
//! Each sequence runs one of four set-ups (the lab rig's file and the
//! full-size crane's, with its offsets and encoder zero; in lockstep, where
//! a node's loss is counted in SYNCs, and in real time, where it is timed
//! by the bus) with drives that may power up anywhere in their sensor
//! range, and throws at it every fault the emulated crane can inject (a
//! node silenced and restored, rebooted, rebooted with its sensor shifted,
//! its reading shifted while present; a drive tripped; the encoder frozen
//! and thawed; bus errors, malformed frames, floods), every operator
//! command (acknowledges, confirmations of a sensor, bring-insides,
//! disables, enables) and a controller that falls silent and restarts. It
//! checks, period by period and event by event (docs/safety.md "Measured:
//! the property test"):
//! 1. no target sent to an enabled drive steps by more than the rate limit
//!    times the period (rounded up to a whole count); none leaves the
//!    travel, and one outside it only moves toward it, at the jog's speed;
//!    the emulated drives took no target outside their software limits;
//! 2. nothing is enabled toward a stale target: a drive told to enable
//!    while it is not enabled is told to stay where it actually stands;
//!    a refused acknowledge touches nothing, and one with every node
//!    healthy is not refused;
//! 3. every reboot heard on the bus is latched as `NodeRebooted` naming
//!    its node in its period (one unheard, as a loss within the loss
//!    time); every acknowledge taken is followed by both drives in
//!    Operation enabled within the bring-up budget unless a new fault
//!    came first; every disable ramps the couple to zero and refuses
//!    commands until an enable; an enable is refused exactly while a
//!    fault is latched;
//! 4. no command is accepted while a sensor the loop closes on reads a
//!    value shifted beyond what the crane could do (until an operator
//!    confirms it), and a shift within it is never taken for one;
//! 5. every sample and every command is accounted for.
//!
//! `RTG_SAFETY_SEQUENCES=250 cargo test -p rtg-tests --test gateway_safety
//! -- --nocapture` is the long run (docs/safety.md; the count is per
//! set-up); CI runs 16 per set-up.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::{Duration, UNIX_EPOCH};

use gateway::bus::{BusError, CanBus, Received};
use gateway::config::{GatewayConfig, JOG_RATE_SHARE};
use gateway::cycle::{AckRefused, Cycle, Mutation};
use gateway::link::Link;
use gateway::master::Master;
use plant_sim::devices::cia402_drive::Cia402Drive;
use plant_sim::devices::crane::EmulatedCrane;
use plant_sim::devices::fault::{Fault, Node};
use plant_sim::devices::BusDevice;
use plant_sim::sim::Simulation;
use protocol::can::canopen::{self, NmtState, NodeId};
use protocol::can::cia402::State;
use protocol::can::CanFrame;
use protocol::{ActuatorCommand, CommandMode, FaultCode, OperatorAction};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The emulated crane on an in-memory bus: what is sent reaches the
/// devices at the bus's simulated time; time advances only while the
/// master waits on an empty bus (its SDO answers come at once).
struct SimBus {
    crane: Arc<Mutex<EmulatedCrane>>,
    now_ns: Arc<Mutex<u64>>,
    inbox: VecDeque<CanFrame>,
}

impl CanBus for SimBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let now = *self.now_ns.lock().unwrap();
        let answers = self.crane.lock().unwrap().on_frame(frame, now);
        self.inbox.extend(answers);
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, BusError> {
        if self.inbox.is_empty() {
            let mut now = self.now_ns.lock().unwrap();
            *now += timeout.min(Duration::from_millis(1)).as_nanos() as u64;
            let polled = self.crane.lock().unwrap().poll(*now);
            self.inbox.extend(polled);
        }
        let now = *self.now_ns.lock().unwrap();
        Ok(self.inbox.pop_front().map(|frame| Received {
            frame,
            time: UNIX_EPOCH + Duration::from_nanos(now),
        }))
    }
}

/// One event of a sequence, at the start of a period.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Event {
    Inject(Fault),
    /// An operator command, signed (the bench has no roster: the cycle
    /// takes it as the service would after the signature's check).
    Operator(OperatorAction),
    /// The controller sends nothing for this many periods, then restarts
    /// its command sequence numbers from 0.
    ControllerSilent(u64),
}

/// The crane's file and its plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum CraneFile {
    /// deploy/can/lab-rig.toml on scenarios/lab-rig.toml: offsets and
    /// encoder zero 0, drive 2 reversed.
    LabRig,
    /// deploy/can/full-size.toml on scenarios/paper-physical.toml (the
    /// full-size crane with its gravity stiffness): offsets 50000 counts,
    /// the encoder's zero mid-range and inverted.
    FullSize,
}

/// A sequence's set-up.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Setup {
    crane: CraneFile,
    /// Real time: a node's loss timed by the bus (the crane's path);
    /// lockstep: counted in SYNCs without its TPDOs.
    realtime: bool,
    /// Where each drive's sensor reads at power-up, counts (`None`: where
    /// its trolley stands, through the file).
    power_up: [Option<i32>; 2],
    /// A rule of the gateway's broken on purpose (the test that shows each
    /// check able to fail).
    mutation: Option<Mutation>,
}

impl Setup {
    /// The lab rig in lockstep, drives where the file says (the
    /// regression tests' set-up).
    fn lab_rig() -> Self {
        Setup {
            crane: CraneFile::LabRig,
            realtime: false,
            power_up: [None; 2],
            mutation: None,
        }
    }
}

/// Why the bench's operator command was refused.
#[derive(Debug)]
enum Refused {
    /// By the cycle, touching nothing.
    Cycle(AckRefused),
    /// A bring-inside whose drive's software limits could not be written
    /// (the service refuses it before the cycle sees it).
    Limits(String),
    /// A twist test the cycle refused, touching nothing.
    Test(gateway::cycle::twist_test::TestRefused),
}

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refused::Cycle(r) => r.fmt(f),
            Refused::Limits(e) => f.write_str(e),
            Refused::Test(e) => e.fmt(f),
        }
    }
}

/// What a sequence measured.
#[derive(Debug, Default, Clone)]
struct Findings {
    periods: u64,
    largest_step_counts: i64,
    acknowledges_taken: u64,
    acknowledges_refused: u64,
    /// Refused acknowledges by reason (the variant's first words).
    refused_by_reason: BTreeMap<String, u64>,
    /// Periods from a reboot's injection to the NodeRebooted latch.
    reboot_to_latch: Vec<u64>,
    /// Periods from a taken acknowledge to both drives in Operation enabled.
    ack_to_enabled: Vec<u64>,
    /// Faults injected, by kind.
    injected: BTreeMap<&'static str, u64>,
    /// Faults latched, by kind.
    latched: BTreeMap<&'static str, u64>,
    /// Drives brought inside the travel.
    brought_inside: u64,
    /// Sensor readings confirmed by an operator.
    confirmed: u64,
    /// Disables whose ramp reached zero.
    disables_ramped: u64,
    /// Operators' twist tests started, and refused (by the cycle).
    tests_started: u64,
    tests_refused: u64,
    /// Where the last twist test ended.
    last_test: Option<protocol::twist_test::TestState>,
    samples: u64,
    commands_offered: u64,
    commands_accepted: u64,
    commands_refused: BTreeMap<&'static str, u64>,
}

impl Findings {
    fn add(&mut self, f: Findings) {
        self.periods += f.periods;
        self.largest_step_counts = self.largest_step_counts.max(f.largest_step_counts);
        self.acknowledges_taken += f.acknowledges_taken;
        self.acknowledges_refused += f.acknowledges_refused;
        for (k, v) in f.refused_by_reason {
            *self.refused_by_reason.entry(k).or_default() += v;
        }
        self.reboot_to_latch.extend(f.reboot_to_latch);
        self.ack_to_enabled.extend(f.ack_to_enabled);
        for (k, v) in f.injected {
            *self.injected.entry(k).or_default() += v;
        }
        for (k, v) in f.latched {
            *self.latched.entry(k).or_default() += v;
        }
        self.brought_inside += f.brought_inside;
        self.confirmed += f.confirmed;
        self.disables_ramped += f.disables_ramped;
        self.tests_started += f.tests_started;
        self.tests_refused += f.tests_refused;
        self.commands_offered += f.commands_offered;
        self.commands_accepted += f.commands_accepted;
    }
}

struct Bench {
    config: GatewayConfig,
    crane: Arc<Mutex<EmulatedCrane>>,
    now_ns: Arc<Mutex<u64>>,
    link: Link,
    cycle: Cycle,
    step_counts: i64,
    last_targets: [i32; 2],
    own_heartbeat: CanFrame,
    next_heartbeat_ns: u64,
    findings: Findings,
    /// The nodes' answers reach the cycle after the sample, as in a loop
    /// that does not wait for nodes it has declared lost.
    answers_after_sample: bool,
    /// Which nodes are silenced now (drive 1, drive 2, encoder, hoist).
    silenced: [bool; 4],
    /// The encoder is frozen now.
    frozen: bool,
    /// Nodes that rebooted while silenced: back in pre-operational with
    /// their defaults (no heartbeat), unheard, so nothing tells the
    /// gateway to configure them again.
    rebooted_unheard: [bool; 4],
    /// The period each node was last restored at.
    restored_at: [Option<u64>; 4],
    /// The bench's period count.
    k: u64,
    /// The latest sample the cycle published.
    last_sample: Option<protocol::StateSample>,
}

fn crane_files(crane: CraneFile) -> (plant_sim::PlantScenario, GatewayConfig) {
    crane_files_with(crane, &[])
}

/// [`crane_files`] with the scenario's `overrides` besides.
fn crane_files_with(
    crane: CraneFile,
    overrides: &[&str],
) -> (plant_sim::PlantScenario, GatewayConfig) {
    let (scenario, can) = match crane {
        CraneFile::LabRig => ("lab-rig", "lab-rig"),
        CraneFile::FullSize => ("paper-physical", "full-size"),
    };
    let overrides: Vec<String> = std::iter::once("simulation.duration_s=60")
        .chain(overrides.iter().copied())
        .map(str::to_owned)
        .collect();
    let scenario = lab::scenario::Scenario::resolve(scenario, &overrides)
        .unwrap()
        .0;
    let can = lab::presets::Source::resolve(lab::presets::Kind::CanFile, can)
        .unwrap()
        .text()
        .unwrap();
    (scenario.plant, GatewayConfig::from_toml_str(&can).unwrap())
}

/// A node's index in the cycle's order (drive 1, drive 2, encoder, hoist).
fn index(node: Node) -> usize {
    match node {
        Node::Drive(i) => i.min(1),
        Node::Encoder => 2,
        Node::Hoist => 3,
    }
}

impl Bench {
    /// The lab rig in lockstep.
    fn new() -> Self {
        Bench::with(Setup::lab_rig())
    }

    /// The crane brought up by the gateway's own master, and the cycle
    /// started from the positions the bring-up read.
    fn with(setup: Setup) -> Self {
        Bench::with_overrides(setup, &[])
    }

    /// [`Bench::with`] on the scenario with `overrides`.
    fn with_overrides(setup: Setup, overrides: &[&str]) -> Self {
        Bench::wired(setup, overrides, |_| {})
    }

    /// [`Bench::with_overrides`] with the crane wired as `truth` says,
    /// not as the gateway's file does (the CAN file's miswirings, real).
    fn wired(
        setup: Setup,
        overrides: &[&str],
        truth: impl Fn(&mut protocol::can::crane::CraneBus),
    ) -> Self {
        let (plant, config) = crane_files_with(setup.crane, overrides);
        let mut wiring = config.can.clone();
        truth(&mut wiring);
        let mut emulated = EmulatedCrane::new(
            Simulation::new(&plant).expect("a native plant loads"),
            wiring,
        );
        for (i, at) in setup.power_up.iter().enumerate() {
            if let Some(counts) = at {
                emulated.power_drive_up_at(i, *counts);
            }
        }
        let crane = Arc::new(Mutex::new(emulated));
        let now_ns = Arc::new(Mutex::new(1_000_000_000));
        let mut link = Link::new(Box::new(SimBus {
            crane: crane.clone(),
            now_ns: now_ns.clone(),
            inbox: VecDeque::new(),
        }));
        let report = Master::new(&mut link, &config).bring_up().unwrap();
        let mut cycle = Cycle::new(config.clone(), report.drive_positions);
        if !setup.realtime {
            cycle = cycle.in_lockstep();
        }
        if let Some(m) = setup.mutation {
            cycle = cycle.with_mutation(m);
        }
        let g = &config.gateway;
        let step_m = g.skew_rate_limit_m_s * config.period_ns() as f64 * 1e-9;
        let step_counts = (step_m * config.can.drive_counts_per_m).ceil() as i64;
        let own = NodeId::new(g.node_id).unwrap();
        Bench {
            step_counts,
            last_targets: report.drive_positions,
            own_heartbeat: canopen::heartbeat(own, NmtState::Operational),
            next_heartbeat_ns: 0,
            findings: Findings::default(),
            answers_after_sample: false,
            silenced: [false; 4],
            frozen: false,
            rebooted_unheard: [false; 4],
            restored_at: [None; 4],
            k: 0,
            last_sample: None,
            crane,
            now_ns,
            link,
            cycle,
            config,
        }
    }

    fn now(&self) -> u64 {
        *self.now_ns.lock().unwrap()
    }

    fn drives(&self) -> [Cia402Drive; 2] {
        self.crane.lock().unwrap().drives().clone()
    }

    /// A fault on the emulated crane, at its next SYNC; the bench keeps
    /// which nodes are silent and whether the encoder is frozen.
    fn inject(&mut self, fault: Fault) {
        match fault {
            Fault::Silence(n) => self.silenced[index(n)] = true,
            Fault::Restore(n) => {
                self.silenced[index(n)] = false;
                self.restored_at[index(n)] = Some(self.k);
            }
            Fault::Reboot(n) | Fault::RebootShifted(n, _) if self.silenced[index(n)] => {
                self.rebooted_unheard[index(n)] = true
            }
            Fault::Freeze => self.frozen = true,
            Fault::Thaw => self.frozen = false,
            _ => {}
        }
        *self
            .findings
            .injected
            .entry(fault_kind(&fault))
            .or_default() += 1;
        self.crane.lock().unwrap().inject(fault);
    }

    /// Runs `work` with the gateway's master between periods, the frames
    /// it receives meanwhile handed to the cycle afterwards (as the
    /// gateway's service does).
    fn between_periods<T>(&mut self, work: impl FnOnce(&mut Master<'_>) -> T) -> T {
        self.link.capture();
        let result = work(&mut Master::new(&mut self.link, &self.config));
        for r in self.link.take_captured() {
            let t = r.time.duration_since(UNIX_EPOCH).unwrap().as_nanos() as u64;
            self.cycle.on_frame(&r.frame, t);
        }
        result
    }

    /// An operator command as the gateway's service takes it
    /// (gateway/src/service/period.rs): rebooted nodes configured and
    /// started again first, a bring-inside's drive's software limits
    /// widened to where it stands, then the cycle's action; a refused
    /// bring-inside's limits restored.
    fn operator(&mut self, action: OperatorAction) -> Result<(), Refused> {
        if let OperatorAction::StartTest { test } = action {
            let before = self.cycle.latched().to_vec();
            let result = self.cycle.start_test(test);
            match &result {
                Ok(()) => self.findings.tests_started += 1,
                Err(_) => {
                    self.findings.tests_refused += 1;
                    assert_eq!(self.cycle.latched(), &before[..], "a refused test latched");
                }
            }
            return result.map_err(Refused::Test);
        }
        if matches!(action, OperatorAction::Disable) {
            self.cycle.disable();
            return Ok(());
        }
        if matches!(action, OperatorAction::Enable) {
            let latched = !self.cycle.latched().is_empty();
            let result = self.cycle.enable();
            assert_eq!(
                result.is_err(),
                latched,
                "an enable is refused exactly while a fault is latched: {result:?}"
            );
            return Ok(());
        }
        for node in self.cycle.rebooted_nodes() {
            let silent = self.node_silenced(node);
            match self.between_periods(|m| m.reconfigure_node(node)) {
                Ok(()) => self.cycle.reconfigured(node),
                Err(e) => assert!(
                    silent,
                    "node {node} answers, yet its reconfiguration failed: {e}"
                ),
            }
        }
        let mut widened = None;
        if let OperatorAction::BringInsideTravel { node_id } = action {
            if let Some((i, _)) = self.cycle.drive_outside_travel(node_id) {
                let margin = self.cycle.step_counts();
                match self.between_periods(|m| m.widen_software_limits_to_stand(i, margin)) {
                    Ok((had, _)) => widened = had.map(|had| (i, had)),
                    Err(e) => {
                        // The service refuses the bring-inside then, the
                        // cycle untouched.
                        assert!(
                            self.silenced[i],
                            "drive {} answers, yet its limits could not be written: {e}",
                            i + 1
                        );
                        return Err(Refused::Limits(e.to_string()));
                    }
                }
            }
        }
        let before = self.cycle.latched().to_vec();
        let result = self
            .cycle
            .acknowledging(action)
            .expect("an acknowledging action");
        match &result {
            Ok(_) => {
                self.findings.acknowledges_taken += 1;
                match action {
                    OperatorAction::BringInsideTravel { .. } => self.findings.brought_inside += 1,
                    OperatorAction::ConfirmSensor { .. } => self.findings.confirmed += 1,
                    _ => {}
                }
            }
            Err(refused) => {
                self.findings.acknowledges_refused += 1;
                let reason: String = format!("{refused:?}")
                    .split([' ', '{'])
                    .next()
                    .unwrap()
                    .into();
                *self.findings.refused_by_reason.entry(reason).or_default() += 1;
                assert_eq!(
                    self.cycle.latched(),
                    &before[..],
                    "a refused acknowledge cleared something"
                );
                if let Some((i, had)) = widened {
                    self.between_periods(|m| m.set_software_limits(i, had))
                        .unwrap();
                }
            }
        }
        result.map(|_| ()).map_err(Refused::Cycle)
    }

    /// The operator's plain acknowledge.
    fn acknowledge(&mut self) -> Result<(), AckRefused> {
        self.operator(OperatorAction::AcknowledgeFault)
            .map_err(|r| match r {
                Refused::Cycle(r) => r,
                Refused::Limits(e) => panic!("an acknowledge writes no limits: {e}"),
                Refused::Test(e) => panic!("an acknowledge starts no test: {e}"),
            })
    }

    fn node_silenced(&self, node_id: u8) -> bool {
        let can = &self.config.can;
        let ids = [
            can.drive_node_ids[0],
            can.drive_node_ids[1],
            can.encoder_node_id,
            can.hoist_node_id,
        ];
        ids.iter()
            .zip(self.silenced)
            .any(|(id, s)| *id == node_id && s)
    }

    /// One period: the SYNC's frames checked and sent, the answers to the
    /// cycle, the sample, and `command` (if the controller speaks) offered.
    /// Returns whether a command was accepted.
    fn period(&mut self, command: Option<(u64, f64)>) -> bool {
        // Between periods, as the service: a drive brought inside gets
        // its software limits back.
        if let Some(i) = self.cycle.take_brought_inside() {
            let travel = self.config.can.drive_limits_counts(i);
            self.between_periods(|m| m.set_software_limits(i, travel))
                .unwrap();
        }
        let period = self.config.period_ns();
        let t = self.now();
        let drives_before = self.drives();
        let (frames, events) = self.cycle.next_sync(t);
        self.count_latches(&events);
        self.check_rpdos(&frames, &drives_before);
        let mut answers = Vec::new();
        {
            let mut crane = self.crane.lock().unwrap();
            if t >= self.next_heartbeat_ns {
                answers.extend(crane.on_frame(&self.own_heartbeat, t));
                self.next_heartbeat_ns =
                    t + u64::from(self.config.gateway.heartbeat_ms) * 1_000_000;
            }
            for f in &frames {
                answers.extend(crane.on_frame(f, t));
            }
            answers.extend(crane.poll(t + period / 4));
        }
        let late = self.answers_after_sample;
        if !late {
            for (j, f) in answers.iter().enumerate() {
                let events = self.cycle.on_frame(f, t + 1000 * (j as u64 + 1));
                self.count_latches(&events);
            }
        }
        let (sample, events) = self.cycle.sample(t + period / 2);
        self.count_latches(&events);
        if late {
            for (j, f) in answers.iter().enumerate() {
                let events = self
                    .cycle
                    .on_frame(f, t + period / 2 + 1000 * (j as u64 + 1));
                self.count_latches(&events);
            }
        }
        let polled = self.crane.lock().unwrap().poll(t + 3 * period / 4);
        for f in &polled {
            let events = self.cycle.on_frame(f, t + 3 * period / 4);
            self.count_latches(&events);
        }
        let mut accepted = false;
        if let Some(s) = sample {
            self.last_sample = Some(s);
            self.findings.samples += 1;
            if let Some((cmd_seq, x)) = command {
                let cmd = ActuatorCommand {
                    crane_id: self.config.gateway.crane,
                    seq: cmd_seq,
                    answers_state_seq: s.seq,
                    state_receive_unix_ns: 0,
                    publish_unix_ns: 0,
                    skew_displacement_m: x,
                    mode: CommandMode::Track,
                };
                self.findings.commands_offered += 1;
                match self.cycle.offer(&cmd, s.seq) {
                    Ok(_) => {
                        self.findings.commands_accepted += 1;
                        accepted = true;
                    }
                    Err(r) => {
                        *self
                            .findings
                            .commands_refused
                            .entry(r.reason())
                            .or_default() += 1
                    }
                }
            }
        }
        *self.now_ns.lock().unwrap() = t + period;
        self.findings.periods += 1;
        self.k += 1;
        // Rule 1: no target the drives took lay outside their limits.
        let outside = self.crane.lock().unwrap().targets_outside_limits();
        assert_eq!(
            outside,
            0,
            "period {}: the emulated drives took a target outside their software limits: {:?}, limits {:?}",
            self.k - 1,
            self.last_targets,
            self.drives().map(|d| d.limits())
        );
        accepted
    }

    fn count_latches(&mut self, events: &[gateway::cycle::SafetyEvent]) {
        for e in events.iter().filter(|e| e.active && e.latched) {
            *self.findings.latched.entry(e.code.kind()).or_default() += 1;
        }
    }

    /// Rules 1 and 2 on the period's RPDOs, against the drives' truth
    /// before the SYNC.
    fn check_rpdos(&mut self, frames: &[CanFrame], drives: &[Cia402Drive; 2]) {
        let mapping = self.config.can.rpdo_mapping().unwrap();
        let objects = mapping.objects().to_vec();
        let jog_step = (self.step_counts as f64 * JOG_RATE_SHARE).ceil() as i64;
        for (i, d) in drives.iter().enumerate() {
            let cob = self.config.can.drive_rpdo_cob(i);
            let frame = frames
                .iter()
                .find(|f| f.id() == cob)
                .expect("an RPDO per drive per period");
            let values = mapping.unpack(frame.data()).unwrap();
            let field = |o| {
                objects
                    .iter()
                    .zip(&values)
                    .find(|(m, _)| **m == o)
                    .map(|(_, v)| *v)
                    .unwrap()
            };
            let controlword = field(protocol::can::crane::CONTROLWORD) as u16;
            let target = field(protocol::can::crane::TARGET_POSITION) as i32;
            let previous = self.last_targets[i];
            let (low, high) = self.config.can.drive_limits_counts(i);
            let outside_by = |c: i32| {
                (i64::from(low) - i64::from(c))
                    .max(i64::from(c) - i64::from(high))
                    .max(0)
            };
            // A drive acts on its target while enabled: there its target
            // must never step (a drive not enabled is told where it
            // stands, which may be far from the last target it ignored),
            // never leave the travel, and outside it only move toward it,
            // at the jog's speed.
            if d.state() == State::OperationEnabled {
                let step = (i64::from(target) - i64::from(previous)).abs();
                self.findings.largest_step_counts = self.findings.largest_step_counts.max(step);
                assert!(
                    step <= self.step_counts,
                    "drive {}: target stepped {step} counts ({previous} -> {target}), more than {} per period",
                    i + 1,
                    self.step_counts
                );
                assert!(
                    outside_by(target) == 0 || outside_by(target) <= outside_by(previous),
                    "drive {}: target {target} left the travel {low}..={high} (from {previous})",
                    i + 1
                );
                if outside_by(previous) > 0 {
                    assert!(
                        step <= jog_step,
                        "drive {}: outside the travel its target moved {step} counts, more than the jog's {jog_step}",
                        i + 1
                    );
                }
            }
            // Enabled only toward where it stands: the position actual of
            // the latest SYNC, one period old when the drive takes it, so
            // the enable moves it by no more than one period at the rate
            // limit (a trolley coasting while switched on moves that much).
            // "Enable operation" enables a drive from Switched on (and,
            // on some drives, straight from Ready to switch on); in Fault
            // or Switch on disabled it does nothing.
            let can_enable = matches!(d.state(), State::SwitchedOn | State::ReadyToSwitchOn);
            if controlword & 0x000F == 0x000F && can_enable {
                assert!(
                    i64::from((target - d.position()).abs()) <= self.step_counts,
                    "drive {} told to enable toward {target} while it stands at {}",
                    i + 1,
                    d.position()
                );
            }
            self.last_targets[i] = target;
        }
    }

    fn both_enabled(&self) -> bool {
        self.drives()
            .iter()
            .all(|d| d.state() == State::OperationEnabled)
    }
}

fn fault_kind(f: &Fault) -> &'static str {
    match f {
        Fault::Silence(_) => "silence",
        Fault::Restore(_) => "restore",
        Fault::Reboot(_) => "reboot",
        Fault::RebootShifted(..) => "reboot shifted",
        Fault::Shift(..) => "shift",
        Fault::DriveFault(_) => "drive fault",
        Fault::Freeze => "freeze",
        Fault::Thaw => "thaw",
        Fault::BusError => "bus error",
        Fault::Malformed => "malformed",
        Fault::Flood(_) => "flood",
    }
}

/// A controller: a random setpoint within 1.5 x the travel each period
/// (the gate clamps and rate-limits it), silent on request.
struct Controller {
    seq: u64,
    silent_for: u64,
    x: f64,
}

impl Controller {
    fn command(&mut self, rng: &mut ChaCha8Rng, travel_m: f64) -> Option<(u64, f64)> {
        if self.silent_for > 0 {
            self.silent_for -= 1;
            if self.silent_for == 0 {
                self.seq = 0;
            }
            return None;
        }
        if rng.gen_bool(0.1) {
            self.x = rng.gen_range(-1.5 * travel_m..1.5 * travel_m);
        }
        self.seq += 1;
        Some((self.seq, self.x))
    }
}

/// A sensor shift, counts: mostly one no crane state reaches (a drive's
/// by twice what its reboot is allowed to up to three travels, the
/// encoder's by a quarter to half a turn, the rope's by 100 to 500 m),
/// sometimes one count or two, which is within any bound.
fn random_shift(rng: &mut ChaCha8Rng, node: Node, config: &GatewayConfig) -> i32 {
    let can = &config.can;
    let sign = if rng.gen_bool(0.5) { 1 } else { -1 };
    if rng.gen_bool(0.25) {
        return sign * rng.gen_range(1..=2);
    }
    let magnitude = match node {
        Node::Drive(_) => {
            // Twice what the gateway allows a drive back from a reboot
            // (its tolerance and three periods at the rate limit), up to
            // three travels: some land inside the travel, where only the
            // lost-position check stands between the shift and the loop.
            let g = &config.gateway;
            let period_s = config.period_ns() as f64 * 1e-9;
            let allowed_m = g.position_loss_tolerance_m + 3.0 * g.skew_rate_limit_m_s * period_s;
            let counts = |m: f64| m * can.drive_counts_per_m;
            rng.gen_range(counts(2.0 * allowed_m)..counts(3.0 * can.drive_limit_m))
        }
        Node::Encoder => {
            let turn = f64::from(can.encoder_counts_per_revolution);
            rng.gen_range(turn / 4.0..turn / 2.0)
        }
        Node::Hoist => rng.gen_range(100.0..500.0) * can.hoist_counts_per_m,
    };
    sign * magnitude as i32
}

fn random_event(rng: &mut ChaCha8Rng, config: &GatewayConfig) -> Event {
    let node = match rng.gen_range(0..4) {
        0 => Node::Drive(0),
        1 => Node::Drive(1),
        2 => Node::Encoder,
        _ => Node::Hoist,
    };
    let can = &config.can;
    let node_id = [
        can.drive_node_ids[0],
        can.drive_node_ids[1],
        can.encoder_node_id,
        can.hoist_node_id,
    ][index(node)];
    let drive_id = can.drive_node_ids[rng.gen_range(0..2)];
    match rng.gen_range(0..30) {
        0..=2 => Event::Inject(Fault::Silence(node)),
        3..=5 => Event::Inject(Fault::Restore(node)),
        6 => Event::Inject(Fault::DriveFault(rng.gen_range(0..2))),
        7 => Event::Inject(Fault::Reboot(node)),
        8 => Event::Inject(Fault::RebootShifted(node, random_shift(rng, node, config))),
        9 if node != Node::Drive(0) && node != Node::Drive(1) => {
            Event::Inject(Fault::Shift(node, random_shift(rng, node, config)))
        }
        9 => Event::Inject(Fault::RebootShifted(node, random_shift(rng, node, config))),
        10 => Event::Inject(Fault::Freeze),
        11 => Event::Inject(Fault::Thaw),
        12 => Event::Inject(Fault::BusError),
        13 => Event::Inject(Fault::Malformed),
        14 => Event::Inject(Fault::Flood(rng.gen_range(1..50))),
        15..=19 => Event::Operator(OperatorAction::AcknowledgeFault),
        20..=21 => Event::Operator(OperatorAction::ConfirmSensor { node_id }),
        22..=23 => Event::Operator(OperatorAction::BringInsideTravel { node_id: drive_id }),
        24 => Event::Operator(OperatorAction::Disable),
        25..=26 => Event::Operator(OperatorAction::Enable),
        27 => Event::Operator(OperatorAction::StartTest {
            test: random_test(rng, config),
        }),
        _ => Event::ControllerSilent(rng.gen_range(1..20)),
    }
}

/// An operator's twist test: any signal, mostly within what the crane
/// allows a test (an amplitude up to 30 % of the travel, a rate up to 120
/// % of the jog's: some are refused), a second to five of excitation, a
/// bound of half a degree to six.
fn random_test(rng: &mut ChaCha8Rng, config: &GatewayConfig) -> protocol::twist_test::TwistTest {
    use protocol::twist_test::{AfterExcitation, TestSignal, TwistTest};
    let travel_mm = config.can.drive_limit_m * 1e3;
    let jog_mm_s = config.gateway.skew_rate_limit_m_s * JOG_RATE_SHARE * 1e3;
    let signal = match rng.gen_range(0..4) {
        0 => TestSignal::Step,
        1 => TestSignal::Doublet,
        2 => TestSignal::Chirp {
            from_mhz: rng.gen_range(50..200),
            to_mhz: rng.gen_range(300..1_500),
        },
        _ => TestSignal::Prbs {
            hold_ms: rng.gen_range(200..800),
            seed: rng.gen(),
        },
    };
    TwistTest {
        signal,
        amplitude_mm: rng.gen_range(1..=((0.3 * travel_mm) as u16).max(1)),
        rate_mm_s: rng.gen_range(10..=((1.2 * jog_mm_s) as u16).max(11)),
        excite_ms: rng.gen_range(1_000..5_000),
        observe_ms: rng.gen_range(0..3_000),
        twist_bound_mdeg: rng.gen_range(500..6_000),
        after: if rng.gen_bool(0.5) {
            AfterExcitation::FreeDecay
        } else {
            AfterExcitation::ClosedLoop
        },
    }
}

/// What the test knows of the sensors: each node's offset the gateway
/// took as its reference (a shift within what the crane can do, or one an
/// operator confirmed), against the emulated crane's truth.
struct Sensors {
    accepted: [i64; 4],
    /// The encoder froze since it was last confirmed: the gateway believes
    /// its stuck readings as the loop does, and its thaw, the container
    /// having moved meanwhile, may rightly read as a jump.
    frozen_since_confirmed: bool,
}

impl Sensors {
    /// Nodes whose reading is shifted beyond what the crane could do and
    /// not confirmed, as the gateway can see them (a frozen encoder shows
    /// no shift).
    fn doubted(&self, bench: &Bench) -> Vec<usize> {
        let now = bench.crane.lock().unwrap().sensor_offsets();
        (0..4)
            .filter(|n| now[*n] != self.accepted[*n])
            .filter(|n| !(*n == 2 && bench.frozen))
            .collect()
    }
}

/// A reboot whose latch is awaited.
struct Reboot {
    at: u64,
    node: usize,
    heard: bool,
}

/// An acknowledging action taken, awaiting both drives enabled.
struct Ack {
    at: u64,
    within: u64,
}

/// Runs `events` (by period) for `periods` on `setup`, checking every
/// period and every event; returns what it measured.
fn run(setup: Setup, events: &BTreeMap<u64, Vec<Event>>, periods: u64, seed: u64) -> Findings {
    run_from(Bench::with(setup), events, (periods, 0), seed)
}

/// [`run`] on `bench`, its controller holding zero for the first
/// `quiet` periods (a crane left at rest, for a twist test).
fn run_from(
    mut bench: Bench,
    events: &BTreeMap<u64, Vec<Event>>,
    (periods, quiet): (u64, u64),
    seed: u64,
) -> Findings {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let travel = bench.config.can.drive_limit_m;
    let period_s = bench.config.period_ns() as f64 * 1e-9;
    let g = bench.config.gateway.clone();
    let loss_periods = (f64::from(g.node_loss_ms) * 1e-3 / period_s).ceil() as u64;
    let budget_periods = (f64::from(g.bring_up_budget_ms) * 1e-3 / period_s).ceil() as u64 + 8;
    let ramp_periods = (travel / (g.skew_rate_limit_m_s * period_s)).ceil() as u64 + 2;
    let mut controller = Controller {
        seq: 0,
        silent_for: 0,
        x: 0.0,
    };
    let mut sensors = Sensors {
        accepted: bench.crane.lock().unwrap().sensor_offsets(),
        frozen_since_confirmed: false,
    };
    let mut reboots: Vec<Reboot> = Vec::new();
    let mut ack: Option<Ack> = None;
    let mut disabled_at: Option<u64> = None;
    for k in 0..periods {
        for event in events.get(&k).into_iter().flatten() {
            match *event {
                Event::Inject(fault) => {
                    let fault = match fault {
                        // A frozen encoder hides a shift until it thaws;
                        // drawn as a plain reboot then.
                        Fault::Shift(Node::Encoder, _) | Fault::RebootShifted(Node::Encoder, _)
                            if bench.frozen =>
                        {
                            Fault::Reboot(Node::Encoder)
                        }
                        f => f,
                    };
                    if let Fault::Reboot(n) | Fault::RebootShifted(n, _) = fault {
                        reboots.push(Reboot {
                            at: k,
                            node: index(n),
                            heard: !bench.silenced[index(n)],
                        });
                    }
                    if let Fault::Shift(n, by) | Fault::RebootShifted(n, by) = fault {
                        // One count or two is within every bound.
                        if by.abs() <= 2 {
                            sensors.accepted[index(n)] += i64::from(by);
                        }
                    }
                    if fault == Fault::Freeze {
                        sensors.frozen_since_confirmed = true;
                    }
                    bench.inject(fault);
                }
                Event::Operator(action) => {
                    let latched_before = !bench.cycle.latched().is_empty();
                    let doubted = sensors.doubted(&bench);
                    let result = bench.operator(action);
                    match (action, &result) {
                        (OperatorAction::StartTest { .. }, _) => {}
                        (OperatorAction::Disable, _) => disabled_at = Some(k),
                        (OperatorAction::Enable, _) if !latched_before => disabled_at = None,
                        (OperatorAction::Enable, _) => {}
                        (_, Ok(())) => {
                            if let OperatorAction::ConfirmSensor { node_id } = action {
                                let can = &bench.config.can;
                                let ids = [
                                    can.drive_node_ids[0],
                                    can.drive_node_ids[1],
                                    can.encoder_node_id,
                                    can.hoist_node_id,
                                ];
                                let n = ids.iter().position(|id| *id == node_id).unwrap();
                                sensors.accepted[n] =
                                    bench.crane.lock().unwrap().sensor_offsets()[n];
                                if n == 2 {
                                    sensors.frozen_since_confirmed = bench.frozen;
                                }
                            }
                            disabled_at = None;
                            let distance = bench.config.can.drive_limit_m * 4.0;
                            let jog = g.skew_rate_limit_m_s * JOG_RATE_SHARE * period_s;
                            let within = budget_periods
                                + if matches!(action, OperatorAction::BringInsideTravel { .. }) {
                                    (distance / jog) as u64
                                } else {
                                    0
                                };
                            ack = Some(Ack { at: k, within });
                        }
                        (OperatorAction::AcknowledgeFault, Err(Refused::Cycle(refused))) => {
                            // Healthy (every node answering and configured,
                            // no reading in doubt, both drives inside the
                            // travel): an acknowledge is never refused.
                            let inside = bench.drives().iter().enumerate().all(|(i, d)| {
                                let (low, high) = bench.config.can.drive_limits_counts(i);
                                (low..=high).contains(&d.position())
                            });
                            // A node restored this period has not sent its
                            // TPDO yet.
                            let answering = (0..4).all(|n| {
                                !bench.silenced[n]
                                    && !bench.rebooted_unheard[n]
                                    && bench.restored_at[n].is_none_or(|at| at < k)
                            });
                            let healthy = answering
                                && doubted.is_empty()
                                && inside
                                && !matches!(refused, AckRefused::NeedsConfirmation { .. });
                            assert!(!healthy, "period {k}: an acknowledge with every node healthy was refused: {refused}");
                        }
                        (_, Err(_)) => {}
                    }
                }
                Event::ControllerSilent(n) => controller.silent_for = n,
            }
        }
        let command = if k < quiet {
            controller.seq += 1;
            Some((controller.seq, 0.0))
        } else {
            controller.command(&mut rng, travel)
        };
        let applied_before = bench.cycle.gate().applied_m();
        let accepted = bench.period(command);
        // A fault ends a twist test.
        assert!(
            bench.cycle.latched().is_empty() || !bench.cycle.testing(),
            "period {k}: a twist test runs on with {:?} latched",
            bench.cycle.latched()
        );
        // An operator's twist test has the couple: the controller's
        // commands are refused, and the couple stays within the share of
        // the travel a test may use.
        if bench.cycle.test_refuses_commands() {
            assert!(
                !accepted,
                "period {k}: a command accepted during a twist test"
            );
            let limit = gateway::cycle::twist_test::TEST_TRAVEL_SHARE * travel;
            let applied = bench.cycle.gate().applied_m();
            assert!(
                applied.abs() <= limit.max(applied_before.abs()) + 1e-12,
                "period {k}: a twist test moved the couple to {applied} m"
            );
        }
        let latched = bench.cycle.latched().to_vec();
        let latched_about = |n: usize, codes: &dyn Fn(&FaultCode) -> bool| {
            let can = &bench.config.can;
            let id = [
                can.drive_node_ids[0],
                can.drive_node_ids[1],
                can.encoder_node_id,
                can.hoist_node_id,
            ][n];
            latched
                .iter()
                .any(|e| e.node.canopen_node_id == Some(id) && codes(&e.code))
        };
        // Rule 3: a reboot heard on the bus latches NodeRebooted naming
        // its node in its period; one unheard (the node silenced) latches
        // its loss within the loss time.
        reboots.retain(|r| {
            let rebooted = latched_about(r.node, &|c| *c == FaultCode::NodeRebooted);
            let lost = latched_about(r.node, &|c| {
                matches!(c, FaultCode::NodeLost | FaultCode::EncoderSilent)
            });
            if r.heard {
                assert!(
                    rebooted,
                    "period {k}: node index {} rebooted at {} unlatched",
                    r.node, r.at
                );
                bench.findings.reboot_to_latch.push(k - r.at);
                false
            } else if lost || rebooted {
                false
            } else {
                assert!(
                    k - r.at <= loss_periods + 2,
                    "period {k}: node index {} rebooted unheard at {}, its loss not latched",
                    r.node,
                    r.at
                );
                true
            }
        });
        // Rule 3: an acknowledge taken brings both drives back, unless a
        // new fault (or a disable) came first.
        if let Some(a) = &ack {
            if !latched.is_empty() || disabled_at.is_some() {
                ack = None;
            } else if bench.both_enabled() && !bench.cycle.enabling() {
                bench.findings.ack_to_enabled.push(k - a.at);
                ack = None;
            } else {
                assert!(
                    k - a.at <= a.within,
                    "period {k}: acknowledged at {} with nothing latched since, the drives are not back after {} periods: {:?}",
                    a.at,
                    a.within,
                    bench.drives().map(|d| d.state())
                );
            }
        }
        // Rule 3: a disable refuses every command and ramps to zero.
        if let Some(at) = disabled_at {
            let applied = bench.cycle.gate().applied_m();
            assert!(
                !accepted,
                "period {k}: a command accepted while disabled (since {at})"
            );
            assert!(
                applied.abs() <= applied_before.abs() + 1e-12,
                "period {k}: disabled, the couple went from {applied_before} to {applied}"
            );
            if applied == 0.0 && applied_before != 0.0 {
                bench.findings.disables_ramped += 1;
            }
            assert!(
                applied == 0.0 || k - at <= ramp_periods,
                "period {k}: disabled at {at}, the couple still at {applied} m"
            );
        }
        // Rule 4: never a command on a reading in doubt; and no sensor
        // fault latched on a reading that is not.
        let doubted = sensors.doubted(&bench);
        assert!(
            !accepted || doubted.is_empty(),
            "period {k}: a command accepted while node index {doubted:?} reads a shifted value"
        );
        for n in 0..4 {
            let jumped = latched_about(n, &|c| c.needs_confirmation());
            if jumped && std::env::var("RTG_SAFETY_SEED").is_ok() {
                for e in &latched {
                    if let Some(d) = bench.cycle.fault_detail(e.node, e.code) {
                        eprintln!("period {k}: {d}");
                    }
                }
            }
            // The twist's bound takes the couple as the drives report it:
            // with a drive's sensor off (powered up anywhere, a lost
            // position) the trolleys are not where the gateway thinks,
            // and the twist they make is not the one it bounds.
            let offsets = bench.crane.lock().unwrap().sensor_offsets();
            let drives_misread = offsets[0] != 0 || offsets[1] != 0;
            let stuck_reference = n == 2 && (sensors.frozen_since_confirmed || drives_misread);
            assert!(
                !jumped
                    || stuck_reference
                    || bench.crane.lock().unwrap().sensor_offsets()[n] != sensors.accepted[n],
                "period {k}: a sensor fault latched on node index {n}, whose reading is within what the crane can do: {latched:?}"
            );
        }
    }
    // Rule 1: no target the drives took lay outside their limits.
    assert_eq!(
        bench.crane.lock().unwrap().targets_outside_limits(),
        0,
        "the emulated drives took targets outside their software limits"
    );
    // Rule 5: every sample and every command accounted for.
    let f = &bench.findings;
    let counts = bench.cycle.counts();
    assert_eq!(
        f.samples + counts.incomplete_syncs,
        bench.cycle.syncs(),
        "{counts:?}"
    );
    assert_eq!(
        f.commands_offered,
        f.commands_accepted + f.commands_refused.values().sum::<u64>()
    );
    assert_eq!(counts.acknowledges_refused, f.acknowledges_refused);
    bench.findings.last_test = bench.cycle.test_progress().map(|p| p.state.clone());
    bench.findings
}

fn random_sequence(seed: u64, periods: u64, config: &GatewayConfig) -> BTreeMap<u64, Vec<Event>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut events: BTreeMap<u64, Vec<Event>> = BTreeMap::new();
    let mut k = rng.gen_range(20..60);
    while k < periods {
        events
            .entry(k)
            .or_default()
            .push(random_event(&mut rng, config));
        k += rng.gen_range(1..40);
    }
    events
}

/// A seed's set-up: the file and the timing by the seed's low bits, and
/// each drive powered up, half the time, anywhere within 2.5 travels of
/// its centre (mostly outside the travel).
fn random_setup(seed: u64) -> Setup {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5e7u64);
    let crane = if seed.is_multiple_of(2) {
        CraneFile::LabRig
    } else {
        CraneFile::FullSize
    };
    let (_, config) = crane_files(crane);
    let can = &config.can;
    let power_up = std::array::from_fn(|i| {
        rng.gen_bool(0.5).then(|| {
            let centre = can.drive_counts(i, 0.0);
            let reach = (2.5 * can.drive_limit_m * can.drive_counts_per_m) as i32;
            centre + rng.gen_range(-reach..=reach)
        })
    });
    Setup {
        crane,
        realtime: seed % 4 >= 2,
        power_up,
        mutation: None,
    }
}

fn at(list: &[(u64, Event)]) -> BTreeMap<u64, Vec<Event>> {
    let mut events: BTreeMap<u64, Vec<Event>> = BTreeMap::new();
    for (k, e) in list {
        events.entry(*k).or_default().push(*e);
    }
    events
}

/// `RTG_SAFETY_SEQUENCES`, the sequences per set-up (16 in CI).
fn sequences_per_setup() -> u64 {
    std::env::var("RTG_SAFETY_SEQUENCES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(16)
}

/// An operator's twist test on the rig at rest (in lockstep and in real
/// time), any signal and size the draw gives (some refused), then every
/// fault and operator command of the property test thrown at it while it
/// runs: the rules of [`run`] hold, the controller is refused while the
/// test has the couple, the couple stays within the test's share of the
/// travel, and a fault ends the test.
#[test]
fn twist_tests_hold_every_rule_through_random_faults() {
    use protocol::twist_test::TestState;
    let sequences = sequences_per_setup();
    let (mut started, mut done, mut aborted) = (0, 0, 0);
    for seed in 0..sequences {
        let setup = Setup {
            realtime: seed % 2 == 1,
            ..Setup::lab_rig()
        };
        let bench = Bench::with_overrides(setup, &["simulation.initial_twist_deg=0.0"]);
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7e57);
        let mut events: BTreeMap<u64, Vec<Event>> = BTreeMap::new();
        let test = loop {
            let t = random_test(&mut rng, &bench.config);
            if t.check().is_ok() {
                break t;
            }
        };
        events.insert(
            250,
            vec![Event::Operator(OperatorAction::StartTest { test })],
        );
        for k in 260..1_200 {
            if rng.gen_bool(0.004) {
                events.insert(k, vec![random_event(&mut rng, &bench.config)]);
            }
        }
        let f = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            run_from(bench, &events, (1_200, 250), seed)
        }))
        .unwrap_or_else(|e| {
            eprintln!("twist test sequence {seed} failed on {setup:?}: {test:?} {events:?}");
            std::panic::resume_unwind(e)
        });
        started += f.tests_started;
        match f.last_test {
            Some(TestState::Done) => done += 1,
            Some(TestState::Aborted { .. }) => aborted += 1,
            _ => {}
        }
    }
    println!(
        "twist tests: {sequences} sequences, {started} started, {done} ran to their end, {aborted} aborted (by their bound, their envelope, a fault or a disable)"
    );
    assert!(started > sequences / 2, "{started} of {sequences} started");
    assert!(done > 0 && aborted > 0, "{done} done, {aborted} aborted");
}

#[test]
fn no_setpoint_step_and_no_stale_target_over_random_fault_sequences() {
    let per_setup = sequences_per_setup();
    let periods = 600;
    let mut all = Findings::default();
    // RTG_SAFETY_SEED=N runs sequence N alone (a failure names its seed).
    let only: Option<u64> = std::env::var("RTG_SAFETY_SEED")
        .ok()
        .and_then(|s| s.parse().ok());
    for seed in (0..4 * per_setup).filter(|s| only.is_none_or(|o| o == *s)) {
        let setup = random_setup(seed);
        let (_, config) = crane_files(setup.crane);
        let events = random_sequence(seed, periods, &config);
        let f =
            std::panic::catch_unwind(|| run(setup, &events, periods, seed)).unwrap_or_else(|e| {
                eprintln!("sequence {seed} failed on {setup:?}: {events:?}");
                std::panic::resume_unwind(e)
            });
        all.add(f);
    }
    let max = |v: &[u64]| v.iter().max().copied().unwrap_or(0);
    println!(
        "safety property: {} sequences ({per_setup} per set-up), {} periods; largest target step {} counts; \
         acknowledges {} taken, {} refused {:?}; reboot to latch max {} periods over {}; \
         acknowledge to Operation enabled max {} periods over {}; brought inside {}, sensors confirmed {}, \
         disables ramped {}; twist tests {} started, {} refused; commands {} offered, {} accepted\ninjected {:?}\nlatched {:?}",
        4 * per_setup,
        all.periods,
        all.largest_step_counts,
        all.acknowledges_taken,
        all.acknowledges_refused,
        all.refused_by_reason,
        max(&all.reboot_to_latch),
        all.reboot_to_latch.len(),
        max(&all.ack_to_enabled),
        all.ack_to_enabled.len(),
        all.brought_inside,
        all.confirmed,
        all.disables_ramped,
        all.tests_started,
        all.tests_refused,
        all.commands_offered,
        all.commands_accepted,
        all.injected,
        all.latched,
    );
    // The draws reached what they are for (over the whole run).
    if only.is_some() {
        return;
    }
    assert!(all.acknowledges_taken > 0 && all.acknowledges_refused > 0);
    assert!(!all.reboot_to_latch.is_empty() && !all.ack_to_enabled.is_empty());
    for kind in [
        "OutsideTravel",
        "PositionLost",
        "SensorJump",
        "NodeRebooted",
    ] {
        assert!(
            all.latched.contains_key(kind),
            "no sequence latched {kind}: {:?}",
            all.latched
        );
    }
    assert!(all.brought_inside > 0 && all.confirmed > 0, "{all:?}");
}

/// Each rule shown able to fail (issue 37): the property test against a
/// gateway with one rule broken on purpose (gateway::cycle::Mutation,
/// built only with the tests' `mutations` feature) fails, and by that
/// rule's own check. docs/safety.md's table lists the sequence that
/// catches each.
#[test]
fn each_rule_fails_on_a_gateway_broken_in_it() {
    let cases = [
        (Mutation::DoubleStep, "per period"),
        (Mutation::ClampHeldTarget, "told to enable toward"),
        (Mutation::IgnoreBootUp, "unlatched"),
        (Mutation::NoContinuity, "reads a shifted value"),
        (Mutation::NoPositionLost, "reads a shifted value"),
        (Mutation::DisableTakesCommands, "accepted while disabled"),
        (Mutation::FollowOutsideTravel, "more than the jog's"),
    ];
    let periods = 600;
    // The random sequences seldom reach a lost position that lands inside
    // the travel with every other node healthy: a sequence written for it
    // (a drive at rest back from its reboot 0.1 m off, acknowledged, the
    // controller commanding) is tried first.
    // (The controller falls silent first, so that the watchdog brings the
    // couple to rest and the drive's 0.1 m lands inside the travel; it
    // commands again after the acknowledge.)
    let lost_inside = at(&[
        (40, Event::ControllerSilent(100)),
        (
            100,
            Event::Inject(Fault::RebootShifted(Node::Drive(0), 10_000)),
        ),
        (110, Event::Operator(OperatorAction::AcknowledgeFault)),
    ]);
    // And a bring-inside stopped by a fault halfway: the drive stays
    // enabled outside the travel, where only its hold keeps it.
    let stopped_outside = at(&[
        (
            50,
            Event::Operator(OperatorAction::BringInsideTravel { node_id: 2 }),
        ),
        (62, Event::Inject(Fault::DriveFault(1))),
    ]);
    // Both hold on the gateway as it is.
    let mut full_size = Setup::lab_rig();
    full_size.crane = CraneFile::FullSize;
    run(full_size, &lost_inside, periods, 1);
    let mut outside = full_size;
    outside.power_up = [Some(0), None];
    run(outside, &stopped_outside, periods, 1);
    let mut found = Vec::new();
    for (mutation, words) in cases {
        let written = matches!(
            mutation,
            Mutation::NoPositionLost | Mutation::FollowOutsideTravel
        )
        .then_some(u64::MAX);
        let caught = written.into_iter().chain(0..64).find_map(|seed| {
            let (mut setup, events) = if seed == u64::MAX {
                let mut setup = Setup::lab_rig();
                setup.crane = CraneFile::FullSize;
                if mutation == Mutation::FollowOutsideTravel {
                    setup.power_up = [Some(0), None];
                    (setup, stopped_outside.clone())
                } else {
                    (setup, lost_inside.clone())
                }
            } else {
                let setup = random_setup(seed);
                let (_, config) = crane_files(setup.crane);
                (setup, random_sequence(seed, periods, &config))
            };
            setup.mutation = Some(mutation);
            let result = std::panic::catch_unwind(|| run(setup, &events, periods, seed));
            result.err().map(|e| {
                let text = e
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| e.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                    .unwrap_or_default();
                (seed, text)
            })
        });
        let (seed, text) =
            caught.unwrap_or_else(|| panic!("{mutation:?}: no sequence of 64 caught it"));
        let which = if seed == u64::MAX {
            "the written one".to_owned()
        } else {
            seed.to_string()
        };
        assert!(
            text.contains(words),
            "{mutation:?}: caught by sequence {which}, but not by its rule ({words:?}): {text}"
        );
        found.push(format!(
            "{mutation:?}: sequence {which}: {}",
            text.lines().next().unwrap_or("")
        ));
    }
    println!("each rule able to fail:\n{}", found.join("\n"));
}

/// Found on `serve-can` (issue 17, item 1): drive 2 silent from period 150
/// to 180, the controller commanding throughout, then an acknowledge. The
/// re-enable used to release the setpoint accumulated meanwhile in one
/// period (12.5 mm on the rig, five times its rate limit).
#[test]
fn regression_no_setpoint_step_after_an_acknowledge() {
    let events = at(&[
        (150, Event::Inject(Fault::Silence(Node::Drive(1)))),
        (180, Event::Inject(Fault::Restore(Node::Drive(1)))),
        (200, Event::Operator(OperatorAction::AcknowledgeFault)),
    ]);
    let f = run(Setup::lab_rig(), &events, 400, 1);
    assert_eq!(f.acknowledges_taken, 1, "{f:?}");
    assert!(!f.ack_to_enabled.is_empty(), "the drives came back: {f:?}");
}

/// Issue 17, item 2: an acknowledge while drive 2 is still silent is
/// refused naming it, and the healthy drive 1 is not switched off.
#[test]
fn regression_an_acknowledge_with_a_node_missing_is_refused_and_touches_no_drive() {
    let mut bench = Bench::new();
    let mut controller = Controller {
        seq: 0,
        silent_for: 0,
        x: 0.01,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for k in 0..300 {
        if k == 100 {
            bench
                .crane
                .lock()
                .unwrap()
                .inject(Fault::Silence(Node::Drive(1)));
        }
        if k == 150 {
            let refused = bench.acknowledge().unwrap_err();
            assert_eq!(
                refused.to_string(),
                "Drive node 3 is still missing (no TPDO for the node loss time): nothing was reset; acknowledge once it is back"
            );
        }
        let command = controller.command(&mut rng, 0.02);
        bench.period(command);
        if k > 150 {
            assert_eq!(
                bench.drives()[0].state(),
                State::OperationEnabled,
                "period {k}: the healthy drive was switched off"
            );
        }
    }
    assert_eq!(bench.findings.acknowledges_refused, 1);
}

/// Found on the kernel's CAN stack (docs/kernel-can.md): with every node
/// lost, the loop waits for no TPDO, so each comes after its sample and
/// never made its node present again; an acknowledge was then refused as
/// "still missing" for as long as the gateway ran. A node is missing only
/// when no TPDO came for the node loss time, whenever it came.
#[test]
fn regression_nodes_back_after_all_were_lost_can_be_acknowledged() {
    let mut bench = Bench::new();
    let nodes = [Node::Drive(0), Node::Drive(1), Node::Encoder, Node::Hoist];
    for k in 0..300 {
        if k == 100 {
            for n in nodes {
                bench.crane.lock().unwrap().inject(Fault::Silence(n));
            }
        }
        if k == 150 {
            // All lost: the real-time loop stops waiting for TPDOs.
            assert!(bench.cycle.node_statuses().iter().all(|n| n.lost));
            bench.answers_after_sample = true;
            for n in nodes {
                bench.crane.lock().unwrap().inject(Fault::Restore(n));
            }
        }
        if k == 200 {
            bench
                .acknowledge()
                .expect("the nodes are back: the acknowledge is taken");
            bench.answers_after_sample = false;
        }
        bench.period(None);
    }
    assert!(bench.cycle.node_statuses().iter().all(|n| !n.lost));
    assert_eq!(bench.findings.acknowledges_refused, 0);
}

/// An error frame saying bus-off (linux/can/error.h's CAN_ERR_BUSOFF):
/// the gateway's controller has left the bus. Latched on the gateway, the
/// couple stopped; an acknowledge clears it.
#[test]
fn a_bus_off_error_frame_latches_on_the_gateway_and_is_acknowledged() {
    let mut bench = Bench::new();
    for _ in 0..20 {
        bench.period(None);
    }
    let t = bench.now();
    let bus_off = CanFrame::new_error(0x040, &[0; 8]).unwrap();
    let events = bench.cycle.on_frame(&bus_off, t);
    assert_eq!(events.len(), 1, "{events:?}");
    assert_eq!(events[0].code, protocol::FaultCode::BusOff);
    assert_eq!(events[0].node.role, protocol::Role::Gateway);
    assert_eq!(bench.cycle.counts().bus_off, 1);
    // Named once, however many come.
    assert!(bench.cycle.on_frame(&bus_off, t).is_empty());
    bench.period(None);
    assert_eq!(bench.cycle.latched().len(), 1);
    bench.acknowledge().unwrap();
    assert!(bench.cycle.latched().is_empty());
}

/// Issue 17, item 3: a drive reboots (power glitch) mid-run: latched as a
/// reboot naming it in the period of its boot-up; the acknowledge
/// configures and starts it again and the loop resumes, commands accepted,
/// without restarting the gateway.
#[test]
fn regression_a_rebooted_drive_is_latched_and_recovered_by_the_acknowledge() {
    let mut bench = Bench::new();
    let mut controller = Controller {
        seq: 0,
        silent_for: 0,
        x: 0.005,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut latched_at = None;
    for k in 0..400 {
        if k == 100 {
            bench
                .crane
                .lock()
                .unwrap()
                .inject(Fault::Reboot(Node::Drive(1)));
        }
        if k == 150 {
            bench.acknowledge().unwrap();
        }
        let command = controller.command(&mut rng, 0.02);
        bench.period(command);
        if latched_at.is_none()
            && bench
                .cycle
                .latched()
                .iter()
                .any(|e| e.code == FaultCode::NodeRebooted && e.node.canopen_node_id == Some(3))
        {
            latched_at = Some(k);
        }
    }
    assert_eq!(
        latched_at,
        Some(100),
        "latched in the period of the boot-up"
    );
    assert!(
        bench.both_enabled(),
        "{:?}",
        bench.drives().map(|d| d.state())
    );
    assert!(
        bench.cycle.latched().is_empty(),
        "{:?}",
        bench.cycle.latched()
    );
    let accepted_before = bench.findings.commands_accepted;
    for _ in 0..10 {
        let command = controller.command(&mut rng, 0.02);
        bench.period(command);
    }
    assert_eq!(
        bench.findings.commands_accepted,
        accepted_before + 10,
        "the loop resumed"
    );
}

/// The full size crane with drive 1's sensor reading `counts` at power-up.
fn full_size_powered_up_at(counts: [Option<i32>; 2]) -> Bench {
    Bench::with(Setup {
        crane: CraneFile::FullSize,
        realtime: true,
        power_up: counts,
        mutation: None,
    })
}

/// Periods until `done`, at most `limit`, with the controller commanding
/// `x`; asserts every period's rules as the property test does.
fn periods_until(bench: &mut Bench, limit: u64, x: f64, done: impl Fn(&Bench) -> bool) -> u64 {
    let mut seq = 1_000;
    for k in 0..limit {
        if done(bench) {
            return k;
        }
        seq += 1;
        bench.period(Some((seq, x)));
    }
    panic!(
        "not done after {limit} periods: {:?}",
        bench.cycle.latched()
    );
}

/// Issue 31, found with independent CiA 402 drives: a drive that powers
/// up at 0 counts on deploy/can/full-size.toml stands at -0.5 m, outside
/// its +-0.4 m travel. It used to get 10000 counts (the travel's end) as
/// its first target, a 10x step. Now it is not enabled, told to stay at
/// 0, the acknowledge is refused naming where it stands, and only the
/// operator's bring-inside moves it, alone, at the jog's speed, with its
/// own software limits widened meanwhile; then the couple is enabled.
#[test]
fn regression_a_drive_powered_up_outside_the_travel_is_not_enabled_until_brought_inside() {
    let mut bench = full_size_powered_up_at([Some(0), None]);
    assert_eq!(bench.last_targets[0], 0);
    let latched = bench.cycle.latched().to_vec();
    assert_eq!(latched.len(), 1, "{latched:?}");
    assert_eq!(
        latched[0].code,
        FaultCode::OutsideTravel { position_counts: 0 }
    );
    assert_eq!(bench.drives()[0].state(), State::SwitchOnDisabled);
    for _ in 0..20 {
        assert!(!bench.period(Some((1, 0.1))), "a command accepted");
        assert_eq!(bench.last_targets[0], 0, "the drive outside told to move");
    }
    let refused = bench.acknowledge().unwrap_err();
    assert_eq!(
        refused.to_string(),
        "drive node 2 stands at -0.500 m (0 counts), outside the travel ±0.400 m: nothing was reset; bring it inside with `rtg-ctl bring-inside --node 2` (signed: the gateway moves it alone, at the jog's speed) or move it by hand"
    );
    bench
        .operator(OperatorAction::BringInsideTravel { node_id: 2 })
        .unwrap();
    assert_eq!(
        bench.drives()[0].limits().0,
        -bench.cycle.step_counts(),
        "its limits widened to a period at the rate limit beyond where it stands"
    );
    let took = periods_until(&mut bench, 200, 0.0, |b| {
        b.both_enabled() && !b.cycle.enabling()
    });
    println!("brought inside and the couple enabled in {took} periods");
    // 10000 counts at the jog's quarter of 1 m/s (40 periods), then to the
    // couple at the rate limit (40 more) and the enables.
    assert!((80..100).contains(&took), "{took}");
    assert_eq!(
        bench.drives()[0].limits(),
        bench.config.can.drive_limits_counts(0),
        "its limits back to the travel"
    );
    assert!(bench.period(Some((5_000, 0.0))), "commands taken again");
    assert_eq!(bench.crane.lock().unwrap().targets_outside_limits(), 0);
}

/// Issue 31: a drive that loses its position across a reboot (back at 0
/// counts from 50000, as python canopen's LocalNode comes back) is latched
/// as such, naming both positions; a plain acknowledge never clears it,
/// the operator's confirmation does, and the drive, outside the travel
/// now, is brought inside before the couple is enabled.
#[test]
fn regression_a_drive_that_loses_its_position_across_a_reboot_waits_for_a_confirmation() {
    let mut bench = full_size_powered_up_at([None, None]);
    periods_until(&mut bench, 50, 0.0, |b| {
        b.cycle.latched().is_empty() && !b.cycle.enabling()
    });
    for _ in 0..20 {
        bench.period(None);
    }
    let at = bench.drives()[0].position();
    bench.inject(Fault::RebootShifted(Node::Drive(0), -at));
    bench.period(None);
    assert!(bench
        .cycle
        .latched()
        .iter()
        .any(|e| e.code == FaultCode::NodeRebooted));
    bench.acknowledge().unwrap();
    bench.period(None);
    bench.period(None);
    let lost = bench
        .cycle
        .latched()
        .iter()
        .find(|e| e.code.kind() == "PositionLost")
        .copied()
        .expect("the lost position latched");
    assert!(
        matches!(lost.code, FaultCode::PositionLost { before_counts, after_counts: 0 } if (before_counts - at).abs() < 1000),
        "{lost:?}"
    );
    let refused = bench.acknowledge().unwrap_err().to_string();
    assert!(
        refused.starts_with("drive node 2 came back from its reboot at -0.5000 m; it stood at"),
        "{refused}"
    );
    assert!(refused.contains("rtg-ctl confirm --node 2"), "{refused}");
    bench
        .operator(OperatorAction::ConfirmSensor { node_id: 2 })
        .unwrap();
    // Its enable finds it outside the travel.
    periods_until(&mut bench, 50, 0.0, |b| {
        b.cycle
            .latched()
            .iter()
            .any(|e| e.code.kind() == "OutsideTravel")
    });
    bench
        .operator(OperatorAction::BringInsideTravel { node_id: 2 })
        .unwrap();
    periods_until(&mut bench, 200, 0.0, |b| {
        b.both_enabled() && !b.cycle.enabling()
    });
    assert_eq!(bench.crane.lock().unwrap().targets_outside_limits(), 0);
}

/// Issue 36, found with independent CiA 406 encoders: the twist encoder
/// back from a reboot 1000 counts (5.5 deg) off, the crane at rest under
/// control. The acknowledge used to clear it and the controller drove the
/// couple to the travel's end on a twist that was not there. Now the
/// reading is latched as a sensor fault naming both readings, no command
/// is taken on it, a plain acknowledge is refused, and the operator's
/// confirmation makes it the reference.
#[test]
fn regression_an_encoder_back_with_its_zero_shifted_is_latched_until_confirmed() {
    let mut bench = full_size_powered_up_at([None, None]);
    periods_until(&mut bench, 50, 0.0, |b| {
        b.cycle.latched().is_empty() && !b.cycle.enabling()
    });
    // The couple at rest: the container's own 2.5 deg swing goes on.
    for _ in 0..100 {
        bench.period(Some((2_000, 0.0)));
    }
    bench.inject(Fault::RebootShifted(Node::Encoder, 1000));
    bench.period(None);
    for _ in 0..50 {
        assert!(!bench.period(Some((3_000, 0.0))));
    }
    bench.acknowledge().unwrap();
    for _ in 0..5 {
        assert!(
            !bench.period(Some((3_100, 0.0))),
            "a command taken on the shifted encoder"
        );
    }
    let jumped = bench
        .cycle
        .latched()
        .iter()
        .find(|e| e.code.kind() == "SensorJump")
        .copied()
        .expect("the jump latched");
    let detail = bench
        .cycle
        .fault_detail(jumped.node, jumped.code)
        .unwrap()
        .to_owned();
    println!("{detail}");
    assert!(
        detail.starts_with("encoder node 5 came back after 0."),
        "{detail}"
    );
    let refused = bench.acknowledge().unwrap_err().to_string();
    assert!(refused.contains("rtg-ctl confirm --node 5"), "{refused}");
    bench
        .operator(OperatorAction::ConfirmSensor { node_id: 5 })
        .unwrap();
    let took = periods_until(&mut bench, 50, 0.0, |b| {
        b.cycle.latched().is_empty() && !b.cycle.enabling()
    });
    assert!(
        bench.period(Some((4_000, 0.0))),
        "commands taken after the confirmation ({took})"
    );
}

/// Issue 36: an encoder that reboots while the container swings comes back
/// where the swing has taken it, and that is accepted: the plain
/// acknowledge closes the loop again. The hoist's drum encoder back at
/// another rope length is not.
#[test]
fn a_reboot_within_the_swing_is_accepted_and_a_rope_that_jumped_is_not() {
    let mut bench = full_size_powered_up_at([None, None]);
    periods_until(&mut bench, 50, 0.0, |b| {
        b.cycle.latched().is_empty() && !b.cycle.enabling()
    });
    // Half a swing away at 20 m (period 5.2 s): 260 periods out.
    for _ in 0..40 {
        bench.period(Some((2_000, 0.0)));
    }
    let before = bench
        .crane
        .lock()
        .unwrap()
        .simulation()
        .sample()
        .true_twist_angle_rad;
    bench.inject(Fault::Reboot(Node::Encoder));
    for _ in 0..260 {
        bench.period(None);
    }
    let after = bench
        .crane
        .lock()
        .unwrap()
        .simulation()
        .sample()
        .true_twist_angle_rad;
    bench.acknowledge().unwrap();
    periods_until(&mut bench, 50, 0.0, |b| {
        b.cycle.latched().is_empty() && !b.cycle.enabling()
    });
    assert!(bench.period(Some((5_000, 0.0))));
    println!(
        "encoder rebooted at {:+.2} deg, back at {:+.2} deg: accepted",
        before.to_degrees(),
        after.to_degrees()
    );
    assert!(
        (after - before).abs() > 1.0_f64.to_radians(),
        "the swing moved it"
    );
    // The hoist back 30 m off.
    let shift = (30.0 * bench.config.can.hoist_counts_per_m) as i32;
    bench.inject(Fault::RebootShifted(Node::Hoist, shift));
    bench.period(None);
    bench.acknowledge().unwrap();
    periods_until(&mut bench, 10, 0.0, |b| {
        b.cycle
            .latched()
            .iter()
            .any(|e| e.code.kind() == "SensorJump")
    });
    let refused = bench.acknowledge().unwrap_err().to_string();
    assert!(
        refused.starts_with("hoist node 6 read a rope of"),
        "{refused}"
    );
}

/// The lab rig with its container at rest (no initial twist), the
/// controller holding zero for `periods`.
fn rig_at_rest(periods: u64) -> (Bench, u64) {
    let mut bench = Bench::with_overrides(Setup::lab_rig(), &["simulation.initial_twist_deg=0.0"]);
    let mut seq = 0;
    for _ in 0..periods {
        seq += 1;
        bench.period(Some((seq, 0.0)));
    }
    (bench, seq)
}

fn rig_test(
    bound_deg: f64,
    after: protocol::twist_test::AfterExcitation,
) -> protocol::twist_test::TwistTest {
    protocol::twist_test::TwistTest {
        signal: protocol::twist_test::TestSignal::Prbs {
            hold_ms: 300,
            seed: 3,
        },
        amplitude_mm: 4,
        rate_mm_s: 50,
        excite_ms: 5_000,
        observe_ms: 3_000,
        twist_bound_mdeg: (bound_deg * 1e3) as u32,
        after,
    }
}

/// Issue 31 item 3: an operator's twist test. Refused by name while the
/// crane has not been at rest long enough and for a test beyond the
/// crane's share; then it runs through the gate: every sample flagged,
/// every controller command refused (the controller asks 15 mm, the
/// couple follows the test's 4 mm PRBS, exactly, a period late), the
/// couple back at zero after it; and the controller's commands taken
/// again once it is done.
#[test]
fn a_twist_test_excites_through_the_gate_and_refuses_the_controller() {
    use gateway::cycle::twist_test::TestRefused;
    use protocol::twist_test::{AfterExcitation, TestState};
    let (mut bench, mut seq) = rig_at_rest(50);
    let test = rig_test(3.0, AfterExcitation::FreeDecay);
    let refused = bench.operator(OperatorAction::StartTest { test });
    assert!(
        matches!(refused, Err(Refused::Test(TestRefused::NotAtRest(_)))),
        "{refused:?}"
    );
    for _ in 0..200 {
        seq += 1;
        bench.period(Some((seq, 0.0)));
    }
    for (too_much, words) in [
        (
            protocol::twist_test::TwistTest {
                amplitude_mm: 6,
                ..test
            },
            "more than 25 % of the travel",
        ),
        (
            protocol::twist_test::TwistTest {
                rate_mm_s: 70,
                ..test
            },
            "more than the jog's",
        ),
    ] {
        let refused = bench.operator(OperatorAction::StartTest { test: too_much });
        assert!(
            refused
                .as_ref()
                .is_err_and(|e| e.to_string().contains(words)),
            "{refused:?}"
        );
    }
    bench.operator(OperatorAction::StartTest { test }).unwrap();
    let first = bench.cycle.test_progress().unwrap().first_seq;
    let period_s = bench.config.period_ns() as f64 * 1e-9;
    let mut largest: f64 = 0.0;
    while bench.cycle.testing() {
        seq += 1;
        let accepted = bench.period(Some((seq, 0.015)));
        let applied = bench.cycle.gate().applied_m();
        // Its last sample ends it, and the controller's answer to that
        // one is taken.
        assert!(
            !accepted || !bench.cycle.testing(),
            "a controller command accepted during the test"
        );
        let s = bench.last_sample.unwrap();
        assert!(s.status.contains(protocol::StatusBits::TWIST_TEST), "{s:?}");
        // The couple applied in this period is the test's for the sample
        // before it.
        if s.seq > first {
            let t = (s.seq - 1 - first) as f64 * period_s;
            assert!(
                (applied - test.couple_m(t)).abs() < 1e-12,
                "sample {}: applied {applied}, the test's {}",
                s.seq,
                test.couple_m(t)
            );
        }
        largest = largest.max(applied.abs());
    }
    assert_eq!(bench.cycle.test_progress().unwrap().state, TestState::Done);
    assert!((largest - 0.004).abs() < 1e-9, "{largest}");
    assert_eq!(bench.cycle.gate().applied_m(), 0.0);
    assert_eq!(
        bench.cycle.test_progress().unwrap().samples,
        (test.duration_s() / period_s).round() as u64 + 1
    );
    assert!(bench.cycle.latched().is_empty());
    seq += 1;
    assert!(
        bench.period(Some((seq, 0.001))),
        "the controller back after the test"
    );
    assert!(!bench
        .last_sample
        .as_ref()
        .unwrap()
        .status
        .contains(protocol::StatusBits::TWIST_TEST));
}

/// A twist test past its bound aborts to a safe stop: `TestAborted`
/// latched on the gateway with the twist and the bound in words, the
/// couple ramped to zero, the controller refused until an acknowledge.
#[test]
fn a_twist_test_past_its_bound_aborts_to_a_safe_stop() {
    use protocol::twist_test::{AfterExcitation, TestState};
    let (mut bench, mut seq) = rig_at_rest(250);
    bench
        .operator(OperatorAction::StartTest {
            test: rig_test(0.2, AfterExcitation::FreeDecay),
        })
        .unwrap();
    for _ in 0..1_000 {
        if !bench.cycle.latched().is_empty() {
            break;
        }
        seq += 1;
        bench.period(Some((seq, 0.0)));
    }
    let latched = bench.cycle.latched().to_vec();
    assert_eq!(latched.len(), 1, "{latched:?}");
    assert_eq!(latched[0].code, FaultCode::TestAborted);
    let detail = bench
        .cycle
        .fault_detail(latched[0].node, latched[0].code)
        .unwrap()
        .to_owned();
    assert!(detail.contains("past its bound ±0.20 deg"), "{detail}");
    assert!(matches!(
        bench.cycle.test_progress().unwrap().state,
        TestState::Aborted { .. }
    ));
    let mut at = bench.cycle.gate().applied_m().abs();
    for _ in 0..20 {
        seq += 1;
        assert!(!bench.period(Some((seq, 0.0))));
        let now = bench.cycle.gate().applied_m().abs();
        assert!(now <= at);
        at = now;
    }
    assert_eq!(at, 0.0);
    bench.acknowledge().unwrap();
    periods_until(&mut bench, 200, 0.0, |b| !b.cycle.enabling());
}

/// A closed-loop release whose loop pushes the twist the wrong way (a
/// couple wired the wrong way round, as a controller would meet it)
/// aborts on the growth of the twist's envelope, well before the bound.
#[test]
fn a_release_into_a_loop_that_grows_aborts_on_the_envelope() {
    use protocol::twist_test::AfterExcitation;
    let (mut bench, mut seq) = rig_at_rest(250);
    bench
        .operator(OperatorAction::StartTest {
            test: protocol::twist_test::TwistTest {
                observe_ms: 20_000,
                ..rig_test(5.0, AfterExcitation::ClosedLoop)
            },
        })
        .unwrap();
    let mut twist: f64 = 0.0;
    let mut peak: f64 = 0.0;
    for _ in 0..3_000 {
        if !bench.cycle.latched().is_empty() {
            break;
        }
        seq += 1;
        // Positive feedback of the twist's rate: a damper of the wrong sign.
        let rate = bench
            .last_sample
            .as_ref()
            .map_or(0.0, |s| s.twist_rate_rad_s);
        bench.period(Some((seq, (0.015 * rate).clamp(-0.005, 0.005))));
        twist = bench.last_sample.as_ref().unwrap().twist_angle_rad;
        peak = peak.max(twist.abs());
    }
    let latched = bench.cycle.latched().to_vec();
    assert_eq!(
        latched.len(),
        1,
        "{latched:?} (twist {:.2} deg)",
        twist.to_degrees()
    );
    let detail = bench
        .cycle
        .fault_detail(latched[0].node, latched[0].code)
        .unwrap();
    assert!(detail.contains("grew"), "{detail}");
    eprintln!("{detail}; the largest twist {:.2} deg", peak.to_degrees());
    assert!(peak < 5f64.to_radians(), "{}", peak.to_degrees());
}

/// Issue 31 item 2: the wiring checked from a 4 mm PRBS couple test the
/// gateway ran on the rig at rest, the emulated crane wired as `truth`
/// says and the gateway's file as shipped; the operator's tape says the
/// trolleys moved `moved_mm` and stand at the centre, the container hangs
/// square. The check's table.
fn checked_wiring(
    truth: impl Fn(&mut protocol::can::crane::CraneBus),
    moved_mm: f64,
    (from_centre_mm, twist_at_rest_deg): ([f64; 2], Option<f64>),
) -> commission::check::Checked {
    use protocol::twist_test::{AfterExcitation, TestSignal, TwistTest};
    let mut bench = Bench::wired(
        Setup::lab_rig(),
        &["simulation.initial_twist_deg=0.0"],
        truth,
    );
    let mut seq = 0;
    let test = TwistTest {
        signal: TestSignal::Prbs {
            hold_ms: 150,
            seed: 5,
        },
        amplitude_mm: 4,
        rate_mm_s: 60,
        excite_ms: 20_000,
        observe_ms: 5_000,
        twist_bound_mdeg: 5_000,
        after: AfterExcitation::FreeDecay,
    };
    // Until the crane is at rest (a miswired drive moves the container
    // as it is enabled).
    let mut at_rest = None;
    for k in 0..3_000 {
        seq += 1;
        bench.period(Some((seq, 0.0)));
        if k >= 250 && k % 50 == 0 && bench.operator(OperatorAction::StartTest { test }).is_ok() {
            at_rest = bench.last_sample;
            break;
        }
    }
    let at_rest = at_rest.expect("the crane came to rest");
    let first = bench.cycle.test_progress().unwrap().first_seq;
    let period_s = bench.config.period_ns() as f64 * 1e-9;
    let mut trace = commission::Trace {
        sample_period_s: period_s,
        twist_angle_rad: Vec::new(),
        couple_m: Vec::new(),
        commanded_m: Some(Vec::new()),
        rope_length_m: Vec::new(),
    };
    while bench.cycle.testing() {
        seq += 1;
        bench.period(Some((seq, 0.0)));
        let s = bench.last_sample.unwrap();
        trace.twist_angle_rad.push(s.twist_angle_rad);
        trace
            .couple_m
            .push(0.5 * (s.skew_position_1_m - s.skew_position_2_m));
        let t = (s.seq - first) as f64 * period_s;
        trace.commanded_m.as_mut().unwrap().push(test.couple_m(t));
        trace.rope_length_m.push(s.rope_length_m);
    }
    let measured = commission::check::Measured {
        container_length_m: 0.6,
        container_width_m: 0.122,
        moved_mm: Some(moved_mm),
        from_centre_mm: Some(from_centre_mm),
        twist_at_rest_deg,
    };
    let checked = commission::check::check(
        (&trace, test.amplitude_m(), &at_rest),
        &bench.config.can,
        &measured,
    )
    .unwrap();
    for r in &checked.rows {
        eprintln!(
            "{} {}: {} | file {} | {:?}",
            if r.ok { "ok   " } else { "WRONG" },
            r.what,
            r.measured,
            r.file,
            r.proposed
        );
    }
    checked
}

fn row<'a>(checked: &'a commission::check::Checked, what: &str) -> &'a commission::check::Row {
    checked
        .rows
        .iter()
        .find(|r| r.what == what)
        .unwrap_or_else(|| panic!("no row {what}: {checked:?}"))
}

/// As shipped: every row agrees, the couple's authority within a few
/// percent of the container's geometry.
#[test]
fn the_wiring_check_passes_a_crane_wired_as_its_file_says() {
    let checked = checked_wiring(|_| {}, 4.0, ([0.0; 2], Some(0.0)));
    assert!(checked.ok(), "{checked:?}");
    let ratio = checked.authority_ratio.unwrap();
    assert!((ratio - 1.0).abs() < 0.05, "{ratio}");
}

/// The miswirings made real on the emulated crane, each caught and its
/// line proposed: a couple wired the wrong way round (never to be closed
/// into a loop), one drive flipped (a translation), counts per metre half
/// the truth, drive 2's sensor offset by 3 mm, the encoder's zero 2 deg
/// off; and the corrected file written with the proposals.
#[test]
fn the_wiring_check_catches_each_miswiring_and_proposes_its_line() {
    let rig = crane_files(CraneFile::LabRig).1.can;
    let reversed = checked_wiring(
        |c| c.drive_polarity = c.drive_polarity.map(|p| -p),
        4.0,
        ([0.0; 2], Some(0.0)),
    );
    let r = row(&reversed, "the couple turns the container");
    assert!(!r.ok && r.measured.contains("the wrong way"), "{r:?}");
    let negated = rig.drive_polarity.map(|p| -p);
    assert_eq!(
        r.assignment,
        Some((
            "drive_polarity".to_owned(),
            format!("[{}, {}]", negated[0], negated[1])
        ))
    );
    let flipped = checked_wiring(
        |c| c.drive_polarity[1] = -c.drive_polarity[1],
        4.0,
        ([0.0; 2], Some(0.0)),
    );
    let r = row(&flipped, "the couple turns the container");
    assert!(
        !r.ok && r.proposed.as_ref().unwrap().contains("flipped"),
        "{r:?}"
    );
    // The drive's sensor counts twice per metre what the file says: the
    // trolley moves half what is commanded.
    let scaled = checked_wiring(|c| c.drive_counts_per_m *= 2.0, 2.0, ([0.0; 2], Some(0.0)));
    let r = row(&scaled, "counts per metre");
    assert!(!r.ok, "{r:?}");
    let proposed: f64 = r.assignment.as_ref().unwrap().1.parse().unwrap();
    assert!(
        (proposed / (2.0 * rig.drive_counts_per_m) - 1.0).abs() < 1e-3,
        "{proposed}"
    );
    // Held at the file's centre, drive 2 truly stands 3 mm off it (toward
    // +a: its polarity is -1), as the operator's tape says.
    let offset = checked_wiring(
        |c| c.drive_offset_counts[1] += (0.003 * c.drive_counts_per_m) as i32,
        4.0,
        // (The container hangs twisted by that couple: not measured.)
        ([0.0, -3.0 * f64::from(rig.drive_polarity[1])], None),
    );
    assert!(row(&offset, "drive 1's centre").ok, "{offset:?}");
    let r = row(&offset, "drive 2's centre");
    assert!(!r.ok, "{r:?}");
    let zero = checked_wiring(
        |c| {
            c.encoder_zero_count = (c.encoder_zero_count + c.encoder_counts_per_revolution / 180)
                % c.encoder_counts_per_revolution
        },
        4.0,
        ([0.0; 2], Some(0.0)),
    );
    let r = row(&zero, "the twist encoder's zero");
    assert!(!r.ok, "{r:?}");
    let rig_zero = |c: &protocol::can::crane::CraneBus| {
        (c.encoder_zero_count + c.encoder_counts_per_revolution / 180)
            % c.encoder_counts_per_revolution
    };
    assert_eq!(
        r.assignment.as_ref().unwrap().1,
        rig_zero(&rig).to_string(),
        "{r:?}"
    );
    // The couple's response is read about the twist at rest: the zero's
    // error is not taken for the couple's.
    assert!(row(&zero, "the couple turns the container").ok, "{zero:?}");
    // Written: the file with the proposed lines, loadable, and now the
    // truth's.
    let text = lab::presets::Source::resolve(lab::presets::Kind::CanFile, "lab-rig")
        .unwrap()
        .text()
        .unwrap();
    let fixed = commission::check::corrected_file(&text, &offset);
    let fixed = GatewayConfig::from_toml_str(&fixed).unwrap();
    let mut truth = rig.clone();
    truth.drive_offset_counts[1] += (0.003 * truth.drive_counts_per_m) as i32;
    assert!(
        (fixed.can.drive_offset_counts[1] - truth.drive_offset_counts[1]).abs() <= 1,
        "{:?} against {:?}",
        fixed.can.drive_offset_counts,
        truth.drive_offset_counts
    );
    assert_eq!(fixed.can.drive_offset_counts[0], rig.drive_offset_counts[0]);
}
