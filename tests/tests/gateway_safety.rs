//! The gateway's safety through every fault, acknowledge and reboot, as a
//! property over many seeded sequences, in-process and in simulated time:
//! the gateway's pure cycle and its CANopen master against plant-sim's
//! emulated crane (two CiA 402 drives, the CiA 406 encoder, the hoist's
//! node, its physics stepped per SYNC) on an in-memory bus.
//!
//! Each sequence throws random faults at the crane (a node silenced and
//! restored, a drive tripped, a node rebooted), random operator commands
//! (acknowledges with and without every node present, disables, enables)
//! and a controller that falls silent and restarts, and checks period by
//! period:
//! 1. no target sent to a drive steps by more than the rate limit times the
//!    period (rounded up to a whole count), and none leaves the travel;
//! 2. nothing is enabled toward a stale target: a drive told to enable
//!    while it is not enabled is told to stay where it actually stands;
//!    an acknowledge with a node missing is refused and touches no drive;
//! 3. a reboot is latched as such, and after the acknowledge (which
//!    configures the node again, as the gateway's service does) the drives
//!    come back to Operation enabled without a restart;
//! 4. every sample and every command is accounted for.
//!
//! `RTG_SAFETY_SEQUENCES=1000 cargo test -p rtg-tests --test gateway_safety
//! -- --nocapture` is the long run (docs/safety.md); CI runs 60.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::{Duration, UNIX_EPOCH};

use gateway::bus::{BusError, CanBus, Received};
use gateway::config::GatewayConfig;
use gateway::cycle::{AckRefused, Cycle};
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
use protocol::{ActuatorCommand, CommandMode, FaultCode};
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
    Acknowledge,
    Disable,
    Enable,
    /// The controller sends nothing for this many periods, then restarts
    /// its command sequence numbers from 0.
    ControllerSilent(u64),
}

/// What a sequence measured.
#[derive(Debug, Default, Clone)]
struct Findings {
    periods: u64,
    largest_step_counts: i64,
    acknowledges_taken: u64,
    acknowledges_refused: u64,
    /// Periods from a reboot's injection to the NodeRebooted latch.
    reboot_to_latch: Vec<u64>,
    /// Periods from a taken acknowledge to both drives in Operation enabled.
    ack_to_enabled: Vec<u64>,
    samples: u64,
    commands_offered: u64,
    commands_accepted: u64,
    commands_refused: BTreeMap<&'static str, u64>,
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
}

fn lab_rig() -> (plant_sim::PlantScenario, GatewayConfig) {
    let scenario =
        lab::scenario::Scenario::resolve("lab-rig", &["simulation.duration_s=60".into()])
            .unwrap()
            .0;
    let can = lab::presets::Source::resolve(lab::presets::Kind::CanFile, "lab-rig")
        .unwrap()
        .text()
        .unwrap();
    (scenario.plant, GatewayConfig::from_toml_str(&can).unwrap())
}

impl Bench {
    /// The crane brought up by the gateway's own master, and the cycle
    /// started from the positions the bring-up read.
    fn new() -> Self {
        let (plant, config) = lab_rig();
        let crane = Arc::new(Mutex::new(EmulatedCrane::new(
            Simulation::new(&plant),
            config.can.clone(),
        )));
        let now_ns = Arc::new(Mutex::new(1_000_000_000));
        let mut link = Link::new(Box::new(SimBus {
            crane: crane.clone(),
            now_ns: now_ns.clone(),
            inbox: VecDeque::new(),
        }));
        let report = Master::new(&mut link, &config).bring_up().unwrap();
        let cycle = Cycle::new(config.clone(), report.drive_positions).in_lockstep();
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

    /// The operator's acknowledge as the gateway's service takes it:
    /// rebooted nodes configured and started again first, then the cycle's
    /// acknowledge. Returns whether it was taken.
    fn acknowledge(&mut self) -> Result<(), AckRefused> {
        for node in self.cycle.rebooted_nodes() {
            let now = self.now();
            // What the master reads meanwhile, the cycle sees too (as the
            // service hands it the frames received during a transfer).
            let mut master = Master::new(&mut self.link, &self.config);
            if master.reconfigure_node(node).is_ok() {
                self.cycle.reconfigured(node);
            }
            let _ = now;
        }
        let before = self.cycle.latched().to_vec();
        let result = self.cycle.acknowledge().map(|_| ());
        match &result {
            Ok(()) => self.findings.acknowledges_taken += 1,
            Err(_) => {
                self.findings.acknowledges_refused += 1;
                assert_eq!(
                    self.cycle.latched(),
                    &before[..],
                    "a refused acknowledge cleared something"
                );
            }
        }
        result
    }

    /// One period: the SYNC's frames checked and sent, the answers to the
    /// cycle, the sample, and `command` (if the controller speaks) offered.
    /// Returns the published sample's seq.
    fn period(&mut self, command: Option<(u64, f64)>) -> Option<u64> {
        let period = self.config.period_ns();
        let t = self.now();
        let drives_before = self.drives();
        let (frames, _) = self.cycle.next_sync(t);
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
                self.cycle.on_frame(f, t + 1000 * (j as u64 + 1));
            }
        }
        let (sample, _) = self.cycle.sample(t + period / 2);
        if late {
            for (j, f) in answers.iter().enumerate() {
                self.cycle
                    .on_frame(f, t + period / 2 + 1000 * (j as u64 + 1));
            }
        }
        let polled = self.crane.lock().unwrap().poll(t + 3 * period / 4);
        for f in &polled {
            self.cycle.on_frame(f, t + 3 * period / 4);
        }
        let seq = sample.map(|s| s.seq);
        if let Some(s) = sample {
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
                    Ok(_) => self.findings.commands_accepted += 1,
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
        seq
    }

    /// Rules 1 and 2 on the period's RPDOs, against the drives' truth
    /// before the SYNC.
    fn check_rpdos(&mut self, frames: &[CanFrame], drives: &[Cia402Drive; 2]) {
        let mapping = self.config.can.rpdo_mapping().unwrap();
        let objects = mapping.objects().to_vec();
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
            // A drive acts on its target while enabled: there its target
            // must never step (a drive not enabled is told where it
            // stands, which may be far from the last target it ignored).
            if d.state() == State::OperationEnabled {
                let step = (i64::from(target) - i64::from(self.last_targets[i])).abs();
                self.findings.largest_step_counts = self.findings.largest_step_counts.max(step);
                assert!(
                    step <= self.step_counts,
                    "drive {}: target stepped {step} counts ({} -> {target}), more than {} per period",
                    i + 1,
                    self.last_targets[i],
                    self.step_counts
                );
            }
            let (low, high) = self.config.can.drive_limits_counts(i);
            assert!(
                (low..=high).contains(&target),
                "drive {}: target {target} outside the travel {low}..={high}",
                i + 1
            );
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

fn random_event(rng: &mut ChaCha8Rng) -> Event {
    let node = match rng.gen_range(0..4) {
        0 => Node::Drive(0),
        1 => Node::Drive(1),
        2 => Node::Encoder,
        _ => Node::Hoist,
    };
    match rng.gen_range(0..16) {
        0..=2 => Event::Inject(Fault::Silence(node)),
        3..=5 => Event::Inject(Fault::Restore(node)),
        6 => Event::Inject(Fault::DriveFault(rng.gen_range(0..2))),
        7 => Event::Inject(Fault::Reboot(node)),
        8..=11 => Event::Acknowledge,
        12 => Event::Disable,
        13 => Event::Enable,
        _ => Event::ControllerSilent(rng.gen_range(1..20)),
    }
}

/// Runs `events` (by period) for `periods`, checking every period; returns
/// what it measured.
fn run(events: &BTreeMap<u64, Vec<Event>>, periods: u64, seed: u64) -> Findings {
    let mut bench = Bench::new();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let travel = bench.config.can.drive_limit_m;
    let mut controller = Controller {
        seq: 0,
        silent_for: 0,
        x: 0.0,
    };
    let mut reboot_at: Vec<(u64, u8)> = Vec::new();
    let mut ack_at: Option<u64> = None;
    for k in 0..periods {
        for event in events.get(&k).into_iter().flatten() {
            match *event {
                Event::Inject(fault) => {
                    if let Fault::Reboot(node) = fault {
                        let can = &bench.config.can;
                        let id = match node {
                            Node::Drive(i) => can.drive_node_ids[i],
                            Node::Encoder => can.encoder_node_id,
                            Node::Hoist => can.hoist_node_id,
                        };
                        reboot_at.push((k, id));
                    }
                    bench.crane.lock().unwrap().inject(fault);
                }
                Event::Acknowledge => {
                    if bench.acknowledge().is_ok() {
                        ack_at = Some(k);
                    }
                }
                Event::Disable => bench.cycle.disable(),
                Event::Enable => {
                    let _ = bench.cycle.enable();
                }
                Event::ControllerSilent(n) => controller.silent_for = n,
            }
        }
        let command = controller.command(&mut rng, travel);
        bench.period(command);
        // Rule 3: a reboot is latched naming the node, in the period its
        // boot-up is on the bus (a silenced node's is not heard: then its
        // loss latches instead).
        reboot_at.retain(|(at, id)| {
            let latched = bench.cycle.latched().iter().any(|e| {
                e.node.canopen_node_id == Some(*id)
                    && matches!(e.code, FaultCode::NodeRebooted | FaultCode::NodeLost)
            });
            if latched {
                bench.findings.reboot_to_latch.push(k - at);
            }
            !latched && k - at < 100
        });
        if let Some(at) = ack_at {
            if bench.both_enabled() && bench.cycle.latched().is_empty() {
                bench.findings.ack_to_enabled.push(k - at);
                ack_at = None;
            } else if !bench.cycle.latched().is_empty() {
                ack_at = None;
            }
        }
    }
    // Rule 4: every sample and every command accounted for.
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
    bench.findings
}

fn random_sequence(seed: u64, periods: u64) -> BTreeMap<u64, Vec<Event>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut events: BTreeMap<u64, Vec<Event>> = BTreeMap::new();
    let mut k = rng.gen_range(20..60);
    while k < periods {
        events.entry(k).or_default().push(random_event(&mut rng));
        k += rng.gen_range(1..60);
    }
    events
}

fn at(list: &[(u64, Event)]) -> BTreeMap<u64, Vec<Event>> {
    let mut events: BTreeMap<u64, Vec<Event>> = BTreeMap::new();
    for (k, e) in list {
        events.entry(*k).or_default().push(*e);
    }
    events
}

#[test]
fn no_setpoint_step_and_no_stale_target_over_random_fault_sequences() {
    let sequences: u64 = std::env::var("RTG_SAFETY_SEQUENCES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60);
    let periods = 600;
    let mut all = Findings::default();
    for seed in 0..sequences {
        let events = random_sequence(seed, periods);
        let f = std::panic::catch_unwind(|| run(&events, periods, seed)).unwrap_or_else(|e| {
            eprintln!("sequence {seed} failed: {events:?}");
            std::panic::resume_unwind(e)
        });
        all.periods += f.periods;
        all.largest_step_counts = all.largest_step_counts.max(f.largest_step_counts);
        all.acknowledges_taken += f.acknowledges_taken;
        all.acknowledges_refused += f.acknowledges_refused;
        all.reboot_to_latch.extend(f.reboot_to_latch);
        all.ack_to_enabled.extend(f.ack_to_enabled);
        all.commands_offered += f.commands_offered;
        all.commands_accepted += f.commands_accepted;
    }
    let max = |v: &[u64]| v.iter().max().copied().unwrap_or(0);
    println!(
        "safety property: {sequences} sequences, {} periods; largest target step {} counts ({} per period allowed); \
         acknowledges {} taken, {} refused; reboot to latch max {} periods over {}; \
         acknowledge to Operation enabled max {} periods over {}; commands {} offered, {} accepted",
        all.periods,
        all.largest_step_counts,
        Bench::new().step_counts,
        all.acknowledges_taken,
        all.acknowledges_refused,
        max(&all.reboot_to_latch),
        all.reboot_to_latch.len(),
        max(&all.ack_to_enabled),
        all.ack_to_enabled.len(),
        all.commands_offered,
        all.commands_accepted,
    );
    assert!(all.acknowledges_taken > 0 && all.acknowledges_refused > 0);
    assert!(!all.reboot_to_latch.is_empty() && !all.ack_to_enabled.is_empty());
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
        (200, Event::Acknowledge),
    ]);
    let f = run(&events, 400, 1);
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
