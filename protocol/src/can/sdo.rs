//! SDO (CiA 301 service data objects): the request and response codecs,
//! expedited and segmented transfers, abort codes, and the client side of an
//! upload or a download as a pure state machine (feed it each response, it
//! says what to send next), for the gateway's configuration at start-up and
//! `rtg-ctl sdo read/write`. Never used in the control loop.
//!
//! Command bytes (client: ccs in bits 7-5; server: scs):
//!
//! | frame | byte 0 |
//! |---|---|
//! | initiate download request | `001x nnes`: n unused bytes (expedited), e expedited, s size given |
//! | download segment request | `000t nnnc`: t toggle, n unused bytes, c last |
//! | initiate upload request | `0100 0000` |
//! | upload segment request | `011t 0000` |
//! | abort (either way) | `1000 0000`, bytes 4-7 the abort code |
//! | initiate download response | `0110 0000` |
//! | download segment response | `001t 0000` |
//! | initiate upload response | `010x nnes` |
//! | upload segment response | `000t nnnc` |
//!
//! Checked against python canopen's `test/test_sdo.py` (christiansandberg/
//! canopen), whose examples come from canopensolutions.com.

use thiserror::Error;

/// A client -> server SDO frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    /// Initiate a download: expedited (up to 4 bytes inline) or segmented
    /// (with the total size).
    InitiateDownload {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub_index: u8,
        /// Expedited data, or `None` for a segmented transfer.
        expedited: Option<Vec<u8>>,
        /// Total size of a segmented transfer.
        size: Option<u32>,
    },
    /// One segment of a download.
    DownloadSegment {
        /// The toggle bit.
        toggle: bool,
        /// Up to 7 bytes.
        data: Vec<u8>,
        /// Whether this is the last segment.
        last: bool,
    },
    /// Initiate an upload.
    InitiateUpload {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub_index: u8,
    },
    /// Ask for the next upload segment.
    UploadSegment {
        /// The toggle bit.
        toggle: bool,
    },
    /// Abort the transfer.
    Abort {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub_index: u8,
        /// Abort code.
        code: u32,
    },
}

/// A server -> client SDO frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Response {
    /// The download is accepted.
    InitiateDownload {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub_index: u8,
    },
    /// A download segment is accepted.
    DownloadSegment {
        /// The toggle bit echoed.
        toggle: bool,
    },
    /// The upload starts: expedited data inline, or the size of a segmented
    /// transfer.
    InitiateUpload {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub_index: u8,
        /// Expedited data, or `None` for a segmented transfer.
        expedited: Option<Vec<u8>>,
        /// Total size, when indicated.
        size: Option<u32>,
    },
    /// One segment of an upload.
    UploadSegment {
        /// The toggle bit.
        toggle: bool,
        /// Up to 7 bytes.
        data: Vec<u8>,
        /// Whether this is the last segment.
        last: bool,
    },
    /// The server aborted.
    Abort {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub_index: u8,
        /// Abort code.
        code: u32,
    },
}

/// Why an SDO frame or transfer failed.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SdoError {
    /// Fewer bytes than the command needs (responses may be unpadded).
    #[error("SDO frame of {0} bytes is too short")]
    TooShort(usize),
    /// A command specifier this codec does not implement (block transfers).
    #[error("unsupported SDO command byte {0:#04x}")]
    Unsupported(u8),
    /// The server aborted the transfer.
    #[error("SDO abort {code:#010x} ({}) on {index:#06x}:{sub_index}", abort_text(*code))]
    Aborted {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub_index: u8,
        /// Abort code.
        code: u32,
    },
    /// A response that does not fit the transfer's state.
    #[error("unexpected SDO response {0:?}")]
    Unexpected(Box<Response>),
    /// More than 4 bytes offered for an expedited transfer, or a segment of
    /// more than 7.
    #[error("{0} bytes do not fit")]
    Size(usize),
}

/// The text of the common abort codes (CiA 301 table 22).
pub fn abort_text(code: u32) -> &'static str {
    match code {
        0x0503_0000 => "toggle bit not alternated",
        0x0504_0000 => "SDO protocol timed out",
        0x0504_0001 => "command specifier not valid or unknown",
        0x0601_0000 => "unsupported access to an object",
        0x0601_0001 => "attempt to read a write-only object",
        0x0601_0002 => "attempt to write a read-only object",
        0x0602_0000 => "object does not exist in the object dictionary",
        0x0604_0041 => "object cannot be mapped to the PDO",
        0x0604_0042 => "the mapped objects would exceed the PDO length",
        0x0607_0010 => "data type does not match, length of service parameter does not match",
        0x0609_0011 => "sub-index does not exist",
        0x0609_0030 => "invalid value for parameter",
        0x0609_0031 => "value of parameter written too high",
        0x0609_0032 => "value of parameter written too low",
        0x0800_0000 => "general error",
        0x0800_0020 => "data cannot be transferred or stored to the application",
        0x0800_0022 => "data cannot be transferred because of the present device state",
        _ => "unknown abort code",
    }
}

/// The command byte of a frame that has one.
fn command(b: &[u8]) -> Result<u8, SdoError> {
    b.first().copied().ok_or(SdoError::TooShort(0))
}

/// Index and sub-index (bytes 1-3), if the frame carries them.
fn multiplexer(b: &[u8]) -> Result<(u16, u8), SdoError> {
    match b {
        [_, lo, hi, sub, ..] => Ok((u16::from_le_bytes([*lo, *hi]), *sub)),
        _ => Err(SdoError::TooShort(b.len())),
    }
}

/// Index, sub-index and abort code of an abort frame (8 bytes).
fn abort_fields(b: &[u8]) -> Result<(u16, u8, u32), SdoError> {
    match b {
        [_, _, _, _, c0, c1, c2, c3] => {
            let (index, sub_index) = multiplexer(b)?;
            Ok((index, sub_index, u32::from_le_bytes([*c0, *c1, *c2, *c3])))
        }
        _ => Err(SdoError::TooShort(b.len())),
    }
}

fn frame(command: u8, index: u16, sub_index: u8, tail: [u8; 4]) -> [u8; 8] {
    let [lo, hi] = index.to_le_bytes();
    [
        command, lo, hi, sub_index, tail[0], tail[1], tail[2], tail[3],
    ]
}

fn segment(command: u8, data: &[u8]) -> [u8; 8] {
    let mut out = [0u8; 8];
    out[0] = command;
    out[1..1 + data.len()].copy_from_slice(data);
    out
}

/// An initiate frame (`base` 0x20 for a download request, 0x40 for an
/// upload response): expedited data inline, or a segmented transfer's size.
fn initiate(
    base: u8,
    index: u16,
    sub_index: u8,
    expedited: &Option<Vec<u8>>,
    size: Option<u32>,
) -> Result<[u8; 8], SdoError> {
    Ok(match (expedited, size) {
        (Some(data), _) => {
            if data.is_empty() || data.len() > 4 {
                return Err(SdoError::Size(data.len()));
            }
            let mut tail = [0u8; 4];
            tail[..data.len()].copy_from_slice(data);
            frame(
                base | 0x03 | ((4 - data.len() as u8) << 2),
                index,
                sub_index,
                tail,
            )
        }
        (None, Some(n)) => frame(base | 0x01, index, sub_index, n.to_le_bytes()),
        (None, None) => frame(base, index, sub_index, [0; 4]),
    })
}

/// A segment frame (`000t nnnc` for both directions) with up to 7 bytes.
fn data_segment(toggle: bool, data: &[u8], last: bool) -> Result<[u8; 8], SdoError> {
    if data.len() > 7 {
        return Err(SdoError::Size(data.len()));
    }
    let command = (u8::from(toggle) << 4) | ((7 - data.len() as u8) << 1) | u8::from(last);
    Ok(segment(command, data))
}

fn expedited_or_size(b: &[u8]) -> (Option<Vec<u8>>, Option<u32>) {
    let (e, s, n) = (
        b[0] & 0x02 != 0,
        b[0] & 0x01 != 0,
        usize::from((b[0] >> 2) & 0x03),
    );
    let mut padded = [0u8; 4];
    let avail = b.len().saturating_sub(4).min(4);
    padded[..avail].copy_from_slice(&b[4..4 + avail]);
    if e {
        let len = if s { 4 - n } else { avail.clamp(1, 4) };
        (Some(padded[..len].to_vec()), s.then_some(len as u32))
    } else {
        (None, s.then(|| u32::from_le_bytes(padded)))
    }
}

fn segment_data(b: &[u8]) -> (bool, Vec<u8>, bool) {
    let toggle = b[0] & 0x10 != 0;
    let unused = usize::from((b[0] >> 1) & 0x07);
    let last = b[0] & 0x01 != 0;
    let len = (7 - unused).min(b.len() - 1);
    (toggle, b[1..1 + len].to_vec(), last)
}

impl Request {
    /// The 8 bytes of the frame.
    pub fn encode(&self) -> Result<[u8; 8], SdoError> {
        match self {
            Request::InitiateDownload {
                index,
                sub_index,
                expedited,
                size,
            } => initiate(0x20, *index, *sub_index, expedited, *size),
            Request::DownloadSegment { toggle, data, last } => data_segment(*toggle, data, *last),
            Request::InitiateUpload { index, sub_index } => {
                Ok(frame(0x40, *index, *sub_index, [0; 4]))
            }
            Request::UploadSegment { toggle } => Ok(segment(0x60 | (u8::from(*toggle) << 4), &[])),
            Request::Abort {
                index,
                sub_index,
                code,
            } => Ok(frame(0x80, *index, *sub_index, code.to_le_bytes())),
        }
    }

    /// Decodes a request (the emulated drives' SDO server).
    pub fn decode(b: &[u8]) -> Result<Request, SdoError> {
        Ok(match command(b)? >> 5 {
            1 => {
                let (index, sub_index) = multiplexer(b)?;
                let (expedited, size) = expedited_or_size(b);
                Request::InitiateDownload {
                    index,
                    sub_index,
                    expedited,
                    size,
                }
            }
            0 => {
                let (toggle, data, last) = segment_data(b);
                Request::DownloadSegment { toggle, data, last }
            }
            2 => {
                let (index, sub_index) = multiplexer(b)?;
                Request::InitiateUpload { index, sub_index }
            }
            3 => Request::UploadSegment {
                toggle: b[0] & 0x10 != 0,
            },
            4 => {
                let (index, sub_index, code) = abort_fields(b)?;
                Request::Abort {
                    index,
                    sub_index,
                    code,
                }
            }
            _ => return Err(SdoError::Unsupported(b[0])),
        })
    }
}

impl Response {
    /// Decodes a response; unpadded frames (fewer than 8 bytes, as some
    /// devices send, see python canopen issue #5) are accepted.
    pub fn decode(b: &[u8]) -> Result<Response, SdoError> {
        Ok(match command(b)? >> 5 {
            3 => {
                let (index, sub_index) = multiplexer(b)?;
                Response::InitiateDownload { index, sub_index }
            }
            1 => Response::DownloadSegment {
                toggle: b[0] & 0x10 != 0,
            },
            2 => {
                let (index, sub_index) = multiplexer(b)?;
                let (expedited, size) = expedited_or_size(b);
                Response::InitiateUpload {
                    index,
                    sub_index,
                    expedited,
                    size,
                }
            }
            0 => {
                let (toggle, data, last) = segment_data(b);
                Response::UploadSegment { toggle, data, last }
            }
            4 => {
                let (index, sub_index, code) = abort_fields(b)?;
                Response::Abort {
                    index,
                    sub_index,
                    code,
                }
            }
            _ => return Err(SdoError::Unsupported(b[0])),
        })
    }

    /// The 8 bytes of the frame (the emulated drives' SDO server).
    pub fn encode(&self) -> Result<[u8; 8], SdoError> {
        match self {
            Response::InitiateDownload { index, sub_index } => {
                Ok(frame(0x60, *index, *sub_index, [0; 4]))
            }
            Response::DownloadSegment { toggle } => {
                Ok(segment(0x20 | (u8::from(*toggle) << 4), &[]))
            }
            Response::InitiateUpload {
                index,
                sub_index,
                expedited,
                size,
            } => initiate(0x40, *index, *sub_index, expedited, *size),
            Response::UploadSegment { toggle, data, last } => data_segment(*toggle, data, *last),
            Response::Abort {
                index,
                sub_index,
                code,
            } => Ok(frame(0x80, *index, *sub_index, code.to_le_bytes())),
        }
    }
}

/// What a client transfer wants next.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Step {
    /// Send this request and feed the response back.
    Send(Request),
    /// The transfer is complete (the uploaded bytes; empty for a download).
    Done(Vec<u8>),
}

/// The client side of one upload (read) or download (write).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Transfer {
    index: u16,
    sub_index: u8,
    kind: Kind,
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Kind {
    Upload {
        toggle: bool,
        data: Vec<u8>,
    },
    Download {
        toggle: bool,
        rest: Vec<u8>,
        started: bool,
    },
}

impl Transfer {
    /// A read of `index:sub_index`, and its first request.
    pub fn upload(index: u16, sub_index: u8) -> (Transfer, Request) {
        (
            Transfer {
                index,
                sub_index,
                kind: Kind::Upload {
                    toggle: false,
                    data: Vec::new(),
                },
            },
            Request::InitiateUpload { index, sub_index },
        )
    }

    /// A write of `data` to `index:sub_index` (expedited up to 4 bytes,
    /// segmented beyond), and its first request.
    pub fn download(
        index: u16,
        sub_index: u8,
        data: &[u8],
    ) -> Result<(Transfer, Request), SdoError> {
        if data.is_empty() {
            return Err(SdoError::Size(0));
        }
        let expedited = data.len() <= 4;
        let first = Request::InitiateDownload {
            index,
            sub_index,
            expedited: expedited.then(|| data.to_vec()),
            size: Some(data.len() as u32),
        };
        let rest = if expedited { Vec::new() } else { data.to_vec() };
        Ok((
            Transfer {
                index,
                sub_index,
                kind: Kind::Download {
                    toggle: false,
                    rest,
                    started: false,
                },
            },
            first,
        ))
    }

    /// Feeds the server's response to the last request.
    pub fn on_response(&mut self, response: Response) -> Result<Step, SdoError> {
        if let Response::Abort {
            index,
            sub_index,
            code,
        } = response
        {
            return Err(SdoError::Aborted {
                index,
                sub_index,
                code,
            });
        }
        let unexpected = |r: Response| Err(SdoError::Unexpected(Box::new(r)));
        match (&mut self.kind, response) {
            (
                Kind::Upload { .. },
                Response::InitiateUpload {
                    index,
                    sub_index,
                    expedited: Some(d),
                    ..
                },
            ) if (index, sub_index) == (self.index, self.sub_index) => Ok(Step::Done(d)),
            (
                Kind::Upload { toggle, .. },
                Response::InitiateUpload {
                    index,
                    sub_index,
                    expedited: None,
                    ..
                },
            ) if (index, sub_index) == (self.index, self.sub_index) => {
                Ok(Step::Send(Request::UploadSegment { toggle: *toggle }))
            }
            (
                Kind::Upload { toggle, data },
                Response::UploadSegment {
                    toggle: t,
                    data: d,
                    last,
                },
            ) if t == *toggle => {
                data.extend_from_slice(&d);
                if last {
                    return Ok(Step::Done(std::mem::take(data)));
                }
                *toggle = !*toggle;
                Ok(Step::Send(Request::UploadSegment { toggle: *toggle }))
            }
            (
                Kind::Download {
                    toggle,
                    rest,
                    started,
                },
                Response::InitiateDownload { index, sub_index },
            ) if !*started && (index, sub_index) == (self.index, self.sub_index) => {
                *started = true;
                if rest.is_empty() {
                    return Ok(Step::Done(Vec::new()));
                }
                Ok(Step::Send(next_segment(toggle, rest)))
            }
            (
                Kind::Download {
                    toggle,
                    rest,
                    started: true,
                },
                Response::DownloadSegment { toggle: t },
            ) if t == *toggle => {
                if rest.is_empty() {
                    return Ok(Step::Done(Vec::new()));
                }
                *toggle = !*toggle;
                Ok(Step::Send(next_segment(toggle, rest)))
            }
            (_, other) => unexpected(other),
        }
    }
}

fn next_segment(toggle: &mut bool, rest: &mut Vec<u8>) -> Request {
    let n = rest.len().min(7);
    let data: Vec<u8> = rest.drain(..n).collect();
    Request::DownloadSegment {
        toggle: *toggle,
        data,
        last: rest.is_empty(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs a client transfer against a scripted server: each request must
    /// equal the script's next TX bytes, answered by its RX bytes.
    fn run(
        mut transfer: Transfer,
        first: Request,
        script: &[(&[u8], &[u8])],
    ) -> Result<Vec<u8>, SdoError> {
        let mut request = first;
        for (i, (tx, rx)) in script.iter().enumerate() {
            assert_eq!(&request.encode().unwrap()[..], *tx, "request {i}");
            match transfer.on_response(Response::decode(rx)?)? {
                Step::Send(next) => request = next,
                Step::Done(data) => {
                    assert_eq!(i, script.len() - 1, "done early");
                    return Ok(data);
                }
            }
        }
        panic!("the transfer did not finish");
    }

    // The exchanges below are python canopen's test/test_sdo.py
    // (christiansandberg/canopen @ 0bc5d1c), node 2.

    #[test]
    fn expedited_upload() {
        let (t, r) = Transfer::upload(0x1018, 1);
        let data = run(
            t,
            r,
            &[(
                b"\x40\x18\x10\x01\x00\x00\x00\x00",
                b"\x43\x18\x10\x01\x04\x00\x00\x00",
            )],
        );
        assert_eq!(data.unwrap(), vec![4, 0, 0, 0]);
        // UNSIGNED8 without the padded data part (python canopen issue #5).
        let (t, r) = Transfer::upload(0x1400, 2);
        assert_eq!(
            run(
                t,
                r,
                &[(b"\x40\x00\x14\x02\x00\x00\x00\x00", b"\x4f\x00\x14\x02\xfe")]
            )
            .unwrap(),
            vec![0xfe]
        );
    }

    #[test]
    fn expedited_download() {
        let (t, r) = Transfer::download(0x1017, 0, &4000u16.to_le_bytes()).unwrap();
        let done = run(
            t,
            r,
            &[(
                b"\x2b\x17\x10\x00\xa0\x0f\x00\x00",
                b"\x60\x17\x10\x00\x00\x00\x00\x00",
            )],
        );
        assert_eq!(done.unwrap(), Vec::<u8>::new());
    }

    #[test]
    fn segmented_upload() {
        let (t, r) = Transfer::upload(0x1008, 0);
        let data = run(
            t,
            r,
            &[
                (
                    b"\x40\x08\x10\x00\x00\x00\x00\x00",
                    b"\x41\x08\x10\x00\x1A\x00\x00\x00",
                ),
                (
                    b"\x60\x00\x00\x00\x00\x00\x00\x00",
                    b"\x00\x54\x69\x6E\x79\x20\x4E\x6F",
                ),
                (
                    b"\x70\x00\x00\x00\x00\x00\x00\x00",
                    b"\x10\x64\x65\x20\x2D\x20\x4D\x65",
                ),
                (
                    b"\x60\x00\x00\x00\x00\x00\x00\x00",
                    b"\x00\x67\x61\x20\x44\x6F\x6D\x61",
                ),
                (
                    b"\x70\x00\x00\x00\x00\x00\x00\x00",
                    b"\x15\x69\x6E\x73\x20\x21\x00\x00",
                ),
            ],
        );
        assert_eq!(data.unwrap(), b"Tiny Node - Mega Domains !".to_vec());
    }

    #[test]
    fn segmented_download() {
        let (t, r) = Transfer::download(0x2000, 0, b"A long string").unwrap();
        let done = run(
            t,
            r,
            &[
                (
                    b"\x21\x00\x20\x00\x0d\x00\x00\x00",
                    b"\x60\x00\x20\x00\x00\x00\x00\x00",
                ),
                (
                    b"\x00\x41\x20\x6c\x6f\x6e\x67\x20",
                    b"\x20\x00\x20\x00\x00\x00\x00\x00",
                ),
                (
                    b"\x13\x73\x74\x72\x69\x6e\x67\x00",
                    b"\x30\x00\x20\x00\x00\x00\x00\x00",
                ),
            ],
        );
        assert_eq!(done.unwrap(), Vec::<u8>::new());
    }

    #[test]
    fn abort_is_an_error_with_its_code() {
        let (mut t, _) = Transfer::upload(0x1018, 1);
        let e = t
            .on_response(Response::decode(b"\x80\x18\x10\x01\x11\x00\x09\x06").unwrap())
            .unwrap_err();
        assert_eq!(
            e,
            SdoError::Aborted {
                index: 0x1018,
                sub_index: 1,
                code: 0x0609_0011
            }
        );
        assert!(e.to_string().contains("sub-index does not exist"));
    }

    #[test]
    fn server_side_codecs_round_trip_and_bad_frames_are_refused() {
        for r in [
            Response::InitiateDownload {
                index: 0x1017,
                sub_index: 0,
            },
            Response::DownloadSegment { toggle: true },
            Response::InitiateUpload {
                index: 0x6041,
                sub_index: 0,
                expedited: Some(vec![0x37, 0x02]),
                size: Some(2),
            },
            Response::InitiateUpload {
                index: 0x1008,
                sub_index: 0,
                expedited: None,
                size: Some(26),
            },
            Response::UploadSegment {
                toggle: false,
                data: b"abc".to_vec(),
                last: true,
            },
            Response::Abort {
                index: 0x6060,
                sub_index: 0,
                code: 0x0609_0030,
            },
        ] {
            assert_eq!(Response::decode(&r.encode().unwrap()).unwrap(), r);
        }
        for q in [
            Request::InitiateDownload {
                index: 0x6060,
                sub_index: 0,
                expedited: Some(vec![8]),
                size: Some(1),
            },
            Request::InitiateUpload {
                index: 0x6064,
                sub_index: 0,
            },
            Request::UploadSegment { toggle: true },
            Request::DownloadSegment {
                toggle: false,
                data: vec![1, 2, 3],
                last: false,
            },
        ] {
            assert_eq!(Request::decode(&q.encode().unwrap()).unwrap(), q);
        }
        assert!(Response::decode(&[]).is_err());
        assert!(Response::decode(&[0x43, 0x00]).is_err());
        assert!(
            Response::decode(&[0xc6, 0, 0x20, 0, 0, 0, 0, 0]).is_err(),
            "block transfers are not ours"
        );
        assert!(Transfer::download(0x2000, 0, &[]).is_err());
        // A response of the wrong kind is refused.
        let (mut t, _) = Transfer::upload(0x1018, 1);
        assert!(t
            .on_response(Response::DownloadSegment { toggle: false })
            .is_err());
    }
}
