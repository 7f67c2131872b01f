//! The CANopen master's start-up: the devices reset, configured by SDO from
//! the crane's file and brought to Operation enabled within a budget, in
//! the order CiA 302 and CiA 402 prescribe:
//!
//! 1. NMT reset communication to all; every node's boot-up awaited;
//! 2. each drive: heartbeat producer (0x1017), consumer heartbeat on the
//!    gateway (0x1016:1), RPDO1 and TPDO1 read first and remapped by CiA
//!    301's procedure (invalidate, clear, entries, count, validate) only
//!    where they differ from the crane file's (a static, read-only mapping
//!    that matches is used; one that does not is refused naming both), with
//!    SYNC transmission, the RPDO timeout (0x1400:5), software limits
//!    (0x607D), CSP mode (0x6060 = 8, checked on 0x6061). 0x1017, 0x1016,
//!    0x1400:5 and 0x607D are optional: a drive without one is used, and
//!    [`BringUpReport::missing`] says what it lacks and what follows;
//! 3. the encoder and the hoist node: heartbeat producer;
//! 4. NMT start all; the gateway's heartbeat from here on;
//! 5. each drive: target = its actual position (no jump at enable), then
//!    shutdown, switch on, enable operation by SDO on 0x6040, each step
//!    confirmed on the statusword (0x6041).
//!
//! A drive found in Fault is not reset here: only an operator's
//! acknowledge does that (nothing re-enables by itself).

use std::time::{Duration, Instant};

use protocol::can::canopen::{self, Message, NmtCommand, NmtState, NodeId};
use protocol::can::cia402::{self, Command, State};
use protocol::can::sdo::{Request, Response, Step, Transfer};
use protocol::can::CanFrame;
use thiserror::Error;

use crate::bus::{BusError, Received};
use crate::config::GatewayConfig;
use crate::link::Link;

/// Why the bring-up (or an SDO transfer) failed; each names the node.
#[derive(Debug, Error)]
pub enum MasterError {
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// A node did not answer in time.
    #[error("node {node}: no answer to {what} within {timeout:?}")]
    Timeout {
        /// The node.
        node: u8,
        /// What was asked.
        what: String,
        /// How long we waited.
        timeout: Duration,
    },
    /// The node refused an SDO transfer.
    #[error("node {node}: SDO {index:04X}:{sub_index:02X} aborted with {code:08X} ({text})")]
    Aborted {
        /// The node.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub_index: u8,
        /// Abort code.
        code: u32,
        /// What the code means (CiA 301).
        text: &'static str,
    },
    /// The SDO exchange went wrong otherwise.
    #[error("node {node}: SDO {what}: {reason}")]
    Sdo {
        /// The node.
        node: u8,
        /// What was asked.
        what: String,
        /// What went wrong.
        reason: String,
    },
    /// A drive is in Fault: an operator must acknowledge it.
    #[error("drive {node} is in Fault; acknowledge it (rtg-ctl ack) to reset and enable")]
    DriveInFault {
        /// The drive.
        node: u8,
    },
    /// A drive did not reach a state.
    #[error("drive {node}: expected {expected:?} after {command:?}, statusword says {got:?}")]
    StateMachine {
        /// The drive.
        node: u8,
        /// The command written.
        command: Command,
        /// The state it should be in.
        expected: State,
        /// The state it reports.
        got: Option<State>,
    },
    /// A drive did not reach Operation enabled in its budget.
    #[error("drive {node}: bring-up took {took:?}, over its budget of {budget:?}")]
    OverBudget {
        /// The drive.
        node: u8,
        /// How long it took.
        took: Duration,
        /// The budget.
        budget: Duration,
    },
    /// A PDO's mapping differs from the crane file's and the drive will not
    /// take another (its mapping objects are read-only).
    #[error("node {node}: {pdo} mapping {object:04X} is read-only and maps {has}, but the crane file wants {wants}: set the file's mapping to the drive's")]
    StaticMapping {
        /// The drive.
        node: u8,
        /// "RPDO1" or "TPDO1".
        pdo: &'static str,
        /// The mapping object (0x1600, 0x1A00).
        object: u16,
        /// The drive's mapping, as 0xIIIISSLL entries.
        has: String,
        /// The file's.
        wants: String,
    },
    /// A drive stands outside the travel: it is not enabled (a target
    /// toward the travel would step it), and only an operator's signed
    /// bring-inside moves it (docs/safety.md).
    #[error("drive {node} stands at {position_counts} counts, outside the travel {low}..={high} counts: it is not enabled; bring it inside with `rtg-ctl bring-inside --node {node}` (signed) or move it by hand")]
    OutsideTravel {
        /// The drive.
        node: u8,
        /// Its position actual (0x6064), counts.
        position_counts: i32,
        /// The travel's lower end, counts.
        low: i32,
        /// Its upper end, counts.
        high: i32,
    },
    /// A drive's mode of operation is not CSP.
    #[error("drive {node}: mode of operation is {got}, not 8 (CSP)")]
    WrongMode {
        /// The drive.
        node: u8,
        /// The mode displayed.
        got: i8,
    },
}

/// The master: the link, the configuration, and the gateway's heartbeat,
/// which it keeps producing while it waits.
pub struct Master<'a> {
    link: &'a mut Link,
    config: &'a GatewayConfig,
    next_heartbeat: Instant,
    /// Frames sent again while the master works mid-run (the loop's last
    /// RPDOs, so that the drives' RPDO timeout does not trip a healthy
    /// drive during another node's reconfiguration), how often, and when
    /// next.
    keepalive: Option<(Vec<CanFrame>, Duration, Instant)>,
    /// Where the gateway's heartbeat comes from: produced here while the
    /// master waits (`None`, commissioning tools), or by the service's
    /// heartbeat thread, which this master then tells it is alive.
    progress: Option<std::sync::Arc<crate::heartbeat::Progress>>,
    /// Frames that were not the answer waited for (heartbeats, EMCY):
    /// the caller's safety sees them.
    pub other: Vec<Received>,
}

/// A drive's software position limits (0x607D:1 and :2), counts.
pub type LimitsCounts = (i32, i32);

/// How long each drive took to reach Operation enabled.
#[derive(Debug, Clone, PartialEq)]
pub struct BringUpReport {
    /// Per drive, from its configuration's first SDO to Operation enabled.
    pub drive_times: [Duration; 2],
    /// The drives' position actual values at enable, counts (a drive
    /// outside the travel is left not enabled, at this position: the
    /// cycle latches it, [`crate::cycle::Cycle::new`]).
    pub drive_positions: [i32; 2],
    /// The optional objects a drive does not have, by node id.
    pub missing: Vec<(u8, Missing)>,
}

/// An optional object a drive does not have (CiA 301 and 402 allow each to
/// be absent), and what the gateway does without it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Missing {
    /// 0x1017, the heartbeat producer: the node's loss is detected from its
    /// TPDOs alone.
    ProducerHeartbeat,
    /// 0x1016, the consumer heartbeat: the drive does not stop by itself
    /// when the gateway's heartbeat stops.
    ConsumerHeartbeat,
    /// 0x1400:5, the RPDO event timer: the drive does not stop by itself
    /// when the RPDOs stop.
    RpdoTimeout,
    /// 0x607D, the software position limits: only the gateway's own travel
    /// limit holds the trolley.
    SoftwareLimits,
}

impl Missing {
    /// What the drive lacks and what that means, for the log and the status.
    pub fn consequence(self) -> &'static str {
        match self {
            Missing::ProducerHeartbeat => {
                "no heartbeat producer (0x1017): its loss is detected from its TPDOs alone"
            }
            Missing::ConsumerHeartbeat => {
                "no consumer heartbeat (0x1016): it will not stop by itself if the gateway dies"
            }
            Missing::RpdoTimeout => {
                "no RPDO timeout (0x1400:5): it will not stop by itself if the gateway's RPDOs stop"
            }
            Missing::SoftwareLimits => {
                "no software position limits (0x607D): only the gateway's travel limit holds it"
            }
        }
    }
}

/// The SDO abort codes that say an object is not there (CiA 301 table 22).
fn absent(error: &MasterError) -> bool {
    matches!(
        error,
        MasterError::Aborted {
            code: 0x0602_0000 | 0x0609_0011,
            ..
        }
    )
}

/// An optional object written: its absence is noted in `missing`, any
/// other failure is an error.
fn optional(
    result: Result<(), MasterError>,
    node: NodeId,
    what: Missing,
    missing: &mut Vec<(u8, Missing)>,
) -> Result<(), MasterError> {
    match result {
        Err(e) if absent(&e) => {
            missing.push((node.get(), what));
            Ok(())
        }
        other => other,
    }
}

fn entries_text(entries: &[u32]) -> String {
    let list: Vec<String> = entries.iter().map(|e| format!("{e:08X}")).collect();
    format!("[{}]", list.join(", "))
}

impl<'a> Master<'a> {
    /// A master on `link`.
    pub fn new(link: &'a mut Link, config: &'a GatewayConfig) -> Self {
        Master {
            link,
            config,
            next_heartbeat: Instant::now(),
            keepalive: None,
            progress: None,
            other: Vec::new(),
        }
    }

    /// The heartbeat is produced elsewhere ([`crate::heartbeat`]): the
    /// master marks `progress` while it waits instead of sending one.
    pub fn with_progress(mut self, progress: std::sync::Arc<crate::heartbeat::Progress>) -> Self {
        self.progress = Some(progress);
        self
    }

    /// Sends `frames` again every `every` while it waits (mid-run work:
    /// the loop's last RPDOs), the first time at its first wait: the
    /// drives' RPDO timeout has run since the loop last sent them, so a
    /// first repeat only `every` later could come after it.
    pub fn with_keepalive(mut self, frames: Vec<CanFrame>, every: Duration) -> Self {
        self.keepalive = Some((frames, every, Instant::now()));
        self
    }

    fn own_node(&self) -> NodeId {
        NodeId::new(self.config.gateway.node_id).expect("validated node id")
    }

    /// Sends the gateway's heartbeat when due.
    pub fn service_heartbeat(&mut self) -> Result<(), MasterError> {
        let now = Instant::now();
        if let Some(p) = &self.progress {
            p.mark();
        } else if now >= self.next_heartbeat {
            self.link
                .send(&canopen::heartbeat(self.own_node(), NmtState::Operational))?;
            self.next_heartbeat =
                now + Duration::from_millis(u64::from(self.config.gateway.heartbeat_ms));
        }
        if let Some((frames, every, next)) = self.keepalive.as_mut() {
            if now >= *next {
                for f in frames.iter() {
                    self.link.send(f)?;
                }
                *next = now + *every;
            }
        }
        Ok(())
    }

    fn sdo_timeout(&self) -> Duration {
        Duration::from_millis(u64::from(self.config.gateway.sdo_timeout_ms))
    }

    /// Waits for a frame `wanted` accepts, up to `timeout`, keeping the
    /// heartbeat going; everything else goes to [`Self::other`].
    fn wait_for(
        &mut self,
        timeout: Duration,
        mut wanted: impl FnMut(&CanFrame) -> bool,
    ) -> Result<Option<CanFrame>, MasterError> {
        let deadline = Instant::now() + timeout;
        loop {
            self.service_heartbeat()?;
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let slice = (deadline - now).min(Duration::from_millis(5));
            if let Some(r) = self.link.recv(slice)? {
                if wanted(&r.frame) {
                    return Ok(Some(r.frame));
                }
                self.other.push(r);
            }
        }
    }

    /// One SDO transfer (expedited or segmented) with `node`.
    fn transfer(
        &mut self,
        node: NodeId,
        mut transfer: Transfer,
        first: Request,
        what: &str,
    ) -> Result<Vec<u8>, MasterError> {
        let n = node.get();
        let sdo_err = |reason: String| MasterError::Sdo {
            node: n,
            what: what.to_owned(),
            reason,
        };
        let mut request = first;
        loop {
            let bytes = request.encode().map_err(|e| sdo_err(e.to_string()))?;
            let frame = CanFrame::new(canopen::SDO_RX_BASE + u32::from(n), &bytes)
                .expect("an 8-byte SDO request");
            self.link.send(&frame)?;
            let timeout = self.sdo_timeout();
            let answer = self
                .wait_for(timeout, |f| {
                    f.id() == canopen::SDO_TX_BASE + u32::from(n) && !f.is_extended()
                })?
                .ok_or_else(|| MasterError::Timeout {
                    node: n,
                    what: what.to_owned(),
                    timeout,
                })?;
            let response = Response::decode(answer.data()).map_err(|e| sdo_err(e.to_string()))?;
            match transfer.on_response(response) {
                Ok(Step::Send(next)) => request = next,
                Ok(Step::Done(data)) => return Ok(data),
                Err(protocol::can::sdo::SdoError::Aborted {
                    index,
                    sub_index,
                    code,
                }) => {
                    return Err(MasterError::Aborted {
                        node: n,
                        index,
                        sub_index,
                        code,
                        text: protocol::can::sdo::abort_text(code),
                    })
                }
                Err(e) => return Err(sdo_err(e.to_string())),
            }
        }
    }

    /// Writes `data` to `node`'s `index:sub_index`.
    pub fn sdo_write(
        &mut self,
        node: NodeId,
        index: u16,
        sub_index: u8,
        data: &[u8],
    ) -> Result<(), MasterError> {
        let what = format!("write {index:04X}:{sub_index:02X}");
        let (t, first) =
            Transfer::download(index, sub_index, data).map_err(|e| MasterError::Sdo {
                node: node.get(),
                what: what.clone(),
                reason: e.to_string(),
            })?;
        self.transfer(node, t, first, &what).map(|_| ())
    }

    /// Reads `node`'s `index:sub_index`.
    pub fn sdo_read(
        &mut self,
        node: NodeId,
        index: u16,
        sub_index: u8,
    ) -> Result<Vec<u8>, MasterError> {
        let (t, first) = Transfer::upload(index, sub_index);
        self.transfer(node, t, first, &format!("read {index:04X}:{sub_index:02X}"))
    }

    fn read_u32(&mut self, node: NodeId, index: u16, sub_index: u8) -> Result<u32, MasterError> {
        let d = self.sdo_read(node, index, sub_index)?;
        let mut b = [0u8; 4];
        b[..d.len().min(4)].copy_from_slice(&d[..d.len().min(4)]);
        Ok(u32::from_le_bytes(b))
    }

    fn drive_state(&mut self, node: NodeId) -> Result<Option<State>, MasterError> {
        let sw = self.read_u32(node, 0x6041, 0)? as u16;
        Ok(State::from_statusword(sw))
    }

    /// Resets every node's communication and waits for their boot-ups.
    pub fn reset_and_await_boot(&mut self, nodes: &[NodeId]) -> Result<(), MasterError> {
        self.link
            .send(&canopen::nmt(NmtCommand::ResetCommunication, None))?;
        let timeout = Duration::from_millis(u64::from(self.config.gateway.bring_up_budget_ms));
        let mut pending: Vec<NodeId> = nodes.to_vec();
        let deadline = Instant::now() + timeout;
        while !pending.is_empty() {
            let left = deadline.saturating_duration_since(Instant::now());
            let got = self.wait_for(left, |f| {
                matches!(
                    Message::decode(f),
                    Ok(Message::Heartbeat {
                        state: NmtState::BootUp,
                        ..
                    })
                )
            })?;
            match got.map(|f| Message::decode(&f)) {
                Some(Ok(Message::Heartbeat { node, .. })) => pending.retain(|n| *n != node),
                _ => {
                    return Err(MasterError::Timeout {
                        node: pending[0].get(),
                        what: "NMT reset communication (no boot-up)".into(),
                        timeout,
                    })
                }
            }
        }
        Ok(())
    }

    /// Remaps a PDO by CiA 301's procedure.
    fn map_pdo(
        &mut self,
        node: NodeId,
        communication: u16,
        cob: u32,
        entries: &[u32],
    ) -> Result<(), MasterError> {
        let mapping = communication + 0x200;
        self.sdo_write(node, communication, 1, &(cob | 0x8000_0000).to_le_bytes())?;
        let remapped = (|| {
            self.sdo_write(node, mapping, 0, &[0])?;
            for (i, e) in entries.iter().enumerate() {
                self.sdo_write(node, mapping, i as u8 + 1, &e.to_le_bytes())?;
            }
            self.sdo_write(node, mapping, 0, &[entries.len() as u8])
        })();
        // The PDO is made valid again whatever the remap did, so a refused
        // mapping leaves the drive as it was.
        let validated = self
            .sdo_write(node, communication, 2, &[1])
            .and_then(|()| self.sdo_write(node, communication, 1, &cob.to_le_bytes()));
        remapped.and(validated)
    }

    /// A PDO's mapping as the drive has it (sub 0 the count, then the
    /// entries).
    fn read_mapping(&mut self, node: NodeId, mapping: u16) -> Result<Vec<u32>, MasterError> {
        let count = self
            .sdo_read(node, mapping, 0)?
            .first()
            .copied()
            .unwrap_or(0);
        (1..=count.min(8))
            .map(|sub| self.read_u32(node, mapping, sub))
            .collect()
    }

    /// Makes a PDO carry `entries` on `cob` at every SYNC, writing only what
    /// differs: a mapping that matches is used as it is (read-only or
    /// not), one that differs is remapped, and a read-only one that
    /// differs is refused naming both.
    fn ensure_pdo(
        &mut self,
        node: NodeId,
        communication: u16,
        cob: u32,
        entries: &[u32],
        pdo: &'static str,
    ) -> Result<(), MasterError> {
        let mapping = communication + 0x200;
        let has = self.read_mapping(node, mapping)?;
        if has == entries {
            let cob_now = self.read_u32(node, communication, 1)?;
            let transmission = self.sdo_read(node, communication, 2)?.first().copied();
            if cob_now & 0x8000_07FF == cob && transmission == Some(1) {
                return Ok(());
            }
            self.sdo_write(node, communication, 1, &(cob | 0x8000_0000).to_le_bytes())?;
            self.sdo_write(node, communication, 2, &[1])?;
            return self.sdo_write(node, communication, 1, &cob.to_le_bytes());
        }
        match self.map_pdo(node, communication, cob, entries) {
            Err(MasterError::Aborted {
                index,
                code: 0x0601_0002 | 0x0601_0000,
                ..
            }) if index == mapping => Err(MasterError::StaticMapping {
                node: node.get(),
                pdo,
                object: mapping,
                has: entries_text(&has),
                wants: entries_text(entries),
            }),
            other => other,
        }
    }

    /// Configures drive `i` (step 2 of the module's list); returns the
    /// optional objects it lacks.
    fn configure_drive(&mut self, i: usize) -> Result<Vec<(u8, Missing)>, MasterError> {
        let can = &self.config.can;
        let g = &self.config.gateway;
        let node = can.drive_node(i);
        let (rpdo_cob, tpdo_cob) = (can.drive_rpdo_cob(i), can.drive_tpdo_cob(i));
        let (rpdo, tpdo) = (
            can.drive_rpdo_mapping.clone(),
            can.drive_tpdo_mapping.clone(),
        );
        let (min, max) = can.drive_limits_counts(i);
        let consumer = (u32::from(g.node_id) << 16) | u32::from(g.drive_consumer_heartbeat_ms);
        let (hb, rpdo_timeout) = (g.node_heartbeat_ms, g.drive_rpdo_timeout_ms);
        let mut missing = Vec::new();
        let r = self.sdo_write(node, 0x1017, 0, &hb.to_le_bytes());
        optional(r, node, Missing::ProducerHeartbeat, &mut missing)?;
        let r = self.sdo_write(node, 0x1016, 1, &consumer.to_le_bytes());
        optional(r, node, Missing::ConsumerHeartbeat, &mut missing)?;
        self.ensure_pdo(node, 0x1400, rpdo_cob, &rpdo, "RPDO1")?;
        let r = self.sdo_write(node, 0x1400, 5, &rpdo_timeout.to_le_bytes());
        optional(r, node, Missing::RpdoTimeout, &mut missing)?;
        self.ensure_pdo(node, 0x1800, tpdo_cob, &tpdo, "TPDO1")?;
        let r = self
            .sdo_write(node, 0x607D, 1, &min.to_le_bytes())
            .and_then(|()| self.sdo_write(node, 0x607D, 2, &max.to_le_bytes()));
        optional(r, node, Missing::SoftwareLimits, &mut missing)?;
        self.sdo_write(
            node,
            0x6060,
            0,
            &[cia402::MODE_CYCLIC_SYNCHRONOUS_POSITION as u8],
        )?;
        let mode = self
            .sdo_read(node, 0x6061, 0)?
            .first()
            .copied()
            .unwrap_or(0) as i8;
        if mode != cia402::MODE_CYCLIC_SYNCHRONOUS_POSITION {
            return Err(MasterError::WrongMode {
                node: node.get(),
                got: mode,
            });
        }
        Ok(missing)
    }

    /// Brings drive `i` from its present state to Operation enabled (step
    /// 5); a drive in Fault is refused unless `reset_fault` (the operator's
    /// acknowledge).
    pub fn enable_drive(&mut self, i: usize, reset_fault: bool) -> Result<i32, MasterError> {
        let node = self.config.can.drive_node(i);
        let state = self.drive_state(node)?;
        if state == Some(State::Fault) && !reset_fault {
            return Err(MasterError::DriveInFault { node: node.get() });
        }
        let actual = self.read_u32(node, 0x6064, 0)? as i32;
        let (low, high) = self.config.can.drive_limits_counts(i);
        if !(low..=high).contains(&actual) {
            return Err(MasterError::OutsideTravel {
                node: node.get(),
                position_counts: actual,
                low,
                high,
            });
        }
        self.sdo_write(node, 0x607A, 0, &actual.to_le_bytes())?;
        let mut at = state.unwrap_or(State::SwitchOnDisabled);
        for command in cia402::path_to_operation_enabled(at) {
            if command == Command::FaultReset {
                // A rising edge of bit 7 from a controlword without it.
                self.sdo_write(node, 0x6040, 0, &0u16.to_le_bytes())?;
            }
            self.sdo_write(node, 0x6040, 0, &command.controlword().to_le_bytes())?;
            let expected = cia402::transition(at, command).unwrap_or(at);
            let got = self.drive_state(node)?;
            if got != Some(expected) {
                return Err(MasterError::StateMachine {
                    node: node.get(),
                    command,
                    expected,
                    got,
                });
            }
            at = expected;
        }
        Ok(actual)
    }

    /// Writes drive `i`'s software position limits (0x607D:1 and :2),
    /// counts, the lower first when it widens them and the upper first
    /// when it narrows them from above, so that min <= max holds between
    /// the two writes (a drive refuses crossed limits). A drive without
    /// them (abort 0x06020000) is no error: it has no limit to clamp to.
    pub fn set_software_limits(
        &mut self,
        i: usize,
        (min, max): (i32, i32),
    ) -> Result<(), MasterError> {
        let node = self.config.can.drive_node(i);
        let now_min = self.read_u32(node, 0x607D, 1);
        let lower_first = match now_min {
            Ok(now) => min <= now as i32,
            Err(MasterError::Aborted { .. }) => return Ok(()),
            Err(e) => return Err(e),
        };
        let writes = if lower_first {
            [(1, min), (2, max)]
        } else {
            [(2, max), (1, min)]
        };
        for (sub, value) in writes {
            self.sdo_write(node, 0x607D, sub, &value.to_le_bytes())?;
        }
        Ok(())
    }

    /// Drive `i`'s software limits widened to take in where it stands now
    /// (its 0x6064, read here: the gateway's last report of it may be
    /// older than a reboot), `margin_counts` beyond it. Returns the limits
    /// it had (`None`: it has none) and the ones it has now.
    pub fn widen_software_limits_to_stand(
        &mut self,
        i: usize,
        margin_counts: i32,
    ) -> Result<(Option<LimitsCounts>, LimitsCounts), MasterError> {
        let node = self.config.can.drive_node(i);
        let at = self.read_u32(node, 0x6064, 0)? as i32;
        let had = match self.read_u32(node, 0x607D, 1) {
            Ok(min) => Some((min as i32, self.read_u32(node, 0x607D, 2)? as i32)),
            Err(MasterError::Aborted { .. }) => None,
            Err(e) => return Err(e),
        };
        let (low, high) = self.config.can.drive_limits_counts(i);
        let widened = (
            low.min(at.saturating_sub(margin_counts)),
            high.max(at.saturating_add(margin_counts)),
        );
        if had.is_some() {
            self.set_software_limits(i, widened)?;
        }
        Ok((had, widened))
    }

    /// A node that rebooted mid-run, configured and started again as at the
    /// bring-up (a drive's heartbeats, consumer heartbeat, PDO mappings,
    /// limits and mode; a position node's heartbeat), without enabling a
    /// drive: the cycle's re-enable does that toward the drive's fresh
    /// position. Every other node is left as it is.
    pub fn reconfigure_node(&mut self, node_id: u8) -> Result<(), MasterError> {
        let can = self.config.can.clone();
        let node = NodeId::new(node_id).ok_or(MasterError::Timeout {
            node: node_id,
            what: "reconfiguration (not a CANopen node id)".into(),
            timeout: Duration::ZERO,
        })?;
        match can.drive_node_ids.iter().position(|id| *id == node_id) {
            Some(i) => {
                self.configure_drive(i)?;
            }
            None => {
                let hb = self.config.gateway.node_heartbeat_ms;
                self.sdo_write(node, 0x1017, 0, &hb.to_le_bytes())?;
            }
        }
        self.link
            .send(&canopen::nmt(NmtCommand::Start, Some(node)))?;
        // Started when its heartbeat says so (0x1017 was written above):
        // any heartbeat it sent in pre-operational is on the bus before
        // that one, so the caller's cycle, which sees every frame after
        // this, never takes a stale one for a new reboot.
        let timeout = Duration::from_millis(u64::from(self.config.gateway.node_heartbeat_ms) * 3)
            .max(self.sdo_timeout());
        let started = self.wait_for(timeout, |f| {
            matches!(
                Message::decode(f),
                Ok(Message::Heartbeat { node: n, state: NmtState::Operational }) if n == node
            )
        })?;
        if started.is_none() {
            return Err(MasterError::Timeout {
                node: node_id,
                what: "NMT start (no heartbeat in Operational)".into(),
                timeout,
            });
        }
        Ok(())
    }

    /// The whole start-up (the module's steps 1-5); a drive in Fault is
    /// refused ([`MasterError::DriveInFault`]).
    pub fn bring_up(&mut self) -> Result<BringUpReport, MasterError> {
        self.bring_up_resetting(false)
    }

    /// The start-up; with `reset_fault` (after an operator's acknowledge) a
    /// drive in Fault is reset on its way to Operation enabled.
    pub fn bring_up_resetting(&mut self, reset_fault: bool) -> Result<BringUpReport, MasterError> {
        let can = self.config.can.clone();
        let nodes = [
            can.drive_node(0),
            can.drive_node(1),
            can.encoder_node(),
            can.hoist_node(),
        ];
        self.reset_and_await_boot(&nodes)?;
        let budget = Duration::from_millis(u64::from(self.config.gateway.bring_up_budget_ms));
        let mut drive_times = [Duration::ZERO; 2];
        let mut missing = Vec::new();
        for (i, time) in drive_times.iter_mut().enumerate() {
            let started = Instant::now();
            missing.extend(self.configure_drive(i)?);
            *time = started.elapsed();
        }
        let hb = self.config.gateway.node_heartbeat_ms;
        for node in [can.encoder_node(), can.hoist_node()] {
            let r = self.sdo_write(node, 0x1017, 0, &hb.to_le_bytes());
            optional(r, node, Missing::ProducerHeartbeat, &mut missing)?;
        }
        self.link.send(&canopen::nmt(NmtCommand::Start, None))?;
        let mut drive_positions = [0; 2];
        for i in 0..2 {
            let started = Instant::now();
            drive_positions[i] = match self.enable_drive(i, reset_fault) {
                Ok(actual) => actual,
                // Not enabled: the cycle starts with it latched.
                Err(MasterError::OutsideTravel {
                    position_counts, ..
                }) => position_counts,
                Err(e) => return Err(e),
            };
            drive_times[i] += started.elapsed();
            if drive_times[i] > budget {
                return Err(MasterError::OverBudget {
                    node: can.drive_node_ids[i],
                    took: drive_times[i],
                    budget,
                });
            }
        }
        Ok(BringUpReport {
            drive_times,
            drive_positions,
            missing,
        })
    }
}
