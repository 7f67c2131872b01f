//! The gateway's one path to the bus: every frame it sends and receives
//! passes here, and is written to the candump -l log (sent frames marked
//! ` T`, received ` R`, as `candump -x` marks them; can-utils and python-can
//! read both), so a run's bus traffic is recorded whole and can be
//! replayed.

use std::io::Write;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use protocol::can::candump::LogLine;
use protocol::can::CanFrame;

use crate::bus::{BusError, CanBus, Received};

/// A frame time as the log keeps it (microseconds since the Unix epoch),
/// in nanoseconds: the cycle is only ever given times in this form, so that
/// a replay of the log gives it the same times.
pub fn log_time_ns(time: SystemTime) -> u64 {
    let micros = time
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default()
        .as_micros() as u64;
    micros * 1000
}

/// A bus with its recording.
pub struct Link {
    bus: Box<dyn CanBus>,
    log: Option<(Box<dyn Write + Send>, String)>,
    /// Frames sent.
    pub sent: u64,
    /// Frames received (error frames included).
    pub received: u64,
    /// Lines written to the log.
    pub logged: u64,
    /// While capturing, every frame received, for the cycle to see later
    /// (what another reader, the master in a transfer, took from the bus).
    captured: Option<Vec<Received>>,
    /// The latest error frame's classes, named (logged when they change:
    /// a failing bus sends thousands a second).
    pub last_bus_error: Option<String>,
}

impl Link {
    /// A link over `bus`, not recording.
    pub fn new(bus: Box<dyn CanBus>) -> Self {
        Link {
            bus,
            log: None,
            sent: 0,
            received: 0,
            logged: 0,
            captured: None,
            last_bus_error: None,
        }
    }

    /// Records every frame from now on to `out`, as interface `interface`.
    pub fn record(&mut self, out: Box<dyn Write + Send>, interface: &str) {
        self.log = Some((out, interface.to_owned()));
    }

    fn write(&mut self, frame: &CanFrame, time: SystemTime, mark: &str) -> Result<(), BusError> {
        if let Some((out, interface)) = self.log.as_mut() {
            let since = time.duration_since(UNIX_EPOCH).unwrap_or_default();
            let line = LogLine {
                secs: since.as_secs(),
                nanos: since.subsec_nanos(),
                interface: interface.clone(),
                frame: *frame,
            };
            // One write per line: a killed gateway leaves whole lines.
            out.write_all(format!("{} {mark}\n", line.format()).as_bytes())?;
            self.logged += 1;
        }
        Ok(())
    }

    /// Sends a frame (and records it).
    pub fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.send_at(frame, SystemTime::now())
    }

    /// Sends a frame and records it with time `time` (a cycle's frames
    /// carry the time the cycle was told).
    pub fn send_at(&mut self, frame: &CanFrame, time: SystemTime) -> Result<(), BusError> {
        self.bus.send(frame)?;
        self.sent += 1;
        self.write(frame, time, "T")
    }

    /// Waits up to `timeout` for a frame (and records it).
    pub fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, BusError> {
        let got = self.bus.recv(timeout)?;
        if let Some(r) = &got {
            if let Some(c) = self.captured.as_mut() {
                c.push(*r);
            }
            self.received += 1;
            self.write(&r.frame, r.time, "R")?;
            if let Some(e) = protocol::can::error::BusError::decode(&r.frame) {
                let text = e.to_string();
                if self.last_bus_error.as_deref() != Some(text.as_str()) {
                    let interface = self.log.as_ref().map_or("the bus", |(_, i)| i.as_str());
                    tracing::warn!(interface, error = %text, "CAN error frame");
                    self.last_bus_error = Some(text);
                }
            }
        }
        Ok(got)
    }

    /// Keeps a copy of every frame received from now on, until
    /// [`Link::take_captured`].
    pub fn capture(&mut self) {
        self.captured = Some(Vec::new());
    }

    /// The frames received since [`Link::capture`], in order; capturing
    /// stops.
    pub fn take_captured(&mut self) -> Vec<Received> {
        self.captured.take().unwrap_or_default()
    }

    /// Flushes the log.
    pub fn flush(&mut self) -> Result<(), BusError> {
        if let Some((out, _)) = self.log.as_mut() {
            out.flush()?;
        }
        Ok(())
    }
}
