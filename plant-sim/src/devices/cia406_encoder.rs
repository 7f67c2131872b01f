//! An emulated CiA 406 rotary encoder (the twist angle) or a position node
//! (the hoist's rope length): position value 0x6004 in TPDO1 on every SYNC
//! once Operational, heartbeat at 0x1017's period, SDO for 0x6004 and
//! 0x1017. The position it reports is set from outside (the plant's
//! physics), and can be frozen to inject a fault.

use protocol::can::canopen::{self, Message, NmtCommand, NmtState, NodeId};
use protocol::can::sdo::{Request, Response};
use protocol::can::CanFrame;

use super::BusDevice;

/// The emulated encoder.
#[derive(Debug, Clone)]
pub struct PositionNode {
    node: NodeId,
    nmt: NmtState,
    booted: bool,
    position: u32,
    frozen: bool,
    silent: bool,
    heartbeat_ms: u16,
    next_heartbeat_ns: Option<u64>,
}

impl PositionNode {
    /// A node reporting `position` counts.
    pub fn new(node: NodeId, position: u32) -> Self {
        PositionNode {
            node,
            nmt: NmtState::BootUp,
            booted: false,
            position,
            frozen: false,
            silent: false,
            heartbeat_ms: 0,
            next_heartbeat_ns: None,
        }
    }

    /// Sets the measured position (ignored while frozen).
    pub fn set_position(&mut self, counts: u32) {
        if !self.frozen {
            self.position = counts;
        }
    }

    /// Fault injection: the value stops changing.
    pub fn freeze(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    /// Fault injection: the node stops sending anything.
    pub fn silence(&mut self, silent: bool) {
        self.silent = silent;
    }
}

impl PositionNode {
    /// A reset of the node (NMT reset, or a power glitch): its boot-up
    /// message, pre-operational, its heartbeat back to the default of 0. A
    /// silent node reboots silently (its boot-up is not heard).
    pub fn reboot(&mut self) -> Vec<CanFrame> {
        self.heartbeat_ms = 0;
        self.next_heartbeat_ns = None;
        self.nmt = NmtState::PreOperational;
        if self.silent {
            return Vec::new();
        }
        vec![canopen::heartbeat(self.node, NmtState::BootUp)]
    }
}

impl BusDevice for PositionNode {
    fn on_frame(&mut self, frame: &CanFrame, _now_ns: u64) -> Vec<CanFrame> {
        if !self.booted || self.silent {
            return Vec::new();
        }
        match Message::decode(frame) {
            Ok(Message::Nmt { command, node }) if node.is_none() || node == Some(self.node) => {
                self.nmt = match command {
                    NmtCommand::Start => NmtState::Operational,
                    NmtCommand::Stop => NmtState::Stopped,
                    NmtCommand::PreOperational => NmtState::PreOperational,
                    NmtCommand::ResetNode | NmtCommand::ResetCommunication => {
                        return self.reboot();
                    }
                };
                Vec::new()
            }
            Ok(Message::Sync { .. }) if self.nmt == NmtState::Operational => {
                let cob = canopen::tpdo_cob(1, self.node).expect("TPDO1 exists");
                vec![CanFrame::new(cob, &self.position.to_le_bytes()).expect("a 4-byte TPDO")]
            }
            Ok(Message::SdoRequest { node })
                if node == self.node && self.nmt != NmtState::Stopped =>
            {
                let response = match Request::decode(frame.data()) {
                    // Device type: CiA 406, single-turn absolute encoder.
                    Ok(Request::InitiateUpload {
                        index: 0x1000,
                        sub_index: 0,
                    }) => Response::InitiateUpload {
                        index: 0x1000,
                        sub_index: 0,
                        expedited: Some(0x0001_0196u32.to_le_bytes().to_vec()),
                        size: Some(4),
                    },
                    Ok(Request::InitiateUpload {
                        index: 0x6004,
                        sub_index: 0,
                    }) => Response::InitiateUpload {
                        index: 0x6004,
                        sub_index: 0,
                        expedited: Some(self.position.to_le_bytes().to_vec()),
                        size: Some(4),
                    },
                    Ok(Request::InitiateDownload {
                        index: 0x1017,
                        sub_index: 0,
                        expedited: Some(d),
                        ..
                    }) => {
                        let mut b = [0u8; 2];
                        b[..d.len().min(2)].copy_from_slice(&d[..d.len().min(2)]);
                        self.heartbeat_ms = u16::from_le_bytes(b);
                        self.next_heartbeat_ns = None;
                        Response::InitiateDownload {
                            index: 0x1017,
                            sub_index: 0,
                        }
                    }
                    Ok(Request::InitiateUpload { index, sub_index })
                    | Ok(Request::InitiateDownload {
                        index, sub_index, ..
                    }) => Response::Abort {
                        index,
                        sub_index,
                        code: 0x0602_0000,
                    },
                    _ => Response::Abort {
                        index: 0,
                        sub_index: 0,
                        code: 0x0504_0001,
                    },
                };
                response
                    .encode()
                    .ok()
                    .and_then(|b| {
                        CanFrame::new(canopen::SDO_TX_BASE + u32::from(self.node.get()), &b).ok()
                    })
                    .into_iter()
                    .collect()
            }
            _ => Vec::new(),
        }
    }

    fn poll(&mut self, now_ns: u64) -> Vec<CanFrame> {
        if self.silent {
            return Vec::new();
        }
        if !self.booted {
            self.booted = true;
            self.nmt = NmtState::PreOperational;
            return vec![canopen::heartbeat(self.node, NmtState::BootUp)];
        }
        if self.heartbeat_ms > 0 {
            let period = u64::from(self.heartbeat_ms) * 1_000_000;
            let due = *self.next_heartbeat_ns.get_or_insert(now_ns);
            if now_ns >= due {
                self.next_heartbeat_ns = Some(due + period * ((now_ns - due) / period + 1));
                return vec![canopen::heartbeat(self.node, self.nmt)];
            }
        }
        Vec::new()
    }

    fn next_poll_ns(&self) -> Option<u64> {
        if !self.booted {
            return Some(0);
        }
        (self.heartbeat_ms > 0 && !self.silent).then(|| self.next_heartbeat_ns.unwrap_or(0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::can::candump::parse_frame;

    #[test]
    fn reports_on_sync_when_operational_and_can_freeze_or_fall_silent() {
        let mut e = PositionNode::new(NodeId::new(5).unwrap(), 8000);
        assert_eq!(e.poll(0), vec![parse_frame("705#00").unwrap()]);
        let sync = parse_frame("080#").unwrap();
        assert!(e.on_frame(&sync, 0).is_empty(), "no PDO before NMT start");
        e.on_frame(&parse_frame("000#0105").unwrap(), 0);
        assert_eq!(
            e.on_frame(&sync, 0),
            vec![parse_frame("185#401F0000").unwrap()]
        );
        e.set_position(8100);
        e.freeze(true);
        e.set_position(9000);
        assert_eq!(
            e.on_frame(&sync, 0),
            vec![parse_frame("185#A41F0000").unwrap()]
        );
        e.silence(true);
        assert!(e.on_frame(&sync, 0).is_empty());
    }
}
