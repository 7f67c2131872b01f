//! An emulated CiA 402 servo drive in cyclic synchronous position mode, as
//! strict as a real one:
//!
//! - NMT: boot-up message, then Pre-operational; PDOs only in Operational,
//!   no SDO in Stopped; reset node / communication reboots it;
//! - heartbeat producer at the period of 0x1017;
//! - SDO server (expedited) for the objects a master configures: 0x1016:1
//!   consumer heartbeat, 0x1017, 0x1400:5 RPDO event timer (the RPDO
//!   timeout), 0x6040/0x6041, 0x6060/0x6061 modes, 0x6064 position actual,
//!   0x607A target, 0x607D:1/2 software limits; anything else is refused
//!   with abort 0x06020000 (object does not exist);
//! - RPDO1 = controlword 0x6040 + target position 0x607A, taken on the next
//!   SYNC; TPDO1 = statusword 0x6041 + position actual 0x6064, sent on every
//!   SYNC;
//! - the CiA 402 state machine of protocol's table: a master that skips a
//!   step (0x0F straight from Switch on disabled) gets no transition and no
//!   motion; a fault needs a rising edge of controlword bit 7;
//! - it moves only in Operation enabled and mode 8 (CSP), towards the
//!   target clamped to its own software limits whatever it is told, at its
//!   speed limit;
//! - consumer heartbeat (0x1016) and RPDO timeout (0x1400:5) fault the
//!   drive with EMCY 0x8130 / 0x8250.

use protocol::can::canopen::{self, Message, NmtCommand, NmtState, NodeId};
use protocol::can::cia402::{self, Command, State};
use protocol::can::sdo::{Request, Response};
use protocol::can::CanFrame;

use super::BusDevice;

/// Object does not exist in the object dictionary.
const ABORT_NO_OBJECT: u32 = 0x0602_0000;
/// Attempt to write a read-only object.
const ABORT_READ_ONLY: u32 = 0x0601_0002;
/// Data cannot be transferred in the present device state.
const ABORT_STATE: u32 = 0x0800_0022;

/// The emulated drive.
#[derive(Debug, Clone)]
pub struct Cia402Drive {
    node: NodeId,
    nmt: NmtState,
    booted: bool,
    state: State,
    mode: i8,
    controlword: u16,
    pending: Option<(u16, i32)>,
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
            pending: None,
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
        }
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

    /// The setpoint the drive is moving to (after its limits).
    pub fn setpoint(&self) -> i32 {
        self.target.clamp(self.limits.0, self.limits.1)
    }

    fn statusword(&self) -> u16 {
        // Bit 9 "remote": the drive is controlled over the bus.
        self.state.statusword() | 0x0200
    }

    fn fault(&mut self, code: u16) {
        if self.state != State::Fault {
            self.state = State::Fault;
            self.emcy_pending.push(code);
        }
    }

    fn reboot(&mut self, now_ns: u64) -> Vec<CanFrame> {
        let keep = (self.node, self.limits, self.speed_counts_per_s, self.actual);
        *self = Cia402Drive::new(keep.0, keep.1 .1, keep.2);
        self.actual = keep.3;
        self.boot(now_ns)
    }

    fn boot(&mut self, now_ns: u64) -> Vec<CanFrame> {
        self.booted = true;
        self.nmt = NmtState::PreOperational;
        let _ = now_ns;
        vec![canopen::heartbeat(self.node, NmtState::BootUp)]
    }

    fn sdo(&mut self, request: Request) -> Response {
        let abort = |index, sub_index, code| Response::Abort {
            index,
            sub_index,
            code,
        };
        match request {
            Request::InitiateUpload { index, sub_index } => {
                let value: Option<Vec<u8>> = match (index, sub_index) {
                    (0x1017, 0) => Some(self.heartbeat_ms.to_le_bytes().to_vec()),
                    (0x1016, 1) => Some(
                        self.consumer
                            .map_or(0u32, |(n, ms)| (u32::from(n) << 16) | u32::from(ms))
                            .to_le_bytes()
                            .to_vec(),
                    ),
                    (0x1400, 5) => Some(self.rpdo_timeout_ms.to_le_bytes().to_vec()),
                    (0x6040, 0) => Some(self.controlword.to_le_bytes().to_vec()),
                    (0x6041, 0) => Some(self.statusword().to_le_bytes().to_vec()),
                    (0x6060 | 0x6061, 0) => Some(vec![self.mode as u8]),
                    (0x6064, 0) => Some(self.actual.to_le_bytes().to_vec()),
                    (0x607a, 0) => Some(self.target.to_le_bytes().to_vec()),
                    (0x607d, 1) => Some(self.limits.0.to_le_bytes().to_vec()),
                    (0x607d, 2) => Some(self.limits.1.to_le_bytes().to_vec()),
                    _ => None,
                };
                match value {
                    Some(v) => Response::InitiateUpload {
                        index,
                        sub_index,
                        size: Some(v.len() as u32),
                        expedited: Some(v),
                    },
                    None => abort(index, sub_index, ABORT_NO_OBJECT),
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
                let u32v = u32::from_le_bytes(word);
                let ok = match (index, sub_index) {
                    (0x1017, 0) => {
                        self.heartbeat_ms = u32v as u16;
                        self.next_heartbeat_ns = None;
                        true
                    }
                    (0x1016, 1) => {
                        let (node, ms) = ((u32v >> 16) as u8, u32v as u16);
                        self.consumer = (ms > 0).then_some((node, ms));
                        self.consumer_last_ns = None;
                        true
                    }
                    (0x1400, 5) => {
                        self.rpdo_timeout_ms = u32v as u16;
                        true
                    }
                    (0x6060, 0) => {
                        self.mode = u32v as u8 as i8;
                        true
                    }
                    (0x607a, 0) => {
                        self.target = u32v as i32;
                        true
                    }
                    (0x607d, 1) => {
                        self.limits.0 = u32v as i32;
                        true
                    }
                    (0x607d, 2) => {
                        self.limits.1 = u32v as i32;
                        true
                    }
                    (0x6041 | 0x6061 | 0x6064, 0) => {
                        return abort(index, sub_index, ABORT_READ_ONLY)
                    }
                    _ => false,
                };
                if ok {
                    Response::InitiateDownload { index, sub_index }
                } else {
                    abort(index, sub_index, ABORT_NO_OBJECT)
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

    fn on_sync(&mut self, now_ns: u64) -> Vec<CanFrame> {
        let dt = self
            .last_sync_ns
            .map_or(0.0, |t| (now_ns.saturating_sub(t)) as f64 * 1e-9);
        self.last_sync_ns = Some(now_ns);
        if let Some((cw, target)) = self.pending.take() {
            let rising_reset = cw & 0x80 != 0 && self.controlword & 0x80 == 0;
            if let Some(command) = Command::from_controlword(cw) {
                let command_ok = command != Command::FaultReset || rising_reset;
                if command_ok {
                    if let Some(next) = cia402::transition(self.state, command) {
                        self.state = next;
                    }
                }
            }
            self.controlword = cw;
            self.target = target;
        }
        if self.state.is_enabled() && self.mode == cia402::MODE_CYCLIC_SYNCHRONOUS_POSITION {
            let step = (self.speed_counts_per_s * dt).round() as i64;
            let error = i64::from(self.setpoint()) - i64::from(self.actual);
            self.actual += error.clamp(-step, step) as i32;
        }
        let mut data = self.statusword().to_le_bytes().to_vec();
        data.extend_from_slice(&self.actual.to_le_bytes());
        let cob = canopen::tpdo_cob(1, self.node).expect("TPDO1 exists");
        vec![CanFrame::new(cob, &data).expect("a 6-byte TPDO")]
    }
}

impl BusDevice for Cia402Drive {
    fn on_frame(&mut self, frame: &CanFrame, now_ns: u64) -> Vec<CanFrame> {
        if !self.booted {
            return Vec::new();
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
                    NmtCommand::ResetNode | NmtCommand::ResetCommunication => {
                        return self.reboot(now_ns)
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
            Message::Rpdo { number: 1, node }
                if node == self.node && self.nmt == NmtState::Operational =>
            {
                if let [c0, c1, t0, t1, t2, t3] = *frame.data() {
                    self.pending = Some((
                        u16::from_le_bytes([c0, c1]),
                        i32::from_le_bytes([t0, t1, t2, t3]),
                    ));
                    self.rpdo_last_ns = Some(now_ns);
                }
                Vec::new()
            }
            Message::Sync { .. } if self.nmt == NmtState::Operational => self.on_sync(now_ns),
            _ => Vec::new(),
        }
    }

    fn poll(&mut self, now_ns: u64) -> Vec<CanFrame> {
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
            out.push(canopen::emcy(self.node, code, 0x01, [0; 5]));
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
        next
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
}
