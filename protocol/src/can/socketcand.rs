//! The socketcand line protocol (linux-can/socketcand, `doc/protocol.md`):
//! ASCII elements in angle brackets over TCP. The server greets with
//! `< hi >`; a client opens a bus (`< open can0 >`, answered `< ok >`) and
//! switches to raw mode (`< rawmode >`, `< ok >`); from then on the server
//! sends every bus frame as `< frame ID SECS.USECS DATA >` and the client
//! sends with `< send ID LEN B0 B1 ... >`. Identifiers of more than three
//! hex digits are extended.
//!
//! [`Decoder`] takes bytes as TCP delivers them, in any split, and yields
//! whole elements; garbage between elements and malformed elements are
//! reported and skipped, so one bad line cannot desynchronise the stream.

use std::fmt::Write as _;

use thiserror::Error;

use super::frame::{CanFrame, FrameError};

/// Longest element accepted; a longer run without `>` is garbage.
pub const MAX_ELEMENT: usize = 256;

/// One protocol element.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Element {
    /// `< hi >`: the server's greeting.
    Hi,
    /// `< ok >`: the last command succeeded.
    Ok,
    /// `< open BUS >`.
    Open(String),
    /// `< rawmode >`.
    RawMode,
    /// `< frame ID SECS.USECS DATA >`: a frame seen on the bus.
    Frame {
        /// The frame.
        frame: CanFrame,
        /// Seconds of its timestamp.
        secs: u64,
        /// Microseconds of its timestamp.
        usecs: u32,
    },
    /// `< send ID LEN B0 ... >`: a frame to put on the bus.
    Send(CanFrame),
    /// `< error CLASS SECS.USECS >`: an error frame in raw mode (socketcand's
    /// state_raw.c reports a frame with CAN_ERR_FLAG this way, its error
    /// class in hex).
    ErrorFrame {
        /// The error frame (its identifier is the error class).
        frame: CanFrame,
        /// Seconds of its timestamp.
        secs: u64,
        /// Microseconds of its timestamp.
        usecs: u32,
    },
    /// `< error TEXT >`: the server refuses a command.
    Error(String),
    /// Any other well-formed element (e.g. `< echo >`), as its words.
    Other(Vec<String>),
}

fn parse_stamp(text: &str, stamp: &str) -> Result<(u64, u32), SocketcandError> {
    let (secs, usecs) = stamp
        .split_once('.')
        .ok_or_else(|| malformed(text, "timestamp is not SECS.USECS"))?;
    let secs = secs.parse().map_err(|_| malformed(text, "bad seconds"))?;
    let usecs = usecs
        .parse()
        .map_err(|_| malformed(text, "bad microseconds"))?;
    Ok((secs, usecs))
}

/// Why an element is not valid.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SocketcandError {
    /// Bytes outside `< ... >`.
    #[error("{0} bytes outside any element skipped")]
    Garbage(usize),
    /// An element too long to be real.
    #[error("element longer than {MAX_ELEMENT} bytes skipped")]
    TooLong,
    /// A frame or send element with bad fields.
    #[error("malformed element {text:?}: {reason}")]
    Malformed {
        /// The element's text.
        text: String,
        /// What is wrong.
        reason: String,
    },
    /// The frame cannot exist.
    #[error(transparent)]
    Invalid(#[from] FrameError),
}

fn malformed(text: &str, reason: &str) -> SocketcandError {
    SocketcandError::Malformed {
        text: text.to_owned(),
        reason: reason.to_owned(),
    }
}

fn parse_id(text: &str, id: &str) -> Result<(u32, bool), SocketcandError> {
    let value = u32::from_str_radix(id, 16).map_err(|_| malformed(text, "identifier not hex"))?;
    Ok((value, id.len() > 3))
}

fn frame_of(id: u32, extended: bool, data: &[u8]) -> Result<CanFrame, SocketcandError> {
    Ok(if extended {
        CanFrame::new_extended(id, data)?
    } else {
        CanFrame::new(id, data)?
    })
}

/// Parses the inside of one element (without the brackets).
pub fn parse_element(inner: &str) -> Result<Element, SocketcandError> {
    let words: Vec<&str> = inner.split_whitespace().collect();
    let text = inner.trim();
    Ok(match words.as_slice() {
        ["hi"] => Element::Hi,
        ["ok"] => Element::Ok,
        ["rawmode"] => Element::RawMode,
        ["open", bus] => Element::Open((*bus).to_owned()),
        ["error", class, stamp]
            if stamp.contains('.') && u32::from_str_radix(class, 16).is_ok() =>
        {
            let class = u32::from_str_radix(class, 16).expect("checked");
            let (secs, usecs) = parse_stamp(text, stamp)?;
            Element::ErrorFrame {
                frame: CanFrame::new_error(class & 0x1FFF_FFFF, &[])?,
                secs,
                usecs,
            }
        }
        ["error", rest @ ..] => Element::Error(rest.join(" ")),
        ["frame", id, stamp, data @ ..] => {
            let (id, extended) = parse_id(text, id)?;
            let (secs, usecs) = parse_stamp(text, stamp)?;
            let hex: String = data.concat();
            // Byte offsets below: a non-ASCII character would split.
            if !hex.is_ascii() {
                return Err(malformed(text, "data not hex"));
            }
            if !hex.len().is_multiple_of(2) {
                return Err(malformed(text, "odd number of hex digits"));
            }
            let bytes = (0..hex.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&hex[i..i + 2], 16))
                .collect::<Result<Vec<u8>, _>>()
                .map_err(|_| malformed(text, "data not hex"))?;
            Element::Frame {
                frame: frame_of(id, extended, &bytes)?,
                secs,
                usecs,
            }
        }
        ["send", id, len, data @ ..] => {
            let (id, extended) = parse_id(text, id)?;
            let len: usize = len
                .parse()
                .map_err(|_| malformed(text, "length not a number"))?;
            if len != data.len() {
                return Err(malformed(text, "length does not match the data bytes"));
            }
            let bytes = data
                .iter()
                .map(|b| u8::from_str_radix(b, 16))
                .collect::<Result<Vec<u8>, _>>()
                .map_err(|_| malformed(text, "data not hex"))?;
            Element::Send(frame_of(id, extended, &bytes)?)
        }
        [] => return Err(malformed(text, "empty element")),
        other => Element::Other(other.iter().map(|s| (*s).to_owned()).collect()),
    })
}

fn id_text(frame: &CanFrame) -> String {
    if frame.is_extended() {
        format!("{:08X}", frame.id())
    } else {
        format!("{:03X}", frame.id())
    }
}

impl Element {
    /// The element as it goes on the wire, brackets and spaces included.
    pub fn encode(&self) -> String {
        match self {
            Element::Hi => "< hi >".into(),
            Element::Ok => "< ok >".into(),
            Element::RawMode => "< rawmode >".into(),
            Element::Open(bus) => format!("< open {bus} >"),
            Element::Error(text) => format!("< error {text} >"),
            Element::ErrorFrame { frame, secs, usecs } => {
                format!("< error {:03X} {secs}.{usecs:06} >", frame.id())
            }
            Element::Frame { frame, secs, usecs } => {
                let mut data = String::new();
                for b in frame.data() {
                    let _ = write!(data, "{b:02X}");
                }
                format!("< frame {} {secs}.{usecs:06} {data} >", id_text(frame))
            }
            Element::Send(frame) => {
                let mut out = format!("< send {} {}", id_text(frame), frame.len());
                for b in frame.data() {
                    let _ = write!(out, " {b:02X}");
                }
                out.push_str(" >");
                out
            }
            Element::Other(words) => format!("< {} >", words.join(" ")),
        }
    }
}

/// Splits a byte stream into elements, whatever the TCP segmentation.
#[derive(Debug, Default)]
pub struct Decoder {
    buffer: Vec<u8>,
}

impl Decoder {
    /// An empty decoder.
    pub fn new() -> Self {
        Decoder::default()
    }

    /// Appends bytes as received.
    pub fn feed(&mut self, bytes: &[u8]) {
        self.buffer.extend_from_slice(bytes);
    }

    /// The next complete element, an error for skipped bytes, or `None`
    /// until more bytes arrive.
    pub fn next_element(&mut self) -> Option<Result<Element, SocketcandError>> {
        // Bytes before the next '<' are garbage, reported once per run:
        // when the '<' that ends the run has arrived, or when the run grows
        // past an element's length.
        let start = self.buffer.iter().position(|b| *b == b'<');
        if start.is_none() && self.buffer.len() <= MAX_ELEMENT {
            return None;
        }
        let garbage = start.unwrap_or(self.buffer.len());
        if garbage > 0 {
            let stray = self.buffer[..garbage]
                .iter()
                .filter(|b| !b.is_ascii_whitespace())
                .count();
            self.buffer.drain(..garbage);
            if stray > 0 {
                return Some(Err(SocketcandError::Garbage(stray)));
            }
        }
        start?;
        let Some(end) = self.buffer.iter().position(|b| *b == b'>') else {
            if self.buffer.len() > MAX_ELEMENT {
                // Skip to the next '<' after this one.
                let next = self.buffer[1..]
                    .iter()
                    .position(|b| *b == b'<')
                    .map_or(self.buffer.len(), |p| p + 1);
                self.buffer.drain(..next);
                return Some(Err(SocketcandError::TooLong));
            }
            return None;
        };
        // A second '<' before the '>' means the first element was cut off.
        if let Some(nested) = self.buffer[1..end].iter().position(|b| *b == b'<') {
            let text = String::from_utf8_lossy(&self.buffer[..nested + 1]).into_owned();
            self.buffer.drain(..nested + 1);
            return Some(Err(malformed(&text, "unterminated element")));
        }
        let element: Vec<u8> = self.buffer.drain(..=end).collect();
        let inner = &element[1..element.len() - 1];
        Some(match std::str::from_utf8(inner) {
            Ok(text) => parse_element(text),
            Err(_) => Err(malformed(&String::from_utf8_lossy(inner), "not ASCII")),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all(decoder: &mut Decoder) -> Vec<Result<Element, SocketcandError>> {
        std::iter::from_fn(|| decoder.next_element()).collect()
    }

    /// The session of socketcand's doc/protocol.md: greeting, open, raw
    /// mode, a received frame and a send.
    #[test]
    fn the_documented_session() {
        let mut d = Decoder::new();
        d.feed(b"< hi >< ok >< ok >< frame 123 1436509052.249713 11223344 >");
        let got: Vec<Element> = all(&mut d).into_iter().map(|r| r.unwrap()).collect();
        assert_eq!(got[0], Element::Hi);
        assert_eq!(got[1], Element::Ok);
        let Element::Frame { frame, secs, usecs } = &got[3] else {
            panic!("{got:?}")
        };
        assert_eq!((frame.id(), *secs, *usecs), (0x123, 1436509052, 249713));
        assert_eq!(frame.data(), &[0x11, 0x22, 0x33, 0x44]);
        assert_eq!(
            parse_element(" open can0 ").unwrap(),
            Element::Open("can0".into())
        );
        let send = parse_element(" send 1AAAAAAA 2 01 23 ").unwrap();
        let Element::Send(f) = &send else { panic!() };
        assert!(f.is_extended());
        assert_eq!(send.encode(), "< send 1AAAAAAA 2 01 23 >");
        assert_eq!(
            Element::Send(CanFrame::new(0x202, &[0x0f, 0, 0xa0, 0x86, 1, 0]).unwrap()).encode(),
            "< send 202 6 0F 00 A0 86 01 00 >"
        );
    }

    #[test]
    fn elements_split_across_reads_are_reassembled() {
        let wire = Element::Frame {
            frame: CanFrame::new(0x181, &[0x27, 0x02, 0xa0, 0x86, 0x01, 0x00]).unwrap(),
            secs: 12,
            usecs: 5,
        }
        .encode()
            + "< ok >";
        for split in 0..wire.len() {
            let mut d = Decoder::new();
            d.feed(&wire.as_bytes()[..split]);
            let mut got = all(&mut d);
            d.feed(&wire.as_bytes()[split..]);
            got.extend(all(&mut d));
            assert_eq!(got.len(), 2, "split at {split}: {got:?}");
            assert!(got.iter().all(|r| r.is_ok()), "split at {split}: {got:?}");
        }
    }

    /// socketcand's state_raw.c writes a frame with CAN_ERR_FLAG as
    /// `< error %03X %ld.%06ld >` (class, timestamp); a refusal is free text.
    #[test]
    fn error_frames_and_refusals_are_told_apart() {
        let e = parse_element("error 008 1436509052.249713").unwrap();
        let Element::ErrorFrame { frame, secs, usecs } = &e else {
            panic!("{e:?}")
        };
        assert!(frame.is_error());
        assert_eq!((frame.id(), *secs, *usecs), (0x008, 1436509052, 249713));
        assert_eq!(e.encode(), "< error 008 1436509052.249713 >");
        assert_eq!(
            parse_element("error could not open bus").unwrap(),
            Element::Error("could not open bus".into())
        );
    }

    #[test]
    fn malformed_input_is_reported_and_skipped() {
        let mut d = Decoder::new();
        d.feed(b"junk< frame 12G 1.0 00 >< send 123 3 01 02 >< frame 123 1.000001 0 >< ok");
        d.feed(b" >< send 123 1 01 ");
        let got = all(&mut d);
        assert!(matches!(got[0], Err(SocketcandError::Garbage(4))));
        assert!(got[1].is_err(), "bad identifier");
        assert!(got[2].is_err(), "length mismatch");
        assert!(got[3].is_err(), "odd hex");
        assert_eq!(got[4], Ok(Element::Ok));
        assert_eq!(got.len(), 5, "the unterminated send waits for more bytes");
        d.feed(b"< hi >");
        let got = all(&mut d);
        assert!(got[0].is_err(), "cut-off element");
        assert_eq!(got[1], Ok(Element::Hi));
        let mut d = Decoder::new();
        d.feed(&[b'<'; 1]);
        d.feed(&[b'x'; 300]);
        assert!(matches!(
            d.next_element(),
            Some(Err(SocketcandError::TooLong))
        ));
    }

    /// Found by the fuzzer (fuzz/corpus/socketcand/regression-nonascii):
    /// a frame line whose data held a multi-byte character panicked on a
    /// byte-offset slice; it is now a malformed element.
    #[test]
    fn non_ascii_frame_data_is_malformed_not_a_panic() {
        let line = "frame 181 1436509052.27 1436 22\u{3d4}n";
        assert!(matches!(
            parse_element(line),
            Err(SocketcandError::Malformed { .. })
        ));
        let mut d = Decoder::new();
        d.feed("< frame 181 1.000000 0\u{e9}0 >< ok >".as_bytes());
        let got = all(&mut d);
        assert!(got[0].is_err());
        assert_eq!(got[1], Ok(Element::Ok));
    }
}
