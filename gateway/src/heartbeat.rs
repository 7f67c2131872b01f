//! The gateway's own CANopen heartbeat, produced on a thread of its own and
//! a bus connection of its own, so that it never waits on an SDO transfer,
//! a slow controller or a full log; and yet withheld once the loop stops
//! making progress, so that a hung gateway is still seen by the drives'
//! consumer heartbeat (0x1016), which then stops them by itself.
//!
//! "Progress" is the loop marking [`Progress::mark`] wherever it runs:
//! every pass of its waits, every SDO wait of the master. A thread that
//! has not marked for the stall limit (the drives' consumer heartbeat
//! time) is taken as hung. SYNC stays in the loop's pure cycle (lockstep
//! depends on it); only the heartbeat moves here.
//!
//! The frames go out on their own connection, so the gateway's CAN log
//! shows them as the loop's connection received them (` R`), with the
//! time the bus delivered them; the cycle counts them as its own.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use protocol::can::CanFrame;

use crate::bus::CanBus;

/// The loop's sign of life, shared with the heartbeat thread.
#[derive(Debug)]
pub struct Progress {
    start: Instant,
    last_us: AtomicU64,
}

impl Progress {
    /// Progress as of now.
    pub fn new() -> Arc<Self> {
        Arc::new(Progress {
            start: Instant::now(),
            last_us: AtomicU64::new(0),
        })
    }

    /// The loop is alive now.
    pub fn mark(&self) {
        self.last_us
            .store(self.start.elapsed().as_micros() as u64, Ordering::Relaxed);
    }

    fn since_last(&self) -> Duration {
        let now = self.start.elapsed().as_micros() as u64;
        Duration::from_micros(now.saturating_sub(self.last_us.load(Ordering::Relaxed)))
    }
}

/// What the heartbeat thread saw, for the loop's diagnosis of a
/// consumer-heartbeat fault (CiA 301 EMCY 0x8130): whose fault it was.
#[derive(Debug, Default)]
pub struct HeartbeatStats {
    /// Heartbeats sent.
    pub sent: AtomicU64,
    /// Heartbeats withheld because the loop had stalled.
    pub withheld: AtomicU64,
    /// Heartbeats that could not be sent (the bus refused them).
    pub failed: AtomicU64,
    /// The longest time between two heartbeats on the bus, µs.
    pub max_gap_us: AtomicU64,
}

/// The running producer; stopped (and joined) when dropped.
pub struct HeartbeatProducer {
    stop: Arc<AtomicBool>,
    stats: Arc<HeartbeatStats>,
    thread: Option<JoinHandle<()>>,
}

/// The heartbeat thread's name.
pub const THREAD_NAME: &str = "rtg-heartbeat";

impl HeartbeatProducer {
    /// Sends `frame` every `every` on `bus` while `progress` was marked
    /// within `stall_limit`. The thread runs `on_start` first (the service
    /// gives it the loop's real-time priority there: from outside, by its
    /// name, it could be looked for before it has one).
    pub fn spawn(
        mut bus: Box<dyn CanBus>,
        frame: CanFrame,
        (every, stall_limit): (Duration, Duration),
        progress: Arc<Progress>,
        on_start: impl FnOnce() + Send + 'static,
    ) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(HeartbeatStats::default());
        let (stop_t, stats_t) = (stop.clone(), stats.clone());
        let thread = std::thread::Builder::new()
            .name(THREAD_NAME.into())
            .spawn(move || {
                on_start();
                let mut next = Instant::now();
                let mut last_sent: Option<Instant> = None;
                let mut failing = false;
                let mut stalled = false;
                while !stop_t.load(Ordering::Relaxed) {
                    let now = Instant::now();
                    if now < next {
                        std::thread::sleep((next - now).min(Duration::from_millis(5)));
                        continue;
                    }
                    next += every;
                    if next < now {
                        next = now + every;
                    }
                    let since = progress.since_last();
                    if since > stall_limit {
                        if !stalled {
                            tracing::error!(
                                stalled_ms = since.as_millis() as u64,
                                "the gateway's loop has made no progress: its heartbeat is withheld, so the drives' consumer heartbeat stops them"
                            );
                        }
                        stalled = true;
                        stats_t.withheld.fetch_add(1, Ordering::Relaxed);
                        continue;
                    }
                    stalled = false;
                    match bus.send(&frame) {
                        Ok(()) => {
                            failing = false;
                            let sent_at = Instant::now();
                            if let Some(prev) = last_sent {
                                let gap = (sent_at - prev).as_micros() as u64;
                                stats_t.max_gap_us.fetch_max(gap, Ordering::Relaxed);
                            }
                            last_sent = Some(sent_at);
                            stats_t.sent.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(e) => {
                            stats_t.failed.fetch_add(1, Ordering::Relaxed);
                            // Once per outage: a full transmit queue
                            // refuses every heartbeat until it drains.
                            if !failing {
                                tracing::warn!(error = %e, "the gateway's heartbeat could not be sent");
                            }
                            failing = true;
                        }
                    }
                }
            })?;
        Ok(HeartbeatProducer {
            stop,
            stats,
            thread: Some(thread),
        })
    }

    /// What it has done so far.
    pub fn stats(&self) -> &HeartbeatStats {
        &self.stats
    }

    /// Whether the heartbeat was ever late enough for a drive's consumer
    /// heartbeat (`consumer` ms) to trip: then a drive's EMCY 0x8130 is the
    /// gateway's own doing. Returns the longest gap, ms, if so.
    pub fn late_beyond(&self, consumer: Duration) -> Option<f64> {
        let gap = Duration::from_micros(self.stats.max_gap_us.load(Ordering::Relaxed));
        let withheld = self.stats.withheld.load(Ordering::Relaxed) > 0;
        (gap > consumer || withheld).then_some(gap.as_secs_f64() * 1e3)
    }
}

impl Drop for HeartbeatProducer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::{BusError, Received};
    use std::sync::Mutex;

    struct Counting(Arc<Mutex<Vec<Instant>>>);

    impl CanBus for Counting {
        fn send(&mut self, _: &CanFrame) -> Result<(), BusError> {
            self.0.lock().unwrap().push(Instant::now());
            Ok(())
        }
        fn recv(&mut self, _: Duration) -> Result<Option<Received>, BusError> {
            Ok(None)
        }
    }

    /// The heartbeat goes on while the loop is busy elsewhere but alive
    /// (marking), and stops once it has not marked for the stall limit.
    #[test]
    fn the_heartbeat_runs_while_the_loop_marks_and_stops_when_it_stalls() {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let progress = Progress::new();
        progress.mark();
        let frame = CanFrame::new(0x701, &[0x05]).unwrap();
        let producer = HeartbeatProducer::spawn(
            Box::new(Counting(sent.clone())),
            frame,
            (Duration::from_millis(10), Duration::from_millis(60)),
            progress.clone(),
            || {},
        )
        .unwrap();
        for _ in 0..20 {
            progress.mark();
            std::thread::sleep(Duration::from_millis(10));
        }
        let while_alive = sent.lock().unwrap().len();
        assert!(while_alive >= 10, "{while_alive} heartbeats in 200 ms");
        // The loop hangs: within the stall limit plus a period, nothing more.
        std::thread::sleep(Duration::from_millis(100));
        let at_stall = sent.lock().unwrap().len();
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(sent.lock().unwrap().len(), at_stall, "sent while hung");
        assert!(producer.stats().withheld.load(Ordering::Relaxed) > 0);
        assert!(producer.late_beyond(Duration::from_millis(100)).is_some());
    }
}
