//! Replay: a gateway's CAN log played back through the pure [`Cycle`] in
//! place of the bus, with no controller and no clock, to reproduce the
//! state samples the run published, bit for bit (their wall-clock publish
//! time aside).
//!
//! What the replay needs, and where it finds it:
//! - the frames and the order the gateway handled them in: the candump log,
//!   whose lines the link writes as it sends (` T`) and receives (` R`);
//! - the times the cycle saw: the log's timestamps (the live loop only ever
//!   gives the cycle times as the log keeps them, see
//!   [`crate::link::log_time_ns`], and ends a collection on a frame's time,
//!   see [`Cycle::collection_end_ns`]);
//! - the drives' positions at the end of the bring-up: their last 0x6064
//!   SDO upload before the first SYNC;
//! - the commands the gate accepted and the operator's commands: the
//!   gateway's run record, in the order it wrote them (operator commands
//!   with the time they took effect, between two SYNCs).
//!
//! Every log line is consumed and counted by kind. The cycle's own output
//! is checked too: the RPDOs it computes for each period must equal the
//! ones the log says were sent, so the replay also verifies the command
//! path, not only the samples.
//!
//! Limit, by construction rather than by chance: where the live loop ended
//! a collection on its timeout (an incomplete SYNC, so a fault case), the
//! log cannot say which late frames the gateway had read before the
//! window's end; the replay takes a received frame stamped after the
//! window's end as read after it. A divergence this causes is reported
//! (`rpdo_mismatches`, `commands_refused`, `differing`), never hidden.

use std::collections::VecDeque;
use std::io::{BufRead, Read};

use protocol::can::candump::{CandumpError, Direction, LogLine};
use protocol::can::canopen::{self, Message as CanMessage};
use protocol::can::sdo::Response;
use protocol::can::CanFrame;
use protocol::record::{RecordError, RecordReader};
use protocol::{
    encode, ActuatorCommand, CraneId, DecodeError, Message, OperatorAction, StateSample, StatusBits,
};
use serde::Serialize;
use thiserror::Error;

use crate::config::GatewayConfig;
use crate::cycle::{Cycle, FrameCounts, SafetyEvent};

const LOCKSTEP: &str = "lockstep";

/// The run record's header note the gateway writes; the replay reads the
/// clock mode back from it (it sets the samples' LOCKSTEP bit and the
/// collection window).
pub fn record_note(lockstep: bool, crane: CraneId, bus: &str) -> String {
    let mode = if lockstep { LOCKSTEP } else { "real time" };
    format!("gateway, {mode}, crane {crane}, bus {bus}")
}

/// Whether a note written by [`record_note`] says lockstep; `None` if the
/// note is not a gateway's.
pub fn note_is_lockstep(note: &str) -> Option<bool> {
    let mut parts = note.split(", ");
    (parts.next() == Some("gateway")).then_some(())?;
    Some(parts.next()? == LOCKSTEP)
}

/// Why a replay cannot run.
#[derive(Debug, Error)]
pub enum ReplayError {
    /// The log cannot be read.
    #[error("reading the CAN log: {0}")]
    Io(#[from] std::io::Error),
    /// A line is not a candump line.
    #[error("CAN log line {line}: {source}")]
    Log {
        /// 1-based line number.
        line: usize,
        /// Why.
        source: CandumpError,
    },
    /// The run never sent a SYNC.
    #[error("the CAN log has no SYNC sent: the run never left its bring-up")]
    NoSync,
    /// The bring-up part of the log lacks a drive's position.
    #[error("the CAN log's bring-up holds no position upload (0x6064) from drive node {node}")]
    NoPosition {
        /// The drive's node id.
        node: u8,
    },
    /// The run record cannot be read.
    #[error("run record: {0}")]
    Record(#[from] RecordError),
    /// A run record entry is not a message.
    #[error("run record entry {index}: {source}")]
    Entry {
        /// 0-based entry index.
        index: usize,
        /// Why.
        source: DecodeError,
    },
    /// The run record is not a gateway's.
    #[error(
        "the run record's note {0:?} is not a gateway's: replay needs the gateway's own record"
    )]
    NotAGatewayRecord(String),
}

/// What a replay consumed and reproduced.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct ReplaySummary {
    /// Log lines read (every one is counted below exactly once).
    pub lines: u64,
    /// Lines of the bring-up (before the first period's RPDOs).
    pub bring_up_frames: u64,
    /// Received frames handed to the cycle.
    pub received_frames: u64,
    /// Sent RPDOs and SYNCs of the periods.
    pub period_frames: u64,
    /// RPDOs sent again while waiting for a controller (lockstep).
    pub repeated_rpdos: u64,
    /// The gateway's own heartbeats.
    pub own_heartbeats: u64,
    /// Frames the gateway sent to configure a rebooted node again mid-run
    /// (SDO requests, its NMT start), before an acknowledge.
    pub reconfiguration_sent: u64,
    /// Other frames the gateway sent after the bring-up.
    pub other_sent: u64,
    /// Periods (SYNCs) replayed.
    pub periods: u64,
    /// Samples the replay produced.
    pub samples: u64,
    /// Of those, identical to the record's sample of the same seq (publish
    /// time aside).
    pub identical: u64,
    /// Of those, different from the record's.
    pub differing: u64,
    /// Samples the record has and the replay did not produce, and the
    /// other way round.
    pub missing: u64,
    /// Samples the replay produced that the record lacks.
    pub extra: u64,
    /// Recorded commands offered to the gate.
    pub commands_offered: u64,
    /// Of those, refused (the run accepted them: a divergence).
    pub commands_refused: u64,
    /// Operator acknowledges applied.
    pub acknowledges: u64,
    /// Operator commands applied (acknowledge, enable, disable).
    pub operator_commands: u64,
    /// Sent RPDOs that differ from what the cycle computes.
    pub rpdo_mismatches: u64,
    /// Whether the run record ended in a cut-off entry (a killed gateway):
    /// the replay used what came before it.
    pub record_cut_off: bool,
    /// RPDOs the log ends with after its last SYNC that are not that
    /// period's: the next period's, its SYNC never sent (a gateway killed
    /// between them). They belong to no period, so they are counted here,
    /// not as mismatches.
    pub unsynced_tail_rpdos: u64,
    /// What the cycle counted.
    pub cycle: FrameCounts,
}

impl ReplaySummary {
    /// Whether the replay reproduced the run exactly: every sample
    /// identical and none missing or extra, every RPDO as sent, every
    /// recorded command accepted again.
    pub fn exact(&self) -> bool {
        self.differing == 0
            && self.missing == 0
            && self.extra == 0
            && self.rpdo_mismatches == 0
            && self.commands_refused == 0
    }
}

/// A replay's result.
#[derive(Debug, Clone)]
pub struct Replayed {
    /// The counts.
    pub summary: ReplaySummary,
    /// The samples, in order, with `publish_unix_ns` set to the bus time
    /// their collection ended.
    pub samples: Vec<StateSample>,
    /// The safety events, with the period (SYNC index) that raised them.
    pub events: Vec<(u64, SafetyEvent)>,
    /// The couple's setpoint each period's RPDOs carried (drive 1, m).
    pub setpoints_m: Vec<f64>,
}

/// One logged frame.
#[derive(Debug, Clone, Copy)]
struct Line {
    time_ns: u64,
    frame: CanFrame,
    sent: bool,
}

/// What the record holds, in its order.
#[derive(Debug, Clone)]
enum Recorded {
    Sample(StateSample),
    Command(u64, ActuatorCommand),
    Operator(u64, OperatorAction),
}

/// Whether the gateway sent `frame`, for a log without direction marks
/// (can-utils' `candump -l` of the same bus): by CiA 301's pre-defined
/// connection set, as the bus's one master sends it: NMT (0x000), SYNC
/// (0x080), SDO requests (0x600 + node), RPDOs (0x200-0x57F by function
/// code). Its own heartbeat (0x700 + its node id) counts as received, as in
/// its own log: it is sent by the heartbeat thread on a connection of its
/// own, which the loop's connection receives like any other frame.
pub fn sent_by_the_master(frame: &CanFrame) -> bool {
    if frame.is_extended() || frame.is_error() {
        return false;
    }
    let id = frame.id();
    matches!(id, 0x000 | 0x080 | 0x601..=0x67F)
        || (0x201..=0x57F).contains(&id) && (id & 0x7F) != 0 && (id >> 7).is_multiple_of(2)
}

fn read_log(log: impl BufRead) -> Result<Vec<Line>, ReplayError> {
    let mut lines = Vec::new();
    for (i, text) in log.lines().enumerate() {
        let text = text?;
        if text.trim().is_empty() {
            continue;
        }
        let (parsed, direction) =
            LogLine::parse_with_direction(&text).map_err(|source| ReplayError::Log {
                line: i + 1,
                source,
            })?;
        let sent = match direction {
            Some(d) => d == Direction::Transmitted,
            None => sent_by_the_master(&parsed.frame),
        };
        lines.push(Line {
            time_ns: parsed.time_ns(),
            frame: parsed.frame,
            sent,
        });
    }
    Ok(lines)
}

/// The record's entries, whether it lockstepped, and whether it ends in a
/// cut-off entry.
fn read_record(record: impl Read) -> Result<(bool, Vec<Recorded>, bool), ReplayError> {
    let reader = RecordReader::new(record)?;
    let note = reader.header().note.clone();
    let lockstep = note_is_lockstep(&note).ok_or(ReplayError::NotAGatewayRecord(note))?;
    let mut out = Vec::new();
    for (index, entry) in reader.enumerate() {
        let entry = match entry {
            Ok(e) => e,
            Err(RecordError::Truncated { .. }) => return Ok((lockstep, out, true)),
            Err(e) => return Err(e.into()),
        };
        let message = entry
            .message()
            .map_err(|source| ReplayError::Entry { index, source })?;
        match message {
            Message::State(s) => out.push(Recorded::Sample(s)),
            Message::Command(c) => out.push(Recorded::Command(entry.receive_time_ns, c)),
            Message::Operator(op) => out.push(Recorded::Operator(entry.receive_time_ns, op.action)),
            _ => {}
        }
    }
    Ok((lockstep, out, false))
}

fn is_sync(frame: &CanFrame) -> bool {
    !frame.is_extended() && !frame.is_remote() && frame.id() == canopen::SYNC_COB
}

/// The drives' positions the bring-up left them at: each drive's last
/// expedited upload of 0x6064:0.
fn bring_up_positions(config: &GatewayConfig, lines: &[Line]) -> Result<[i32; 2], ReplayError> {
    let mut positions = [None; 2];
    for l in lines.iter().filter(|l| !l.sent) {
        let Ok(CanMessage::SdoResponse { node }) = CanMessage::decode(&l.frame) else {
            continue;
        };
        let Some(i) = (0..2).find(|&i| config.can.drive_node_ids[i] == node.get()) else {
            continue;
        };
        if let Ok(Response::InitiateUpload {
            index: 0x6064,
            sub_index: 0,
            expedited: Some(bytes),
            ..
        }) = Response::decode(l.frame.data())
        {
            if let Ok(b) = <[u8; 4]>::try_from(bytes.as_slice()) {
                positions[i] = Some(i32::from_le_bytes(b));
            }
        }
    }
    let get = |i: usize| {
        positions[i].ok_or(ReplayError::NoPosition {
            node: config.can.drive_node_ids[i],
        })
    };
    Ok([get(0)?, get(1)?])
}

/// Replays `log` (the gateway's `--candump`) with the commands of `record`
/// (its `--record`) through a fresh cycle for `config`.
pub fn replay(
    config: &GatewayConfig,
    log: impl BufRead,
    record: impl Read,
) -> Result<Replayed, ReplayError> {
    let lines = read_log(log)?;
    let (lockstep, recorded, record_cut_off) = read_record(record)?;
    let rpdo_cobs = [config.can.drive_rpdo_cob(0), config.can.drive_rpdo_cob(1)];
    let own_heartbeat = canopen::HEARTBEAT_BASE + u32::from(config.gateway.node_id);
    let is_rpdo = |f: &CanFrame| !f.is_extended() && rpdo_cobs.contains(&f.id());

    let (syncs, starts) = periods_of(&lines, is_rpdo);
    let first = *starts.first().ok_or(ReplayError::NoSync)?;
    let positions = bring_up_positions(config, &lines[..first])?;
    let sync_times: Vec<u64> = syncs.iter().map(|&s| lines[s].time_ns).collect();

    let periods = syncs.len();
    let (commands, operator, expected) = by_period(&recorded, &sync_times, periods);

    let mut summary = ReplaySummary {
        lines: lines.len() as u64,
        bring_up_frames: first as u64,
        record_cut_off,
        ..ReplaySummary::default()
    };
    let mut events = Vec::new();
    let mut setpoints_m = Vec::with_capacity(periods);
    let window_ns = config.collection_window(lockstep).as_nanos() as u64;
    let mut cycle = Cycle::new(config.clone(), positions);
    if lockstep {
        cycle = cycle.in_lockstep();
    }
    let mut samples = Vec::new();
    let mut missed_last = false;
    // Nodes started one by one since the last acknowledge (rebooted nodes
    // configured again).
    let mut started: Vec<u8> = Vec::new();
    let mut starting: Vec<u8> = Vec::new();
    for p in 0..periods {
        take_operator(
            &mut cycle,
            &operator[p],
            p,
            &mut started,
            &mut events,
            &mut summary,
        );
        let (frames, raised) = cycle.next_sync(sync_times[p]);
        events.extend(raised.into_iter().map(|e| (p as u64, e)));
        setpoints_m.push(cycle.gate().applied_m());
        summary.periods += 1;
        let rpdos: Vec<CanFrame> = frames.iter().filter(|f| is_rpdo(f)).copied().collect();
        let end = starts.get(p + 1).copied().unwrap_or(lines.len());
        let (logged_rpdos, before_sync): (Vec<&Line>, Vec<&Line>) =
            lines[starts[p]..syncs[p]].iter().partition(|l| l.sent);
        summary.period_frames += (logged_rpdos.len() + 1) as u64;
        if logged_rpdos.len() != rpdos.len()
            || logged_rpdos.iter().zip(&rpdos).any(|(l, f)| l.frame != *f)
        {
            summary.rpdo_mismatches += 1;
        }
        let collection_end = sync_times[p] + window_ns;
        let mut sampled = false;
        // What the bus carried between the RPDOs and the SYNC reached the
        // live gateway after it sent the SYNC.
        for line in before_sync.into_iter().chain(&lines[syncs[p] + 1..end]) {
            if !sampled {
                let window_over = if line.sent {
                    is_rpdo(&line.frame)
                } else {
                    line.time_ns >= collection_end
                };
                if cycle.complete() || window_over {
                    missed_last = take_sample(
                        &mut cycle,
                        p as u64,
                        window_ns,
                        lockstep,
                        missed_last,
                        &commands[p],
                        &mut samples,
                        &mut events,
                        &mut summary,
                    );
                    sampled = true;
                }
            }
            if !line.sent {
                // A started node's heartbeat in Operational: the live
                // master's reconfiguration of it succeeded.
                if let Ok(CanMessage::Heartbeat {
                    node,
                    state: canopen::NmtState::Operational,
                }) = CanMessage::decode(&line.frame)
                {
                    if let Some(i) = starting.iter().position(|n| *n == node.get()) {
                        started.push(starting.remove(i));
                    }
                }
                summary.received_frames += 1;
                let raised = cycle.on_frame(&line.frame, line.time_ns);
                events.extend(raised.into_iter().map(|e| (p as u64, e)));
            } else {
                count_sent(
                    &line.frame,
                    (own_heartbeat, &is_rpdo, &rpdos),
                    p + 1 == syncs.len(),
                    &mut starting,
                    &mut summary,
                );
            }
        }
        if !sampled {
            missed_last = take_sample(
                &mut cycle,
                p as u64,
                window_ns,
                lockstep,
                missed_last,
                &commands[p],
                &mut samples,
                &mut events,
                &mut summary,
            );
        }
    }
    summary.cycle = cycle.counts();
    if record_cut_off {
        // The cut-off entry may have been the last period's sample.
        let kept = expected.back().map_or(0, |s| s.seq);
        samples.retain(|s| s.seq <= kept);
        summary.samples = samples.len() as u64;
    }
    compare(&samples, expected, &mut summary);
    Ok(Replayed {
        summary,
        samples,
        events,
        setpoints_m,
    })
}

/// Takes period `k`'s sample as the live loop does, then offers the
/// commands the run accepted in that period's wait; returns the next
/// The log's periods: each SYNC the gateway sent, and where its period
/// begins (with its RPDOs, sent just before the SYNC).
fn periods_of(lines: &[Line], is_rpdo: impl Fn(&CanFrame) -> bool) -> (Vec<usize>, Vec<usize>) {
    let syncs: Vec<usize> = (0..lines.len())
        .filter(|&i| lines[i].sent && is_sync(&lines[i].frame))
        .collect();
    let starts: Vec<usize> = syncs
        .iter()
        .map(|&s| {
            // Exactly the cycle's two RPDOs: RPDOs sent again before
            // them (kept going during a node's reconfiguration) belong to
            // the period before. Frames received between them are skipped:
            // a log of the bus (candump -l) has them in the bus's order,
            // where the gateway's own log has them after the SYNC, when it
            // read them.
            let (mut start, mut rpdos, mut i) = (s, 0, s);
            while i > 0 && rpdos < 2 {
                i -= 1;
                if !lines[i].sent {
                    continue;
                }
                if !is_rpdo(&lines[i].frame) {
                    break;
                }
                rpdos += 1;
                start = i;
            }
            start
        })
        .collect();
    (syncs, starts)
}

/// The record's commands and acknowledges, by the period whose wait
/// (commands) or start (acknowledges) handled them, and its samples.
fn by_period(
    recorded: &[Recorded],
    sync_times: &[u64],
    periods: usize,
) -> (
    Vec<Vec<ActuatorCommand>>,
    Vec<Vec<OperatorAction>>,
    VecDeque<StateSample>,
) {
    let mut commands: Vec<Vec<ActuatorCommand>> = vec![Vec::new(); periods];
    let mut operator: Vec<Vec<OperatorAction>> = vec![Vec::new(); periods];
    let mut expected: VecDeque<StateSample> = VecDeque::new();
    // The seq of the next recorded sample after each entry.
    let mut next_sample = vec![None; recorded.len()];
    let mut after = None;
    for (i, r) in recorded.iter().enumerate().rev() {
        next_sample[i] = after;
        if let Recorded::Sample(s) = r {
            after = Some(s.seq as usize);
        }
    }
    let last_period = periods.saturating_sub(1);
    let mut last_sample = 0;
    for (i, r) in recorded.iter().enumerate() {
        match r {
            Recorded::Sample(s) => {
                last_sample = s.seq as usize;
                expected.push_back(*s);
            }
            Recorded::Command(received, c) => {
                // Handled in the wait of the period it arrived in, but never
                // before the sample the record has before it, nor at or
                // after the one it has after it.
                let by_time = sync_times
                    .partition_point(|&t| t <= *received)
                    .saturating_sub(1);
                let high = next_sample[i].map_or(last_period, |n| n.saturating_sub(1));
                let p = by_time.min(high).max(last_sample).min(last_period);
                commands[p].push(*c);
            }
            Recorded::Operator(at, action) => {
                // Taken between two periods, before the first SYNC after it.
                let p = sync_times.partition_point(|&t| t <= *at);
                if p < periods {
                    operator[p].push(*action);
                }
            }
        }
    }
    (commands, operator, expected)
}

/// The operator commands the live gateway took before period `p`'s SYNC,
/// taken here alike.
fn take_operator(
    cycle: &mut Cycle,
    actions: &[OperatorAction],
    p: usize,
    started: &mut Vec<u8>,
    events: &mut Vec<(u64, SafetyEvent)>,
    summary: &mut ReplaySummary,
) {
    for action in actions {
        match action {
            OperatorAction::AcknowledgeFault
            | OperatorAction::ConfirmSensor { .. }
            | OperatorAction::BringInsideTravel { .. } => {
                // The live gateway configured these rebooted nodes
                // again just before it acknowledged: its NMT start to
                // each is in the log.
                for node in started.drain(..) {
                    cycle.reconfigured(node);
                }
                // A refused acknowledge touched nothing live, and here.
                if let Some(Ok(cleared)) = cycle.acknowledging(*action) {
                    events.extend(cleared.into_iter().map(|e| (p as u64, e)));
                }
                summary.acknowledges += 1;
            }
            OperatorAction::Disable => cycle.disable(),
            OperatorAction::Enable => {
                let _ = cycle.enable();
            }
            OperatorAction::StartTest { test } => {
                let _ = cycle.start_test(*test);
            }
        }
        summary.operator_commands += 1;
    }
}

/// What tells the gateway's own frames apart: its heartbeat's COB-ID, the
/// RPDO test, and the period's RPDOs as the cycle made them.
type OwnFrames<'a> = (u32, &'a dyn Fn(&CanFrame) -> bool, &'a [CanFrame]);

/// Counts a frame the gateway sent within a period (its heartbeat, a
/// rebooted node's reconfiguration, a repeated RPDO, anything else).
fn count_sent(
    frame: &CanFrame,
    (own_heartbeat, is_rpdo, rpdos): OwnFrames<'_>,
    last_period: bool,
    starting: &mut Vec<u8>,
    summary: &mut ReplaySummary,
) {
    if frame.id() == own_heartbeat && !frame.is_extended() {
        summary.own_heartbeats += 1;
    } else if let Ok(CanMessage::Nmt {
        command: canopen::NmtCommand::Start,
        node: Some(node),
    }) = CanMessage::decode(frame)
    {
        summary.reconfiguration_sent += 1;
        starting.push(node.get());
    } else if !frame.is_extended()
        && (canopen::SDO_RX_BASE + 1..canopen::SDO_RX_BASE + 0x80).contains(&frame.id())
    {
        summary.reconfiguration_sent += 1;
    } else if is_rpdo(frame) {
        if rpdos.contains(frame) {
            summary.repeated_rpdos += 1;
        } else if last_period {
            summary.unsynced_tail_rpdos += 1;
        } else {
            summary.repeated_rpdos += 1;
            summary.rpdo_mismatches += 1;
        }
    } else {
        summary.other_sent += 1;
    }
}

/// sample's DEADLINE_MISSED bit.
#[allow(clippy::too_many_arguments)]
fn take_sample(
    cycle: &mut Cycle,
    k: u64,
    window_ns: u64,
    lockstep: bool,
    missed_last: bool,
    commands: &[ActuatorCommand],
    samples: &mut Vec<StateSample>,
    events: &mut Vec<(u64, SafetyEvent)>,
    summary: &mut ReplaySummary,
) -> bool {
    let end = cycle.collection_end_ns(window_ns);
    let (sample, raised) = cycle.sample(end);
    events.extend(raised.into_iter().map(|e| (k, e)));
    let published = sample.is_some();
    let latched_at_sample = !cycle.latched().is_empty() || cycle.test_refuses_commands();
    if let Some(mut s) = sample {
        s.status.set(StatusBits::DEADLINE_MISSED, missed_last);
        if lockstep {
            s.status = s.status | StatusBits::LOCKSTEP;
        }
        s.publish_unix_ns = end;
        samples.push(s);
        summary.samples += 1;
    }
    let mut accepted_answer = false;
    for c in commands {
        summary.commands_offered += 1;
        match cycle.offer(c, k) {
            Ok(_) => accepted_answer |= c.answers_state_seq == k,
            Err(_) => summary.commands_refused += 1,
        }
    }
    published && !accepted_answer && !latched_at_sample
}

/// Compares the replayed samples with the recorded ones, seq by seq, as
/// encoded bytes with the publish time set equal.
fn compare(
    samples: &[StateSample],
    mut expected: VecDeque<StateSample>,
    summary: &mut ReplaySummary,
) {
    for s in samples {
        while expected.front().is_some_and(|e| e.seq < s.seq) {
            expected.pop_front();
            summary.missing += 1;
        }
        match expected.front() {
            Some(e) if e.seq == s.seq => {
                let theirs = encode(e);
                let ours = encode(&StateSample {
                    publish_unix_ns: e.publish_unix_ns,
                    ..*s
                });
                if theirs == ours {
                    summary.identical += 1;
                } else {
                    summary.differing += 1;
                }
                expected.pop_front();
            }
            _ => summary.extra += 1,
        }
    }
    summary.missing += expected.len() as u64;
}

/// `rtg-gateway replay` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// The crane's CAN file the run used.
    #[arg(long)]
    pub config: std::path::PathBuf,
    /// The run's CAN log (`rtg-gateway run --candump`).
    #[arg(long)]
    pub candump: std::path::PathBuf,
    /// The run's record (`rtg-gateway run --record`): its accepted
    /// commands drive the gate, its samples are what the replay must
    /// reproduce.
    #[arg(long)]
    pub record: std::path::PathBuf,
    /// Write the replayed samples to this run record.
    #[arg(long)]
    pub out: Option<std::path::PathBuf>,
}

/// Runs a replay from files; fails if the replay was not exact (the
/// summary is returned either way inside the error's context).
pub fn replay_files(args: &ReplayArgs) -> anyhow::Result<ReplaySummary> {
    use anyhow::Context;
    let open = |p: &std::path::Path| {
        std::fs::File::open(p)
            .map(std::io::BufReader::new)
            .with_context(|| format!("opening {}", p.display()))
    };
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("reading {}", args.config.display()))?;
    let config = GatewayConfig::from_toml_str(&text)
        .with_context(|| format!("in {}", args.config.display()))?;
    let replayed = replay(&config, open(&args.candump)?, open(&args.record)?)
        .with_context(|| format!("replaying {}", args.candump.display()))?;
    if let Some(path) = &args.out {
        let file =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let header = protocol::record::RunHeader {
            writer: format!("rtg-gateway replay {}", env!("CARGO_PKG_VERSION")),
            scenario: args.config.display().to_string(),
            started_unix_ns: replayed.samples.first().map_or(0, |s| s.publish_unix_ns),
            clock: protocol::record::RecordClock::UnixWall,
            note: format!("replay of {}", args.candump.display()),
        };
        let mut writer =
            protocol::record::RecordWriter::new(std::io::BufWriter::new(file), &header)?;
        for s in &replayed.samples {
            writer.append(s.publish_unix_ns, &encode(s))?;
        }
        writer.finish()?;
    }
    let summary = replayed.summary;
    if !summary.exact() {
        anyhow::bail!(
            "the replay diverged from the run: {}",
            serde_json::to_string(&summary)?
        );
    }
    Ok(summary)
}
