//! `rtg-monitor record`: every message of one or more cranes from Zenoh
//! into a [`Recording`]. A subscriber only: the monitor never declares a
//! publisher on a crane's keys, and with the monitor's credentials the
//! router would refuse one anyway.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use net::zenoh::Wait;
use net::ZenohArgs;
use protocol::{keys, CraneId};

use crate::recording::{Recording, RecordingOptions, RecordingSummary};

/// How long the recorder may go without making its files durable.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// What to record.
#[derive(Debug, Clone)]
pub struct Watch {
    /// The cranes (empty: all of them, `rtg/*/**`).
    pub cranes: Vec<CraneId>,
    /// Stop after this long (none: until stopped).
    pub duration: Option<Duration>,
}

impl Watch {
    /// The key expressions to subscribe to.
    pub fn key_exprs(&self) -> Vec<String> {
        if self.cranes.is_empty() {
            vec![format!("{}/*/**", keys::ROOT)]
        } else {
            self.cranes.iter().map(|c| keys::all_of(*c)).collect()
        }
    }
}

/// The watched keys' payloads, taken from Zenoh's callback into a bounded
/// queue: a payload that finds it full is counted as dropped, and never
/// blocks Zenoh. Dropping the subscribers ends the queue.
pub struct Queued {
    /// The subscriptions.
    pub subscribers: Vec<net::zenoh::pubsub::Subscriber<()>>,
    /// Key, receive time (Unix ns) and payload, in arrival order.
    pub rx: std::sync::mpsc::Receiver<(String, u64, Vec<u8>)>,
    /// Payloads dropped because the queue was full.
    pub dropped: Arc<std::sync::atomic::AtomicU64>,
}

/// Subscribes to the watch's keys into a [`Queued`].
pub fn subscribe_queued(session: &net::zenoh::Session, watch: &Watch) -> anyhow::Result<Queued> {
    let (tx, rx) = sync_channel::<(String, u64, Vec<u8>)>(65_536);
    let dropped = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let mut subscribers = Vec::new();
    for key in watch.key_exprs() {
        let tx = tx.clone();
        let dropped = dropped.clone();
        subscribers.push(
            session
                .declare_subscriber(&key)
                .callback(move |sample| {
                    let bytes = sample.payload().to_bytes().into_owned();
                    let key = sample.key_expr().as_str().to_owned();
                    if tx.try_send((key, protocol::unix_now_ns(), bytes)).is_err() {
                        dropped.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .wait()
                .map_err(|e| anyhow!("subscribing to {key}: {e}"))?,
        );
    }
    Ok(Queued {
        subscribers,
        rx,
        dropped,
    })
}

/// Records until `stop` is set or the watch's duration is over, from a
/// [`Queued`] subscription.
pub fn record(
    zenoh: &ZenohArgs,
    watch: &Watch,
    options: RecordingOptions,
    stop: &AtomicBool,
) -> anyhow::Result<(RecordingSummary, u64)> {
    let session = net::open(zenoh).context("opening the Zenoh session")?;
    let Queued {
        subscribers,
        rx,
        dropped,
    } = subscribe_queued(&session, watch)?;
    let mut recording = Recording::create(options)?;
    let started = Instant::now();
    let mut flushed = Instant::now();
    eprintln!("recording {}", watch.key_exprs().join(", "));
    loop {
        if stop.load(Ordering::SeqCst) || watch.duration.is_some_and(|d| started.elapsed() >= d) {
            break;
        }
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok((key, time, bytes)) => recording.record_from(&key, time, &bytes)?,
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if flushed.elapsed() >= FLUSH_EVERY {
            recording.flush()?;
            flushed = Instant::now();
        }
    }
    drop(subscribers);
    // What was queued when the stop came is written too.
    while let Ok((key, time, bytes)) = rx.try_recv() {
        recording.record_from(&key, time, &bytes)?;
    }
    let summary = recording.finish()?;
    session
        .close()
        .wait()
        .map_err(|e| anyhow!("closing the session: {e}"))?;
    Ok((summary, dropped.load(Ordering::Relaxed)))
}

/// Counts the payloads on the watched keys until `stop` is set or the
/// watch's duration is over, and nothing else: the reference a monitor's
/// cost is measured against (BENCHMARKS.md, "A fleet through one router"),
/// the same subscriptions through the same link, with no copy, decoding or
/// writing.
pub fn count(zenoh: &ZenohArgs, watch: &Watch, stop: &AtomicBool) -> anyhow::Result<u64> {
    let session = net::open(zenoh).context("opening the Zenoh session")?;
    let counted = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let mut subscribers = Vec::new();
    for key in watch.key_exprs() {
        let counted = counted.clone();
        subscribers.push(
            session
                .declare_subscriber(&key)
                .callback(move |_| {
                    counted.fetch_add(1, Ordering::Relaxed);
                })
                .wait()
                .map_err(|e| anyhow!("subscribing to {key}: {e}"))?,
        );
    }
    let started = Instant::now();
    while !(stop.load(Ordering::SeqCst) || watch.duration.is_some_and(|d| started.elapsed() >= d)) {
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(subscribers);
    session
        .close()
        .wait()
        .map_err(|e| anyhow!("closing the session: {e}"))?;
    Ok(counted.load(Ordering::Relaxed))
}

/// What a live view (terminal or web) is fed from Zenoh.
pub trait LiveSink: Send + 'static {
    /// A payload received on one of the watched cranes' keys.
    fn on_payload(&mut self, payload: &[u8]);
    /// A liveliness token `rtg/<crane>/alive/<role>` appeared or went.
    fn on_alive(&mut self, key: &str, alive: bool);
}

impl LiveSink for crate::live::LiveModel {
    fn on_payload(&mut self, payload: &[u8]) {
        crate::live::LiveModel::on_payload(self, payload)
    }
    fn on_alive(&mut self, key: &str, alive: bool) {
        crate::live::LiveModel::on_alive(self, key, alive)
    }
}

/// The subscriptions feeding a live view; dropping them stops the feed.
pub struct LiveFeed {
    _data: Vec<net::zenoh::pubsub::Subscriber<()>>,
    _alive: Vec<net::zenoh::pubsub::Subscriber<()>>,
}

// A panic elsewhere must not blind the view.
fn lock<S>(s: &std::sync::Mutex<S>) -> std::sync::MutexGuard<'_, S> {
    s.lock().unwrap_or_else(|e| e.into_inner())
}

/// Subscribes `sink` to the watched cranes' messages and to their
/// liveliness tokens (with history, so services already up are seen).
pub fn feed_live<S: LiveSink>(
    session: &net::zenoh::Session,
    cranes: &[CraneId],
    sink: Arc<std::sync::Mutex<S>>,
) -> anyhow::Result<LiveFeed> {
    use net::zenoh::sample::SampleKind;
    let watch = Watch {
        cranes: cranes.to_vec(),
        duration: None,
    };
    let alive_keys: Vec<String> = if cranes.is_empty() {
        vec![format!("{}/*/{}/*", keys::ROOT, keys::ALIVE)]
    } else {
        cranes.iter().map(|c| keys::alive(*c, "*")).collect()
    };
    let mut data = Vec::new();
    for key in watch.key_exprs() {
        let sink = sink.clone();
        data.push(
            session
                .declare_subscriber(&key)
                .callback(move |sample| lock(&sink).on_payload(&sample.payload().to_bytes()))
                .wait()
                .map_err(|e| anyhow!("subscribing to {key}: {e}"))?,
        );
    }
    let mut alive = Vec::new();
    for key in alive_keys {
        let sink = sink.clone();
        alive.push(
            session
                .liveliness()
                .declare_subscriber(&key)
                .history(true)
                .callback(move |sample| {
                    lock(&sink)
                        .on_alive(sample.key_expr().as_str(), sample.kind() == SampleKind::Put)
                })
                .wait()
                .map_err(|e| anyhow!("watching liveliness on {key}: {e}"))?,
        );
    }
    Ok(LiveFeed {
        _data: data,
        _alive: alive,
    })
}
