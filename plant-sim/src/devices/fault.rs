//! Fault injection on the emulated crane's bus, on command: what a real
//! crane's CAN side does when a wire breaks, a drive trips, an encoder
//! sticks or the bus is disturbed. Each fault is applied at a SYNC, so a
//! run with a fault schedule repeats exactly.
//!
//! The text form is what `rtg-plant-sim serve-can` takes on its command
//! line (`--inject 300:freeze encoder`) and on its standard input (one
//! fault per line, applied at the next SYNC).

use std::fmt;
use std::str::FromStr;

use protocol::can::CanFrame;

/// A node of the emulated crane.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Node {
    /// Skew drive 1 or 2 (index 0 or 1).
    Drive(usize),
    /// The twist encoder.
    Encoder,
    /// The hoist's position node.
    Hoist,
}

/// One injected fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// The node stops sending anything (heartbeat, PDOs, SDO answers).
    Silence(Node),
    /// A silenced node speaks again.
    Restore(Node),
    /// The node reboots (a power glitch): its boot-up message, then
    /// pre-operational with its defaults (no heartbeat, PDO mappings and
    /// modes as shipped) until a master configures and starts it again.
    Reboot(Node),
    /// The node reboots as [`Fault::Reboot`] and comes back reading this
    /// many counts off the truth: a drive whose incremental sensor lost
    /// its position, an encoder whose preset was lost or that was
    /// replaced.
    RebootShifted(Node, i32),
    /// The node's reading jumps by this many counts while it stays
    /// present (a glitch, a wrap): what the bus does not show as a reboot.
    Shift(Node, i32),
    /// The drive trips (CiA 402 Fault, EMCY 0x5000).
    DriveFault(usize),
    /// The encoder's value stops changing (its PDOs keep coming).
    Freeze,
    /// A frozen encoder follows the angle again.
    Thaw,
    /// An error frame on the bus (a protocol violation: form error).
    BusError,
    /// A burst of frames no correct node sends: wrong lengths on the
    /// encoder's and the drives' TPDOs, an empty heartbeat, a remote frame
    /// on a TPDO, a 29-bit identifier.
    Malformed,
    /// This many 8-byte frames at identifier 0x001, the highest priority a
    /// CANopen node can lose arbitration to: they occupy the bus before
    /// any SYNC or PDO.
    Flood(u32),
}

/// linux/can/error.h: CAN_ERR_PROT (protocol violation) | CAN_ERR_BUSERROR,
/// the class a SocketCAN driver (e.g. flexcan) reports a bus error with;
/// python-can's log reader recognises an error frame only with
/// CAN_ERR_BUSERROR set.
const CAN_ERR_PROT: u32 = 0x0008 | 0x0080;
/// linux/can/error.h: CAN_ERR_PROT_FORM in data[2].
const CAN_ERR_PROT_FORM: u8 = 0x02;

/// Why a fault's text does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown fault {0:?}: expected silence|restore|reboot NODE, reboot NODE shifted COUNTS, shift NODE COUNTS, fault drive1|drive2, freeze|thaw encoder, bus-error, malformed, flood N (NODE: drive1, drive2, encoder, hoist)")]
pub struct FaultParseError(pub String);

impl FromStr for Node {
    type Err = FaultParseError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "drive1" => Node::Drive(0),
            "drive2" => Node::Drive(1),
            "encoder" => Node::Encoder,
            "hoist" => Node::Hoist,
            _ => return Err(FaultParseError(s.to_owned())),
        })
    }
}

impl fmt::Display for Node {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Node::Drive(i) => write!(f, "drive{}", i + 1),
            Node::Encoder => f.write_str("encoder"),
            Node::Hoist => f.write_str("hoist"),
        }
    }
}

impl FromStr for Fault {
    type Err = FaultParseError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || FaultParseError(s.to_owned());
        let words: Vec<&str> = s.split_whitespace().collect();
        Ok(match words.as_slice() {
            ["silence", node] => Fault::Silence(node.parse().map_err(|_| bad())?),
            ["restore", node] => Fault::Restore(node.parse().map_err(|_| bad())?),
            ["reboot", node] => Fault::Reboot(node.parse().map_err(|_| bad())?),
            ["reboot", node, "shifted", by] => Fault::RebootShifted(
                node.parse().map_err(|_| bad())?,
                by.parse().map_err(|_| bad())?,
            ),
            ["shift", node, by] => Fault::Shift(
                node.parse().map_err(|_| bad())?,
                by.parse().map_err(|_| bad())?,
            ),
            ["fault", node] => match node.parse().map_err(|_| bad())? {
                Node::Drive(i) => Fault::DriveFault(i),
                _ => return Err(bad()),
            },
            ["freeze", "encoder"] => Fault::Freeze,
            ["thaw", "encoder"] => Fault::Thaw,
            ["bus-error"] => Fault::BusError,
            ["malformed"] => Fault::Malformed,
            ["flood", n] => Fault::Flood(n.parse().map_err(|_| bad())?),
            _ => return Err(bad()),
        })
    }
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Fault::Silence(n) => write!(f, "silence {n}"),
            Fault::Restore(n) => write!(f, "restore {n}"),
            Fault::Reboot(n) => write!(f, "reboot {n}"),
            Fault::RebootShifted(n, by) => write!(f, "reboot {n} shifted {by}"),
            Fault::Shift(n, by) => write!(f, "shift {n} {by}"),
            Fault::DriveFault(i) => write!(f, "fault drive{}", i + 1),
            Fault::Freeze => f.write_str("freeze encoder"),
            Fault::Thaw => f.write_str("thaw encoder"),
            Fault::BusError => f.write_str("bus-error"),
            Fault::Malformed => f.write_str("malformed"),
            Fault::Flood(n) => write!(f, "flood {n}"),
        }
    }
}

/// A fault at a SYNC: `SYNC:FAULT`, e.g. `300:silence drive2` (SYNCs
/// counted from 1, the first period).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Injection {
    /// The SYNC it is applied at.
    pub at_sync: u64,
    /// The fault.
    pub fault: Fault,
}

impl FromStr for Injection {
    type Err = FaultParseError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (at, fault) = s
            .split_once(':')
            .ok_or_else(|| FaultParseError(format!("{s} (expected SYNC:FAULT)")))?;
        Ok(Injection {
            at_sync: at
                .trim()
                .parse()
                .map_err(|_| FaultParseError(format!("{s} (SYNC is not a number)")))?,
            fault: fault.parse()?,
        })
    }
}

/// The frames a bus-level fault puts on the bus; `encoder_tpdo` and
/// `drive_tpdo` are the COB-IDs whose length it breaks, `heartbeat` a
/// heartbeat identifier it sends empty.
pub fn bus_frames(
    fault: Fault,
    encoder_tpdo: u32,
    drive_tpdo: u32,
    heartbeat: u32,
) -> Vec<CanFrame> {
    let frame = |id, data: &[u8]| CanFrame::new(id, data).expect("a valid frame");
    match fault {
        Fault::BusError => {
            vec![
                CanFrame::new_error(CAN_ERR_PROT, &[0, 0, CAN_ERR_PROT_FORM, 0, 0, 0, 0, 0])
                    .expect("an error frame"),
            ]
        }
        Fault::Malformed => vec![
            frame(encoder_tpdo, &[0x12, 0x34]),
            frame(drive_tpdo, &[0x37, 0x02, 0x00]),
            frame(heartbeat, &[]),
            CanFrame::new_remote(encoder_tpdo, false, 4).expect("a remote frame"),
            CanFrame::new_extended(0x1234_5678, &[0xde, 0xad]).expect("a 29-bit frame"),
        ],
        Fault::Flood(n) => (0..n)
            .map(|i| frame(0x001, &u64::from(i).to_le_bytes()))
            .collect(),
        _ => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_read_and_print_the_same_and_bad_text_is_named() {
        for text in [
            "silence drive2",
            "restore encoder",
            "fault drive1",
            "freeze encoder",
            "thaw encoder",
            "bus-error",
            "malformed",
            "flood 400",
            "silence hoist",
            "reboot encoder shifted 1000",
            "reboot drive2 shifted -50000",
            "shift hoist 20000",
        ] {
            assert_eq!(text.parse::<Fault>().unwrap().to_string(), text);
        }
        assert_eq!(
            "300:silence drive2".parse::<Injection>().unwrap(),
            Injection {
                at_sync: 300,
                fault: Fault::Silence(Node::Drive(1))
            }
        );
        let e = "fault encoder".parse::<Fault>().unwrap_err();
        assert!(e.to_string().contains("\"fault encoder\""), "{e}");
        assert!("x:malformed".parse::<Injection>().is_err());
        assert!("flood many".parse::<Fault>().is_err());
    }
}
