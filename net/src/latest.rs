//! A latest-value slot: the newest payload wins, older ones are counted and
//! dropped. The Zenoh callback (on Zenoh's receive thread) only swaps a
//! buffer in, and never blocks on the consumer; the control thread waits for
//! a new value. Zenoh's default FIFO handler, by contrast, blocks its
//! receive thread once the consumer is 256 samples behind, and a queue of
//! stale states is worse than useless to a controller.

use std::sync::{Condvar, Mutex};
use std::time::Duration;

/// Counters of a slot.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SlotStats {
    /// Values put in.
    pub received: u64,
    /// Values overwritten before they were taken.
    pub overwritten: u64,
}

#[derive(Debug, Default)]
struct Inner<T> {
    value: Option<T>,
    stats: SlotStats,
    closed: bool,
}

/// The newest value of a stream.
#[derive(Debug, Default)]
pub struct LatestSlot<T> {
    inner: Mutex<Inner<T>>,
    ready: Condvar,
}

impl<T> LatestSlot<T> {
    /// An empty slot.
    pub fn new() -> Self {
        LatestSlot {
            inner: Mutex::new(Inner {
                value: None,
                stats: SlotStats::default(),
                closed: false,
            }),
            ready: Condvar::new(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner<T>> {
        // A panic while holding this lock cannot leave the slot inconsistent
        // (each critical section is a swap), so a poisoned lock is usable.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Puts a value, replacing (and counting) one not yet taken.
    pub fn put(&self, value: T) {
        let mut inner = self.lock();
        inner.stats.received += 1;
        if inner.value.replace(value).is_some() {
            inner.stats.overwritten += 1;
        }
        drop(inner);
        self.ready.notify_one();
    }

    /// Takes the newest value, waiting up to `timeout` for one. `None` on
    /// timeout or when the slot is closed and empty.
    pub fn take_timeout(&self, timeout: Duration) -> Option<T> {
        let inner = self.lock();
        let (mut inner, _) = self
            .ready
            .wait_timeout_while(inner, timeout, |i| i.value.is_none() && !i.closed)
            .unwrap_or_else(|e| e.into_inner());
        inner.value.take()
    }

    /// Takes the newest value if there is one, without waiting.
    pub fn try_take(&self) -> Option<T> {
        self.lock().value.take()
    }

    /// Busy-polls for a value until `until` (keeping the thread on its core,
    /// so that a sample due now is not met by a wake-up from sleep), then
    /// waits for one up to `timeout` more.
    pub fn take_spinning(&self, until: std::time::Instant, timeout: Duration) -> Option<T> {
        while std::time::Instant::now() < until {
            if let Some(v) = self.try_take() {
                return Some(v);
            }
            std::hint::spin_loop();
        }
        self.take_timeout(timeout)
    }

    /// Wakes every waiter for good (shutdown).
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }

    /// Whether [`Self::close`] was called.
    pub fn is_closed(&self) -> bool {
        self.lock().closed
    }

    /// The counters.
    pub fn stats(&self) -> SlotStats {
        self.lock().stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn newest_wins_and_overwrites_are_counted() {
        let slot = LatestSlot::new();
        slot.put(1);
        slot.put(2);
        slot.put(3);
        assert_eq!(slot.take_timeout(Duration::ZERO), Some(3));
        assert_eq!(slot.take_timeout(Duration::from_millis(1)), None);
        assert_eq!(
            slot.stats(),
            SlotStats {
                received: 3,
                overwritten: 2
            }
        );
    }

    #[test]
    fn a_waiter_is_woken_by_a_put_from_another_thread() {
        let slot = std::sync::Arc::new(LatestSlot::new());
        let s = slot.clone();
        let t = std::thread::spawn(move || s.take_timeout(Duration::from_secs(10)));
        slot.put(7);
        assert_eq!(t.join().unwrap(), Some(7));
    }
}
