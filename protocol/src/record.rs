//! The run-record file format: every state, command, telemetry and fault
//! message of a run, each with its receive time. Every recorder writes it and
//! every reader reads it; the monitor exports it to MCAP and CSV.
//!
//! ```text
//! file   := magic header frame*
//! magic  := "RTGRUN" 0x00 FORMAT_VERSION          (8 bytes)
//! header := frame whose body is postcard(RunHeader)
//! frame  := len:u32-le crc:u32-le body[len]      (crc = CRC-32/ISO-HDLC of body)
//! body   := postcard(Entry) for every frame after the header
//! ```
//!
//! An [`Entry`] holds the message exactly as it crossed the wire (the
//! versioned envelope of [`crate::wire`]), so a record replays byte for byte
//! and an old record still says which wire version it holds. Frames are
//! appended and never rewritten: a recording cut off by a killed process is
//! readable up to its last complete frame, and the reader reports the
//! truncation instead of hiding it.

use std::io::{self, Read, Write};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::wire::DecodeError;
use crate::Message;

/// The file's first bytes: "RTGRUN", a zero, and [`FORMAT_VERSION`].
pub const MAGIC: [u8; 7] = *b"RTGRUN\0";
/// Version of the record layout (not of the messages inside).
pub const FORMAT_VERSION: u8 = 1;
/// Largest frame a reader accepts; guards against a corrupt length.
pub const MAX_FRAME_LEN: u32 = 1 << 20;

/// What the record is about, written once at the start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunHeader {
    /// Who wrote it (e.g. "rtg-plant-sim 0.1.0").
    pub writer: String,
    /// The scenario's name.
    pub scenario: String,
    /// Wall clock at the start, ns since the epoch.
    pub started_unix_ns: u64,
    /// Which clock `Entry::receive_time_ns` is on.
    pub clock: RecordClock,
    /// Free text (e.g. the command line).
    pub note: String,
}

/// The clock of the receive times in a record.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RecordClock {
    /// Wall clock, ns since the Unix epoch.
    UnixWall,
    /// The plant's simulated clock, ns since the start of the run (in-process
    /// runs, which have no network to receive from).
    Simulated,
}

/// One recorded message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// When the recorder received (or, in-process, produced) the message, ns
    /// on the header's clock.
    pub receive_time_ns: u64,
    /// The message as it crossed the wire (envelope included).
    pub payload: Vec<u8>,
}

impl Entry {
    /// Decodes the payload.
    pub fn message(&self) -> Result<Message, DecodeError> {
        Message::decode_any(&self.payload)
    }
}

/// Why a record cannot be read (further).
#[derive(Debug, Error)]
pub enum RecordError {
    /// The underlying file failed.
    #[error("run record I/O: {0}")]
    Io(#[from] io::Error),
    /// Not a run record at all.
    #[error("not a run record (bad magic bytes)")]
    BadMagic,
    /// A run record of another layout version.
    #[error("run record format version {found}, this build reads version {FORMAT_VERSION}")]
    Version {
        /// Version found.
        found: u8,
    },
    /// The file ends inside a frame: the writer was cut off.
    #[error("record truncated after {complete_frames} complete frames ({partial_bytes} bytes of a partial frame)")]
    Truncated {
        /// Frames read intact before the cut.
        complete_frames: u64,
        /// Bytes of the incomplete frame.
        partial_bytes: usize,
    },
    /// A frame's checksum does not match its body.
    #[error("frame {index}: checksum mismatch (corrupt record)")]
    Checksum {
        /// Index of the frame (0 is the header).
        index: u64,
    },
    /// A frame's length is impossible.
    #[error("frame {index}: length {len} exceeds the {MAX_FRAME_LEN}-byte limit (corrupt record)")]
    FrameTooLong {
        /// Index of the frame.
        index: u64,
        /// The length read.
        len: u32,
    },
    /// A frame's body is not a valid header or entry.
    #[error("frame {index}: {reason}")]
    Body {
        /// Index of the frame.
        index: u64,
        /// What postcard said.
        reason: String,
    },
}

/// Appends frames to a run record.
pub struct RecordWriter<W: Write> {
    out: W,
    frames: u64,
    scratch: Vec<u8>,
}

impl<W: Write> RecordWriter<W> {
    /// Writes the magic and the header.
    pub fn new(mut out: W, header: &RunHeader) -> io::Result<Self> {
        out.write_all(&MAGIC)?;
        out.write_all(&[FORMAT_VERSION])?;
        let mut w = RecordWriter {
            out,
            frames: 0,
            scratch: Vec::with_capacity(128),
        };
        w.write_frame(header)?;
        Ok(w)
    }

    /// Appends one message as received at `receive_time_ns`.
    pub fn append(&mut self, receive_time_ns: u64, payload: &[u8]) -> io::Result<()> {
        #[derive(Serialize)]
        struct EntryRef<'a> {
            receive_time_ns: u64,
            payload: &'a [u8],
        }
        self.write_frame(&EntryRef {
            receive_time_ns,
            payload,
        })
    }

    fn write_frame<T: Serialize>(&mut self, body: &T) -> io::Result<()> {
        self.scratch.clear();
        postcard::to_io(body, &mut self.scratch)
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
        let len = u32::try_from(self.scratch.len())
            .ok()
            .filter(|l| *l <= MAX_FRAME_LEN)
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "record frame too long"))?;
        self.out.write_all(&len.to_le_bytes())?;
        self.out
            .write_all(&crc32fast::hash(&self.scratch).to_le_bytes())?;
        self.out.write_all(&self.scratch)?;
        self.frames += 1;
        Ok(())
    }

    /// Entries written so far (the header not counted).
    pub fn entries(&self) -> u64 {
        self.frames.saturating_sub(1)
    }

    /// Pushes what was appended to the underlying writer (a recorder that
    /// may be killed flushes once per period, so the record is complete up
    /// to its last period).
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the inner writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// Reads a run record frame by frame.
pub struct RecordReader<R: Read> {
    input: R,
    header: RunHeader,
    frames: u64,
    done: bool,
}

impl<R: Read> RecordReader<R> {
    /// Checks the magic and reads the header.
    pub fn new(mut input: R) -> Result<Self, RecordError> {
        let mut magic = [0u8; 8];
        input.read_exact(&mut magic).map_err(|e| match e.kind() {
            io::ErrorKind::UnexpectedEof => RecordError::BadMagic,
            _ => RecordError::Io(e),
        })?;
        if magic[..7] != MAGIC {
            return Err(RecordError::BadMagic);
        }
        if magic[7] != FORMAT_VERSION {
            return Err(RecordError::Version { found: magic[7] });
        }
        let body = read_frame(&mut input, 0)?.ok_or(RecordError::Truncated {
            complete_frames: 0,
            partial_bytes: 0,
        })?;
        let header = postcard::from_bytes(&body).map_err(|e| RecordError::Body {
            index: 0,
            reason: e.to_string(),
        })?;
        Ok(RecordReader {
            input,
            header,
            frames: 1,
            done: false,
        })
    }

    /// The run's header.
    pub fn header(&self) -> &RunHeader {
        &self.header
    }
}

impl<R: Read> Iterator for RecordReader<R> {
    type Item = Result<Entry, RecordError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let result = match read_frame(&mut self.input, self.frames) {
            Ok(None) => {
                self.done = true;
                return None;
            }
            Ok(Some(body)) => postcard::from_bytes::<Entry>(&body).map_err(|e| RecordError::Body {
                index: self.frames,
                reason: e.to_string(),
            }),
            Err(RecordError::Truncated { partial_bytes, .. }) => Err(RecordError::Truncated {
                complete_frames: self.frames - 1,
                partial_bytes,
            }),
            Err(e) => Err(e),
        };
        self.frames += 1;
        // After a bad frame nothing that follows can be trusted to be aligned.
        if result.is_err() {
            self.done = true;
        }
        Some(result)
    }
}

/// Reads one frame; `Ok(None)` at a clean end of file.
fn read_frame<R: Read>(input: &mut R, index: u64) -> Result<Option<Vec<u8>>, RecordError> {
    let mut head = [0u8; 8];
    let got = read_full(input, &mut head)?;
    if got == 0 {
        return Ok(None);
    }
    if got < head.len() {
        return Err(RecordError::Truncated {
            complete_frames: index,
            partial_bytes: got,
        });
    }
    let len = u32::from_le_bytes([head[0], head[1], head[2], head[3]]);
    let crc = u32::from_le_bytes([head[4], head[5], head[6], head[7]]);
    if len > MAX_FRAME_LEN {
        return Err(RecordError::FrameTooLong { index, len });
    }
    let mut body = vec![0u8; len as usize];
    let got = read_full(input, &mut body)?;
    if got < body.len() {
        return Err(RecordError::Truncated {
            complete_frames: index,
            partial_bytes: head.len() + got,
        });
    }
    if crc32fast::hash(&body) != crc {
        return Err(RecordError::Checksum { index });
    }
    Ok(Some(body))
}

/// Reads until `buf` is full or the input ends; returns the bytes read.
fn read_full<R: Read>(input: &mut R, buf: &mut [u8]) -> io::Result<usize> {
    let mut filled = 0;
    while filled < buf.len() {
        match input.read(&mut buf[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(filled)
}

/// Counts the gaps in a stream of sequence numbers, so that a record (or a
/// live subscriber) can say exactly what was missed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct GapCounter {
    next: Option<u64>,
    /// Sequence numbers skipped over.
    pub missing: u64,
    /// Sequence numbers seen at or below one already seen.
    pub out_of_order: u64,
    /// Sequence numbers seen in order.
    pub received: u64,
}

impl GapCounter {
    /// Accounts for one received sequence number.
    pub fn observe(&mut self, seq: u64) {
        match self.next {
            Some(next) if seq < next => self.out_of_order += 1,
            Some(next) => {
                self.missing += seq - next;
                self.received += 1;
                self.next = Some(seq + 1);
            }
            None => {
                self.received += 1;
                self.next = Some(seq + 1);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> RunHeader {
        RunHeader {
            writer: "test".into(),
            scenario: "unit".into(),
            started_unix_ns: 1,
            clock: RecordClock::Simulated,
            note: String::new(),
        }
    }

    fn sample_record() -> Vec<u8> {
        let mut w = RecordWriter::new(Vec::new(), &header()).unwrap();
        for k in 0..5u8 {
            w.append(u64::from(k) * 10, &[1, 2, k]).unwrap();
        }
        assert_eq!(w.entries(), 5);
        w.finish().unwrap()
    }

    #[test]
    fn round_trips() {
        let bytes = sample_record();
        let r = RecordReader::new(&bytes[..]).unwrap();
        assert_eq!(r.header(), &header());
        let entries: Vec<Entry> = r.map(|e| e.unwrap()).collect();
        assert_eq!(entries.len(), 5);
        assert_eq!(entries[3].receive_time_ns, 30);
        assert_eq!(entries[3].payload, vec![1, 2, 3]);
    }

    #[test]
    fn a_cut_off_record_reads_to_its_last_complete_frame() {
        let bytes = sample_record();
        for cut in 1..12 {
            let r = RecordReader::new(&bytes[..bytes.len() - cut]).unwrap();
            let results: Vec<_> = r.collect();
            let good = results.iter().filter(|r| r.is_ok()).count();
            assert_eq!(good, 4, "cut {cut}");
            assert!(matches!(
                results.last(),
                Some(Err(RecordError::Truncated {
                    complete_frames: 4,
                    ..
                }))
            ));
        }
    }

    #[test]
    fn corruption_is_detected() {
        let mut bytes = sample_record();
        let n = bytes.len();
        bytes[n - 1] ^= 0xff;
        let last = RecordReader::new(&bytes[..]).unwrap().last().unwrap();
        assert!(matches!(last, Err(RecordError::Checksum { index: 5 })));
        assert!(matches!(
            RecordReader::new(&b"NOTARECORD"[..]),
            Err(RecordError::BadMagic)
        ));
    }

    #[test]
    fn gaps_are_counted() {
        let mut g = GapCounter::default();
        for s in [0, 1, 2, 5, 6, 4, 7] {
            g.observe(s);
        }
        assert_eq!(g.missing, 2);
        assert_eq!(g.out_of_order, 1);
        assert_eq!(g.received, 6);
    }
}
