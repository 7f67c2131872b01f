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

/// Puts the calling thread (only it: Zenoh's runtime threads are
/// [`realtime_zenoh_path`]'s) under SCHED_FIFO at `priority`, so the
/// control loop preempts everything else on the IPC but the kernel's own
/// RT work.
pub fn realtime_thread(priority: i32) -> Result<(), SchedulingError> {
    set_fifo(0, priority)
}

/// The names Zenoh 1.10 gives the threads a sample and a command pass
/// through (zenoh-runtime's `{pool}-{n}`): `rx-*` reads a link and runs
/// the subscribers' callbacks (ours only hand the payload to a channel),
/// `tx-*` writes a link, and, found by tracing loaded runs (docs/realtime.md),
/// `acc-*` (the listening side's link tasks) and `net-*` (each switched
/// about once per period at 1 kHz in the direct chain), and `app-*`: idle
/// in a peer, but in a router's client (the deployed path: the gateway
/// and the controller) it woke once per period and waited up to 1.2 ms
/// behind a busy process. Every pool Zenoh runs, then; our own threads
/// besides the loop's (logging, recording, the main thread's warnings)
/// are not on that path and keep the normal policy.
pub const ZENOH_PATH_THREADS: [&str; 5] = ["rx-", "tx-", "acc-", "net-", "app-"];

/// Puts the process's Zenoh threads on the loop's path
/// ([`ZENOH_PATH_THREADS`], found by name in /proc/self/task) under
/// SCHED_FIFO at `priority`: with only the control thread real-time, a
/// loaded IPC starves them and the sample waits for them however high the
/// loop's priority (issue 24: p99 3.6 ms idle 0.8 ms). zenoh-runtime has
/// no thread-start hook, so this runs once the session is open, when its
/// pools' worker threads exist (tokio makes them all at start). Returns
/// the threads it set, by name.
pub fn realtime_zenoh_path(priority: i32) -> Result<Vec<String>, SchedulingError> {
    // The pools start when first used (a peer that waits for its first
    // link has none yet): started here, their threads exist below.
    use zenoh_runtime::ZRuntime;
    for pool in [
        ZRuntime::RX,
        ZRuntime::TX,
        ZRuntime::Acceptor,
        ZRuntime::Net,
        ZRuntime::Application,
    ] {
        let _handle = std::ops::Deref::deref(&pool);
    }
    // A new thread names itself once it runs: wait (up to a second) until
    // both pools' threads carry their names and their number holds.
    let deadline = std::time::Instant::now() + Duration::from_secs(1);
    let mut seen = 0;
    loop {
        let names: Vec<String> = threads()
            .unwrap_or_default()
            .into_iter()
            .map(|(_, n)| n)
            .collect();
        let on_path = |p: &str| names.iter().filter(|n| n.starts_with(p)).count();
        let count: usize = ZENOH_PATH_THREADS.iter().map(|p| on_path(p)).sum();
        let settled = ZENOH_PATH_THREADS.iter().all(|p| on_path(p) > 0) && count == seen;
        if settled || std::time::Instant::now() > deadline {
            break;
        }
        seen = count;
        std::thread::sleep(Duration::from_millis(20));
    }
    realtime_threads_named(&ZENOH_PATH_THREADS, priority)
}

/// This process's threads: their ids and names (`comm`), from /proc.
fn threads() -> std::io::Result<Vec<(i32, String)>> {
    Ok(std::fs::read_dir("/proc/self/task")?
        .flatten()
        .filter_map(|task| {
            let tid = task.file_name().to_str()?.parse::<i32>().ok()?;
            let name = std::fs::read_to_string(task.path().join("comm")).ok()?;
            Some((tid, name.trim().to_owned()))
        })
        .collect())
}

/// Puts the process's threads whose names start with one of `prefixes`
/// (their `comm`, at most 15 bytes) under SCHED_FIFO at `priority`;
/// returns their names.
pub fn realtime_threads_named(
    prefixes: &[&str],
    priority: i32,
) -> Result<Vec<String>, SchedulingError> {
    let mut set = Vec::new();
    let threads = threads().map_err(|source| SchedulingError::Refused { priority, source })?;
    for (tid, name) in threads {
        if prefixes.iter().any(|p| name.starts_with(p)) {
            set_fifo(tid, priority)?;
            set.push(name);
        }
    }
    set.sort();
    Ok(set)
}

/// The loop's Zenoh threads at the service's real-time priority
/// ([`realtime_zenoh_path`]) if one is asked for, and with `loop_cpus`, the
/// process's threads placed ([`place_threads`]). Called once the session is
/// open; the loop's own thread calls [`realtime_thread_or_warn`]. A refusal
/// is a warning, as for the loop's thread.
pub fn loop_threads_or_warn(priority: Option<i32>, loop_cpus: Option<&CpuList>, what: &str) {
    if let Some(priority) = priority {
        match realtime_zenoh_path(priority) {
            Ok(threads) => tracing::info!(
                priority,
                ?threads,
                "{what}: Zenoh's threads on the loop's path SCHED_FIFO"
            ),
            Err(e) => tracing::warn!("{what}: Zenoh's threads at normal scheduling: {e}"),
        }
    }
    if let Some(cpus) = loop_cpus {
        match place_threads(cpus) {
            Ok(others) => {
                tracing::info!(loop_cpus = %cpus, other_cpus = ?others, "{what}: threads placed")
            }
            Err(e) => tracing::warn!("{what}: threads not placed: {e}"),
        }
    }
}

/// A set of CPUs, as `--loop-cpus` takes it: `1`, `0,2`, `2-3`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CpuList(pub Vec<usize>);

impl std::str::FromStr for CpuList {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        let mut cpus = Vec::new();
        for part in text.split(',') {
            let bad = || format!("{text:?} is not a list of CPUs (e.g. 1, 0,2 or 2-3)");
            let (a, b) = part.split_once('-').unwrap_or((part, part));
            let (a, b): (usize, usize) = (
                a.trim().parse().map_err(|_| bad())?,
                b.trim().parse().map_err(|_| bad())?,
            );
            if a > b || b >= libc::CPU_SETSIZE as usize {
                return Err(bad());
            }
            cpus.extend(a..=b);
        }
        cpus.sort_unstable();
        cpus.dedup();
        Ok(CpuList(cpus))
    }
}

impl std::fmt::Display for CpuList {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names: Vec<String> = self.0.iter().map(usize::to_string).collect();
        f.write_str(&names.join(","))
    }
}

/// Why threads could not be placed on CPUs.
#[derive(Debug, thiserror::Error)]
pub enum AffinityError {
    /// A CPU the process may not run on.
    #[error("CPUs {asked} are not all among the {allowed:?} this process may use")]
    NotAllowed {
        /// Asked for.
        asked: CpuList,
        /// What the process's affinity allows.
        allowed: Vec<usize>,
    },
    /// The kernel refused.
    #[error("sched_setaffinity: {0}")]
    Refused(std::io::Error),
}

/// The CPUs this process may run on.
fn allowed_cpus() -> Result<Vec<usize>, AffinityError> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; the kernel fills it.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `set` is a valid cpu_set_t of the size passed.
    let rc =
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return Err(AffinityError::Refused(std::io::Error::last_os_error()));
    }
    // SAFETY: CPU_ISSET reads the set within its size.
    Ok((0..libc::CPU_SETSIZE as usize)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect())
}

fn set_affinity(tid: i32, cpus: &[usize]) -> Result<(), AffinityError> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &c in cpus {
        // SAFETY: c < CPU_SETSIZE (CpuList and allowed_cpus say so).
        unsafe { libc::CPU_SET(c, &mut set) };
    }
    // SAFETY: a thread of this process (0: the calling one), a valid set.
    let rc = unsafe { libc::sched_setaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc != 0 {
        return Err(AffinityError::Refused(std::io::Error::last_os_error()));
    }
    Ok(())
}

/// Places the process's threads: Zenoh's threads on the loop's path
/// ([`ZENOH_PATH_THREADS`]) on `loop_cpus`, every other thread on the
/// CPUs left (the loop's own thread moves to `loop_cpus` with
/// [`pin_this_thread`]; threads made later inherit their maker's). With
/// nothing left (`loop_cpus` are all the CPUs there are) the others stay
/// where they are. Returns the CPUs the others got.
pub fn place_threads(loop_cpus: &CpuList) -> Result<Vec<usize>, AffinityError> {
    let allowed = allowed_cpus()?;
    if loop_cpus.0.is_empty() || !loop_cpus.0.iter().all(|c| allowed.contains(c)) {
        return Err(AffinityError::NotAllowed {
            asked: loop_cpus.clone(),
            allowed,
        });
    }
    let others: Vec<usize> = allowed
        .iter()
        .copied()
        .filter(|c| !loop_cpus.0.contains(c))
        .collect();
    for (tid, name) in threads().map_err(AffinityError::Refused)? {
        if ZENOH_PATH_THREADS.iter().any(|p| name.starts_with(p)) {
            set_affinity(tid, &loop_cpus.0)?;
        } else if !others.is_empty() {
            set_affinity(tid, &others)?;
        }
    }
    Ok(others)
}

/// The calling thread (the loop's) on `cpus`.
pub fn pin_this_thread(cpus: &CpuList) -> Result<(), AffinityError> {
    set_affinity(0, &cpus.0)
}

/// SCHED_FIFO at `priority` for thread `tid` (0: the calling thread).
fn set_fifo(tid: i32, priority: i32) -> Result<(), SchedulingError> {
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
    // SAFETY: a thread id of this process (or 0, the calling thread);
    // `param` outlives the call.
    let rc = unsafe { libc::sched_setscheduler(tid, libc::SCHED_FIFO, &param) };
    if rc != 0 {
        return Err(SchedulingError::Refused {
            priority,
            source: std::io::Error::last_os_error(),
        });
    }
    Ok(())
}

/// [`realtime_thread`] if a priority is asked for, and the calling thread
/// on `loop_cpus` if given ([`pin_this_thread`]); a refusal is a warning,
/// not an error: the loop runs, with the jitter of normal scheduling.
pub fn realtime_thread_or_warn(priority: Option<i32>, loop_cpus: Option<&CpuList>, what: &str) {
    if let Some(priority) = priority {
        match realtime_thread(priority) {
            Ok(()) => tracing::info!(priority, "{what}: SCHED_FIFO"),
            Err(e) => tracing::warn!("{what}: normal scheduling: {e}"),
        }
    }
    if let Some(cpus) = loop_cpus {
        match pin_this_thread(cpus) {
            Ok(()) => tracing::info!(cpus = %cpus, "{what}: on its CPUs"),
            Err(e) => tracing::warn!("{what}: not placed: {e}"),
        }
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

    /// Every thread of this process by name, with whether it is SCHED_FIFO.
    fn policies() -> Vec<(String, bool)> {
        threads()
            .unwrap()
            .into_iter()
            // SAFETY: a plain query of a thread of this process.
            .map(|(tid, name)| {
                (
                    name,
                    unsafe { libc::sched_getscheduler(tid) } == libc::SCHED_FIFO,
                )
            })
            .collect()
    }

    #[test]
    fn zenohs_threads_on_the_loops_path_get_the_policy_and_no_other_thread_does() {
        let _session = crate::open(&crate::ZenohArgs::default()).unwrap();
        match realtime_zenoh_path(1) {
            Ok(set) => {
                for pool in ZENOH_PATH_THREADS {
                    assert!(set.iter().any(|n| n.starts_with(pool)), "{pool}: {set:?}");
                }
                let seen = policies();
                for (name, fifo) in &seen {
                    let on_path = ZENOH_PATH_THREADS.iter().any(|p| name.starts_with(p));
                    assert_eq!(*fifo, on_path, "{name}: {seen:?}");
                }
                // The test's own thread is no Zenoh pool's: left alone.
                assert!(seen.iter().any(|(_, fifo)| !fifo), "{seen:?}");
                // Back to normal for the other tests of this binary.
                let param = libc::sched_param { sched_priority: 0 };
                for (tid, _) in threads().unwrap() {
                    // SAFETY: a thread of this process; `param` is valid.
                    unsafe { libc::sched_setscheduler(tid, libc::SCHED_OTHER, &param) };
                }
            }
            Err(e) => assert!(e.to_string().contains("CAP_SYS_NICE"), "{e}"),
        }
    }

    #[test]
    fn cpu_lists_read_as_the_kernel_writes_them_and_bad_ones_are_named() {
        assert_eq!("1".parse::<CpuList>(), Ok(CpuList(vec![1])));
        assert_eq!("2-3,0".parse::<CpuList>(), Ok(CpuList(vec![0, 2, 3])));
        for bad in ["", "a", "3-1", "1,", "99999"] {
            let e = bad.parse::<CpuList>().unwrap_err();
            assert!(e.contains("not a list of CPUs"), "{bad}: {e}");
        }
        let none = CpuList(vec![libc::CPU_SETSIZE as usize - 1]);
        assert!(matches!(
            place_threads(&none),
            Err(AffinityError::NotAllowed { .. })
        ));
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
