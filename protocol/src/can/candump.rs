//! The candump log line, `candump -l`'s format (linux-can/can-utils,
//! `candump.c` and `lib.h`), so that users' tools (canplayer, python-can's
//! log reader, Wireshark's import) read the gateway's CAN recordings:
//!
//! ```text
//! (1436509052.249713) can0 181#2702A0860100
//! ```
//!
//! Frame text: three hex digits for a standard identifier, eight for an
//! extended one; `#`, then the data in hex (dots between bytes allowed on
//! input); `R` (optionally with a length digit) for a remote frame; an
//! eight-digit identifier with bit 29 (CAN_ERR_FLAG) set for an error frame.
//! Timestamps with 6 decimals (microseconds) or 9 (`candump -N`).

use std::fmt::Write as _;

use thiserror::Error;

use super::frame::{CanFrame, FrameError};

/// SocketCAN's error-frame flag in the identifier (linux/can.h).
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;

/// One line of a candump log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine {
    /// Seconds of the timestamp.
    pub secs: u64,
    /// Nanoseconds of the timestamp.
    pub nanos: u32,
    /// The interface name (e.g. `can0`).
    pub interface: String,
    /// The frame.
    pub frame: CanFrame,
}

/// Why a line is not a candump log line.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CandumpError {
    /// The `(secs.frac)` timestamp is missing or malformed.
    #[error("bad timestamp in {0:?}")]
    Timestamp(String),
    /// The line has no interface or no frame.
    #[error("expected '(time) interface frame', got {0:?}")]
    Shape(String),
    /// The frame text is malformed.
    #[error("bad frame text {text:?}: {reason}")]
    Frame {
        /// The frame text.
        text: String,
        /// What is wrong.
        reason: String,
    },
    /// The frame cannot exist.
    #[error(transparent)]
    Invalid(#[from] FrameError),
}

fn frame_err(text: &str, reason: &str) -> CandumpError {
    CandumpError::Frame {
        text: text.to_owned(),
        reason: reason.to_owned(),
    }
}

fn hex_bytes(text: &str, hex: &str) -> Result<Vec<u8>, CandumpError> {
    let digits: Vec<u8> = hex.bytes().filter(|b| *b != b'.').collect();
    if !digits.len().is_multiple_of(2) {
        return Err(frame_err(text, "odd number of hex digits"));
    }
    digits
        .chunks(2)
        .map(|pair| {
            std::str::from_utf8(pair)
                .ok()
                .and_then(|s| u8::from_str_radix(s, 16).ok())
                .ok_or_else(|| frame_err(text, "not hex"))
        })
        .collect()
}

/// Parses the frame text `ID#DATA`.
pub fn parse_frame(text: &str) -> Result<CanFrame, CandumpError> {
    let (id_text, rest) = text
        .split_once('#')
        .ok_or_else(|| frame_err(text, "no '#'"))?;
    if rest.starts_with('#') {
        return Err(frame_err(text, "CAN FD frames are not supported"));
    }
    let id = u32::from_str_radix(id_text, 16).map_err(|_| frame_err(text, "identifier not hex"))?;
    let extended = match id_text.len() {
        3 => false,
        8 => true,
        _ => return Err(frame_err(text, "identifier must be 3 or 8 hex digits")),
    };
    if extended && id & CAN_ERR_FLAG != 0 {
        return Ok(CanFrame::new_error(
            id & !CAN_ERR_FLAG,
            &hex_bytes(text, rest)?,
        )?);
    }
    if let Some(len) = rest.strip_prefix('R') {
        let len = match len {
            "" => 0,
            d if d.len() == 1 => d
                .parse::<u8>()
                .map_err(|_| frame_err(text, "remote length not a digit"))?,
            _ => return Err(frame_err(text, "remote length must be one digit")),
        };
        return Ok(CanFrame::new_remote(id, extended, len)?);
    }
    let data = hex_bytes(text, rest)?;
    Ok(if extended {
        CanFrame::new_extended(id, &data)?
    } else {
        CanFrame::new(id, &data)?
    })
}

/// Formats a frame as candump does (uppercase hex, no separators).
pub fn format_frame(frame: &CanFrame) -> String {
    let mut out = String::with_capacity(26);
    if frame.is_error() {
        let _ = write!(out, "{:08X}#", frame.id() | CAN_ERR_FLAG);
    } else if frame.is_extended() {
        let _ = write!(out, "{:08X}#", frame.id());
    } else {
        let _ = write!(out, "{:03X}#", frame.id());
    }
    if frame.is_remote() {
        out.push('R');
        if !frame.is_empty() {
            let _ = write!(out, "{}", frame.len());
        }
    } else {
        for b in frame.data() {
            let _ = write!(out, "{b:02X}");
        }
    }
    out
}

/// Which way a logged frame went, as `candump -x` marks it (` R`, ` T`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Received from the bus.
    Received,
    /// Sent by the logging node.
    Transmitted,
}

impl LogLine {
    /// Parses one log line (a trailing ` R` / ` T` direction mark of
    /// `candump -x` is accepted and ignored).
    pub fn parse(line: &str) -> Result<Self, CandumpError> {
        Self::parse_with_direction(line).map(|(l, _)| l)
    }

    /// Parses one log line and its direction mark, if it has one.
    pub fn parse_with_direction(line: &str) -> Result<(Self, Option<Direction>), CandumpError> {
        let line = line.trim_end();
        let rest = line
            .strip_prefix('(')
            .ok_or_else(|| CandumpError::Timestamp(line.to_owned()))?;
        let (stamp, rest) = rest
            .split_once(") ")
            .ok_or_else(|| CandumpError::Timestamp(line.to_owned()))?;
        let (secs, frac) = stamp
            .split_once('.')
            .ok_or_else(|| CandumpError::Timestamp(line.to_owned()))?;
        let secs: u64 = secs
            .parse()
            .map_err(|_| CandumpError::Timestamp(line.to_owned()))?;
        let nanos = match frac.len() {
            6 => frac.parse::<u32>().map(|u| u * 1000),
            9 => frac.parse::<u32>(),
            _ => return Err(CandumpError::Timestamp(line.to_owned())),
        }
        .map_err(|_| CandumpError::Timestamp(line.to_owned()))?;
        let mut fields = rest.split(' ');
        let (Some(interface), Some(frame)) = (fields.next(), fields.next()) else {
            return Err(CandumpError::Shape(line.to_owned()));
        };
        let direction = match (fields.next(), fields.next()) {
            (None, None) => None,
            (Some("R"), None) => Some(Direction::Received),
            (Some("T"), None) => Some(Direction::Transmitted),
            _ => return Err(CandumpError::Shape(line.to_owned())),
        };
        if interface.is_empty() {
            return Err(CandumpError::Shape(line.to_owned()));
        }
        let parsed = LogLine {
            secs,
            nanos,
            interface: interface.to_owned(),
            frame: parse_frame(frame)?,
        };
        Ok((parsed, direction))
    }

    /// The timestamp in nanoseconds since the Unix epoch.
    pub fn time_ns(&self) -> u64 {
        self.secs * 1_000_000_000 + u64::from(self.nanos)
    }

    /// Formats the line with microseconds, as `candump -l` writes it.
    pub fn format(&self) -> String {
        format!(
            "({}.{:06}) {} {}",
            self.secs,
            self.nanos / 1000,
            self.interface,
            format_frame(&self.frame)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The example line of can-utils' candump.c documentation, as quoted in
    /// ../shared/notes/canopen.md section 3.7: a TPDO1 of node 1.
    #[test]
    fn the_can_utils_example_round_trips() {
        let text = "(1436509052.249713) can0 181#2702A0860100";
        let line = LogLine::parse(text).unwrap();
        assert_eq!(line.secs, 1436509052);
        assert_eq!(line.nanos, 249_713_000);
        assert_eq!(line.interface, "can0");
        assert_eq!(line.frame.id(), 0x181);
        assert_eq!(line.frame.data(), &[0x27, 0x02, 0xa0, 0x86, 0x01, 0x00]);
        assert_eq!(line.format(), text);
    }

    /// Frame texts from can-utils lib.h's comment: remote frames, extended
    /// identifiers, dotted data, error frames.
    #[test]
    fn lib_h_frame_forms() {
        let f = parse_frame("123#R").unwrap();
        assert!(f.is_remote() && f.is_empty());
        assert_eq!(format_frame(&f), "123#R");
        let f = parse_frame("123#R7").unwrap();
        assert_eq!(f.len(), 7);
        let f = parse_frame("1F334455#1122334455667788").unwrap();
        assert!(f.is_extended());
        assert_eq!(f.id(), 0x1f33_4455);
        assert_eq!(
            parse_frame("5AA#11.22.33.44").unwrap().data(),
            &[0x11, 0x22, 0x33, 0x44]
        );
        let e = parse_frame("20000080#0000000000000000").unwrap();
        assert!(e.is_error());
        assert_eq!(e.id(), 0x80);
        assert_eq!(format_frame(&e), "20000080#0000000000000000");
        // Nanosecond stamps (candump -N) and the -x direction mark.
        let (l, d) =
            LogLine::parse_with_direction("(1436509052.249713123) can0 000#0105 R").unwrap();
        assert_eq!(l.nanos, 249_713_123);
        assert_eq!(l.time_ns(), 1_436_509_052_249_713_123);
        assert_eq!(l.frame.data(), &[0x01, 0x05]);
        assert_eq!(d, Some(Direction::Received));
        let (_, d) = LogLine::parse_with_direction("(1436509052.249713) can0 080# T").unwrap();
        assert_eq!(d, Some(Direction::Transmitted));
        let (_, d) = LogLine::parse_with_direction("(1436509052.249713) can0 080#").unwrap();
        assert_eq!(d, None);
    }

    #[test]
    fn malformed_lines_are_refused() {
        for bad in [
            "",
            "1436509052.249713 can0 181#00",
            "(1436509052.2497) can0 181#00",
            "(x.249713) can0 181#00",
            "(1436509052.249713) can0",
            "(1436509052.249713) can0 181",
            "(1436509052.249713) can0 18#00",
            "(1436509052.249713) can0 181#0",
            "(1436509052.249713) can0 181#GG",
            "(1436509052.249713) can0 181#001122334455667788",
            "(1436509052.249713) can0 800#00",
            "(1436509052.249713) can0 123##1",
            "(1436509052.249713) can0 181#00 X",
        ] {
            assert!(LogLine::parse(bad).is_err(), "{bad:?} parsed");
        }
    }
}
