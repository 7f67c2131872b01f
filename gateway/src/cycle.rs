//! One SYNC cycle of the gateway, pure: frames in (with their bus times),
//! state samples, safety events and frames out. No clock and no I/O, so
//! the live loop and the replay of a candump log run the same code and give
//! the same samples bit for bit.
//!
//! Per period k:
//! 1. [`Cycle::next_sync`]: the period's end for the gate (watchdog, ramp),
//!    then the RPDOs carrying the applied couple x_s1 = u, x_s2 = -u, then
//!    the SYNC;
//! 2. [`Cycle::on_frame`]: the SYNC's TPDOs (drive positions and
//!    statuswords, twist angle, rope length), heartbeats and EMCYs;
//! 3. [`Cycle::sample`]: the safety checks, then state sample k if the
//!    SYNC's TPDOs are complete (an incomplete SYNC publishes nothing: a
//!    gap in `seq` is a lost sample, never a made-up one);
//! 4. [`Cycle::offer`]: commands through protocol's acceptance gate.
//!
//! Safety (ARCHITECTURE.md, "Safety"): a drive not in Operation enabled,
//! an EMCY, a node lost (no heartbeat and no TPDO for `node_loss_ms`), a
//! node that rebooted, a silent or frozen encoder latch a fault naming the
//! node; the setpoint ramps to zero skew at the rate limit and no command
//! is accepted until an operator acknowledges ([`Cycle::acknowledge`]),
//! which resets the drives' faults and re-enables them over the next SYNCs.
//! The command watchdog (k periods without a valid fresh command) is not
//! latched: a fresh valid stream resumes, bumpless.
//!
//! The targets sent to the drives obey three rules whatever happens (docs/
//! safety.md; a property test holds them over random fault sequences):
//! - no target steps by more than the rate limit times the period (rounded
//!   up to a whole count) from the one before it: a per-drive limiter after
//!   the gate, so that a drive re-enabled where it stands, apart from its
//!   partner, ramps to the couple instead of jumping to it;
//! - a drive that is not in Operation enabled is told to stay at its own
//!   position actual (0x6064) from this period's TPDO, never at a position
//!   from before a fault and never clamped into the travel, and is told to
//!   enable only toward such a fresh target. Commands are refused
//!   ([`Rejection::Enabling`]) until both drives follow the couple again;
//! - no target leaves the travel, and one outside it (a drive that stood
//!   outside) only moves toward it: a drive standing outside the travel is
//!   not enabled ([`FaultCode::OutsideTravel`]) unless an operator's signed
//!   bring-inside asks, and then it alone moves, at the jog's speed, until
//!   it is inside ([`Cycle::bring_inside`]).
//!
//! A drive back from a reboot at another position than before
//! ([`FaultCode::PositionLost`]) and a sensor reading the crane could not
//! have reached ([`FaultCode::SensorJump`], `continuity`) are latched
//! until an operator's signed confirmation ([`Cycle::confirm_sensor`]): a
//! plain acknowledge would close the loop on a reading in doubt.

use plant_edge::acceptance::{AcceptanceConfig, Accepted, CommandGate, Rejection};
use plant_edge::rate_estimator::RateEstimator;
use protocol::can::canopen::{self, Message, NmtState, PdoMapping};
use protocol::can::cia402::State;
use protocol::can::cia406::{position_from_payload, EncoderScaling};
use protocol::can::crane::{CONTROLWORD, POSITION_ACTUAL, STATUSWORD, TARGET_POSITION};
use protocol::can::CanFrame;
use protocol::{ActuatorCommand, FaultCode, NodeRef, Role, StateSample, StatusBits};

use crate::config::GatewayConfig;

pub mod continuity;
mod frames;
mod operator;
pub mod twist_test;

use continuity::{RopeReference, TwistReference};

/// The four nodes, in this order everywhere: drive 1, drive 2, encoder,
/// hoist.
const NODES: usize = 4;
const ENCODER: usize = 2;
const HOIST: usize = 3;

/// A safety event for the health channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SafetyEvent {
    /// The node it is about.
    pub node: NodeRef,
    /// What happened.
    pub code: FaultCode,
    /// Latched (needs an acknowledge) or not (the command watchdog).
    pub latched: bool,
    /// Raised (`true`) or cleared.
    pub active: bool,
}

/// Counters of everything the cycle saw, so a run accounts for every
/// frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FrameCounts {
    /// Frames handed to [`Cycle::on_frame`].
    pub frames: u64,
    /// TPDOs used in a sample.
    pub tpdos: u64,
    /// Heartbeats.
    pub heartbeats: u64,
    /// The gateway's own heartbeats, as the bus delivered them (they are
    /// produced on a connection of their own).
    pub own_heartbeats: u64,
    /// EMCY frames.
    pub emergencies: u64,
    /// Error frames (bus errors).
    pub bus_errors: u64,
    /// Of those, bus-off reports (each latches BusOff).
    #[serde(default)]
    pub bus_off: u64,
    /// Frames for a known COB-ID with the wrong length or shape.
    pub invalid: u64,
    /// Frames no node of this crane sends (other masters, SDO answers
    /// outside a transfer, other identifiers).
    pub unknown: u64,
    /// SYNCs whose TPDOs were incomplete (no sample published).
    pub incomplete_syncs: u64,
    /// Commands refused because a fault is latched.
    pub refused_while_faulted: u64,
    /// Operator acknowledges refused (a node still missing).
    pub acknowledges_refused: u64,
}

/// Why an acknowledge was refused: it touched no drive and cleared nothing.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AckRefused {
    /// A node has sent no TPDO for the node loss time: re-enabling now
    /// would enable toward positions nobody reported, and its loss would
    /// latch again at once. (One late TPDO does not make a node missing.)
    #[error("{role:?} node {node_id} is still missing (no TPDO for the node loss time): nothing was reset; acknowledge once it is back")]
    NodeMissing {
        /// The node's role.
        role: Role,
        /// Its CANopen node id.
        node_id: u8,
    },
    /// The gateway's frames still cannot be sent (the interface's transmit
    /// queue is full): re-enabling now would enable drives the gateway
    /// cannot command.
    #[error("the CAN interface still refuses the gateway's frames (transmit queue full): nothing was reset; acknowledge once frames go out again")]
    TransmitFailing,
    /// A node rebooted and has not been configured and started again (the
    /// gateway's service does that on an acknowledge, before it asks the
    /// cycle).
    #[error("{role:?} node {node_id} rebooted and is not configured again: nothing was reset")]
    NotReconfigured {
        /// The node's role.
        role: Role,
        /// Its CANopen node id.
        node_id: u8,
    },
    /// A sensor's reading is in doubt ([`FaultCode::PositionLost`],
    /// [`FaultCode::SensorJump`]): only an operator's signed confirmation
    /// that it was checked clears it.
    #[error("{detail}: nothing was reset; check it, then confirm it with `rtg-ctl confirm --node {node_id}` (signed)")]
    NeedsConfirmation {
        /// Its CANopen node id.
        node_id: u8,
        /// The fault in words, with its readings.
        detail: String,
    },
    /// A drive stands outside the travel: enabling it would step its
    /// target, or leave it where the couple cannot be.
    #[error("{detail}: nothing was reset; bring it inside with `rtg-ctl bring-inside --node {node_id}` (signed: the gateway moves it alone, at the jog's speed) or move it by hand")]
    OutsideTravel {
        /// Its CANopen node id.
        node_id: u8,
        /// Where it stands, in words.
        detail: String,
    },
    /// A confirmation for a node with nothing to confirm.
    #[error("node {node_id} has no lost position or sensor jump latched: nothing to confirm, nothing was reset")]
    NothingToConfirm {
        /// The node named.
        node_id: u8,
    },
    /// A bring-inside for a node that is not a drive standing outside the
    /// travel.
    #[error("node {node_id} is not a drive standing outside the travel: nothing was moved, nothing was reset")]
    NotOutsideTravel {
        /// The node named.
        node_id: u8,
    },
}

#[derive(Debug, Clone, Copy, Default)]
struct Collected {
    drives: [Option<(u16, i32)>; 2],
    encoder: Option<u32>,
    hoist: Option<u32>,
}

/// The controlwords of a re-enable after an acknowledge or an enable, one
/// per SYNC: a rising edge of bit 7 (fault reset; ignored by a drive not in
/// Fault), shutdown, switch on, enable, and enable once more while the
/// drive's statusword catches up (its TPDO at a SYNC reports the state
/// before that SYNC's controlword took effect).
const REENABLE: [u16; 6] = [0x0000, 0x0080, 0x0006, 0x0007, 0x000F, 0x000F];

/// The step of [`REENABLE`] that first sends "enable operation".
const ENABLE_STEP: usize = 4;

/// A rule of the module doc deliberately broken, for the safety tests to
/// show that each of their checks can fail (tests/tests/gateway_safety.rs,
/// docs/safety.md "Measured: the property test"). Only the `mutations`
/// feature, which only the tests enable, can set one
/// ([`Cycle::with_mutation`]); without it every check below is `false`.
#[doc(hidden)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mutation {
    /// The limiter lets a target step twice the rate limit.
    DoubleStep,
    /// A drive not enabled is told a target clamped into the travel, not
    /// where it stands (the bug found with python canopen's drives).
    ClampHeldTarget,
    /// The enable does not wait for a fresh position: it goes toward the
    /// last target sent.
    EnableTowardStale,
    /// Boot-up messages are ignored: a reboot shows only as a loss.
    IgnoreBootUp,
    /// No sensor continuity check.
    NoContinuity,
    /// No check of a drive's position across its reboot.
    NoPositionLost,
    /// A disable does not refuse commands.
    DisableTakesCommands,
    /// A drive standing outside the travel follows the couple at the rate
    /// limit instead of being held (or brought in at the jog's speed).
    FollowOutsideTravel,
}

/// The gateway's loop state.
#[derive(Debug, Clone)]
pub struct Cycle {
    config: GatewayConfig,
    rpdo: PdoMapping,
    tpdo: PdoMapping,
    scaling: EncoderScaling,
    /// TPDO1 COB-IDs of drive 1, drive 2, the encoder and the hoist.
    tpdo_cobs: [u32; NODES],
    gate: CommandGate,
    estimator: RateEstimator,
    period_ns: u64,
    syncs: u64,
    sync_ns: u64,
    /// When the SYNC's last awaited TPDO arrived.
    completed_ns: Option<u64>,
    collected: Collected,
    last_heard_ns: [u64; NODES],
    missed_tpdos: [u32; NODES],
    lost: [bool; NODES],
    last_states: [Option<State>; 2],
    last_statuswords: [Option<u16>; 2],
    frozen: (Option<u32>, u32),
    latched: Vec<SafetyEvent>,
    /// Each drive's position actual from its newest TPDO, counts, with the
    /// SYNC count it answered (fresh: the latest SYNC's).
    positions: [(i32, u64); 2],
    /// The target last sent to each drive, counts.
    targets: [i32; 2],
    /// The most a target may move in one period, counts: the rate limit
    /// times the period, rounded up (both drives share the scaling).
    step_counts: i64,
    /// Each drive's step in [`REENABLE`], while it is being enabled again;
    /// a drive already in Operation enabled is left alone.
    reenable: [Option<usize>; 2],
    /// Each drive's target follows the couple (after a re-enable, once its
    /// ramp from where it stood met the couple).
    joined: [bool; 2],
    /// Nodes that rebooted and are not configured again.
    rebooted: [bool; NODES],
    /// Consecutive periods whose frames could not all be sent.
    untransmitted_periods: u64,
    /// The SYNC count at each node's latest TPDO, whenever it arrived: a
    /// lost node is not waited for, so its TPDOs come after the sample
    /// and never make it present; this says it is back.
    last_tpdo_sync: [u64; NODES],
    /// The bus time of each node's latest TPDO, ns.
    last_tpdo_ns: [u64; NODES],
    /// Samples in a row in which each drive was out of its expected state.
    off_state: [u32; 2],
    /// An operator disabled the drives.
    disabled: bool,
    /// Each drive's last position actual before its reboot, counts, and
    /// for how long its trolley may have moved after it, s, until its first
    /// one after it (a lost position is latched then).
    before_reboot: [Option<(i32, f64)>; 2],
    /// The twist encoder's last good reading (continuity's reference).
    twist_ref: Option<TwistReference>,
    /// The rope length's last good reading.
    rope_ref: Option<RopeReference>,
    /// Each latched fault's words, where the code alone does not say
    /// enough (the readings in metres and degrees, the bound).
    details: Vec<(NodeRef, FaultCode, String)>,
    /// The drive an operator's bring-inside is moving, alone, and the SYNC
    /// its target reached the travel at (its position must follow within
    /// the bring-up budget).
    bringing_inside: Option<usize>,
    bring_inside_arrived: Option<u64>,
    /// A drive the bring-inside has brought inside, until the service has
    /// restored its software limits ([`Cycle::take_brought_inside`]).
    brought_inside: Option<usize>,
    /// An acknowledge (or enable) was taken and no complete sample has been
    /// judged since: a node configured again by it has not been read yet,
    /// so its outcome is not known (a sensor back at another reading
    /// latches only then).
    awaiting_sample: bool,
    /// The last seconds of samples, for a twist test's at-rest check.
    rest: twist_test::RestWatch,
    /// An operator's twist test, running or the last one.
    test: Option<twist_test::TestRun>,
    /// Loss counted in SYNCs only (see [`Cycle::in_lockstep`]).
    lockstep: bool,
    counts: FrameCounts,
    /// A rule broken on purpose, in the safety tests only.
    #[cfg(feature = "mutations")]
    mutation: Option<Mutation>,
}

impl Cycle {
    /// The loop after a bring-up that left the drives at `positions`
    /// (counts). The nodes' silence is timed from the first SYNC.
    pub fn new(config: GatewayConfig, positions: [i32; 2]) -> Self {
        let g = &config.gateway;
        let period_ns = config.period_ns();
        let mut gate = CommandGate::new(AcceptanceConfig {
            crane_id: g.crane,
            travel_limit_m: config.can.drive_limit_m,
            rate_limit_m_s: g.skew_rate_limit_m_s,
            max_age_samples: g.command_max_age_samples,
            watchdog_periods: g.watchdog_periods,
        });
        // The couple held where a drive inside the travel stands (a drive
        // outside it is not enabled, below).
        let inside = |i: usize| {
            let (low, high) = config.can.drive_limits_counts(i);
            (low..=high).contains(&positions[i])
        };
        let hold_m = if inside(0) {
            config.can.drive_metres(0, positions[0])
        } else if inside(1) {
            -config.can.drive_metres(1, positions[1])
        } else {
            0.0
        };
        gate.hold_at(hold_m);
        let step_m = g.skew_rate_limit_m_s * period_ns as f64 * 1e-9;
        let step_counts = (step_m * config.can.drive_counts_per_m).ceil().max(1.0) as i64;
        let mut cycle = Cycle {
            rpdo: config.can.rpdo_mapping().expect("validated mapping"),
            tpdo: config.can.tpdo_mapping().expect("validated mapping"),
            scaling: config.can.encoder_scaling(),
            tpdo_cobs: [
                config.can.drive_tpdo_cob(0),
                config.can.drive_tpdo_cob(1),
                canopen::tpdo_cob(1, config.can.encoder_node()).expect("TPDO1 exists"),
                canopen::tpdo_cob(1, config.can.hoist_node()).expect("TPDO1 exists"),
            ],
            estimator: RateEstimator::new(g.rate_bandwidth_rad_s, period_ns as f64 * 1e-9),
            gate,
            period_ns,
            syncs: 0,
            sync_ns: 0,
            completed_ns: None,
            collected: Collected::default(),
            last_heard_ns: [0; NODES],
            missed_tpdos: [0; NODES],
            lost: [false; NODES],
            last_states: [Some(State::OperationEnabled); 2],
            last_statuswords: [None; 2],
            frozen: (None, 0),
            latched: Vec::new(),
            positions: [(positions[0], 0), (positions[1], 0)],
            targets: positions,
            step_counts,
            reenable: [None; 2],
            joined: [false; 2],
            rebooted: [false; NODES],
            untransmitted_periods: 0,
            last_tpdo_sync: [0; NODES],
            last_tpdo_ns: [0; NODES],
            off_state: [0; 2],
            disabled: false,
            before_reboot: [None; 2],
            twist_ref: None,
            rope_ref: None,
            details: Vec::new(),
            bringing_inside: None,
            bring_inside_arrived: None,
            brought_inside: None,
            rest: twist_test::RestWatch::new(period_ns as f64 * 1e-9),
            test: None,
            awaiting_sample: false,
            lockstep: false,
            counts: FrameCounts::default(),
            #[cfg(feature = "mutations")]
            mutation: None,
            config,
        };
        // The master enabled no drive standing outside the travel
        // (`MasterError::OutsideTravel`): latched here, named.
        for (i, at) in positions.into_iter().enumerate() {
            if cycle.outside_travel(i, at) {
                cycle.last_states[i] = None;
                let mut events = Vec::new();
                cycle.latch_outside_travel(i, at, &mut events);
            }
        }
        cycle
    }

    /// Whether drive `i` at `counts` stands outside the travel.
    fn outside_travel(&self, i: usize, counts: i32) -> bool {
        let (low, high) = self.config.can.drive_limits_counts(i);
        !(low..=high).contains(&counts)
    }

    /// Latches [`FaultCode::OutsideTravel`] on drive `i`, with its words.
    fn latch_outside_travel(&mut self, i: usize, counts: i32, events: &mut Vec<SafetyEvent>) {
        let code = FaultCode::OutsideTravel {
            position_counts: counts,
        };
        let detail = self.outside_travel_words(i, counts);
        tracing::warn!(detail, "drive not enabled");
        self.latch_with(i, code, detail, events);
    }

    fn outside_travel_words(&self, i: usize, counts: i32) -> String {
        format!(
            "drive node {} stands at {:+.3} m ({counts} counts), outside the travel ±{:.3} m",
            self.config.can.drive_node_ids[i],
            self.config.can.drive_metres(i, counts),
            self.config.can.drive_limit_m,
        )
    }

    /// Latches `code` on node `n` with its words (shown in the status and
    /// in a refused acknowledge).
    fn latch_with(
        &mut self,
        n: usize,
        code: FaultCode,
        detail: String,
        events: &mut Vec<SafetyEvent>,
    ) {
        let node = self.node_ref(n);
        if !self
            .latched
            .iter()
            .any(|e| e.node == node && e.code == code)
        {
            self.details.push((node, code, detail));
        }
        self.latch(n, code, events);
    }

    /// The words of a latched fault, where it has more than its code.
    pub fn fault_detail(&self, node: NodeRef, code: FaultCode) -> Option<&str> {
        self.details
            .iter()
            .find(|(n, c, _)| *n == node && *c == code)
            .map(|(_, _, d)| d.as_str())
    }

    /// Lockstep: a period lasts as long as the chain takes to answer, so
    /// the bus's wall time is not the crane's time, and a node's loss is
    /// counted in SYNCs without its TPDOs only (node_loss_ms worth of
    /// periods), never in wall time without a frame.
    pub fn in_lockstep(mut self) -> Self {
        self.lockstep = true;
        self
    }

    /// The cycle with `mutation`'s rule broken (the safety tests only).
    #[cfg(feature = "mutations")]
    #[doc(hidden)]
    pub fn with_mutation(mut self, mutation: Mutation) -> Self {
        self.mutation = Some(mutation);
        self
    }

    /// Whether `m`'s rule is broken (never without the `mutations`
    /// feature).
    #[cfg(feature = "mutations")]
    fn mutated(&self, m: Mutation) -> bool {
        self.mutation == Some(m)
    }

    #[cfg(not(feature = "mutations"))]
    fn mutated(&self, _m: Mutation) -> bool {
        false
    }

    /// The configuration.
    pub fn config(&self) -> &GatewayConfig {
        &self.config
    }

    /// What the cycle has counted.
    pub fn counts(&self) -> FrameCounts {
        self.counts
    }

    /// The latched faults.
    pub fn latched(&self) -> &[SafetyEvent] {
        &self.latched
    }

    /// SYNCs produced so far.
    pub fn syncs(&self) -> u64 {
        self.syncs
    }

    /// The acceptance gate (applied setpoint, watchdog).
    pub fn gate(&self) -> &CommandGate {
        &self.gate
    }

    fn node_ref(&self, n: usize) -> NodeRef {
        let can = &self.config.can;
        let (role, id) = match n {
            0 | 1 => (Role::Drive, can.drive_node_ids[n]),
            ENCODER => (Role::Encoder, can.encoder_node_id),
            _ => (Role::Hoist, can.hoist_node_id),
        };
        NodeRef {
            role,
            canopen_node_id: Some(id),
        }
    }

    fn node_index(&self, id: u8) -> Option<usize> {
        let can = &self.config.can;
        [
            can.drive_node_ids[0],
            can.drive_node_ids[1],
            can.encoder_node_id,
            can.hoist_node_id,
        ]
        .iter()
        .position(|n| *n == id)
    }

    /// The gateway itself, as the node its own faults are about.
    fn own_node(&self) -> NodeRef {
        NodeRef {
            role: Role::Gateway,
            canopen_node_id: Some(self.config.gateway.node_id),
        }
    }

    fn latch(&mut self, n: usize, code: FaultCode, events: &mut Vec<SafetyEvent>) {
        self.latch_about(self.node_ref(n), code, events);
    }

    /// Latches `code` about `node` (once), and stops the couple.
    fn latch_about(&mut self, node: NodeRef, code: FaultCode, events: &mut Vec<SafetyEvent>) {
        if self
            .latched
            .iter()
            .any(|e| e.node == node && e.code == code)
        {
            return;
        }
        let event = SafetyEvent {
            node,
            code,
            latched: true,
            active: true,
        };
        self.latched.push(event);
        self.gate.safe_stop();
        self.reenable = [None; 2];
        self.rest.clear();
        self.stop_test(&format!(
            "{} latched on {:?} node {}",
            code.kind(),
            node.role,
            node.canopen_node_id.unwrap_or(0)
        ));
        // A drive being brought inside stops where it is.
        self.bringing_inside = None;
        self.bring_inside_arrived = None;
        events.push(event);
    }

    /// The couple's RPDO for drive `i`.
    fn rpdo_frame(&self, i: usize, controlword: u16, target: i32) -> CanFrame {
        let values: Vec<u32> = self
            .rpdo
            .objects()
            .iter()
            .map(|o| {
                if *o == CONTROLWORD {
                    u32::from(controlword)
                } else if *o == TARGET_POSITION {
                    target as u32
                } else {
                    0
                }
            })
            .collect();
        let data = self.rpdo.pack(&values).expect("values match the mapping");
        CanFrame::new(self.config.can.drive_rpdo_cob(i), &data).expect("a PDO fits 8 bytes")
    }

    /// Ends the period for the gate and returns the frames of the next one:
    /// each drive's RPDO, then the SYNC. `now_ns` is the SYNC's bus time.
    pub fn next_sync(&mut self, now_ns: u64) -> (Vec<CanFrame>, Vec<SafetyEvent>) {
        let mut events = Vec::new();
        if self.syncs > 0 {
            let period_s = self.period_ns as f64 * 1e-9;
            if self.gate.tick(period_s).watchdog_tripped {
                events.push(SafetyEvent {
                    node: NodeRef {
                        role: Role::Gateway,
                        canopen_node_id: Some(self.config.gateway.node_id),
                    },
                    code: FaultCode::CommandTimeout,
                    latched: false,
                    active: true,
                });
            }
        }
        // Disabled: ramp to zero enabled, then "disable operation"
        // (Switched on: powered, holding no position).
        let base = if self.disabled && self.gate.applied_m() == 0.0 {
            0x0007
        } else {
            0x000F
        };
        let u = self.gate.applied_m();
        if let Some(r) = self.twist_ref.as_mut() {
            let (lo, hi) = r.couple_range_m;
            r.couple_range_m = (lo.min(u), hi.max(u));
        }
        // A drive about to be told "enable operation" toward where it
        // stands, outside the travel, is not enabled (unless an operator is
        // bringing it inside).
        for i in 0..2 {
            if self.reenable[i] == Some(ENABLE_STEP) && self.bringing_inside != Some(i) {
                if let Some(p) = self
                    .fresh_position(i)
                    .filter(|p| self.outside_travel(i, *p))
                {
                    self.latch_outside_travel(i, p, &mut events);
                }
            }
        }
        let mut frames = Vec::with_capacity(3);
        for (i, x) in [u, -u].into_iter().enumerate() {
            let (controlword, target) = self.drive_output(i, x, base);
            frames.push(self.rpdo_frame(i, controlword, target));
        }
        // An enabled drive held outside the travel (its bring-inside was
        // stopped by a fault) is named: commands wait for it.
        for i in 0..2 {
            let target = self.targets[i];
            if self.drive_enabled(i)
                && self.bringing_inside != Some(i)
                && self.outside_travel(i, target)
                && !self.latched_kind(i, "OutsideTravel")
            {
                let at = self.fresh_position(i).unwrap_or(target);
                self.latch_outside_travel(i, at, &mut events);
            }
        }
        frames.push(canopen::sync(None));
        if self.syncs == 0 {
            self.last_heard_ns = [now_ns; NODES];
        }
        self.syncs += 1;
        self.sync_ns = now_ns;
        self.completed_ns = None;
        self.collected = Collected::default();
        (frames, events)
    }

    /// The bus time at which this SYNC's collection ends, for
    /// [`Cycle::sample`]: when its last awaited TPDO arrived, or, for an
    /// incomplete SYNC, `window_ns` after it. Taken from frame times, never
    /// from a clock read, so a replay of the CAN log ends each collection
    /// at the same instant as the run that wrote it.
    pub fn collection_end_ns(&self, window_ns: u64) -> u64 {
        match self.completed_ns {
            Some(t) => t,
            None if self.complete() => self.sync_ns,
            None => self.sync_ns + window_ns,
        }
    }

    /// Drive `i`'s position actual if its TPDO answered the latest SYNC.
    fn fresh_position(&self, i: usize) -> Option<i32> {
        let (counts, sync) = self.positions[i];
        (sync == self.syncs).then_some(counts)
    }

    /// Drive `i`'s controlword and target for the next SYNC, toward
    /// `couple_m` (its side of the couple), by the two rules of the module
    /// doc: the target limiter, and a drive not enabled held at its fresh
    /// position and enabled only toward it.
    fn drive_output(&mut self, i: usize, couple_m: f64, base_controlword: u16) -> (u16, i32) {
        let fresh = self.fresh_position(i);
        let controlword = match self.reenable[i] {
            // The enable itself waits for a position read this period:
            // the drive is held in Switched on until then.
            // (Only the first "enable operation": once it is sent, the
            // drive is enabling toward that target, and its repeats keep
            // it so.)
            Some(ENABLE_STEP) if fresh.is_none() && !self.mutated(Mutation::EnableTowardStale) => {
                0x0007
            }
            // Past the sequence, "enable operation" is repeated until the
            // drive's statusword confirms it ([`Cycle::sample`] ends the
            // re-enable then), for at most the bring-up budget: a drive
            // whose TPDO lags a period or two is not taken for a failed
            // one.
            Some(step) => {
                let budget = self.confirm_syncs();
                self.reenable[i] = (step + 1 < REENABLE.len() + budget).then_some(step + 1);
                REENABLE[step.min(REENABLE.len() - 1)]
            }
            // A drive that is not enabled is never told "enable
            // operation" outside the re-enable (a drive in Switched on
            // would enable toward whatever target it was last given):
            // "shutdown" keeps it from enabling, and a drive in Fault
            // ignores it.
            None if !self.drive_enabled(i) && base_controlword == 0x000F => 0x0006,
            None => base_controlword,
        };
        let (low, high) = self.config.can.drive_limits_counts(i);
        let (low, high) = (i64::from(low), i64::from(high));
        let following = self.drive_enabled(i) && self.reenable[i].is_none();
        let target = if following {
            let previous = i64::from(self.targets[i]);
            let outside = !(low..=high).contains(&previous);
            let (desired, step) = if self.bringing_inside == Some(i) {
                // The nearest end of the travel, at the jog's speed.
                let jog = (self.step_counts as f64 * crate::config::JOG_RATE_SHARE).ceil();
                (previous.clamp(low, high), (jog as i64).max(1))
            } else if outside && !self.mutated(Mutation::FollowOutsideTravel) {
                // Outside the travel and not brought in: held where it is.
                (previous, self.step_counts)
            } else {
                let desired = i64::from(self.config.can.drive_counts(i, couple_m));
                (desired, self.step_counts)
            };
            let step = if self.mutated(Mutation::DoubleStep) {
                2 * step
            } else {
                step
            };
            let target = previous + (desired - previous).clamp(-step, step);
            if self.bringing_inside != Some(i) && !outside {
                self.joined[i] |= target == desired;
            }
            // Never further out than it stood.
            if self.mutated(Mutation::FollowOutsideTravel) {
                target.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
            } else {
                target.clamp(low.min(previous), high.max(previous)) as i32
            }
        } else {
            // Not enabled: stay where it stands, wherever that is (a drive
            // keeps its target for its enable; without a fresh reading, the
            // last target).
            self.joined[i] = false;
            let held = i64::from(fresh.unwrap_or(self.targets[i]));
            if self.mutated(Mutation::ClampHeldTarget) {
                held.clamp(low, high) as i32
            } else {
                held as i32
            }
        };
        self.targets[i] = target;
        (controlword, target)
    }

    fn drive_enabled(&self, i: usize) -> bool {
        self.last_states[i] == Some(State::OperationEnabled)
    }

    /// The SYNC's sample, after the safety checks at bus time `now_ns`
    /// (the collection's end); `None` when its TPDOs are incomplete.
    pub fn sample(&mut self, now_ns: u64) -> (Option<StateSample>, Vec<SafetyEvent>) {
        let mut events = Vec::new();
        let c = self.collected;
        let present = [
            c.drives[0].is_some(),
            c.drives[1].is_some(),
            c.encoder.is_some(),
            c.hoist.is_some(),
        ];
        let loss_ns = u64::from(self.config.gateway.node_loss_ms) * 1_000_000;
        let loss_syncs = self.loss_syncs();
        for (n, present) in present.into_iter().enumerate() {
            self.missed_tpdos[n] = if present { 0 } else { self.missed_tpdos[n] + 1 };
            let silent = !self.lockstep && now_ns.saturating_sub(self.last_heard_ns[n]) > loss_ns;
            if (silent || u64::from(self.missed_tpdos[n]) >= loss_syncs) && !self.lost[n] {
                self.lost[n] = true;
                let code = if n == ENCODER {
                    FaultCode::EncoderSilent
                } else {
                    FaultCode::NodeLost
                };
                self.latch(n, code, &mut events);
            }
        }
        for i in 0..2 {
            if let Some((sw, _)) = c.drives[i] {
                self.last_states[i] = State::from_statusword(sw);
                self.last_statuswords[i] = Some(sw);
                // Enabled after "enable operation" was sent: the re-enable
                // is done.
                let enable_sent = self.reenable[i].is_some_and(|step| step > ENABLE_STEP);
                if enable_sent && self.last_states[i] == Some(State::OperationEnabled) {
                    self.reenable[i] = None;
                }
                // The partner of a drive being brought inside waits, not
                // enabled, in whatever state it is (a trip is reset by its
                // re-enable afterwards), and so does a drive held outside
                // the travel: neither is a drive out of its state (the
                // partner was, and latched, and stopped every bring-inside
                // of one drive while the other stood outside too: found by
                // the mutation test's sequences).
                let waiting = self.bringing_inside.is_some_and(|b| b != i)
                    || self.latched_kind(i, "OutsideTravel");
                let enabling = self.reenable[i].is_some() || waiting;
                let expected = if self.disabled && self.gate.applied_m() == 0.0 {
                    // Either, while "disable operation" takes effect.
                    [State::SwitchedOn, State::OperationEnabled]
                } else {
                    [State::OperationEnabled; 2]
                };
                let ok = self.last_states[i].is_some_and(|s| expected.contains(&s));
                // A TPDO carries no SYNC counter: one from a drive that
                // answers a period late is taken for this SYNC's, and just
                // after a re-enable it can show the state before the
                // enable. So a drive out of its state is latched when its
                // statusword says Fault, or when two samples in a row say
                // so; a trip also raises its EMCY at once.
                self.off_state[i] = if ok || enabling {
                    0
                } else {
                    self.off_state[i] + 1
                };
                let faulted = self.last_states[i] == Some(State::Fault);
                if !ok && !enabling && (faulted || self.off_state[i] >= 2) {
                    self.latch(i, FaultCode::DriveFault, &mut events);
                }
            }
        }
        if let Some(count) = c.encoder {
            let still = self.frozen.0 == Some(count);
            let skewed =
                self.gate.applied_m().abs() >= self.config.gateway.encoder_freeze_min_skew_m;
            self.frozen = (
                Some(count),
                if still && skewed {
                    self.frozen.1 + 1
                } else {
                    0
                },
            );
            if self.frozen.1 >= self.config.gateway.encoder_freeze_periods {
                self.latch(ENCODER, FaultCode::EncoderSilent, &mut events);
            }
        }
        // The rope first: the twist's bound takes its length.
        if let Some(count) = c.hoist {
            self.check_rope(count, &mut events);
        }
        if let Some(count) = c.encoder {
            self.check_twist(count, &mut events);
        }
        if let Some(i) = self.bringing_inside {
            let (low, high) = self.config.can.drive_limits_counts(i);
            let inside = |p: i32| (low..=high).contains(&p);
            if self.bring_inside_arrived.is_none() && inside(self.targets[i]) {
                self.bring_inside_arrived = Some(self.syncs);
            }
            let budget = self.confirm_syncs() as u64;
            let stalled = self
                .bring_inside_arrived
                .is_some_and(|at| self.syncs.saturating_sub(at) > budget);
            if stalled && !self.fresh_position(i).is_some_and(inside) {
                // Its target is at the travel's end and it does not get
                // there: an end stop, or its sensor's zero is not the
                // crane's. Held where it is, named.
                let at = self.positions[i].0;
                let detail = format!(
                    "{}: its target reached the travel {:.1} s ago and it did not follow (an end stop, or its sensor's zero is not the crane's?)",
                    self.outside_travel_words(i, at),
                    self.config.gateway.bring_up_budget_ms as f64 * 1e-3,
                );
                tracing::error!(detail, "bring-inside stalled");
                let code = FaultCode::OutsideTravel {
                    position_counts: at,
                };
                self.latch_with(i, code, detail, &mut events);
            } else if self.fresh_position(i).is_some_and(inside) && inside(self.targets[i]) {
                tracing::info!(
                    node = self.config.can.drive_node_ids[i],
                    "drive brought inside the travel: the couple is enabled"
                );
                self.bringing_inside = None;
                self.bring_inside_arrived = None;
                self.brought_inside = Some(i);
                self.restart_from_rest();
            }
        }
        // The rate tracker follows every twist reading, published or not:
        // the continuity bound takes its rate, which a drive's loss (no
        // sample published) must not leave stale.
        let tracked = c
            .encoder
            .map(|enc| self.estimator.update(self.scaling.angle_rad(enc)));
        let seq = self.syncs.saturating_sub(1);
        let (Some((_, p1)), Some((_, p2)), Some((twist_angle_rad, twist_rate_rad_s)), Some(hoist)) =
            (c.drives[0], c.drives[1], tracked, c.hoist)
        else {
            self.counts.incomplete_syncs += 1;
            self.rest.clear();
            return (None, events);
        };
        self.counts.tpdos += 4;
        self.awaiting_sample = false;
        let mut status = self.gate.status();
        if !self.latched.is_empty() {
            status = status | StatusBits::FAULT_LATCHED | StatusBits::SAFE_STOP;
        }
        let mut sample = StateSample {
            crane_id: self.config.gateway.crane,
            seq,
            sample_time_ns: (self.syncs - 1) * self.period_ns,
            publish_unix_ns: 0,
            twist_angle_rad,
            twist_rate_rad_s,
            rope_length_m: self.config.can.hoist_metres(hoist),
            skew_position_1_m: self.config.can.drive_metres(0, p1),
            skew_position_2_m: self.config.can.drive_metres(1, p2),
            status,
        };
        let couple_m = self.gate.applied_m();
        self.rest
            .push(sample.twist_angle_rad, sample.rope_length_m, couple_m);
        self.test_sample(&mut sample, &mut events);
        (Some(sample), events)
    }

    /// Whether `code`'s kind is latched on node `n`.
    fn latched_kind(&self, n: usize, kind: &str) -> bool {
        let node = self.node_ref(n);
        self.latched
            .iter()
            .any(|e| e.node == node && e.code.kind() == kind)
    }

    /// Seconds on the bus's clock from node `n`'s latest TPDO to `t_ns`
    /// (0 before its first).
    fn since_tpdo_s(&self, n: usize, t_ns: u64) -> f64 {
        match self.last_tpdo_ns[n] {
            0 => 0.0,
            at => t_ns.saturating_sub(at) as f64 * 1e-9,
        }
    }

    /// How long since a continuity reference taken at SYNC `sync` and bus
    /// time `at_ns`, s: in SYNCs or on the bus's clock, whichever is
    /// longer (in real time a stalled loop's SYNCs come late while the
    /// crane moves on; in lockstep the crane's time is the SYNCs').
    fn outage_s(&self, n: usize, (sync, at_ns): (u64, u64)) -> f64 {
        let period_s = self.period_ns as f64 * 1e-9;
        let by_syncs = self.syncs.saturating_sub(sync) as f64 * period_s;
        let by_bus = self.last_tpdo_ns[n].saturating_sub(at_ns) as f64 * 1e-9;
        if self.lockstep {
            by_syncs
        } else {
            by_syncs.max(by_bus)
        }
    }

    /// Sensor continuity on the twist encoder's reading `count`
    /// (`continuity`): one the crane could not have reached since the
    /// last good one latches [`FaultCode::SensorJump`] and does not become
    /// the reference.
    fn check_twist(&mut self, count: u32, events: &mut Vec<SafetyEvent>) {
        // Every reading becomes the reference, an unchanged one too: a
        // container at rest reads the same count for minutes while the
        // couple moves, and a reference left at the last count that moved
        // would carry the couple's whole range since (found against the
        // independent encoder at rest: a 5.5 deg jump passed). A stuck
        // encoder's readings are believed as the loop believes them, so
        // its thaw, if the crane moved meanwhile, is a jump: a sensor
        // fault, as it should be.
        if self.latched_kind(ENCODER, "SensorJump") || self.mutated(Mutation::NoContinuity) {
            return;
        }
        let angle_rad = self.scaling.angle_rad(count);
        let period_s = self.period_ns as f64 * 1e-9;
        // Without a rope length (the hoist never answered) there is no
        // frequency to bound the twist with: the reading is the reference.
        if let (Some(r), Some(rope)) = (self.twist_ref, self.rope_ref) {
            let g = &self.config.gateway;
            let outage_s = self.outage_s(ENCODER, (r.sync, r.time_ns));
            let rope_m = rope.length_m;
            let resolution =
                continuity::encoder_resolution_rad(self.config.can.encoder_counts_per_revolution);
            let bound = continuity::twist_bound(
                &r,
                rope_m,
                g.container_width_m,
                outage_s,
                (resolution, g.twist_continuity_margin_rad),
            );
            if !continuity::twist_possible(&r, angle_rad, &bound) {
                let how = if outage_s > period_s * 1.5 {
                    format!("came back after {outage_s:.2} s")
                } else {
                    "jumped in one period".to_owned()
                };
                let detail = format!(
                    "encoder node {} {how} at {:+.2} deg; the twist since the last reading at {:+.2} deg can be at most ±{:.2} deg and change by at most {:.2} deg: preset lost, encoder changed or a glitch?",
                    self.config.can.encoder_node_id,
                    angle_rad.to_degrees(),
                    r.angle_rad.to_degrees(),
                    bound.max_abs_rad.to_degrees(),
                    bound.max_change_rad.to_degrees(),
                );
                tracing::error!(detail, "sensor fault");
                let code = FaultCode::SensorJump {
                    before_counts: r.counts,
                    after_counts: count,
                };
                self.latch_with(ENCODER, code, detail, events);
                return;
            }
        }
        let u = self.gate.applied_m();
        self.twist_ref = Some(TwistReference {
            counts: count,
            angle_rad,
            rate_rad_s: self.estimator.estimate().1,
            sync: self.syncs,
            time_ns: self.last_tpdo_ns[ENCODER],
            couple_range_m: (u, u),
        });
    }

    /// Sensor continuity on the hoist's reading `count`: the rope moves at
    /// most at the hoist's top speed.
    fn check_rope(&mut self, count: u32, events: &mut Vec<SafetyEvent>) {
        if self.latched_kind(HOIST, "SensorJump") || self.mutated(Mutation::NoContinuity) {
            return;
        }
        let length_m = self.config.can.hoist_metres(count);
        if let Some(r) = self.rope_ref {
            let g = &self.config.gateway;
            let outage_s = self.outage_s(HOIST, (r.sync, r.time_ns));
            let resolution = 1.0 / self.config.can.hoist_counts_per_m;
            let bound = continuity::rope_bound(
                g.hoist_speed_max_m_s,
                outage_s,
                (resolution, g.rope_continuity_margin_m),
            );
            if (length_m - r.length_m).abs() > bound {
                let detail = format!(
                    "hoist node {} read a rope of {length_m:.3} m {outage_s:.2} s after {:.3} m; at most {:.1} m/s it can have changed by {bound:.3} m: drum encoder reset or changed?",
                    self.config.can.hoist_node_id, r.length_m, g.hoist_speed_max_m_s,
                );
                tracing::error!(detail, "sensor fault");
                let code = FaultCode::SensorJump {
                    before_counts: r.counts,
                    after_counts: count,
                };
                self.latch_with(HOIST, code, detail, events);
                return;
            }
        }
        self.rope_ref = Some(RopeReference {
            counts: count,
            length_m,
            sync: self.syncs,
            time_ns: self.last_tpdo_ns[HOIST],
        });
    }

    /// A drive the bring-inside brought inside the travel, once: the
    /// service restores its software limits (0x607D) then.
    pub fn take_brought_inside(&mut self) -> Option<usize> {
        self.brought_inside.take()
    }

    /// The most a target may move in one period, counts.
    pub fn step_counts(&self) -> i32 {
        self.step_counts.min(i64::from(i32::MAX)) as i32
    }

    /// The drive an operator's bring-inside is moving, if any.
    pub fn bringing_inside(&self) -> Option<usize> {
        self.bringing_inside
    }

    /// Offers a command received while sample `latest_seq` is the newest
    /// published; refused while a fault is latched, while disabled, and
    /// while the drives are being re-enabled.
    pub fn offer(&mut self, cmd: &ActuatorCommand, latest_seq: u64) -> Result<Accepted, Rejection> {
        if !self.latched.is_empty() {
            self.counts.refused_while_faulted += 1;
            return Err(Rejection::FaultLatched);
        }
        if self.disabled && !self.mutated(Mutation::DisableTakesCommands) {
            return Err(Rejection::Disabled);
        }
        // Counted by reason in the edge's summary, as every refusal is.
        if self.enabling() {
            return Err(Rejection::Enabling);
        }
        if self.test_refuses_commands() {
            return Err(Rejection::Testing);
        }
        self.gate.offer(cmd, latest_seq)
    }

    /// Whether a drive is being enabled again or has not met the couple
    /// yet, or an acknowledge's first complete sample is still to come.
    pub fn enabling(&self) -> bool {
        self.awaiting_sample
            || self.reenable.iter().any(Option::is_some)
            || !self.joined.iter().all(|j| *j)
    }

    /// Periods a re-enabled drive is given to confirm Operation enabled
    /// after the sequence: its bring-up budget.
    fn confirm_syncs(&self) -> usize {
        let budget_ns = u64::from(self.config.gateway.bring_up_budget_ms) * 1_000_000;
        budget_ns.div_ceil(self.period_ns.max(1)) as usize
    }

    /// Whether this period's frames all went out (the service tells, after
    /// sending what [`Cycle::next_sync`] returned). Frames the interface
    /// refused are dropped, not queued: the next period sends fresh ones.
    /// Refused for the node loss time, the gateway latches
    /// `TransmitFailed` on itself: the drives' RPDO timeout has stopped
    /// them by then, and the operator must know why.
    pub fn transmitted(&mut self, all_sent: bool) -> Vec<SafetyEvent> {
        if all_sent {
            self.untransmitted_periods = 0;
            return Vec::new();
        }
        self.untransmitted_periods += 1;
        let mut events = Vec::new();
        if self.untransmitted_periods >= self.loss_syncs() {
            self.latch_about(self.own_node(), FaultCode::TransmitFailed, &mut events);
        }
        events
    }

    /// SYNCs without a node's TPDO that make it lost: the node loss time
    /// in periods.
    fn loss_syncs(&self) -> u64 {
        let loss_ns = u64::from(self.config.gateway.node_loss_ms) * 1_000_000;
        loss_ns.div_ceil(self.period_ns.max(1)).max(1)
    }
}
