//! An emulated CiA 402 servo drive in cyclic synchronous position mode, as
//! strict as a real one:
//!
//! - NMT: boot-up message, then Pre-operational; PDOs only in Operational,
//!   no SDO in Stopped; reset node / communication reboots it;
//! - heartbeat producer at the period of 0x1017;
//! - SDO server (expedited) for the objects a master configures: 0x1016:1
//!   consumer heartbeat, 0x1017, 0x1400:1/2/5 (COB-ID, transmission type,
//!   event timer = the RPDO timeout), 0x1600, 0x1800:1/2, 0x1A00, 0x6040/0x6041, 0x6060/0x6061 modes, 0x6064 position actual,
//!   0x607A target, 0x607D:1/2 software limits; anything else is refused
//!   with abort 0x06020000 (object does not exist);
//! - RPDO1 = controlword 0x6040 + target position 0x607A, taken on the next
//!   SYNC; TPDO1 = statusword 0x6041 + position actual 0x6064, sent on every
//!   SYNC; both remappable by SDO (0x1400/0x1600, 0x1800/0x1A00) through
//!   CiA 301's procedure ([`super::pdo`]); an RPDO of the wrong length is
//!   not processed (EMCY 0x8210);
//! - the CiA 402 state machine of protocol's table: a master that skips a
//!   step (0x0F straight from Switch on disabled) gets no transition and no
//!   motion; a fault needs a rising edge of controlword bit 7;
//! - it moves only in Operation enabled and mode 8 (CSP), towards the
//!   target clamped to its own software limits whatever it is told, at its
//!   speed limit;
//! - consumer heartbeat (0x1016) and RPDO timeout (0x1400:5) fault the
//!   drive with EMCY 0x8130 / 0x8250.

use protocol::can::canopen::{self, MappedObject, Message, NmtCommand, NmtState, NodeId};
use protocol::can::cia402::{self, Command, State};
use protocol::can::sdo::{Request, Response};
use protocol::can::CanFrame;

use super::pdo::PdoObjects;
use super::BusDevice;

/// Object does not exist in the object dictionary.
const ABORT_NO_OBJECT: u32 = 0x0602_0000;
/// Attempt to write a read-only object.
const ABORT_READ_ONLY: u32 = 0x0601_0002;
/// Data cannot be transferred in the present device state.
const ABORT_STATE: u32 = 0x0800_0022;
/// CiA 301 SDO abort: maximum value is less than minimum value.
const ABORT_MAX_BELOW_MIN: u32 = 0x0609_0036;

/// PDO length error: an RPDO of the wrong length was not processed.
pub const EMCY_PDO_LENGTH: u16 = 0x8210;
/// The error code of an injected drive fault: "device hardware" (CiA 301
/// table 21, 0x5000 generic hardware).
pub const EMCY_INJECTED: u16 = 0x5000;

const fn object(index: u16, bits: u8) -> MappedObject {
    MappedObject {
        index,
        sub_index: 0,
        bits,
    }
}
/// 0x6040 controlword.
pub const CONTROLWORD: MappedObject = object(0x6040, 16);
/// 0x6041 statusword.
pub const STATUSWORD: MappedObject = object(0x6041, 16);
/// 0x607A target position.
pub const TARGET_POSITION: MappedObject = object(0x607A, 32);
/// 0x6064 position actual value.
pub const POSITION_ACTUAL: MappedObject = object(0x6064, 32);
/// 0x6060 modes of operation.
pub const MODES_OF_OPERATION: MappedObject = object(0x6060, 8);
/// 0x6061 modes of operation display.
pub const MODES_DISPLAY: MappedObject = object(0x6061, 8);
const RPDO_MAPPABLE: &[MappedObject] = &[CONTROLWORD, TARGET_POSITION, MODES_OF_OPERATION];
const TPDO_MAPPABLE: &[MappedObject] = &[STATUSWORD, POSITION_ACTUAL, MODES_DISPLAY];

/// The mapped objects of the RPDOs received since the last SYNC.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Pending {
    controlword: Option<u16>,
    target: Option<i32>,
    mode: Option<i8>,
}

/// The emulated drive.
#[derive(Debug, Clone)]
pub struct Cia402Drive {
    node: NodeId,
    nmt: NmtState,
    booted: bool,
    state: State,
    mode: i8,
    controlword: u16,
    /// What the RPDOs since the last SYNC carried, for the next SYNC: only
    /// the objects they map (a PDO writes nothing it does not map, so an
    /// SDO write of 0x6060 between an RPDO without it and the SYNC stays).
    pending: Pending,
    rpdo1: PdoObjects,
    tpdo1: PdoObjects,
    syncs: u64,
    silent: bool,
    target: i32,
    actual: i32,
    limits: (i32, i32),
    speed_counts_per_s: f64,
    heartbeat_ms: u16,
    next_heartbeat_ns: Option<u64>,
    consumer: Option<(u8, u16)>,
    consumer_last_ns: Option<u64>,
    rpdo_timeout_ms: u16,
    rpdo_last_ns: Option<u64>,
    last_sync_ns: Option<u64>,
    emcy_pending: Vec<u16>,
    /// Targets taken while enabled in CSP that lay outside the software
    /// limits: the drive clamps them (and jumps to its limit), a master
    /// must never send one. Counted so that a test can fail on them
    /// instead of reading a position the clamp has already made safe.
    targets_outside_limits: u64,
}

impl Cia402Drive {
    /// A drive at `node`, its position at zero, software limits of +-limit
    /// counts, moving at most `speed_counts_per_s`.
    pub fn new(node: NodeId, limit_counts: i32, speed_counts_per_s: f64) -> Self {
        Cia402Drive {
            node,
            nmt: NmtState::BootUp,
            booted: false,
            state: State::SwitchOnDisabled,
            mode: 0,
            controlword: 0,
            pending: Pending::default(),
            rpdo1: PdoObjects::new(
                canopen::rpdo_cob(1, node).expect("RPDO1 exists"),
                &[CONTROLWORD, TARGET_POSITION],
                RPDO_MAPPABLE,
            ),
            tpdo1: PdoObjects::new(
                canopen::tpdo_cob(1, node).expect("TPDO1 exists"),
                &[STATUSWORD, POSITION_ACTUAL],
                TPDO_MAPPABLE,
            ),
            syncs: 0,
            silent: false,
            target: 0,
            actual: 0,
            limits: (-limit_counts, limit_counts),
            speed_counts_per_s,
            heartbeat_ms: 0,
            next_heartbeat_ns: None,
            consumer: None,
            consumer_last_ns: None,
            rpdo_timeout_ms: 0,
            rpdo_last_ns: None,
            last_sync_ns: None,
            emcy_pending: Vec::new(),
            targets_outside_limits: 0,
        }
    }

    /// Targets a master sent outside the software limits while the drive
    /// was enabled in CSP (each one a jump to the limit on a real drive).
    pub fn targets_outside_limits(&self) -> u64 {
        self.targets_outside_limits
    }

    /// The CiA 402 state.
    pub fn state(&self) -> State {
        self.state
    }

    /// The mode of operation (0x6060).
    pub fn mode(&self) -> i8 {
        self.mode
    }

    /// The NMT state.
    pub fn nmt(&self) -> NmtState {
        self.nmt
    }

    /// The position actual value, counts.
    pub fn position(&self) -> i32 {
        self.actual
    }

    /// Sets the position the drive measures (the plant's physics drives it
    /// in a HIL run).
    pub fn set_position(&mut self, counts: i32) {
        self.actual = counts;
    }

    /// The software position limits (0x607D:1, :2), counts.
    pub fn limits(&self) -> (i32, i32) {
        self.limits
    }

    /// Sets the software position limits (0x607D:1, :2), counts.
    pub fn set_limits(&mut self, (min, max): (i32, i32)) {
        self.limits = (min, max);
    }

    /// The last target position the master sent, counts, before the
    /// drive's limits clamp it.
    pub fn target(&self) -> i32 {
        self.target
    }

    /// The setpoint the drive is moving to (after its limits).
    pub fn setpoint(&self) -> i32 {
        self.target.clamp(self.limits.0, self.limits.1)
    }

    fn statusword(&self) -> u16 {
        // Bit 9 "remote": the drive is controlled over the bus. Bit 12 in
        // cyclic synchronous position mode (CiA 402, 8.4.2 for csp):
        // "drive follows the command value", set while enabled in CSP.
        let follows = self.state == State::OperationEnabled
            && self.mode == cia402::MODE_CYCLIC_SYNCHRONOUS_POSITION;
        self.state.statusword() | 0x0200 | if follows { 0x1000 } else { 0 }
    }

    /// Fault injection: the drive faults as on a hardware error (EMCY
    /// 0x5000); a fault reset from the master clears it.
    pub fn inject_fault(&mut self) {
        self.fault(EMCY_INJECTED);
    }

    /// Fault injection: the node stops sending anything (a cut wire, a dead
    /// node); it still moves as it was last told.
    pub fn silence(&mut self, silent: bool) {
        self.silent = silent;
    }

    /// The TPDO1 of this SYNC, as mapped.
    fn tpdo(&self) -> Vec<CanFrame> {
        let Some(cob) = self.tpdo1.cob() else {
            return Vec::new();
        };
        if !self.tpdo1.on_sync(self.syncs) {
            return Vec::new();
        }
        let values: Vec<u32> = self
            .tpdo1
            .mapping()
            .objects()
            .iter()
            .map(|o| match o.index {
                0x6041 => u32::from(self.statusword()),
                0x6064 => self.actual as u32,
                _ => self.mode as u8 as u32,
            })
            .collect();
        let data = self
            .tpdo1
            .mapping()
            .pack(&values)
            .expect("values match the mapping");
        vec![CanFrame::new(cob, &data).expect("a mapping fits 8 bytes")]
    }

    fn fault(&mut self, code: u16) {
        if self.state != State::Fault {
            self.state = State::Fault;
            self.emcy_pending.push(code);
        }
    }

    /// A reset of the node (NMT reset node, or a power glitch): its
    /// boot-up message, pre-operational, its communication and CiA 402
    /// objects back to their defaults.
    pub fn reboot(&mut self, now_ns: u64) -> Vec<CanFrame> {
        // What survives a reset: the hardware (position, limits, speed) and
        // an injected silence; the communication objects return to their
        // defaults, as CiA 301 says of a reset.
        let keep = (
            self.node,
            self.limits,
            self.speed_counts_per_s,
            self.actual,
            self.silent,
            self.targets_outside_limits,
        );
        *self = Cia402Drive::new(keep.0, keep.1 .1, keep.2);
        self.limits = keep.1;
        self.actual = keep.3;
        self.silent = keep.4;
        self.targets_outside_limits = keep.5;
        self.boot(now_ns)
    }

    fn boot(&mut self, now_ns: u64) -> Vec<CanFrame> {
        self.booted = true;
        self.nmt = NmtState::PreOperational;
        let _ = now_ns;
        if self.silent {
            // A silenced node reboots unheard.
            return Vec::new();
        }
        vec![canopen::heartbeat(self.node, NmtState::BootUp)]
    }

    /// One step of the state machine for a controlword (from an RPDO at
    /// SYNC, or from an SDO write at once); a fault reset needs a rising
    /// edge of bit 7.
    fn apply_controlword(&mut self, cw: u16) {
        let rising_reset = cw & 0x80 != 0 && self.controlword & 0x80 == 0;
        if let Some(command) = Command::from_controlword(cw) {
            if command != Command::FaultReset || rising_reset {
                if let Some(next) = cia402::transition(self.state, command) {
                    if self.state == State::Fault && next != State::Fault {
                        // CiA 301 7.2.7: the error is gone, said with an
                        // EMCY of error code 0000 ("error reset or no
                        // error") and a clear error register.
                        self.emcy_pending.push(0x0000);
                    }
                    self.state = next;
                }
            }
        }
        self.controlword = cw;
    }

    /// An object's value, little-endian in its own size.
    fn read_object(&self, index: u16, sub_index: u8) -> Result<Vec<u8>, u32> {
        let u32_bytes = |v: u32| v.to_le_bytes().to_vec();
        Ok(match (index, sub_index) {
            // Device type: CiA 402, servo drive (additional information 2).
            (0x1000, 0) => u32_bytes(0x0002_0192),
            (0x1017, 0) => self.heartbeat_ms.to_le_bytes().to_vec(),
            (0x1016, 0) => vec![1],
            (0x1016, 1) => u32_bytes(
                self.consumer
                    .map_or(0u32, |(n, ms)| (u32::from(n) << 16) | u32::from(ms)),
            ),
            (0x1400, 5) => self.rpdo_timeout_ms.to_le_bytes().to_vec(),
            (0x1400, sub) => u32_bytes(self.rpdo1.read_communication(sub)?),
            (0x1800, sub) => u32_bytes(self.tpdo1.read_communication(sub)?),
            (0x1600, 0) => vec![self.rpdo1.read_mapping(0)? as u8],
            (0x1A00, 0) => vec![self.tpdo1.read_mapping(0)? as u8],
            (0x1600, sub) => u32_bytes(self.rpdo1.read_mapping(sub)?),
            (0x1A00, sub) => u32_bytes(self.tpdo1.read_mapping(sub)?),
            (0x6040, 0) => self.controlword.to_le_bytes().to_vec(),
            (0x6041, 0) => self.statusword().to_le_bytes().to_vec(),
            (0x6060 | 0x6061, 0) => vec![self.mode as u8],
            (0x6064, 0) => self.actual.to_le_bytes().to_vec(),
            (0x607a, 0) => self.target.to_le_bytes().to_vec(),
            (0x607d, 0) => vec![2],
            (0x607d, 1) => self.limits.0.to_le_bytes().to_vec(),
            (0x607d, 2) => self.limits.1.to_le_bytes().to_vec(),
            _ => return Err(ABORT_NO_OBJECT),
        })
    }

    /// Writes an object (the low bytes of `value`).
    fn write_object(&mut self, index: u16, sub_index: u8, value: u32) -> Result<(), u32> {
        match (index, sub_index) {
            (0x1017, 0) => {
                self.heartbeat_ms = value as u16;
                self.next_heartbeat_ns = None;
            }
            (0x1016, 1) => {
                let (node, ms) = ((value >> 16) as u8, value as u16);
                self.consumer = (ms > 0).then_some((node, ms));
                self.consumer_last_ns = None;
            }
            (0x1400, 5) => self.rpdo_timeout_ms = value as u16,
            (0x1400, sub) => self.rpdo1.write_communication(sub, value)?,
            (0x1800, sub) => self.tpdo1.write_communication(sub, value)?,
            (0x1600, sub) => self.rpdo1.write_mapping(sub, value)?,
            (0x1A00, sub) => self.tpdo1.write_mapping(sub, value)?,
            (0x6040, 0) => self.apply_controlword(value as u16),
            (0x6060, 0) => self.mode = value as u8 as i8,
            (0x607a, 0) => self.target = value as i32,
            // A minimum above the maximum (or the reverse) is refused, as
            // CiA 301 says; accepted, it would leave no position to hold
            // (found by the random-frame test: it panicked the drive).
            (0x607d, 1) if value as i32 > self.limits.1 => return Err(ABORT_MAX_BELOW_MIN),
            (0x607d, 2) if (value as i32) < self.limits.0 => return Err(ABORT_MAX_BELOW_MIN),
            (0x607d, 1) => self.limits.0 = value as i32,
            (0x607d, 2) => self.limits.1 = value as i32,
            (0x1016 | 0x607d, 0) | (0x6041 | 0x6061 | 0x6064, 0) => return Err(ABORT_READ_ONLY),
            _ => return Err(ABORT_NO_OBJECT),
        }
        Ok(())
    }

    fn sdo(&mut self, request: Request) -> Response {
        let abort = |index, sub_index, code| Response::Abort {
            index,
            sub_index,
            code,
        };
        match request {
            Request::InitiateUpload { index, sub_index } => {
                match self.read_object(index, sub_index) {
                    Ok(v) => Response::InitiateUpload {
                        index,
                        sub_index,
                        size: Some(v.len() as u32),
                        expedited: Some(v),
                    },
                    Err(code) => abort(index, sub_index, code),
                }
            }
            Request::InitiateDownload {
                index,
                sub_index,
                expedited: Some(data),
                ..
            } => {
                let mut word = [0u8; 4];
                word[..data.len().min(4)].copy_from_slice(&data[..data.len().min(4)]);
                match self.write_object(index, sub_index, u32::from_le_bytes(word)) {
                    Ok(()) => Response::InitiateDownload { index, sub_index },
                    Err(code) => abort(index, sub_index, code),
                }
            }
            Request::Abort {
                index, sub_index, ..
            } => abort(index, sub_index, 0),
            Request::InitiateDownload {
                index, sub_index, ..
            } => abort(index, sub_index, ABORT_STATE),
            _ => abort(0, 0, 0x0504_0001),
        }
    }

    /// An RPDO1 as its mapping says: controlword, target and mode, each
    /// where mapped, taken on the next SYNC. A PDO of the wrong length is
    /// not processed (EMCY 0x8210, CiA 301 7.2.2.4).
    fn on_rpdo(&mut self, data: &[u8], now_ns: u64) -> Vec<CanFrame> {
        let Ok(values) = self.rpdo1.mapping().unpack(data) else {
            return vec![canopen::emcy(self.node, EMCY_PDO_LENGTH, 0x11, [0; 5])];
        };
        for (o, v) in self.rpdo1.mapping().objects().iter().zip(values) {
            match o.index {
                0x6040 => self.pending.controlword = Some(v as u16),
                0x607a => self.pending.target = Some(v as i32),
                0x6060 => self.pending.mode = Some(v as u8 as i8),
                _ => {}
            }
        }
        self.rpdo_last_ns = Some(now_ns);
        Vec::new()
    }

    fn on_sync(&mut self, now_ns: u64) -> Vec<CanFrame> {
        let dt = self
            .last_sync_ns
            .map_or(0.0, |t| (now_ns.saturating_sub(t)) as f64 * 1e-9);
        self.last_sync_ns = Some(now_ns);
        self.syncs += 1;
        let pending = std::mem::take(&mut self.pending);
        if let Some(cw) = pending.controlword {
            self.apply_controlword(cw);
        }
        if let Some(target) = pending.target {
            self.target = target;
        }
        if let Some(mode) = pending.mode {
            self.mode = mode;
        }
        let csp = self.state.is_enabled() && self.mode == cia402::MODE_CYCLIC_SYNCHRONOUS_POSITION;
        if csp
            && pending.target.is_some()
            && !(self.limits.0..=self.limits.1).contains(&self.target)
        {
            self.targets_outside_limits += 1;
        }
        if csp {
            let step = (self.speed_counts_per_s * dt).round() as i64;
            let error = i64::from(self.setpoint()) - i64::from(self.actual);
            self.actual += error.clamp(-step, step) as i32;
        }
        self.tpdo()
    }
}

impl BusDevice for Cia402Drive {
    fn on_frame(&mut self, frame: &CanFrame, now_ns: u64) -> Vec<CanFrame> {
        if !self.booted {
            return Vec::new();
        }
        let out = self.on_frame_inner(frame, now_ns);
        if self.silent {
            return Vec::new();
        }
        out
    }

    fn poll(&mut self, now_ns: u64) -> Vec<CanFrame> {
        let out = self.poll_inner(now_ns);
        if self.silent {
            return Vec::new();
        }
        out
    }

    fn next_poll_ns(&self) -> Option<u64> {
        let mut next: Option<u64> = if self.booted { None } else { Some(0) };
        let mut consider = |t: u64| next = Some(next.map_or(t, |n| n.min(t)));
        if self.heartbeat_ms > 0 {
            consider(self.next_heartbeat_ns.unwrap_or(0));
        }
        if let (Some((_, ms)), Some(last)) = (self.consumer, self.consumer_last_ns) {
            consider(last + u64::from(ms) * 1_000_000 + 1);
        }
        if let (true, Some(last)) = (self.rpdo_timeout_ms > 0, self.rpdo_last_ns) {
            consider(last + u64::from(self.rpdo_timeout_ms) * 1_000_000 + 1);
        }
        if !self.emcy_pending.is_empty() {
            consider(0);
        }
        next
    }
}

impl Cia402Drive {
    fn on_frame_inner(&mut self, frame: &CanFrame, now_ns: u64) -> Vec<CanFrame> {
        let is_rpdo = self.rpdo1.cob() == Some(frame.id()) && !frame.is_extended();
        if is_rpdo && !frame.is_remote() && !frame.is_error() {
            if self.nmt != NmtState::Operational {
                return Vec::new();
            }
            return self.on_rpdo(frame.data(), now_ns);
        }
        let Ok(message) = Message::decode(frame) else {
            return Vec::new();
        };
        match message {
            Message::Nmt { command, node } if node.is_none() || node == Some(self.node) => {
                match command {
                    NmtCommand::Start => self.nmt = NmtState::Operational,
                    NmtCommand::Stop => self.nmt = NmtState::Stopped,
                    NmtCommand::PreOperational => self.nmt = NmtState::PreOperational,
                    NmtCommand::ResetNode => return self.reboot(now_ns),
                    NmtCommand::ResetCommunication => {
                        // The communication objects return to their
                        // defaults; the drive (its CiA 402 state, a fault
                        // included, its mode and limits) is untouched.
                        let drive = (self.state, self.mode, self.controlword, self.target);
                        let frames = self.reboot(now_ns);
                        (self.state, self.mode, self.controlword, self.target) = drive;
                        return frames;
                    }
                }
                Vec::new()
            }
            Message::Heartbeat { node, .. } if self.consumer.map(|c| c.0) == Some(node.get()) => {
                self.consumer_last_ns = Some(now_ns);
                Vec::new()
            }
            Message::SdoRequest { node } if node == self.node && self.nmt != NmtState::Stopped => {
                let response = match Request::decode(frame.data()) {
                    Ok(request) => self.sdo(request),
                    Err(_) => Response::Abort {
                        index: 0,
                        sub_index: 0,
                        code: 0x0504_0001,
                    },
                };
                match response.encode() {
                    Ok(bytes) => vec![CanFrame::new(
                        canopen::SDO_TX_BASE + u32::from(self.node.get()),
                        &bytes,
                    )
                    .expect("an 8-byte SDO response")],
                    Err(_) => Vec::new(),
                }
            }
            Message::Sync { .. } if self.nmt == NmtState::Operational => self.on_sync(now_ns),
            _ => Vec::new(),
        }
    }

    fn poll_inner(&mut self, now_ns: u64) -> Vec<CanFrame> {
        let mut out = Vec::new();
        if !self.booted {
            out.extend(self.boot(now_ns));
        }
        if self.heartbeat_ms > 0 {
            let period = u64::from(self.heartbeat_ms) * 1_000_000;
            let due = *self.next_heartbeat_ns.get_or_insert(now_ns);
            if now_ns >= due {
                out.push(canopen::heartbeat(self.node, self.nmt));
                self.next_heartbeat_ns = Some(due + period * ((now_ns - due) / period + 1));
            }
        }
        if let (Some((_, ms)), Some(last)) = (self.consumer, self.consumer_last_ns) {
            if now_ns > last + u64::from(ms) * 1_000_000 {
                self.fault(canopen::EMCY_HEARTBEAT);
                self.consumer_last_ns = None;
            }
        }
        if let (true, Some(last)) = (self.rpdo_timeout_ms > 0, self.rpdo_last_ns) {
            if self.nmt == NmtState::Operational
                && now_ns > last + u64::from(self.rpdo_timeout_ms) * 1_000_000
            {
                self.fault(canopen::EMCY_RPDO_TIMEOUT);
                self.rpdo_last_ns = None;
            }
        }
        for code in self.emcy_pending.drain(..) {
            // Error register 0x01 (generic error) with a fault, 0x00 with
            // the error reset.
            let register = if code == 0 { 0x00 } else { 0x01 };
            out.push(canopen::emcy(self.node, code, register, [0; 5]));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::can::candump::parse_frame;

    fn f(text: &str) -> CanFrame {
        parse_frame(text).unwrap()
    }

    fn rpdo(cw: u16, target: i32) -> CanFrame {
        let mut d = cw.to_le_bytes().to_vec();
        d.extend_from_slice(&target.to_le_bytes());
        CanFrame::new(0x202, &d).unwrap()
    }

    fn drive() -> Cia402Drive {
        let mut d = Cia402Drive::new(NodeId::new(2).unwrap(), 10_000, 1e6);
        assert_eq!(d.poll(0), vec![f("702#00")], "boot-up message");
        d
    }

    fn step(d: &mut Cia402Drive, cw: u16, target: i32, t: u64) -> Vec<CanFrame> {
        d.on_frame(&rpdo(cw, target), t);
        d.on_frame(&f("080#"), t + 1_000_000)
    }

    #[test]
    fn the_standard_bring_up_enables_and_moves_within_the_limits() {
        let mut d = drive();
        // SDO in pre-operational: modes of operation = 8 (python canopen's
        // expedited 1-byte download 0x2F).
        let r = d.on_frame(&f("602#2F60600008000000"), 0);
        assert_eq!(r, vec![f("582#6060600000000000")]);
        // No PDOs before NMT start.
        assert!(step(&mut d, 0x06, 0, 1_000_000).is_empty());
        d.on_frame(&f("000#0102"), 2_000_000);
        assert_eq!(d.nmt(), NmtState::Operational);
        let mut t = 10_000_000;
        for cw in [0x06, 0x07, 0x0f] {
            step(&mut d, cw, 0, t);
            t += 10_000_000;
        }
        assert_eq!(d.state(), State::OperationEnabled);
        let out = step(&mut d, 0x0f, 50_000, t);
        assert_eq!(out.len(), 1);
        let sw = u16::from_le_bytes([out[0].data()[0], out[0].data()[1]]);
        assert_eq!(State::from_statusword(sw), Some(State::OperationEnabled));
        for _ in 0..100 {
            t += 10_000_000;
            step(&mut d, 0x0f, 50_000, t);
        }
        assert_eq!(d.position(), 10_000, "held at its own software limit");
    }

    /// Found by the random-frame test (tests/tests/can_random_frames.rs):
    /// a minimum limit written above the maximum panicked the drive.
    #[test]
    fn crossed_software_limits_are_refused_by_sdo() {
        let mut d = drive();
        // 0x607D:1 = 20000 (above the maximum of 10000): abort 0x06090036.
        let r = d.on_frame(&f("602#237D6001204E0000"), 0);
        assert_eq!(r, vec![f("582#807D600136000906")]);
        // 0x607D:2 = -20000 (below the minimum of -10000): refused too.
        let r = d.on_frame(&f("602#237D6002E0B1FFFF"), 0);
        assert_eq!(r, vec![f("582#807D600236000906")]);
        assert_eq!(d.limits(), (-10_000, 10_000));
        assert_eq!(d.setpoint(), 0);
    }

    #[test]
    fn a_skipped_step_gives_no_motion() {
        let mut d = drive();
        d.on_frame(&f("602#2F60600008000000"), 0);
        d.on_frame(&f("000#0102"), 0);
        for i in 0..10 {
            step(&mut d, 0x0f, 5_000, 10_000_000 * (i + 1));
        }
        assert_eq!(d.state(), State::SwitchOnDisabled);
        assert_eq!(d.position(), 0);
    }

    #[test]
    fn lost_heartbeat_and_rpdo_timeout_fault_the_drive_with_emcy() {
        let mut d = drive();
        d.on_frame(&f("602#23161001C8007F00"), 0); // 0x1016:1 = node 0x7F, 200 ms
        d.on_frame(&f("602#2B00140564000000"), 0); // 0x1400:5 = 100 ms
        d.on_frame(&f("602#2F60600008000000"), 0);
        d.on_frame(&f("000#0102"), 0);
        d.on_frame(&f("77F#05"), 1_000_000);
        let mut t = 10_000_000;
        for cw in [0x06, 0x07, 0x0f] {
            step(&mut d, cw, 0, t);
            d.on_frame(&f("77F#05"), t);
            t += 10_000_000;
        }
        assert_eq!(d.state(), State::OperationEnabled);
        // The master goes quiet: first the RPDO timeout (100 ms) fires.
        let out = d.poll(t + 150_000_000);
        assert_eq!(out, vec![f("082#5082010000000000")]);
        assert_eq!(d.state(), State::Fault);
        // Nothing re-enables without a fault reset (rising edge of bit 7).
        step(&mut d, 0x0f, 0, t + 200_000_000);
        assert_eq!(d.state(), State::Fault);
        step(&mut d, 0x80, 0, t + 210_000_000);
        assert_eq!(d.state(), State::SwitchOnDisabled);
        // Unknown objects are refused with 0x06020000.
        let r = d.on_frame(&f("602#4000200000000000"), t);
        assert_eq!(r, vec![f("582#8000200000000206")]);
    }

    #[test]
    fn a_remapped_rpdo_is_read_by_its_new_mapping_and_a_short_one_is_refused() {
        let mut d = drive();
        // RPDO1 = target position, then controlword, on COB-ID 0x302.
        for sdo in [
            "602#2300140102020080", // 0x1400:1 = 0x80000202 (invalid)
            "602#2F00160000000000", // 0x1600:0 = 0
            "602#230016012000 7A60",
            "602#2300160210004060",
            "602#2F00160002000000", // 0x1600:0 = 2
            "602#2300140102030000", // 0x1400:1 = 0x302
            "602#2F60600008000000",
        ] {
            let r = d.on_frame(&f(&sdo.replace(' ', "")), 0);
            assert_eq!(r[0].data()[0], 0x60, "{sdo}: {r:?}");
        }
        d.on_frame(&f("000#0102"), 0);
        let remapped = |cw: u16, target: i32| {
            let mut data = target.to_le_bytes().to_vec();
            data.extend_from_slice(&cw.to_le_bytes());
            CanFrame::new(0x302, &data).unwrap()
        };
        let mut t = 10_000_000;
        for cw in [0x06, 0x07, 0x0f] {
            d.on_frame(&remapped(cw, 0), t);
            d.on_frame(&f("080#"), t + 1);
            t += 10_000_000;
        }
        assert_eq!(d.state(), State::OperationEnabled);
        // The old COB-ID means nothing now.
        step(&mut d, 0x0f, 9_000, t);
        assert_eq!(d.setpoint(), 0);
        d.on_frame(&remapped(0x0f, 7_000), t);
        d.on_frame(&f("080#"), t + 1);
        assert_eq!(d.setpoint(), 7_000);
        // Three bytes: not processed, EMCY 0x8210.
        let r = d.on_frame(&CanFrame::new(0x302, &[1, 2, 3]).unwrap(), t);
        assert_eq!(r, vec![f("082#1082110000000000")]);
        assert_eq!(d.setpoint(), 7_000);
    }
}
