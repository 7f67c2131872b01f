//! A recording on disk: MCAP (JSON messages, a JSON schema per channel,
//! chunked so that a recording cut off by a killed process is readable up
//! to its last complete chunk, each chunk compressed with zstd unless told
//! otherwise) and CSV (one file per channel), rotated by
//! size or time, with every message counted and every gap in a stream's
//! sequence numbers counted.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use protocol::record::GapCounter;
use protocol::Message;
use serde::Serialize;

use crate::channel::{self, ChannelId, Columns};
use crate::site_link::{SiteLinkAccount, SiteLinkLedger};

/// Why a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// A file could not be made or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The MCAP writer refused.
    #[error("{path}: MCAP: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// Why.
        source: mcap::McapError,
    },
    /// Neither format was asked for.
    #[error("nothing to write: ask for MCAP, CSV or both")]
    NoFormat,
}

/// How to record.
#[derive(Debug, Clone)]
pub struct RecordingOptions {
    /// The directory the files go to (created).
    pub dir: PathBuf,
    /// The files' name prefix: `<prefix>-000.mcap`,
    /// `<prefix>-000-crane41-state.csv`.
    pub prefix: String,
    /// Write MCAP.
    pub mcap: bool,
    /// Write CSV.
    pub csv: bool,
    /// Start a new segment (a new set of files) after this many bytes.
    pub rotate_bytes: Option<u64>,
    /// Start a new segment after this long (on the messages' receive
    /// clock).
    pub rotate_after: Option<Duration>,
    /// MCAP chunk size, bytes: what a killed recorder can lose at most
    /// (with [`Recording::flush`] once a second, at most a second's worth).
    pub chunk_bytes: u64,
    /// How each MCAP chunk is compressed.
    pub compression: ChunkCompression,
}

/// How an MCAP chunk is compressed. zstd by default: the JSON messages of a
/// crane shrink about tenfold (BENCHMARKS.md, "Recording size"), and every
/// MCAP reader (Foxglove, the PyPI reader with `zstandard`) reads it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ChunkCompression {
    /// zstd at its default level.
    #[default]
    Zstd,
    /// Uncompressed chunks (for readers without zstd).
    None,
}

impl ChunkCompression {
    fn mcap(self) -> Option<mcap::Compression> {
        match self {
            ChunkCompression::Zstd => Some(mcap::Compression::Zstd),
            ChunkCompression::None => None,
        }
    }
}

impl RecordingOptions {
    /// MCAP and CSV into `dir`, no rotation, 64 KiB chunks, compressed
    /// with zstd.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        RecordingOptions {
            dir: dir.into(),
            prefix: "rtg".into(),
            mcap: true,
            csv: true,
            rotate_bytes: None,
            rotate_after: None,
            chunk_bytes: 64 * 1024,
            compression: ChunkCompression::default(),
        }
    }
}

/// One channel's count.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct ChannelCount {
    /// The MCAP topic.
    pub topic: String,
    /// Messages written.
    pub messages: u64,
    /// Sequence numbers skipped (streams only: state, cmd, telemetry,
    /// loop).
    pub missing: u64,
    /// Sequence numbers at or below one already seen.
    pub out_of_order: u64,
    /// The first and the last sequence number seen (streams only): what
    /// was missed before the first or after the last is not a gap the
    /// recorder can see, but a reader that knows the run's length can.
    pub seq_range: Option<(u64, u64)>,
}

/// What a recording holds, printed as JSON at the end.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct RecordingSummary {
    /// Every channel.
    pub channels: Vec<ChannelCount>,
    /// Payloads that were not a message (counted, not written).
    pub malformed: u64,
    /// Messages whose key names another crane than the message itself
    /// (written, and counted: a message that crossed cranes).
    pub crossed: u64,
    /// Every file written, in order.
    pub files: Vec<PathBuf>,
    /// Each crane's site link, where its router reported it (two-level
    /// layout): what was put, dropped by the rule, received and lost.
    #[serde(default)]
    pub site_links: Vec<SiteLinkAccount>,
}

struct CsvFile {
    columns: Columns,
    out: BufWriter<File>,
    path: PathBuf,
}

/// One set of files (a rotation period).
struct Segment {
    index: u32,
    mcap: Option<(mcap::Writer<BufWriter<File>>, PathBuf)>,
    mcap_channels: BTreeMap<ChannelId, u16>,
    csv: BTreeMap<ChannelId, CsvFile>,
    bytes: u64,
    first_ns: Option<u64>,
}

/// A recording in progress.
pub struct Recording {
    options: RecordingOptions,
    segment: Option<Segment>,
    next_index: u32,
    gaps: BTreeMap<ChannelId, GapCounter>,
    seq_ranges: BTreeMap<ChannelId, (u64, u64)>,
    counts: BTreeMap<ChannelId, u64>,
    malformed: u64,
    crossed: u64,
    files: Vec<PathBuf>,
    site_links: SiteLinkLedger,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RecordingError + '_ {
    move |source| RecordingError::Io {
        path: path.to_owned(),
        source,
    }
}

fn mcap_err(path: &Path) -> impl FnOnce(mcap::McapError) -> RecordingError + '_ {
    move |source| RecordingError::Mcap {
        path: path.to_owned(),
        source,
    }
}

impl Recording {
    /// Starts a recording (its first files are made with its first
    /// message).
    pub fn create(options: RecordingOptions) -> Result<Self, RecordingError> {
        if !options.mcap && !options.csv {
            return Err(RecordingError::NoFormat);
        }
        std::fs::create_dir_all(&options.dir).map_err(io_err(&options.dir))?;
        Ok(Recording {
            options,
            segment: None,
            next_index: 0,
            gaps: BTreeMap::new(),
            seq_ranges: BTreeMap::new(),
            counts: BTreeMap::new(),
            malformed: 0,
            crossed: 0,
            files: Vec::new(),
            site_links: SiteLinkLedger::default(),
        })
    }

    /// Records one payload as received (envelope included) at
    /// `receive_unix_ns`. A payload that is not a message is counted.
    pub fn record(&mut self, receive_unix_ns: u64, payload: &[u8]) -> Result<(), RecordingError> {
        match Message::decode_any(payload) {
            Ok(message) => self.record_message(receive_unix_ns, &message),
            Err(_) => {
                self.malformed += 1;
                Ok(())
            }
        }
    }

    /// Records one payload received on `key`; a message whose crane is not
    /// the key's is counted as crossed.
    pub fn record_from(
        &mut self,
        key: &str,
        receive_unix_ns: u64,
        payload: &[u8],
    ) -> Result<(), RecordingError> {
        match Message::decode_any(payload) {
            Ok(message) => {
                if protocol::keys::crane_of(key) != Some(message.crane_id()) {
                    self.crossed += 1;
                }
                self.record_message(receive_unix_ns, &message)
            }
            Err(_) => {
                self.malformed += 1;
                Ok(())
            }
        }
    }

    /// Records one decoded message.
    pub fn record_message(
        &mut self,
        receive_unix_ns: u64,
        message: &Message,
    ) -> Result<(), RecordingError> {
        let id = ChannelId::of(message);
        self.site_links.observe(message);
        if let Some(seq) = channel::stream_seq(message) {
            self.gaps.entry(id).or_default().observe(seq);
            let range = self.seq_ranges.entry(id).or_insert((seq, seq));
            *range = (range.0.min(seq), range.1.max(seq));
        }
        let count = self.counts.entry(id).or_default();
        *count += 1;
        let sequence = *count as u32;
        if self.rotation_due(receive_unix_ns) {
            self.close_segment()?;
        }
        if self.segment.is_none() {
            self.segment = Some(self.open_segment()?);
        }
        let options = &self.options;
        let files = &mut self.files;
        let Some(segment) = self.segment.as_mut() else {
            unreachable!("opened above")
        };
        segment.first_ns.get_or_insert(receive_unix_ns);
        let json = channel::to_json(message);
        if let Some((writer, path)) = segment.mcap.as_mut() {
            let channel_id = match segment.mcap_channels.get(&id) {
                Some(c) => *c,
                None => {
                    let (name, schema) = channel::schema(id.kind);
                    let schema_id = writer
                        .add_schema(name, "jsonschema", schema.as_bytes())
                        .map_err(mcap_err(path))?;
                    let c = writer
                        .add_channel(schema_id, &id.topic(), "json", &BTreeMap::new())
                        .map_err(mcap_err(path))?;
                    segment.mcap_channels.insert(id, c);
                    c
                }
            };
            let data = json.to_string();
            writer
                .write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id,
                        sequence,
                        log_time: receive_unix_ns,
                        publish_time: publish_ns(message).unwrap_or(receive_unix_ns),
                    },
                    data.as_bytes(),
                )
                .map_err(mcap_err(path))?;
            segment.bytes += data.len() as u64;
        }
        if options.csv {
            if !segment.csv.contains_key(&id) {
                let path = options.dir.join(format!(
                    "{}-{:03}-{}.csv",
                    options.prefix,
                    segment.index,
                    id.stem()
                ));
                let file = File::create(&path).map_err(io_err(&path))?;
                let columns = Columns::of(&json);
                let mut out = BufWriter::new(file);
                writeln!(out, "receive_unix_ns,{}", columns.0.join(",")).map_err(io_err(&path))?;
                files.push(path.clone());
                segment.csv.insert(id, CsvFile { columns, out, path });
            }
            let csv = segment.csv.get_mut(&id).unwrap_or_else(|| unreachable!());
            let row = format!("{receive_unix_ns},{}\n", csv.columns.row(&json).join(","));
            csv.out
                .write_all(row.as_bytes())
                .map_err(io_err(&csv.path))?;
            segment.bytes += row.len() as u64;
        }
        Ok(())
    }

    fn rotation_due(&self, now_ns: u64) -> bool {
        let Some(segment) = &self.segment else {
            return false;
        };
        let by_size = self
            .options
            .rotate_bytes
            .is_some_and(|max| segment.bytes >= max);
        let by_time = match (self.options.rotate_after, segment.first_ns) {
            (Some(after), Some(first)) => now_ns.saturating_sub(first) >= after.as_nanos() as u64,
            _ => false,
        };
        by_size || by_time
    }

    fn open_segment(&mut self) -> Result<Segment, RecordingError> {
        let index = self.next_index;
        self.next_index += 1;
        let mcap = if self.options.mcap {
            let path = self
                .options
                .dir
                .join(format!("{}-{index:03}.mcap", self.options.prefix));
            let file = File::create(&path).map_err(io_err(&path))?;
            let writer = mcap::WriteOptions::new()
                .compression(self.options.compression.mcap())
                .profile("")
                .chunk_size(Some(self.options.chunk_bytes))
                .create(BufWriter::new(file))
                .map_err(mcap_err(&path))?;
            self.files.push(path.clone());
            Some((writer, path))
        } else {
            None
        };
        Ok(Segment {
            index,
            mcap,
            mcap_channels: BTreeMap::new(),
            csv: BTreeMap::new(),
            bytes: 0,
            first_ns: None,
        })
    }

    fn close_segment(&mut self) -> Result<(), RecordingError> {
        let Some(mut segment) = self.segment.take() else {
            return Ok(());
        };
        if let Some((mut writer, path)) = segment.mcap.take() {
            writer.finish().map_err(mcap_err(&path))?;
            writer.into_inner().flush().map_err(io_err(&path))?;
        }
        for csv in segment.csv.values_mut() {
            csv.out.flush().map_err(io_err(&csv.path))?;
        }
        Ok(())
    }

    /// Makes everything so far durable: closes the MCAP chunk in progress
    /// (a reader sees up to here even if the process dies now) and flushes
    /// the CSV files.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        let Some(segment) = self.segment.as_mut() else {
            return Ok(());
        };
        if let Some((writer, path)) = segment.mcap.as_mut() {
            writer.flush().map_err(mcap_err(path))?;
        }
        for csv in segment.csv.values_mut() {
            csv.out.flush().map_err(io_err(&csv.path))?;
        }
        Ok(())
    }

    /// What was recorded so far.
    pub fn summary(&self) -> RecordingSummary {
        RecordingSummary {
            channels: self
                .counts
                .iter()
                .map(|(id, messages)| {
                    let gaps = self.gaps.get(id).cloned().unwrap_or_default();
                    ChannelCount {
                        topic: id.topic(),
                        messages: *messages,
                        missing: gaps.missing,
                        out_of_order: gaps.out_of_order,
                        seq_range: self.seq_ranges.get(id).copied(),
                    }
                })
                .collect(),
            malformed: self.malformed,
            crossed: self.crossed,
            files: self.files.clone(),
            site_links: self.site_links.accounts(),
        }
    }

    /// Closes the files (the MCAP summary and index are written).
    pub fn finish(mut self) -> Result<RecordingSummary, RecordingError> {
        self.close_segment()?;
        Ok(self.summary())
    }
}

/// The message's own publish time, where it carries one.
fn publish_ns(message: &Message) -> Option<u64> {
    match message {
        Message::State(m) => Some(m.publish_unix_ns),
        Message::Command(m) => Some(m.publish_unix_ns),
        Message::ControllerTelemetry(m) => Some(m.publish_unix_ns),
        Message::LoopTelemetry(m) => Some(m.publish_unix_ns),
        Message::Health(m) => Some(m.time_unix_ns),
        Message::Operator(m) => Some(m.time_unix_ns),
        Message::Status(m) => Some(m.time_unix_ns),
        Message::SiteLink(m) => Some(m.publish_unix_ns),
    }
    .filter(|&t| t > 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures;

    /// Records `n` state samples of a swinging crane as MCAP only, and
    /// returns the file's size and its messages read back.
    fn record_states(compression: ChunkCompression, n: u64) -> (u64, Vec<Vec<u8>>) {
        let dir = tempfile::tempdir().unwrap();
        let mut options = RecordingOptions::new(dir.path());
        options.csv = false;
        options.compression = compression;
        let mut recording = Recording::create(options).unwrap();
        for seq in 0..n {
            let twist = 0.1 * (seq as f64 * 0.05).sin();
            let payload = protocol::encode(&fixtures::state(41, seq, twist));
            recording.record(seq * 10_000_000, &payload).unwrap();
        }
        let summary = recording.finish().unwrap();
        let path = &summary.files[0];
        let bytes = std::fs::read(path).unwrap();
        let messages = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap().data.into_owned())
            .collect();
        (bytes.len() as u64, messages)
    }

    #[test]
    fn zstd_chunks_read_back_the_same_messages_in_far_fewer_bytes() {
        let (plain_bytes, plain) = record_states(ChunkCompression::None, 3000);
        let (zstd_bytes, zstd) = record_states(ChunkCompression::Zstd, 3000);
        assert_eq!(plain.len(), 3000);
        assert_eq!(plain, zstd);
        assert!(
            zstd_bytes * 3 < plain_bytes,
            "zstd {zstd_bytes} B against {plain_bytes} B uncompressed"
        );
    }
}
