//! SocketCAN error frames (CAN_ERR_FLAG), decoded by class as
//! linux/can/error.h defines them: what the CAN controller reports about
//! the bus, not a message of any node.

use super::CanFrame;

/// Error classes in the identifier (linux/can/error.h, CAN_ERR_*).
const CLASSES: [(u32, &str); 10] = [
    (0x001, "transmit timeout"),
    (0x002, "arbitration lost"),
    (0x004, "controller problem"),
    (0x008, "protocol violation"),
    (0x010, "transceiver status"),
    (0x020, "no acknowledge on transmission"),
    (0x040, "bus off"),
    (0x080, "bus error"),
    (0x100, "controller restarted"),
    (0x200, "error counters"),
];

/// Controller problems in data byte 1 (CAN_ERR_CRTL_*).
const CONTROLLER: [(u8, &str); 7] = [
    (0x01, "receive buffer overflow"),
    (0x02, "transmit buffer overflow"),
    (0x04, "receive error warning"),
    (0x08, "transmit error warning"),
    (0x10, "receive error passive"),
    (0x20, "transmit error passive"),
    (0x40, "back to error active"),
];

/// CAN_ERR_BUSOFF: the controller has left the bus.
const BUS_OFF: u32 = 0x040;
/// CAN_ERR_CRTL: data byte 1 holds the controller's problems.
const CONTROLLER_PROBLEM: u32 = 0x004;

/// What an error frame says, named.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusError {
    /// Each class and controller problem the frame carries, named.
    pub names: Vec<&'static str>,
    /// The controller is off the bus: nothing it sends reaches any node.
    pub bus_off: bool,
}

impl BusError {
    /// Decodes an error frame; `None` for any other frame.
    pub fn decode(frame: &CanFrame) -> Option<BusError> {
        if !frame.is_error() {
            return None;
        }
        let class = frame.id();
        let mut names: Vec<&'static str> = CLASSES
            .iter()
            .filter(|(bit, _)| class & bit != 0)
            .map(|(_, name)| *name)
            .collect();
        if class & CONTROLLER_PROBLEM != 0 {
            let status = frame.data().get(1).copied().unwrap_or(0);
            names.extend(
                CONTROLLER
                    .iter()
                    .filter(|(bit, _)| status & bit != 0)
                    .map(|(_, name)| *name),
            );
        }
        Some(BusError {
            names,
            bus_off: class & BUS_OFF != 0,
        })
    }
}

impl std::fmt::Display for BusError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.names.is_empty() {
            return write!(f, "error frame of no known class");
        }
        write!(f, "{}", self.names.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_and_controller_problems_are_named_as_linux_defines_them() {
        // candump -e prints these as "bus-off" and "controller-problem
        // {rx-error-passive}" (can-utils' lib.c).
        let off = CanFrame::new_error(0x040, &[0; 8]).unwrap();
        let e = BusError::decode(&off).unwrap();
        assert!(e.bus_off);
        assert_eq!(e.to_string(), "bus off");
        let passive = CanFrame::new_error(0x004, &[0, 0x10, 0, 0, 0, 0, 0, 0]).unwrap();
        let e = BusError::decode(&passive).unwrap();
        assert!(!e.bus_off);
        assert_eq!(e.to_string(), "controller problem, receive error passive");
        assert_eq!(BusError::decode(&CanFrame::new(0x80, &[]).unwrap()), None);
    }
}
