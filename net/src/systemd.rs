//! The service manager's side of a service: readiness, status and the
//! watchdog (sd_notify(3)), and real-time scheduling of a control thread.
//!
//! Under systemd (`Type=notify`, `WatchdogSec=`), a service says READY=1
//! once it serves, and WATCHDOG=1 at least every `WATCHDOG_USEC`; when the
//! kicks stop, systemd kills and restarts it. The kicks come from the
//! control loop itself (not from a timer thread), so that a hung loop is a
//! missed kick. Outside systemd (no `NOTIFY_SOCKET`) every call is a no-op.

use std::time::{Duration, Instant};

use sd_notify::NotifyState;

/// The watchdog period systemd asked for, if it asked this process.
///
/// Read as sd_watchdog_enabled(3) does: `WATCHDOG_USEC` sets the period,
/// and `WATCHDOG_PID`, when set, names the one process it is for. (The
/// sd-notify crate's own check also requires `WATCHDOG_PID`, which
/// systemd always sets but a test's fake service manager need not.)
pub fn watchdog_period() -> Option<Duration> {
    let usec: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
    if let Ok(pid) = std::env::var("WATCHDOG_PID") {
        if pid.parse::<u32>().ok() != Some(std::process::id()) {
            return None;
        }
    }
    (usec > 0).then(|| Duration::from_micros(usec))
}

fn notify(states: &[NotifyState]) {
    // A service manager that went away is not a reason to stop controlling.
    if let Err(e) = sd_notify::notify(false, states) {
        tracing::debug!(error = %e, "sd_notify failed");
    }
}

/// Tells the service manager the service is up (READY=1), with a status
/// line for `systemctl status`.
pub fn ready(status: &str) {
    notify(&[NotifyState::Ready, NotifyState::Status(status)]);
}

/// Updates the status line `systemctl status` shows.
pub fn status(status: &str) {
    notify(&[NotifyState::Status(status)]);
}

/// Tells the service manager the service is stopping (STOPPING=1).
pub fn stopping() {
    notify(&[NotifyState::Stopping]);
}

/// Feeds the systemd watchdog from a loop: [`Watchdog::feed`] on every
/// iteration sends WATCHDOG=1 at half the period systemd asked for, as
/// sd_watchdog_enabled(3) recommends, so one late iteration is not a
/// restart.
#[derive(Debug)]
pub struct Watchdog {
    every: Option<Duration>,
    next: Instant,
}

impl Watchdog {
    /// A feeder for the period in the environment (none: feeding is a
    /// no-op).
    pub fn from_env() -> Self {
        Self::every(watchdog_period().map(|p| p / 2))
    }

    /// A feeder that kicks at most once per `every`.
    pub fn every(every: Option<Duration>) -> Self {
        Watchdog {
            every,
            next: Instant::now(),
        }
    }

    /// Whether systemd watches this process.
    pub fn enabled(&self) -> bool {
        self.every.is_some()
    }

    /// The loop made progress: kicks the watchdog if a kick is due.
    pub fn feed(&mut self) {
        let Some(every) = self.every else { return };
        let now = Instant::now();
        if now >= self.next {
            notify(&[NotifyState::Watchdog]);
            self.next = now + every;
        }
    }
}

/// Why a thread could not get real-time scheduling.
#[derive(Debug, thiserror::Error)]
pub enum SchedulingError {
    /// The priority is outside SCHED_FIFO's range.
    #[error("real-time priority {priority} is outside SCHED_FIFO's range {min}..={max}")]
    OutOfRange {
        /// Asked for.
        priority: i32,
        /// Lowest.
        min: i32,
        /// Highest.
        max: i32,
    },
    /// The kernel refused (no CAP_SYS_NICE or RLIMIT_RTPRIO, or an RT
    /// group without a budget).
    #[error("the kernel refused SCHED_FIFO priority {priority}: {source} (the unit needs AmbientCapabilities=CAP_SYS_NICE or LimitRTPRIO=)")]
    Refused {
        /// Asked for.
        priority: i32,
        /// The kernel's answer.
        source: std::io::Error,
    },
}

/// Puts the calling thread (only it: not Zenoh's runtime, whose threads
/// exist already and keep their normal policy) under SCHED_FIFO at
/// `priority`, so the control loop preempts everything else on the IPC
/// but the kernel's own RT work.
pub fn realtime_thread(priority: i32) -> Result<(), SchedulingError> {
    // SAFETY: plain syscalls on the calling thread with a valid,
    // initialized sched_param.
    let (min, max) = unsafe {
        (
            libc::sched_get_priority_min(libc::SCHED_FIFO),
            libc::sched_get_priority_max(libc::SCHED_FIFO),
        )
    };
    if !(min..=max).contains(&priority) {
        return Err(SchedulingError::OutOfRange { priority, min, max });
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pid 0 is the calling thread; `param` outlives the call.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc != 0 {
        return Err(SchedulingError::Refused {
            priority,
            source: std::io::Error::last_os_error(),
        });
    }
    Ok(())
}

/// [`realtime_thread`] if a priority is asked for; a refusal is a warning,
/// not an error: the loop runs, with the jitter of normal scheduling.
pub fn realtime_thread_or_warn(priority: Option<i32>, what: &str) {
    let Some(priority) = priority else { return };
    match realtime_thread(priority) {
        Ok(()) => tracing::info!(priority, "{what}: SCHED_FIFO"),
        Err(e) => tracing::warn!("{what}: normal scheduling: {e}"),
    }
}

/// The kernel refused to lock the process's memory.
#[derive(Debug, thiserror::Error)]
#[error("the kernel refused to lock the process's memory: {source} (the unit needs LimitMEMLOCK=infinity, or CAP_IPC_LOCK)")]
pub struct MemoryLockRefused {
    /// The kernel's answer.
    pub source: std::io::Error,
}

/// Locks every page the process has mapped and will map into RAM
/// (mlockall MCL_CURRENT | MCL_FUTURE): a control loop that touches a page
/// the kernel paged out, or a code page it dropped under memory pressure,
/// waits milliseconds for the disk, which no scheduling policy prevents.
/// The price is resident memory: every thread's stack and every mapping
/// is in RAM from the start (measured in BENCHMARKS.md).
pub fn lock_memory() -> Result<(), MemoryLockRefused> {
    // SAFETY: a plain syscall with valid flags; it changes no memory.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc != 0 {
        return Err(MemoryLockRefused {
            source: std::io::Error::last_os_error(),
        });
    }
    Ok(())
}

/// [`lock_memory`] when a service runs real-time; a refusal is a warning,
/// as for SCHED_FIFO: the service runs, exposed to page faults.
pub fn lock_memory_or_warn(realtime: bool, what: &str) {
    if !realtime {
        return;
    }
    match lock_memory() {
        Ok(()) => tracing::info!("{what}: memory locked"),
        Err(e) => tracing::warn!("{what}: memory not locked: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_is_locked_where_the_limit_allows_and_a_refusal_names_the_fix() {
        let locked_kib = || {
            std::fs::read_to_string("/proc/self/status")
                .unwrap()
                .lines()
                .find_map(|l| l.strip_prefix("VmLck:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
                .unwrap()
        };
        match lock_memory() {
            Ok(()) => {
                let kib = locked_kib();
                // SAFETY: undoes the lock for the rest of the test binary.
                unsafe { libc::munlockall() };
                assert!(kib > 0, "mlockall succeeded but nothing is locked");
            }
            Err(e) => assert!(e.to_string().contains("LimitMEMLOCK"), "{e}"),
        }
    }

    #[test]
    fn a_feeder_without_a_period_never_kicks_and_one_with_kicks_at_its_rate() {
        let mut off = Watchdog::every(None);
        assert!(!off.enabled());
        off.feed();
        let mut on = Watchdog::every(Some(Duration::from_secs(3600)));
        assert!(on.enabled());
        on.feed();
        assert!(on.next > Instant::now(), "the next kick waits a period");
    }

    #[test]
    fn an_out_of_range_priority_is_refused_by_name() {
        let e = realtime_thread(1000).unwrap_err();
        assert!(e.to_string().contains("1000"), "{e}");
    }
}
