//! Network impairment at the plant's edge, in simulated time: what a
//! crane's real network does to the loop (delay with jitter, random and
//! burst loss, duplication, reordering), as pure seeded code, so that a
//! lockstep run under impairment repeats exactly and the in-process and
//! distributed runs of one scenario agree bit for bit.
//!
//! `[impairment]` of a scenario (plant-sim) or of a gateway's config
//! configures one [`LinkImpairment`]; it is applied independently to the
//! states the edge sends and to the commands it receives, each direction
//! an [`ImpairedLink`] with its own random stream. Off by default: an
//! absent section is a perfect link, and the edge then takes its usual,
//! unimpaired path.
//!
//! The model, per message and direction:
//! 1. loss: a Gilbert-Elliott channel (a good and a bad state, switched
//!    per message with probabilities `burst_enter` and `burst_exit`) drops
//!    it with probability `loss` in the good state and `burst_loss` in the
//!    bad one; with `burst_enter = 0` it is plain Bernoulli loss;
//! 2. delay: `delay_ms` plus a jitter, uniform on [0, `jitter_ms`] or a
//!    Pareto (Lomax) tail of scale `jitter_ms` and shape `pareto_shape`,
//!    capped at `jitter_cap_ms`;
//! 3. reordering: with probability `reorder` the message is held
//!    `reorder_ms` longer than its delay says, so later ones overtake it
//!    (jitter reorders too, as on a real network);
//! 4. duplication: with probability `duplicate` a second copy follows,
//!    with a delay of its own.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use protocol::sections::ConfigError;
use protocol::{ActuatorCommand, StateSample};

/// The jitter's distribution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Jitter {
    /// Uniform on [0, jitter_ms].
    #[default]
    Uniform,
    /// A heavy tail: jitter_ms (U^(-1/shape) - 1), capped.
    Pareto,
}

/// `[impairment]`: one direction's link model (both directions use it,
/// each with its own random stream).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkImpairment {
    /// Seed of the random streams (states: stream 0, commands: stream 1).
    pub seed: u64,
    /// Fixed one-way delay, ms.
    pub delay_ms: f64,
    /// Jitter scale, ms (0: none).
    pub jitter_ms: f64,
    /// The jitter's distribution.
    pub jitter: Jitter,
    /// Pareto tail index (> 1: finite mean jitter_ms / (shape - 1)).
    pub pareto_shape: f64,
    /// Largest jitter, ms (a Pareto tail is unbounded otherwise).
    pub jitter_cap_ms: f64,
    /// Loss probability in the good state.
    pub loss: f64,
    /// Gilbert-Elliott: probability per message of entering the bad state.
    pub burst_enter: f64,
    /// Gilbert-Elliott: probability per message of leaving it (mean burst
    /// length 1 / burst_exit messages).
    pub burst_exit: f64,
    /// Loss probability in the bad state.
    pub burst_loss: f64,
    /// Probability of a second copy.
    pub duplicate: f64,
    /// Probability of being held back by `reorder_ms`.
    pub reorder: f64,
    /// How long a reordered message is held back, ms.
    pub reorder_ms: f64,
}

impl Default for LinkImpairment {
    fn default() -> Self {
        LinkImpairment {
            seed: 0,
            delay_ms: 0.0,
            jitter_ms: 0.0,
            jitter: Jitter::Uniform,
            pareto_shape: 1.5,
            jitter_cap_ms: 1000.0,
            loss: 0.0,
            burst_enter: 0.0,
            burst_exit: 1.0,
            burst_loss: 1.0,
            duplicate: 0.0,
            reorder: 0.0,
            reorder_ms: 0.0,
        }
    }
}

impl LinkImpairment {
    /// Checks every value, naming the first bad one under `section`
    /// (e.g. "impairment").
    pub fn validate(&self, section: &str) -> Result<(), ConfigError> {
        let key = |k: &str| format!("{section}.{k}");
        for (k, v) in [
            ("delay_ms", self.delay_ms),
            ("jitter_ms", self.jitter_ms),
            ("jitter_cap_ms", self.jitter_cap_ms),
            ("reorder_ms", self.reorder_ms),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ConfigError::new(
                    key(k),
                    format!("must be a finite number of ms >= 0, got {v}"),
                ));
            }
        }
        for (k, v) in [
            ("loss", self.loss),
            ("burst_enter", self.burst_enter),
            ("burst_exit", self.burst_exit),
            ("burst_loss", self.burst_loss),
            ("duplicate", self.duplicate),
            ("reorder", self.reorder),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(ConfigError::new(
                    key(k),
                    format!("must be a probability in [0, 1], got {v}"),
                ));
            }
        }
        if self.burst_enter > 0.0 && self.burst_exit == 0.0 {
            return Err(ConfigError::new(
                key("burst_exit"),
                "0 with burst_enter > 0 would make the first burst last for ever",
            ));
        }
        if !(self.pareto_shape.is_finite() && self.pareto_shape > 0.0) {
            return Err(ConfigError::new(
                key("pareto_shape"),
                format!("must be a positive number, got {}", self.pareto_shape),
            ));
        }
        Ok(())
    }

    /// Whether this link changes anything at all.
    pub fn is_perfect(&self) -> bool {
        self.delay_ms == 0.0
            && self.jitter_ms == 0.0
            && self.loss == 0.0
            && (self.burst_enter == 0.0 || self.burst_loss == 0.0)
            && self.duplicate == 0.0
            && (self.reorder == 0.0 || self.reorder_ms == 0.0)
    }
}

/// What happened to a message sent into a link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fate {
    /// Dropped; `burst` if in the bad state.
    Lost {
        /// Lost in a burst (the channel's bad state).
        burst: bool,
    },
    /// On its way, in `copies` copies (2 when duplicated).
    InFlight {
        /// Copies scheduled.
        copies: u8,
    },
}

/// A link's counts, so that every message is accounted for:
/// `sent = lost_random + lost_burst + (delivered + in_flight - duplicated)`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkStats {
    /// Messages sent into the link.
    pub sent: u64,
    /// Lost in the good state.
    pub lost_random: u64,
    /// Lost in the bad state (bursts).
    pub lost_burst: u64,
    /// Second copies made.
    pub duplicated: u64,
    /// Held back to be overtaken.
    pub reordered: u64,
    /// Copies delivered.
    pub delivered: u64,
}

/// What became of every state and command of a run under impairment.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImpairmentReport {
    /// The state link's counts.
    pub states: LinkStats,
    /// The command link's counts.
    pub commands: LinkStats,
    /// States delivered that the controller answered.
    pub answered: u64,
    /// States delivered that it did not answer (duplicates, overtaken).
    pub unanswered: u64,
    /// Commands delivered and accepted by the gate.
    pub accepted: u64,
    /// Of those, how many the travel clamp changed.
    pub clamped: u64,
    /// Commands delivered and refused, by reason.
    pub rejected: std::collections::BTreeMap<String, u64>,
}

impl ImpairmentReport {
    /// Counts the gate's verdict on a command the link delivered; true if
    /// it was accepted.
    pub fn count_offer(&mut self, verdict: crate::acceptance::Verdict) -> bool {
        match verdict {
            Ok(accepted) => {
                self.accepted += 1;
                self.clamped += u64::from(accepted.clamped);
                true
            }
            Err(rejection) => {
                *self
                    .rejected
                    .entry(rejection.reason().to_owned())
                    .or_default() += 1;
                false
            }
        }
    }
}

/// One direction of an impaired link: messages go in with their send
/// time, come out when simulated time reaches their delivery time.
#[derive(Debug, Clone)]
pub struct ImpairedLink<T> {
    config: LinkImpairment,
    rng: ChaCha8Rng,
    bad: bool,
    next_order: u64,
    /// (deliver at ns, order, message), sorted by (deliver at, order).
    in_flight: Vec<(u64, u64, T)>,
    stats: LinkStats,
}

/// ms -> ns, rounded to the nanosecond.
fn ns(ms: f64) -> u64 {
    (ms * 1e6).round() as u64
}

impl<T: Clone> ImpairedLink<T> {
    /// A link with `config`, drawing from random stream `stream` of its
    /// seed (0: states, 1: commands).
    pub fn new(config: &LinkImpairment, stream: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        rng.set_stream(stream);
        ImpairedLink {
            config: config.clone(),
            rng,
            bad: false,
            next_order: 0,
            in_flight: Vec::new(),
            stats: LinkStats::default(),
        }
    }

    fn delay_ns(&mut self) -> u64 {
        let c = &self.config;
        let jitter_ms = if c.jitter_ms == 0.0 {
            0.0
        } else {
            match c.jitter {
                Jitter::Uniform => self.rng.gen::<f64>() * c.jitter_ms,
                Jitter::Pareto => {
                    // 1 - U is in (0, 1]: the power is finite.
                    let u = 1.0 - self.rng.gen::<f64>();
                    (c.jitter_ms * (u.powf(-1.0 / c.pareto_shape) - 1.0)).min(c.jitter_cap_ms)
                }
            }
        };
        let mut delay = ns(c.delay_ms + jitter_ms);
        if c.reorder > 0.0 && self.rng.gen::<f64>() < c.reorder {
            delay += ns(c.reorder_ms);
            self.stats.reordered += 1;
        }
        delay
    }

    fn schedule(&mut self, at_ns: u64, message: T) {
        let key = (at_ns, self.next_order);
        self.next_order += 1;
        let i = self.in_flight.partition_point(|(t, o, _)| (*t, *o) <= key);
        self.in_flight.insert(i, (key.0, key.1, message));
    }

    /// Sends `message` at simulated time `now_ns`.
    pub fn send(&mut self, now_ns: u64, message: T) -> Fate {
        self.stats.sent += 1;
        let c = &self.config;
        // Gilbert-Elliott: the state moves first, then decides this message.
        if self.bad {
            if self.rng.gen::<f64>() < c.burst_exit {
                self.bad = false;
            }
        } else if c.burst_enter > 0.0 && self.rng.gen::<f64>() < c.burst_enter {
            self.bad = true;
        }
        let p_loss = if self.bad { c.burst_loss } else { c.loss };
        if p_loss > 0.0 && self.rng.gen::<f64>() < p_loss {
            if self.bad {
                self.stats.lost_burst += 1;
            } else {
                self.stats.lost_random += 1;
            }
            return Fate::Lost { burst: self.bad };
        }
        let duplicate = c.duplicate > 0.0 && self.rng.gen::<f64>() < c.duplicate;
        let first = self.delay_ns();
        if duplicate {
            let second = self.delay_ns();
            self.stats.duplicated += 1;
            self.schedule(now_ns + first, message.clone());
            self.schedule(now_ns + second, message);
            Fate::InFlight { copies: 2 }
        } else {
            self.schedule(now_ns + first, message);
            Fate::InFlight { copies: 1 }
        }
    }

    /// The messages due by `now_ns`, in delivery order.
    pub fn deliver(&mut self, now_ns: u64) -> Vec<T> {
        let due = self.in_flight.partition_point(|(t, _, _)| *t <= now_ns);
        self.stats.delivered += due as u64;
        self.in_flight.drain(..due).map(|(_, _, m)| m).collect()
    }

    /// When the next copy is due, ns.
    pub fn next_due_ns(&self) -> Option<u64> {
        self.in_flight.first().map(|(t, _, _)| *t)
    }

    /// Copies on their way.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// The counts so far.
    pub fn stats(&self) -> LinkStats {
        self.stats
    }
}

/// A delivered state, and whether the controller will answer it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeliveredState {
    /// The state as it arrives.
    pub state: StateSample,
    /// Newer than every state delivered before it: the controller's seq
    /// filter lets it through, so an answer is due (a duplicate or an
    /// overtaken state gets none, and a lockstep edge must not wait for
    /// one).
    pub fresh: bool,
}

/// An edge's network under `[impairment]`: the state link out, the
/// command link in, the controller's seq filter, and the report of what
/// became of every message. The part both edges (plant-sim's and the
/// gateway's) share, whatever their clock: each calls it with its own
/// simulated time (a physics step, a SYNC, the wall clock since the
/// loop's start).
#[derive(Debug, Clone)]
pub struct ImpairedNetwork {
    states: ImpairedLink<StateSample>,
    commands: ImpairedLink<ActuatorCommand>,
    newest_delivered: Option<u64>,
    report: ImpairmentReport,
}

impl ImpairedNetwork {
    /// Both directions with `config`: states on random stream 0, commands
    /// on stream 1.
    pub fn new(config: &LinkImpairment) -> Self {
        ImpairedNetwork {
            states: ImpairedLink::new(config, 0),
            commands: ImpairedLink::new(config, 1),
            newest_delivered: None,
            report: ImpairmentReport::default(),
        }
    }

    /// The edge sends a state at `now_ns`.
    pub fn send_state(&mut self, now_ns: u64, state: StateSample) -> Fate {
        self.states.send(now_ns, state)
    }

    /// The states due by `now_ns`, in delivery order; the stale ones (not
    /// `fresh`) are counted unanswered here.
    pub fn deliver_states(&mut self, now_ns: u64) -> Vec<DeliveredState> {
        let mut out = Vec::new();
        for state in self.states.deliver(now_ns) {
            let fresh = self.newest_delivered.is_none_or(|n| state.seq > n);
            if fresh {
                self.newest_delivered = Some(state.seq);
            } else {
                self.report.unanswered += 1;
            }
            out.push(DeliveredState { state, fresh });
        }
        out
    }

    /// The controller's answer to a fresh state, at `now_ns`: sent into the
    /// command link; `None` (no answer within the deadline) is counted
    /// unanswered. Lockstep only: in real time which state a command
    /// answers is the gate's business, and commands go in by
    /// [`ImpairedNetwork::send_command`].
    pub fn answer(&mut self, now_ns: u64, command: Option<ActuatorCommand>) {
        match command {
            Some(c) => {
                self.report.answered += 1;
                self.commands.send(now_ns, c);
            }
            None => self.report.unanswered += 1,
        }
    }

    /// A command that reached the edge's side of the network at `now_ns`
    /// (real time: whenever it arrived).
    pub fn send_command(&mut self, now_ns: u64, command: ActuatorCommand) -> Fate {
        self.commands.send(now_ns, command)
    }

    /// The commands due by `now_ns`, in delivery order, for the gate.
    pub fn deliver_commands(&mut self, now_ns: u64) -> Vec<ActuatorCommand> {
        self.commands.deliver(now_ns)
    }

    /// Counts the gate's verdict on a delivered command; true if accepted.
    pub fn count_offer(&mut self, verdict: crate::acceptance::Verdict) -> bool {
        self.report.count_offer(verdict)
    }

    /// When the next state is due, ns.
    pub fn next_state_due_ns(&self) -> Option<u64> {
        self.states.next_due_ns()
    }

    /// When the next message (either way) is due, ns; `None` if none is in
    /// flight. An edge whose clock is not stepped waits until then.
    pub fn next_due_ns(&self) -> Option<u64> {
        match (self.states.next_due_ns(), self.commands.next_due_ns()) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// The counts so far (copies in flight are neither lost nor delivered
    /// yet).
    pub fn report(&self) -> ImpairmentReport {
        let mut r = self.report.clone();
        r.states = self.states.stats();
        r.commands = self.commands.stats();
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(config: &LinkImpairment, n: u64) -> (Vec<(u64, u64)>, LinkStats) {
        let mut link = ImpairedLink::new(config, 0);
        let mut out = Vec::new();
        for k in 0..n {
            let t = k * 10_000_000;
            link.send(t, k);
            out.extend(link.deliver(t).into_iter().map(|m| (t, m)));
        }
        out.extend(link.deliver(u64::MAX).into_iter().map(|m| (u64::MAX, m)));
        (out, link.stats())
    }

    #[test]
    fn a_perfect_link_delivers_everything_at_once_in_order() {
        let c = LinkImpairment::default();
        assert!(c.is_perfect());
        let (out, stats) = run(&c, 100);
        assert_eq!(
            out,
            (0..100).map(|k| (k * 10_000_000, k)).collect::<Vec<_>>()
        );
        assert_eq!(stats.delivered, 100);
    }

    #[test]
    fn the_network_flags_stale_states_and_says_when_the_next_message_is_due() {
        let c = LinkImpairment {
            delay_ms: 2.0,
            duplicate: 1.0,
            ..LinkImpairment::default()
        };
        let mut net = ImpairedNetwork::new(&c);
        assert_eq!(net.next_due_ns(), None);
        let state = |seq| StateSample {
            crane_id: 1,
            seq,
            sample_time_ns: 0,
            publish_unix_ns: 0,
            twist_angle_rad: 0.0,
            twist_rate_rad_s: 0.0,
            rope_length_m: 10.0,
            skew_position_1_m: 0.0,
            skew_position_2_m: 0.0,
            status: protocol::StatusBits::default(),
        };
        net.send_state(0, state(0));
        assert_eq!(net.next_due_ns(), Some(2_000_000));
        assert!(net.deliver_states(1_999_999).is_empty());
        let both = net.deliver_states(2_000_000);
        assert_eq!(
            both.iter().map(|d| d.fresh).collect::<Vec<_>>(),
            [true, false],
            "the duplicate is stale"
        );
        net.answer(2_000_000, None);
        let r = net.report();
        assert_eq!((r.answered, r.unanswered), (0, 2));
        assert_eq!(r.states.delivered, 2);
        let command = ActuatorCommand {
            crane_id: 1,
            seq: 0,
            answers_state_seq: 0,
            state_receive_unix_ns: 0,
            publish_unix_ns: 0,
            skew_displacement_m: 0.0,
            mode: protocol::CommandMode::Track,
        };
        net.send_command(5_000_000, command);
        assert_eq!(net.next_due_ns(), Some(7_000_000));
        assert_eq!(net.deliver_commands(7_000_000).len(), 2);
    }

    #[test]
    fn the_same_seed_gives_the_same_run_and_another_seed_another() {
        let c = LinkImpairment {
            seed: 7,
            delay_ms: 5.0,
            jitter_ms: 20.0,
            jitter: Jitter::Pareto,
            loss: 0.05,
            burst_enter: 0.02,
            burst_exit: 0.3,
            duplicate: 0.02,
            reorder: 0.05,
            reorder_ms: 30.0,
            ..LinkImpairment::default()
        };
        c.validate("impairment").unwrap();
        assert_eq!(run(&c, 2000), run(&c, 2000));
        let other = LinkImpairment {
            seed: 8,
            ..c.clone()
        };
        assert_ne!(run(&c, 2000).0, run(&other, 2000).0);
    }

    #[test]
    fn every_message_is_accounted_for() {
        let c = LinkImpairment {
            seed: 3,
            jitter_ms: 15.0,
            loss: 0.1,
            burst_enter: 0.05,
            burst_exit: 0.2,
            duplicate: 0.1,
            ..LinkImpairment::default()
        };
        let (out, s) = run(&c, 10_000);
        assert_eq!(out.len() as u64, s.delivered);
        assert_eq!(
            s.sent,
            s.lost_random + s.lost_burst + s.delivered - s.duplicated
        );
        // Bernoulli 10 % in the good state and bursts of mean length 5
        // entered 5 % of the time: about 0.1 * 0.8 + 1.0 * 0.2 = 28 % lost.
        let lost = (s.lost_random + s.lost_burst) as f64 / s.sent as f64;
        assert!((0.24..0.32).contains(&lost), "{lost}");
        assert!(s.lost_burst > s.lost_random, "{s:?}");
        let dup = s.duplicated as f64 / (s.sent - s.lost_random - s.lost_burst) as f64;
        assert!((0.08..0.12).contains(&dup), "{dup}");
    }

    #[test]
    fn loss_is_as_configured_and_bursts_cluster() {
        let bernoulli = LinkImpairment {
            seed: 1,
            loss: 0.05,
            ..LinkImpairment::default()
        };
        let (_, s) = run(&bernoulli, 100_000);
        let p = s.lost_random as f64 / s.sent as f64;
        assert!((0.045..0.055).contains(&p), "{p}");
        // Same mean loss in bursts: losses come in runs (mean 1/exit).
        let bursty = LinkImpairment {
            seed: 1,
            burst_enter: 0.05 / 0.95 * 0.25,
            burst_exit: 0.25,
            ..LinkImpairment::default()
        };
        let (out, s) = run(&bursty, 100_000);
        let p = s.lost_burst as f64 / s.sent as f64;
        assert!((0.04..0.06).contains(&p), "{p}");
        let got: std::collections::BTreeSet<u64> = out.iter().map(|(_, m)| *m).collect();
        let (mut runs, mut in_run) = (0, false);
        for k in 0..100_000 {
            let lost = !got.contains(&k);
            if lost && !in_run {
                runs += 1;
            }
            in_run = lost;
        }
        let mean_run = s.lost_burst as f64 / runs as f64;
        assert!((3.5..4.5).contains(&mean_run), "mean burst {mean_run}");
    }

    #[test]
    fn delay_and_jitter_stay_in_their_bounds_and_reorder() {
        let c = LinkImpairment {
            seed: 2,
            delay_ms: 20.0,
            jitter_ms: 15.0,
            ..LinkImpairment::default()
        };
        let mut link = ImpairedLink::new(&c, 1);
        let mut order = Vec::new();
        for k in 0..1000u64 {
            link.send(k * 10_000_000, k);
            for t in (k * 10..k * 10 + 10).map(|ms| ms * 1_000_000) {
                for m in link.deliver(t) {
                    let delay_ms = (t - m * 10_000_000) as f64 / 1e6;
                    assert!((20.0..=36.0).contains(&delay_ms), "{delay_ms}");
                    order.push(m);
                }
            }
        }
        assert!(
            order.windows(2).any(|w| w[1] < w[0]),
            "jitter > period reorders"
        );
    }

    #[test]
    fn a_pareto_tail_is_heavy_but_capped() {
        let c = LinkImpairment {
            seed: 4,
            jitter_ms: 2.0,
            jitter: Jitter::Pareto,
            pareto_shape: 1.5,
            jitter_cap_ms: 100.0,
            ..LinkImpairment::default()
        };
        let mut link = ImpairedLink::<()>::new(&c, 0);
        let delays: Vec<f64> = (0..20_000).map(|_| link.delay_ns() as f64 / 1e6).collect();
        let max = delays.iter().cloned().fold(0.0, f64::max);
        assert!(max <= 100.0 && max > 50.0, "{max}");
        let mut sorted = delays.clone();
        sorted.sort_by(f64::total_cmp);
        // Lomax(scale 2, shape 1.5): median 2 (2^(1/1.5) - 1) = 1.17 ms.
        let median = sorted[sorted.len() / 2];
        assert!((1.05..1.3).contains(&median), "{median}");
    }

    #[test]
    fn bad_values_are_named() {
        let c = LinkImpairment {
            loss: 1.5,
            ..LinkImpairment::default()
        };
        assert_eq!(c.validate("impairment").unwrap_err().key, "impairment.loss");
        let c = LinkImpairment {
            delay_ms: f64::NAN,
            ..LinkImpairment::default()
        };
        assert_eq!(
            c.validate("impairment").unwrap_err().key,
            "impairment.delay_ms"
        );
        let c = LinkImpairment {
            burst_enter: 0.1,
            burst_exit: 0.0,
            ..LinkImpairment::default()
        };
        assert_eq!(
            c.validate("impairment").unwrap_err().key,
            "impairment.burst_exit"
        );
    }
}
