//! The crane as its CAN devices see it: two CiA 402 skew drives, the CiA 406
//! twist encoder and the hoist's position node, all driven by plant-sim's
//! physics (the same model as the direct mode). The physics advances one
//! control period per SYNC, so a hardware-in-the-loop run is as
//! deterministic as a lockstep one: the SYNC producer (the gateway) is the
//! loop's clock.
//!
//! On each SYNC: the nodes' measured values are set from the plant state
//! (trolley positions, twist angle, rope length, in counts through the
//! configured scaling and polarity); the SYNC is handed to every node (the
//! drives take their RPDO targets, every node sends its TPDO1); then the
//! plant advances one period with the drives' setpoints. A drive that is
//! not in Operation enabled (or not in CSP) holds its trolley where it is.

use protocol::can::cia402;
use protocol::can::cia406::EncoderScaling;
use protocol::can::CanFrame;

use super::cia402_drive::Cia402Drive;
use super::cia406_encoder::PositionNode;
use super::fault::{self, Fault, Injection, Node};
use super::BusDevice;
use crate::sim::{SimError, Simulation};

/// The crane's CAN side, as protocol describes it (the `[can]` section of
/// a crane's file in deploy/can/).
pub use protocol::can::crane::CraneBus as CraneBusConfig;

/// The emulated crane on the bus.
pub struct EmulatedCrane {
    config: CraneBusConfig,
    sim: Simulation,
    drives: [Cia402Drive; 2],
    encoder: PositionNode,
    hoist: PositionNode,
    scaling: EncoderScaling,
    syncs: u64,
    error: Option<SimError>,
    /// Faults due at a SYNC, soonest last.
    schedule: Vec<Injection>,
    /// Faults asked for now, applied at the next SYNC.
    queued: Vec<Fault>,
    /// Faults applied so far, with the SYNC they were applied at.
    applied: Vec<(u64, Fault)>,
    /// What each node's sensor reads beyond the truth through the crane
    /// file, counts (drive 1, drive 2, encoder, hoist): a sensor whose
    /// zero is not the file's (a drive powered up anywhere, an incremental
    /// encoder back from a reboot, a preset lost).
    offsets: [i64; 4],
    /// The largest |target| the drives were sent while enabled in CSP,
    /// m, before their limits clamp it: what a test checks against the
    /// travel (the trolleys' positions cannot pass it, clamped).
    largest_target_m: f64,
}

impl EmulatedCrane {
    /// The crane of a simulation with its CAN side.
    pub fn new(sim: Simulation, config: CraneBusConfig) -> Self {
        // The drives' own speed model is not used (speed 0): the plant's
        // servo model moves the trolleys, and each SYNC sets the drives'
        // positions, so a drive's position actual is its trolley's, lagging
        // its target as a real servo's does (with an infinite speed the
        // drives reported their targets as their positions, and a drive
        // rebooted mid-move came back where its trolley was, millimetres
        // from the last position it had reported). Their
        // software limits are the crane's travel, as commissioned (a master
        // may write them again through 0x607D).
        let drive = |i| {
            let mut d = Cia402Drive::new(config.drive_node(i), 0, 0.0);
            d.set_limits(config.drive_limits_counts(i));
            d
        };
        let scaling = config.encoder_scaling();
        let mut crane = EmulatedCrane {
            drives: [drive(0), drive(1)],
            encoder: PositionNode::new(config.encoder_node(), 0),
            hoist: PositionNode::new(config.hoist_node(), 0),
            scaling,
            config,
            sim,
            syncs: 0,
            error: None,
            schedule: Vec::new(),
            queued: Vec::new(),
            applied: Vec::new(),
            offsets: [0; 4],
            largest_target_m: 0.0,
        };
        crane.measure();
        crane
    }

    /// Drive `i`'s sensor reads `counts` where the crane stands now (a
    /// drive that powers up anywhere in its sensor range: an incremental
    /// encoder, a lost homing); the physics is untouched, and the drive's
    /// targets are read through the same offset.
    pub fn power_drive_up_at(&mut self, i: usize, counts: i32) {
        let i = i.min(1);
        let truth = self
            .config
            .drive_counts(i, self.sim.sample().skew_positions_m[i]);
        self.offsets[i] = i64::from(counts) - i64::from(truth);
        self.measure();
    }

    /// What each node's sensor reads beyond the truth, counts (drive 1,
    /// drive 2, encoder, hoist).
    pub fn sensor_offsets(&self) -> [i64; 4] {
        self.offsets
    }

    /// Targets the drives were sent outside their software limits while
    /// enabled, in all (docs/safety.md: every test that uses the emulated
    /// crane requires none).
    pub fn targets_outside_limits(&self) -> u64 {
        self.drives
            .iter()
            .map(Cia402Drive::targets_outside_limits)
            .sum()
    }

    /// The largest |target| the drives were sent while enabled, m, read
    /// as the crane stands (through each sensor's offset), before the
    /// drives' limits clamp it.
    pub fn largest_target_m(&self) -> f64 {
        self.largest_target_m
    }

    fn node_index(n: Node) -> usize {
        match n {
            Node::Drive(i) => i.min(1),
            Node::Encoder => 2,
            Node::Hoist => 3,
        }
    }

    /// Sets every node's measured value from the plant state.
    fn measure(&mut self) {
        let s = *self.sim.sample();
        let o = self.offsets;
        for (i, (drive, offset)) in self.drives.iter_mut().zip(o).enumerate() {
            let c = i64::from(self.config.drive_counts(i, s.skew_positions_m[i])) + offset;
            drive.set_position(c.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32);
        }
        // A rotary encoder's count wraps at its revolution; the hoist's
        // drum count wraps at its 32 bits.
        let revolution = i64::from(self.config.encoder_counts_per_revolution.max(1));
        let twist = i64::from(self.scaling.position(s.true_twist_angle_rad)) + o[2];
        self.encoder
            .set_position(twist.rem_euclid(revolution) as u32);
        let rope = i64::from(self.config.hoist_counts(s.rope_length_m)) + o[3];
        self.hoist.set_position(rope as u32);
    }

    /// SYNCs handled (control periods simulated).
    pub fn syncs(&self) -> u64 {
        self.syncs
    }

    /// The simulation (its current sample, the truth).
    pub fn simulation(&self) -> &Simulation {
        &self.sim
    }

    /// The physics' failure, if the state left the model's domain.
    pub fn error(&self) -> Option<&SimError> {
        self.error.as_ref()
    }

    /// The drives (their CiA 402 states).
    pub fn drives(&self) -> &[Cia402Drive; 2] {
        &self.drives
    }

    /// Fault injection on the encoder.
    pub fn encoder_mut(&mut self) -> &mut PositionNode {
        &mut self.encoder
    }

    /// Faults to apply at given SYNCs (a run with a schedule repeats
    /// exactly).
    pub fn schedule(&mut self, injections: &[Injection]) {
        self.schedule.extend_from_slice(injections);
        self.schedule.sort_by_key(|i| std::cmp::Reverse(i.at_sync));
    }

    /// A fault on command, applied at the next SYNC.
    pub fn inject(&mut self, fault: Fault) {
        self.queued.push(fault);
    }

    /// The faults applied so far and the SYNC each was applied at.
    pub fn applied(&self) -> &[(u64, Fault)] {
        &self.applied
    }

    /// Applies the faults due at this SYNC; returns the frames they put on
    /// the bus.
    fn apply_faults(&mut self, now_ns: u64) -> Vec<CanFrame> {
        let sync = self.syncs + 1;
        let mut due = std::mem::take(&mut self.queued);
        while self.schedule.last().is_some_and(|i| i.at_sync <= sync) {
            due.push(self.schedule.pop().expect("checked").fault);
        }
        let encoder_tpdo =
            protocol::can::canopen::tpdo_cob(1, self.config.encoder_node()).expect("TPDO1");
        let drive_tpdo = self.config.drive_tpdo_cob(0);
        let heartbeat =
            protocol::can::canopen::HEARTBEAT_BASE + u32::from(self.config.hoist_node_id);
        let mut out = Vec::new();
        for f in due {
            tracing::info!(sync, fault = %f, "fault injected");
            match f {
                Fault::Silence(n) | Fault::Restore(n) => {
                    let silent = matches!(f, Fault::Silence(_));
                    match n {
                        Node::Drive(i) => self.drives[i.min(1)].silence(silent),
                        Node::Encoder => self.encoder.silence(silent),
                        Node::Hoist => self.hoist.silence(silent),
                    }
                }
                Fault::Reboot(n) | Fault::RebootShifted(n, _) => {
                    if let Fault::RebootShifted(_, by) = f {
                        self.offsets[Self::node_index(n)] += i64::from(by);
                    }
                    out.extend(match n {
                        Node::Drive(i) => self.drives[i.min(1)].reboot(now_ns),
                        Node::Encoder => self.encoder.reboot(),
                        Node::Hoist => self.hoist.reboot(),
                    })
                }
                Fault::Shift(n, by) => self.offsets[Self::node_index(n)] += i64::from(by),
                Fault::DriveFault(i) => self.drives[i.min(1)].inject_fault(),
                Fault::Freeze => self.encoder.freeze(true),
                Fault::Thaw => self.encoder.freeze(false),
                Fault::BusError | Fault::Malformed | Fault::Flood(_) => {
                    out.extend(fault::bus_frames(f, encoder_tpdo, drive_tpdo, heartbeat))
                }
            }
            self.applied.push((sync, f));
        }
        out
    }
}

impl BusDevice for EmulatedCrane {
    fn on_frame(&mut self, frame: &CanFrame, now_ns: u64) -> Vec<CanFrame> {
        let is_sync = frame.id() == protocol::can::canopen::SYNC_COB && !frame.is_extended();
        let mut out = Vec::new();
        if is_sync {
            out.extend(self.apply_faults(now_ns));
            self.measure();
        }
        for d in &mut self.drives {
            out.extend(d.on_frame(frame, now_ns));
        }
        out.extend(self.encoder.on_frame(frame, now_ns));
        out.extend(self.hoist.on_frame(frame, now_ns));
        if is_sync && self.error.is_none() {
            let s = *self.sim.sample();
            // Each drive's target, read through its sensor's offset, before
            // and after the drive's limits.
            let through_offset = |i: usize, counts: i32| {
                let truth = i64::from(counts) - self.offsets[i];
                self.config.drive_metres(i, truth as i32)
            };
            let csp = |d: &Cia402Drive| {
                d.state().is_enabled() && d.mode() == cia402::MODE_CYCLIC_SYNCHRONOUS_POSITION
            };
            let mut largest = self.largest_target_m;
            let setpoints: [f64; 2] = std::array::from_fn(|i| {
                let d = &self.drives[i];
                if csp(d) {
                    largest = largest.max(through_offset(i, d.target()).abs());
                    through_offset(i, d.setpoint())
                } else {
                    s.skew_positions_m[i]
                }
            });
            self.largest_target_m = largest;
            match self.sim.advance_trolleys(setpoints) {
                Ok(_) => self.syncs += 1,
                Err(e) => self.error = Some(e),
            }
        }
        out
    }

    fn poll(&mut self, now_ns: u64) -> Vec<CanFrame> {
        let mut out = Vec::new();
        for d in &mut self.drives {
            out.extend(d.poll(now_ns));
        }
        out.extend(self.encoder.poll(now_ns));
        out.extend(self.hoist.poll(now_ns));
        out
    }

    fn next_poll_ns(&self) -> Option<u64> {
        [
            self.drives[0].next_poll_ns(),
            self.drives[1].next_poll_ns(),
            self.encoder.next_poll_ns(),
            self.hoist.next_poll_ns(),
        ]
        .into_iter()
        .flatten()
        .min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::can::candump::parse_frame;

    #[test]
    fn the_deploy_configs_load_and_bad_ones_are_refused() {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/can");
        for name in ["lab-rig", "full-size"] {
            let text = std::fs::read_to_string(format!("{root}/{name}.toml")).unwrap();
            CraneBusConfig::from_crane_file(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        let text = std::fs::read_to_string(format!("{root}/lab-rig.toml")).unwrap();
        let dup = text.replace("encoder_node_id = 5", "encoder_node_id = 2");
        assert!(CraneBusConfig::from_crane_file(&dup)
            .unwrap_err()
            .reason
            .contains("not distinct"));
        let bad = text.replace("drive_polarity = [1, -1]", "drive_polarity = [1, 2]");
        assert!(CraneBusConfig::from_crane_file(&bad).is_err());
        let typo = text.replace("hoist_node_id", "hoist_nod_id");
        assert!(CraneBusConfig::from_crane_file(&typo)
            .unwrap_err()
            .reason
            .contains("unknown field"));
    }

    #[test]
    fn answers_sdo_after_boot() {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
        let scenario = crate::PlantScenario::from_toml_str(
            &std::fs::read_to_string(format!("{root}/scenarios/lab-rig.toml")).unwrap(),
        )
        .unwrap();
        let config = CraneBusConfig::from_crane_file(
            &std::fs::read_to_string(format!("{root}/deploy/can/lab-rig.toml")).unwrap(),
        )
        .unwrap();
        let mut crane = EmulatedCrane::new(
            Simulation::new(&scenario).expect("a native plant loads"),
            config,
        );
        assert_eq!(crane.next_poll_ns(), Some(0));
        let boot = crane.poll(0);
        assert_eq!(boot.len(), 4, "{boot:?}");
        let r = crane.on_frame(&parse_frame("602#2F60600008000000").unwrap(), 0);
        assert_eq!(r, vec![parse_frame("582#6060600000000000").unwrap()]);
    }

    fn lab_crane() -> EmulatedCrane {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
        let scenario = crate::PlantScenario::from_toml_str(
            &std::fs::read_to_string(format!("{root}/scenarios/lab-rig.toml")).unwrap(),
        )
        .unwrap();
        let config = CraneBusConfig::from_crane_file(
            &std::fs::read_to_string(format!("{root}/deploy/can/lab-rig.toml")).unwrap(),
        )
        .unwrap();
        let mut crane = EmulatedCrane::new(
            Simulation::new(&scenario).expect("a native plant loads"),
            config,
        );
        crane.poll(0);
        crane.on_frame(&parse_frame("000#0100").unwrap(), 0);
        crane
    }

    #[test]
    fn scheduled_faults_act_at_their_sync() {
        let mut crane = lab_crane();
        let ids = crane.config.clone();
        crane.schedule(&[
            "2:silence encoder".parse().unwrap(),
            "3:fault drive2".parse().unwrap(),
            "4:malformed".parse().unwrap(),
            "5:flood 3".parse().unwrap(),
            "6:bus-error".parse().unwrap(),
            "7:restore encoder".parse().unwrap(),
        ]);
        let encoder_tpdo = 0x180 + u32::from(ids.encoder_node_id);
        let sync = parse_frame("080#").unwrap();
        let mut t = 0;
        let mut step = |crane: &mut EmulatedCrane| {
            t += 10_000_000;
            let mut out = crane.on_frame(&sync, t);
            out.extend(crane.poll(t));
            out
        };
        let has = |out: &[CanFrame], id: u32| out.iter().any(|f| f.id() == id && !f.is_error());
        assert!(has(&step(&mut crane), encoder_tpdo), "sync 1: all speak");
        assert!(!has(&step(&mut crane), encoder_tpdo), "sync 2: silent");
        let out = step(&mut crane);
        let emcy = 0x80 + u32::from(ids.drive_node_ids[1]);
        assert!(
            out.iter()
                .any(|f| f.id() == emcy && f.data()[..2] == [0x00, 0x50]),
            "sync 3: EMCY 0x5000 from drive 2: {out:?}"
        );
        assert_eq!(crane.drives()[1].state(), cia402::State::Fault);
        let out = step(&mut crane);
        assert!(out.iter().any(|f| f.is_extended()), "sync 4: {out:?}");
        assert!(out.iter().any(|f| f.id() == encoder_tpdo && f.len() == 2));
        let out = step(&mut crane);
        assert_eq!(out.iter().filter(|f| f.id() == 0x001).count(), 3);
        assert!(step(&mut crane).iter().any(|f| f.is_error()), "sync 6");
        assert!(has(&step(&mut crane), encoder_tpdo), "sync 7: restored");
        let applied: Vec<String> = crane
            .applied()
            .iter()
            .map(|(s, f)| format!("{s}:{f}"))
            .collect();
        assert_eq!(applied[0], "2:silence encoder");
        assert_eq!(applied.len(), 6);
        // On command: at the next SYNC.
        crane.inject(Fault::Freeze);
        step(&mut crane);
        assert_eq!(crane.applied().last(), Some(&(8, Fault::Freeze)));
    }
}
