//! CiA 301 services as frames: NMT, SYNC, EMCY, heartbeat, and PDO mapping
//! (COB-IDs and layouts of CANopenNode `301/CO_driver.h`, as tabulated in
//! ../shared/notes/canopen.md section 3.1).

use thiserror::Error;

use super::frame::{CanFrame, FrameError};

/// COB-ID of NMT commands.
pub const NMT_COB: u32 = 0x000;
/// COB-ID of SYNC.
pub const SYNC_COB: u32 = 0x080;
/// Base COB-ID of EMCY (plus node id).
pub const EMCY_BASE: u32 = 0x080;
/// Base COB-IDs of TPDO1..4 (plus node id).
pub const TPDO_BASE: [u32; 4] = [0x180, 0x280, 0x380, 0x480];
/// Base COB-IDs of RPDO1..4 (plus node id).
pub const RPDO_BASE: [u32; 4] = [0x200, 0x300, 0x400, 0x500];
/// Base COB-ID of SDO responses, server -> client (plus node id).
pub const SDO_TX_BASE: u32 = 0x580;
/// Base COB-ID of SDO requests, client -> server (plus node id).
pub const SDO_RX_BASE: u32 = 0x600;
/// Base COB-ID of heartbeats (plus node id).
pub const HEARTBEAT_BASE: u32 = 0x700;

/// EMCY error code: heartbeat / life guard error.
pub const EMCY_HEARTBEAT: u16 = 0x8130;
/// EMCY error code: RPDO timeout.
pub const EMCY_RPDO_TIMEOUT: u16 = 0x8250;

/// A CANopen node id, 1..=127.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(u8);

impl NodeId {
    /// A node id, if it is in 1..=127.
    pub fn new(id: u8) -> Option<Self> {
        (1..=127).contains(&id).then_some(NodeId(id))
    }

    /// The raw id.
    pub fn get(self) -> u8 {
        self.0
    }

    fn cob(self, base: u32) -> u32 {
        base + u32::from(self.0)
    }
}

/// An NMT command (CiA 301; CANopenNode `CO_NMT_command_t`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum NmtCommand {
    /// Enter Operational.
    Start = 0x01,
    /// Enter Stopped.
    Stop = 0x02,
    /// Enter Pre-operational.
    PreOperational = 0x80,
    /// Reset the application.
    ResetNode = 0x81,
    /// Reset communication.
    ResetCommunication = 0x82,
}

/// An NMT state as a heartbeat reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum NmtState {
    /// The boot-up message.
    BootUp = 0x00,
    /// Stopped.
    Stopped = 0x04,
    /// Operational.
    Operational = 0x05,
    /// Pre-operational.
    PreOperational = 0x7f,
}

/// A decoded CANopen message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    /// NMT command to one node or (None) to all.
    Nmt {
        /// The command.
        command: NmtCommand,
        /// The addressee; `None` for all nodes.
        node: Option<NodeId>,
    },
    /// SYNC, with its counter when 0x1019 enables one.
    Sync {
        /// The counter byte.
        counter: Option<u8>,
    },
    /// An emergency.
    Emcy {
        /// The producer.
        node: NodeId,
        /// Error code (0x0000: reset / no error).
        error_code: u16,
        /// Error register 0x1001.
        error_register: u8,
        /// Manufacturer-specific bytes.
        manufacturer: [u8; 5],
    },
    /// A heartbeat (or the boot-up message).
    Heartbeat {
        /// The producer.
        node: NodeId,
        /// Its state.
        state: NmtState,
    },
    /// A transmit PDO (1..=4) of a node.
    Tpdo {
        /// 1..=4.
        number: u8,
        /// The producer.
        node: NodeId,
    },
    /// A receive PDO (1..=4) of a node.
    Rpdo {
        /// 1..=4.
        number: u8,
        /// The consumer.
        node: NodeId,
    },
    /// An SDO request to a node's server.
    SdoRequest {
        /// The server.
        node: NodeId,
    },
    /// An SDO response from a node's server.
    SdoResponse {
        /// The server.
        node: NodeId,
    },
}

/// Why a frame is not the CANopen message its COB-ID says.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CanOpenError {
    /// Extended, remote or error frames are not CANopen messages here.
    #[error("not a CANopen frame (extended, remote or error frame)")]
    NotCanOpen,
    /// The COB-ID is not one of the predefined connection set.
    #[error("COB-ID {0:#05x} is not a predefined CANopen COB-ID")]
    UnknownCobId(u32),
    /// Wrong data length for the service.
    #[error("{service} frame with {len} bytes")]
    Length {
        /// The service.
        service: &'static str,
        /// The bytes received.
        len: usize,
    },
    /// A field has a value the service does not define.
    #[error("{service}: undefined value {value:#04x}")]
    Value {
        /// The service.
        service: &'static str,
        /// The value.
        value: u8,
    },
    /// The frame cannot be built.
    #[error(transparent)]
    Frame(#[from] FrameError),
}

impl Message {
    /// Decodes a frame of the predefined connection set. PDO and SDO
    /// payloads are classified only; their codecs are [`PdoMapping`] and
    /// [`crate::can::sdo`].
    pub fn decode(frame: &CanFrame) -> Result<Message, CanOpenError> {
        if frame.is_extended() || frame.is_remote() || frame.is_error() {
            return Err(CanOpenError::NotCanOpen);
        }
        let id = frame.id();
        let data = frame.data();
        let node = |base: u32| NodeId::new((id - base) as u8).ok_or(CanOpenError::UnknownCobId(id));
        let function = id & 0x780;
        Ok(match (function, id & 0x7f) {
            (0x000, 0) => {
                let [command, target] = data else {
                    return Err(CanOpenError::Length {
                        service: "NMT",
                        len: data.len(),
                    });
                };
                let command = match command {
                    0x01 => NmtCommand::Start,
                    0x02 => NmtCommand::Stop,
                    0x80 => NmtCommand::PreOperational,
                    0x81 => NmtCommand::ResetNode,
                    0x82 => NmtCommand::ResetCommunication,
                    v => {
                        return Err(CanOpenError::Value {
                            service: "NMT",
                            value: *v,
                        })
                    }
                };
                let node = match target {
                    0 => None,
                    n => Some(NodeId::new(*n).ok_or(CanOpenError::Value {
                        service: "NMT node",
                        value: *n,
                    })?),
                };
                Message::Nmt { command, node }
            }
            (0x080, 0) => match data {
                [] => Message::Sync { counter: None },
                [c] => Message::Sync { counter: Some(*c) },
                _ => {
                    return Err(CanOpenError::Length {
                        service: "SYNC",
                        len: data.len(),
                    })
                }
            },
            (0x080, _) => {
                let &[lo, hi, register, m0, m1, m2, m3, m4] = data else {
                    return Err(CanOpenError::Length {
                        service: "EMCY",
                        len: data.len(),
                    });
                };
                Message::Emcy {
                    node: node(EMCY_BASE)?,
                    error_code: u16::from_le_bytes([lo, hi]),
                    error_register: register,
                    manufacturer: [m0, m1, m2, m3, m4],
                }
            }
            (0x700, n) if n != 0 => {
                let [state] = data else {
                    return Err(CanOpenError::Length {
                        service: "heartbeat",
                        len: data.len(),
                    });
                };
                let state = match state {
                    0x00 => NmtState::BootUp,
                    0x04 => NmtState::Stopped,
                    0x05 => NmtState::Operational,
                    0x7f => NmtState::PreOperational,
                    v => {
                        return Err(CanOpenError::Value {
                            service: "heartbeat",
                            value: *v,
                        })
                    }
                };
                Message::Heartbeat {
                    node: node(HEARTBEAT_BASE)?,
                    state,
                }
            }
            (0x580, n) if n != 0 => Message::SdoResponse {
                node: node(SDO_TX_BASE)?,
            },
            (0x600, n) if n != 0 => Message::SdoRequest {
                node: node(SDO_RX_BASE)?,
            },
            (f, n) if n != 0 => {
                if let Some(i) = TPDO_BASE.iter().position(|b| *b == f) {
                    Message::Tpdo {
                        number: i as u8 + 1,
                        node: node(f)?,
                    }
                } else if let Some(i) = RPDO_BASE.iter().position(|b| *b == f) {
                    Message::Rpdo {
                        number: i as u8 + 1,
                        node: node(f)?,
                    }
                } else {
                    return Err(CanOpenError::UnknownCobId(id));
                }
            }
            _ => return Err(CanOpenError::UnknownCobId(id)),
        })
    }
}

/// An NMT command frame.
pub fn nmt(command: NmtCommand, node: Option<NodeId>) -> CanFrame {
    CanFrame::new(NMT_COB, &[command as u8, node.map_or(0, NodeId::get)]).expect("valid NMT frame")
}

/// A SYNC frame.
pub fn sync(counter: Option<u8>) -> CanFrame {
    match counter {
        Some(c) => CanFrame::new(SYNC_COB, &[c]),
        None => CanFrame::new(SYNC_COB, &[]),
    }
    .expect("valid SYNC frame")
}

/// A heartbeat frame.
pub fn heartbeat(node: NodeId, state: NmtState) -> CanFrame {
    CanFrame::new(node.cob(HEARTBEAT_BASE), &[state as u8]).expect("valid heartbeat frame")
}

/// An EMCY frame.
pub fn emcy(node: NodeId, error_code: u16, error_register: u8, manufacturer: [u8; 5]) -> CanFrame {
    let [lo, hi] = error_code.to_le_bytes();
    let [m0, m1, m2, m3, m4] = manufacturer;
    CanFrame::new(
        node.cob(EMCY_BASE),
        &[lo, hi, error_register, m0, m1, m2, m3, m4],
    )
    .expect("valid EMCY frame")
}

/// The COB-ID of TPDO `number` (1..=4) of a node.
pub fn tpdo_cob(number: u8, node: NodeId) -> Option<u32> {
    TPDO_BASE
        .get(usize::from(number).checked_sub(1)?)
        .map(|b| node.cob(*b))
}

/// The COB-ID of RPDO `number` (1..=4) of a node.
pub fn rpdo_cob(number: u8, node: NodeId) -> Option<u32> {
    RPDO_BASE
        .get(usize::from(number).checked_sub(1)?)
        .map(|b| node.cob(*b))
}

/// One PDO mapping entry, `0xIIIISSLL` (index, sub-index, length in bits).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct MappedObject {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub_index: u8,
    /// Length in bits: 8, 16, 24 or 32 here.
    pub bits: u8,
}

impl MappedObject {
    /// From the 32-bit mapping entry of objects 0x1600.. / 0x1A00...
    pub fn from_entry(entry: u32) -> Self {
        MappedObject {
            index: (entry >> 16) as u16,
            sub_index: (entry >> 8) as u8,
            bits: entry as u8,
        }
    }

    /// The 32-bit mapping entry.
    pub fn entry(&self) -> u32 {
        (u32::from(self.index) << 16) | (u32::from(self.sub_index) << 8) | u32::from(self.bits)
    }
}

/// Why values do not fit a mapping.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum PdoError {
    /// The mapped objects exceed 64 bits, or one is not whole bytes.
    #[error("mapping of {0} bits does not fit a PDO in whole bytes")]
    BadMapping(u32),
    /// Wrong number of values or of bytes for the mapping.
    #[error("expected {expected} {what}, got {got}")]
    Shape {
        /// Values or bytes.
        what: &'static str,
        /// Expected count.
        expected: usize,
        /// Received count.
        got: usize,
    },
}

/// A PDO's mapping: the objects in order, packed little-endian.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PdoMapping {
    objects: Vec<MappedObject>,
}

impl PdoMapping {
    /// A mapping of at most 64 bits of whole-byte objects.
    pub fn new(objects: Vec<MappedObject>) -> Result<Self, PdoError> {
        let bits: u32 = objects.iter().map(|o| u32::from(o.bits)).sum();
        if bits > 64
            || objects
                .iter()
                .any(|o| o.bits == 0 || o.bits % 8 != 0 || o.bits > 32)
        {
            return Err(PdoError::BadMapping(bits));
        }
        Ok(PdoMapping { objects })
    }

    /// The mapped objects.
    pub fn objects(&self) -> &[MappedObject] {
        &self.objects
    }

    /// Bytes of the PDO.
    pub fn len(&self) -> usize {
        self.objects.iter().map(|o| usize::from(o.bits / 8)).sum()
    }

    /// Whether nothing is mapped.
    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }

    /// Packs raw values (the low bits of each, little-endian) in order.
    pub fn pack(&self, values: &[u32]) -> Result<Vec<u8>, PdoError> {
        if values.len() != self.objects.len() {
            return Err(PdoError::Shape {
                what: "values",
                expected: self.objects.len(),
                got: values.len(),
            });
        }
        let mut out = Vec::with_capacity(self.len());
        for (o, v) in self.objects.iter().zip(values) {
            out.extend_from_slice(&v.to_le_bytes()[..usize::from(o.bits / 8)]);
        }
        Ok(out)
    }

    /// Unpacks raw values (zero-extended) from a PDO's bytes.
    pub fn unpack(&self, data: &[u8]) -> Result<Vec<u32>, PdoError> {
        if data.len() != self.len() {
            return Err(PdoError::Shape {
                what: "bytes",
                expected: self.len(),
                got: data.len(),
            });
        }
        let mut at = 0;
        Ok(self
            .objects
            .iter()
            .map(|o| {
                let n = usize::from(o.bits / 8);
                let mut b = [0u8; 4];
                b[..n].copy_from_slice(&data[at..at + n]);
                at += n;
                u32::from_le_bytes(b)
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::candump::{format_frame, parse_frame};

    fn node(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    /// `000#0105` = start node 5 (CANopenNode CO_NMT_Heartbeat.c writes
    /// data[0] = command, data[1] = node; notes section 3.1).
    #[test]
    fn nmt_frames() {
        let f = nmt(NmtCommand::Start, Some(node(5)));
        assert_eq!(format_frame(&f), "000#0105");
        assert_eq!(
            Message::decode(&f).unwrap(),
            Message::Nmt {
                command: NmtCommand::Start,
                node: Some(node(5))
            }
        );
        assert_eq!(
            format_frame(&nmt(NmtCommand::ResetCommunication, None)),
            "000#8200"
        );
        assert!(Message::decode(&parse_frame("000#0305").unwrap()).is_err());
        assert!(Message::decode(&parse_frame("000#01").unwrap()).is_err());
    }

    /// Heartbeat states 0x00 / 0x04 / 0x05 / 0x7F at 0x700 + node (CiA 301,
    /// CANopenNode CO_NMT_Heartbeat.h), SYNC at 0x080, EMCY 0x080 + node.
    #[test]
    fn heartbeat_sync_emcy() {
        assert_eq!(
            format_frame(&heartbeat(node(2), NmtState::Operational)),
            "702#05"
        );
        assert_eq!(
            Message::decode(&parse_frame("77F#7F").unwrap()).unwrap(),
            Message::Heartbeat {
                node: node(127),
                state: NmtState::PreOperational
            }
        );
        assert!(Message::decode(&parse_frame("702#06").unwrap()).is_err());
        assert_eq!(format_frame(&sync(None)), "080#");
        assert_eq!(
            Message::decode(&sync(Some(7))).unwrap(),
            Message::Sync { counter: Some(7) }
        );
        let e = emcy(node(2), EMCY_RPDO_TIMEOUT, 0x11, [0; 5]);
        assert_eq!(format_frame(&e), "082#5082110000000000");
        assert!(matches!(
            Message::decode(&e).unwrap(),
            Message::Emcy {
                error_code: 0x8250,
                error_register: 0x11,
                ..
            }
        ));
        assert!(Message::decode(&parse_frame("082#5082").unwrap()).is_err());
    }

    /// ros2_canopen's cia402_slave.eds maps controlword 0x6040 16 bit
    /// (0x60400010); the notes' RPDO1 example `202#0F00A0860100` is cw
    /// 0x000F and target 100000 on node 2.
    #[test]
    fn pdo_mapping_packs_the_notes_example() {
        let rpdo1 = PdoMapping::new(vec![
            MappedObject::from_entry(0x6040_0010),
            MappedObject::from_entry(0x607a_0020),
        ])
        .unwrap();
        assert_eq!(rpdo1.objects()[0].entry(), 0x6040_0010);
        let data = rpdo1.pack(&[0x000f, 100_000]).unwrap();
        let f = CanFrame::new(rpdo_cob(1, node(2)).unwrap(), &data).unwrap();
        assert_eq!(format_frame(&f), "202#0F00A0860100");
        assert_eq!(rpdo1.unpack(&data).unwrap(), vec![0x000f, 100_000]);
        assert_eq!(
            Message::decode(&f).unwrap(),
            Message::Rpdo {
                number: 1,
                node: node(2)
            }
        );
        assert_eq!(
            Message::decode(&parse_frame("181#2702A0860100").unwrap()).unwrap(),
            Message::Tpdo {
                number: 1,
                node: node(1)
            }
        );
        assert!(rpdo1.unpack(&data[..5]).is_err());
        assert!(PdoMapping::new(vec![MappedObject::from_entry(0x6040_0020); 3]).is_err());
    }

    #[test]
    fn unknown_cob_ids_and_node_zero_are_refused() {
        for text in ["700#05", "180#00", "7FF#00", "12345678#00"] {
            assert!(
                Message::decode(&parse_frame(text).unwrap()).is_err(),
                "{text}"
            );
        }
        assert!(NodeId::new(0).is_none() && NodeId::new(128).is_none());
    }
}
