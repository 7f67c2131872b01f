//! Lockstep on a direct network with the period run on Zenoh's receive
//! thread: the command that answers sample k ends period k and begins
//! period k + 1 (the edge advanced, sample k + 1 published) inside the
//! subscription's callback, so no thread is woken per step. On this
//! 2-core machine the plant thread's wake-up was 7-12 us of a 90-110 us
//! step (BENCHMARKS.md, the lockstep bench); the controller's law runs on
//! its receive thread for the same reason (`rtg-controller
//! --law-on-receive`).
//!
//! The periods are [`crate::matrix::run`]'s lockstep periods, in the same
//! order and through the same pieces (the sample, the gate, the end of a
//! period): only the thread differs, so a run's record and summary are the
//! same bits either way. The edge's own thread starts period 0 and then
//! waits for the end of the run, waking only when a period's deadline
//! passes without its answer (it ends that period as missed, as the loop
//! does). Real time and `[impairment]` keep [`crate::matrix::run`]: there
//! the loop has a clock or a link of its own to keep.

use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use net::health::Health;
use zenoh::pubsub::Publisher;

use crate::matrix::{end_period, offer_direct, take_sample, EdgeIo, LoopEdge, LoopFlags};
use crate::matrix::{Payload, PeriodOutcome};
use crate::service::{Accounting, ReceiveHook};

/// What a loop on the receive thread owns of [`EdgeIo`]: the callback
/// outlives any borrow the edge's thread could lend it.
pub struct OwnedIo {
    /// The run's counts and record.
    pub run: Accounting,
    /// The health key.
    pub health: Health<'static>,
    /// The state key.
    pub state_pub: Publisher<'static>,
    /// The loop-telemetry key.
    pub loop_pub: Publisher<'static>,
}

impl OwnedIo {
    /// Lent as the loop matrix takes it.
    pub fn io(&mut self) -> EdgeIo<'_, 'static> {
        EdgeIo {
            run: &mut self.run,
            health: &mut self.health,
            state_pub: &self.state_pub,
            loop_pub: &self.loop_pub,
        }
    }
}

/// Runs the lockstep loop from period 0 to `flags.last_period` on the
/// receive thread of `hook`'s subscription; the edge and its io back at
/// the end, with the first error of the run if it failed.
pub fn run<E: LoopEdge + Send + 'static>(
    edge: E,
    io: OwnedIo,
    flags: LoopFlags,
    hook: &ReceiveHook,
) -> (E, OwnedIo, anyhow::Result<()>) {
    let shared = Arc::new(Shared {
        lockstep: Mutex::new(Lockstep {
            edge,
            io,
            flags,
            k: 0,
            previous: PeriodOutcome::default(),
            outcome: PeriodOutcome::default(),
            deadline: Instant::now(),
            started: Instant::now(),
            finished: None,
        }),
        finished: Condvar::new(),
    });
    let receiving = shared.clone();
    set_hook(
        hook,
        Some(Box::new(move |payload| receiving.on_payload(payload))),
    );
    let mut lockstep = shared.lock();
    lockstep.started = Instant::now();
    lockstep.begin();
    while lockstep.finished.is_none() {
        let wait = lockstep.deadline.saturating_duration_since(Instant::now());
        lockstep = shared
            .finished
            .wait_timeout(lockstep, wait.max(Duration::from_micros(1)))
            .unwrap_or_else(|e| e.into_inner())
            .0;
        if lockstep.finished.is_none() && Instant::now() >= lockstep.deadline {
            // Its answer did not come in time: the period ends as missed.
            let result = lockstep.deadline_passed();
            lockstep.settle(result);
        }
    }
    let wall_s = lockstep.started.elapsed().as_secs_f64();
    drop(lockstep);
    // After the run's end: a late payload waits in the channel, unread,
    // as the threaded loop leaves it.
    set_hook(hook, None);
    let Lockstep {
        edge,
        mut io,
        finished,
        ..
    } = Arc::try_unwrap(shared)
        .ok()
        .expect("the hook that shared the loop is gone")
        .lockstep
        .into_inner()
        .unwrap_or_else(|e| e.into_inner());
    io.run.summary.loop_wall_s = wall_s;
    (edge, io, finished.unwrap_or(Ok(())))
}

fn set_hook(hook: &ReceiveHook, take: Option<Box<dyn FnMut(Payload) + Send>>) {
    *hook.lock().unwrap_or_else(|e| e.into_inner()) = take;
}

/// The loop and the edge thread's wake-up at its end.
struct Shared<E> {
    lockstep: Mutex<Lockstep<E>>,
    finished: Condvar,
}

impl<E: LoopEdge> Shared<E> {
    fn lock(&self) -> MutexGuard<'_, Lockstep<E>> {
        self.lockstep.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// From the receive thread: a payload offered to the waiting period.
    fn on_payload(&self, payload: Payload) {
        let mut lockstep = self.lock();
        if lockstep.finished.is_some() {
            return;
        }
        let result = lockstep.offer(payload);
        lockstep.settle(result);
        if lockstep.finished.is_some() {
            self.finished.notify_all();
        }
    }
}

/// The loop between payloads: period k waits for its answer.
struct Lockstep<E> {
    edge: E,
    io: OwnedIo,
    flags: LoopFlags,
    k: u64,
    previous: PeriodOutcome,
    outcome: PeriodOutcome,
    /// When period k's answer is due.
    deadline: Instant,
    started: Instant,
    /// The run's end and how it ended.
    finished: Option<anyhow::Result<()>>,
}

impl<E: LoopEdge> Lockstep<E> {
    /// Period k begins: sample k taken and published, its answer awaited
    /// (a period without a sample has none: it ends at once).
    fn begin(&mut self) {
        let result = self.begin_periods();
        self.settle(result);
    }

    /// Ends the run on an error.
    fn settle(&mut self, result: anyhow::Result<()>) {
        if let Err(e) = result {
            self.finished = Some(Err(e));
        }
    }

    fn begin_periods(&mut self) -> anyhow::Result<()> {
        loop {
            let k = self.k;
            if k > self.flags.last_period {
                self.finished = Some(Ok(()));
                return Ok(());
            }
            if self.edge.stop_requested() {
                tracing::info!(period = k, "stop requested: the loop ends here");
                self.finished = Some(Ok(()));
                return Ok(());
            }
            let mut io = self.io.io();
            let sample = take_sample(&mut self.edge, &mut io, k, &self.previous)?;
            self.outcome = PeriodOutcome {
                published: sample.is_some(),
                ..PeriodOutcome::default()
            };
            if let Some(sample) = sample {
                io.run.publish(sample, io.state_pub)?;
            }
            if k == self.flags.last_period && !self.flags.answer_last {
                self.finished = Some(Ok(()));
                return Ok(());
            }
            if self.outcome.published {
                self.deadline = Instant::now() + self.flags.deadline;
                return Ok(());
            }
            self.end()?;
        }
    }

    /// A payload to the gate; the answer to sample k ends period k.
    fn offer(&mut self, payload: Payload) -> anyhow::Result<()> {
        let mut io = self.io.io();
        offer_direct(&mut self.edge, &mut io, payload, self.k, &mut self.outcome)?;
        if self.outcome.answered {
            self.end()?;
            self.begin_periods()?;
        }
        Ok(())
    }

    /// Period k's deadline passed without its answer.
    fn deadline_passed(&mut self) -> anyhow::Result<()> {
        self.outcome.missed = self.outcome.published && !self.outcome.answered;
        self.end()?;
        self.begin_periods()
    }

    fn end(&mut self) -> anyhow::Result<()> {
        let mut io = self.io.io();
        end_period(&mut self.edge, &mut io, &self.flags, self.k, &self.outcome)?;
        self.previous = self.outcome;
        self.k += 1;
        Ok(())
    }
}
