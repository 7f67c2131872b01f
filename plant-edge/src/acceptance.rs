//! The command-acceptance rules: what a plant edge (plant-sim's direct mode,
//! the gateway) does with a command from the network before it moves a skew
//! trolley. Pure code, so that both edges apply exactly the same rules.
//!
//! The network is never trusted:
//! 1. a command for another crane is refused;
//! 2. a command whose `seq` is not above the last accepted one is refused
//!    (duplicate, replay or reordering);
//! 3. a command that answers a state sample we have not published yet, or one
//!    more than `max_age_samples` behind the latest published, is refused as
//!    stale (a late command acts on an old picture of the crane);
//! 4. a non-finite setpoint is refused;
//! 5. an accepted setpoint is clamped to the travel limit;
//! 6. the applied setpoint follows the accepted one through a rate limit, so
//!    that every change of command (a controller restart included) is
//!    bumpless at the actuator;
//! 7. the watchdog: no accepted command for `watchdog_periods` consecutive
//!    control periods latches a [`FaultCode::CommandTimeout`] and ramps the
//!    setpoint to zero skew (the safe state). Controller silence alone is not
//!    a drive fault: the first accepted command afterwards clears it, and the
//!    ramp carries the trolley bumplessly to the new setpoint. A stream that
//!    returns after a trip is a new stream (typically a restarted controller,
//!    whose command numbers start again), so rule 2 compares against the new
//!    stream only: sequence tracking restarts at the first command accepted
//!    after the trip. Rules 1 and 3-5 still apply to it.
//!
//! [`FaultCode::CommandTimeout`]: protocol::FaultCode::CommandTimeout

use thiserror::Error;

use protocol::{ActuatorCommand, CommandMode, CraneId, StatusBits};

/// Limits and timeouts of the acceptance rules.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcceptanceConfig {
    /// The crane this edge drives.
    pub crane_id: CraneId,
    /// Largest |setpoint|, metres (the skew travel limit).
    pub travel_limit_m: f64,
    /// Largest rate of change of the applied setpoint, m/s.
    pub rate_limit_m_s: f64,
    /// A command may answer a sample at most this many samples old.
    pub max_age_samples: u64,
    /// Control periods without an accepted command before the watchdog trips
    /// (k in ARCHITECTURE.md, "Safety"; 3 by default).
    pub watchdog_periods: u32,
}

/// Why a command was refused. Each refusal is counted by the caller.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum Rejection {
    /// Addressed to another crane.
    #[error("command for crane {got}, this edge drives crane {expected}")]
    WrongCrane {
        /// Our crane.
        expected: CraneId,
        /// The command's crane.
        got: CraneId,
    },
    /// Not newer than the last accepted command.
    #[error("command seq {got} is not after the last accepted seq {last}")]
    OutOfOrder {
        /// Last accepted command seq.
        last: u64,
        /// The command's seq.
        got: u64,
    },
    /// Answers a state sample that has not been published.
    #[error("command answers state {answers}, but the latest published state is {latest}")]
    FromTheFuture {
        /// The state seq the command answers.
        answers: u64,
        /// The latest published state seq.
        latest: u64,
    },
    /// Answers a state sample that is too old.
    #[error(
        "command answers state {answers}, {age} samples behind the latest (at most {max_age})"
    )]
    Stale {
        /// The state seq the command answers.
        answers: u64,
        /// How many samples behind.
        age: u64,
        /// The configured limit.
        max_age: u64,
    },
    /// The setpoint is NaN or infinite.
    #[error("setpoint {0} is not a finite number")]
    NotFinite(f64),
    /// A fault is latched at the edge: nothing moves until an operator
    /// acknowledges it.
    #[error("a fault is latched; commands are refused until it is acknowledged")]
    FaultLatched,
    /// An operator disabled the drives: nothing moves until one enables
    /// them again.
    #[error("the drives are disabled by an operator; commands are refused until enabled")]
    Disabled,
    /// The drives are being enabled again (after an acknowledge or an
    /// enable): each ramps from where it stands to the couple at the rate
    /// limit, and commands are taken once both follow it.
    #[error("the drives are being re-enabled; commands are refused until both follow the couple")]
    Enabling,
    /// An operator's twist test has the couple (the gateway's own
    /// excitation, then the free decay): the controller's commands wait
    /// for its end.
    #[error("an operator's twist test has the couple; commands are refused until it ends")]
    Testing,
}

impl Rejection {
    /// A short name of the reason, for counts by reason.
    pub fn reason(&self) -> &'static str {
        match self {
            Rejection::WrongCrane { .. } => "wrong_crane",
            Rejection::OutOfOrder { .. } => "out_of_order",
            Rejection::FromTheFuture { .. } => "from_the_future",
            Rejection::Stale { .. } => "stale",
            Rejection::NotFinite(_) => "not_finite",
            Rejection::FaultLatched => "fault_latched",
            Rejection::Disabled => "disabled",
            Rejection::Enabling => "enabling",
            Rejection::Testing => "testing",
        }
    }
}

/// The gate's verdict on one command.
pub type Verdict = Result<Accepted, Rejection>;

/// What an accepted command did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accepted {
    /// The target setpoint after clamping, metres.
    pub target_m: f64,
    /// Whether the travel clamp changed it.
    pub clamped: bool,
    /// Whether this command ended a watchdog safe stop.
    pub resumed: bool,
}

/// What one control period of the gate produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// The setpoint to apply to the actuator this period, metres.
    pub applied_m: f64,
    /// The watchdog tripped in this period (the fault is to be published).
    pub watchdog_tripped: bool,
}

/// The acceptance rules with their state: last accepted sequence, target and
/// applied setpoints, watchdog counter.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandGate {
    config: AcceptanceConfig,
    last_seq: Option<u64>,
    target_m: f64,
    applied_m: f64,
    accepted_this_period: bool,
    silent_periods: u32,
    timed_out: bool,
    clamped: bool,
}

impl CommandGate {
    /// A gate at rest: zero setpoint, nothing accepted yet. The watchdog
    /// starts counting at the first tick, so a plant whose controller never
    /// starts trips it too.
    pub fn new(config: AcceptanceConfig) -> Self {
        CommandGate {
            config,
            last_seq: None,
            target_m: 0.0,
            applied_m: 0.0,
            accepted_this_period: false,
            silent_periods: 0,
            timed_out: false,
            clamped: false,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &AcceptanceConfig {
        &self.config
    }

    /// Applies rules 1-5 to a command received while `latest_state_seq` is
    /// the newest published sample.
    pub fn offer(
        &mut self,
        cmd: &ActuatorCommand,
        latest_state_seq: u64,
    ) -> Result<Accepted, Rejection> {
        let c = &self.config;
        if cmd.crane_id != c.crane_id {
            return Err(Rejection::WrongCrane {
                expected: c.crane_id,
                got: cmd.crane_id,
            });
        }
        if let (Some(last), false) = (self.last_seq, self.timed_out) {
            if cmd.seq <= last {
                return Err(Rejection::OutOfOrder { last, got: cmd.seq });
            }
        }
        if cmd.answers_state_seq > latest_state_seq {
            return Err(Rejection::FromTheFuture {
                answers: cmd.answers_state_seq,
                latest: latest_state_seq,
            });
        }
        let age = latest_state_seq - cmd.answers_state_seq;
        if age > c.max_age_samples {
            return Err(Rejection::Stale {
                answers: cmd.answers_state_seq,
                age,
                max_age: c.max_age_samples,
            });
        }
        if !cmd.skew_displacement_m.is_finite() {
            return Err(Rejection::NotFinite(cmd.skew_displacement_m));
        }
        let requested = match cmd.mode {
            CommandMode::Track => cmd.skew_displacement_m,
            CommandMode::Neutral => 0.0,
        };
        let target_m = requested.clamp(-c.travel_limit_m, c.travel_limit_m);
        self.last_seq = Some(cmd.seq);
        self.target_m = target_m;
        self.clamped = target_m != requested;
        self.accepted_this_period = true;
        let resumed = self.timed_out;
        self.timed_out = false;
        self.silent_periods = 0;
        Ok(Accepted {
            target_m,
            clamped: self.clamped,
            resumed,
        })
    }

    /// Ends one control period of `period_s` seconds: runs the watchdog
    /// (rule 7) and moves the applied setpoint toward the target by at most
    /// the rate limit (rule 6). The lockstep plant calls this once per
    /// period; a real-time plant calls [`Self::ramp`] at each physics step
    /// and [`Self::end_period`] at each period's end.
    pub fn tick(&mut self, period_s: f64) -> Tick {
        let watchdog_tripped = self.end_period();
        Tick {
            applied_m: self.ramp(period_s),
            watchdog_tripped,
        }
    }

    /// The watchdog's part of a period (rule 7): returns whether it tripped
    /// now; from then on the target is zero skew.
    pub fn end_period(&mut self) -> bool {
        let mut tripped = false;
        if self.accepted_this_period {
            self.accepted_this_period = false;
        } else {
            self.silent_periods = self.silent_periods.saturating_add(1);
            if !self.timed_out && self.silent_periods >= self.config.watchdog_periods {
                self.timed_out = true;
                tripped = true;
            }
        }
        if self.timed_out {
            self.target_m = 0.0;
        }
        tripped
    }

    /// Moves the applied setpoint toward the target for `dt_s` seconds at
    /// most at the rate limit (rule 6); returns the applied setpoint.
    pub fn ramp(&mut self, dt_s: f64) -> f64 {
        let max_step = self.config.rate_limit_m_s * dt_s;
        let step = (self.target_m - self.applied_m).clamp(-max_step, max_step);
        self.applied_m += step;
        self.applied_m
    }

    /// Starts (or restarts) from a measured position: the applied setpoint
    /// is `applied_m`, in the safe stop (ramping to zero skew) until a fresh
    /// valid command stream takes over: bumpless after an enable.
    pub fn hold_at(&mut self, applied_m: f64) {
        self.applied_m = applied_m;
        self.target_m = 0.0;
        self.timed_out = true;
    }

    /// Forces the safe stop (a fault latched at the edge): zero skew is the
    /// target until a command is accepted; the caller offers none while
    /// its fault is latched.
    pub fn safe_stop(&mut self) {
        self.target_m = 0.0;
        self.timed_out = true;
    }

    /// The seq of the last accepted command, if any (a source of commands
    /// that takes over, as the gateway's twist test does, numbers its own
    /// after it).
    pub fn last_seq(&self) -> Option<u64> {
        self.last_seq
    }

    /// The setpoint applied in the last period, metres.
    pub fn applied_m(&self) -> f64 {
        self.applied_m
    }

    /// The target the ramp is heading for, metres.
    pub fn target_m(&self) -> f64 {
        self.target_m
    }

    /// Whether the watchdog has the trolley in its safe stop.
    pub fn timed_out(&self) -> bool {
        self.timed_out
    }

    /// The status flags this gate contributes to a state sample.
    pub fn status(&self) -> StatusBits {
        let mut s = StatusBits::empty();
        s.set(StatusBits::SAFE_STOP, self.timed_out);
        s.set(StatusBits::FAULT_LATCHED, self.timed_out);
        s.set(StatusBits::TRAVEL_CLAMPED, self.clamped);
        s.set(
            StatusBits::RATE_LIMITED,
            (self.target_m - self.applied_m).abs() > 1e-12,
        );
        s
    }

    /// Time from the current applied setpoint to rest at zero skew at the rate
    /// limit, seconds (the "at rest" part of a fault's timing).
    pub fn time_to_rest_s(&self) -> f64 {
        self.applied_m.abs() / self.config.rate_limit_m_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.01;

    fn config() -> AcceptanceConfig {
        AcceptanceConfig {
            crane_id: 3,
            travel_limit_m: 0.4,
            rate_limit_m_s: 1.0,
            max_age_samples: 2,
            watchdog_periods: 3,
        }
    }

    fn cmd(seq: u64, answers: u64, u: f64) -> ActuatorCommand {
        ActuatorCommand {
            crane_id: 3,
            seq,
            answers_state_seq: answers,
            state_receive_unix_ns: 0,
            publish_unix_ns: 0,
            skew_displacement_m: u,
            mode: CommandMode::Track,
        }
    }

    #[test]
    fn refuses_what_it_must_and_names_why() {
        let mut g = CommandGate::new(config());
        let other = ActuatorCommand {
            crane_id: 4,
            ..cmd(0, 0, 0.1)
        };
        assert_eq!(
            g.offer(&other, 0),
            Err(Rejection::WrongCrane {
                expected: 3,
                got: 4
            })
        );
        assert!(g.offer(&cmd(5, 10, 0.1), 10).is_ok());
        assert_eq!(
            g.offer(&cmd(5, 10, 0.1), 10),
            Err(Rejection::OutOfOrder { last: 5, got: 5 })
        );
        assert_eq!(
            g.offer(&cmd(6, 11, 0.1), 10),
            Err(Rejection::FromTheFuture {
                answers: 11,
                latest: 10
            })
        );
        assert_eq!(
            g.offer(&cmd(6, 7, 0.1), 10),
            Err(Rejection::Stale {
                answers: 7,
                age: 3,
                max_age: 2
            })
        );
        assert!(matches!(
            g.offer(&cmd(6, 10, f64::NAN), 10),
            Err(Rejection::NotFinite(_))
        ));
        // A refused command changes nothing.
        assert_eq!(g.target_m(), 0.1);
    }

    #[test]
    fn clamps_travel_and_limits_rate() {
        let mut g = CommandGate::new(config());
        let a = g.offer(&cmd(0, 0, 2.0), 0).unwrap();
        assert_eq!(a.target_m, 0.4);
        assert!(a.clamped);
        let t = g.tick(DT);
        assert!((t.applied_m - 0.01).abs() < 1e-15);
        assert!(g
            .status()
            .contains(StatusBits::TRAVEL_CLAMPED | StatusBits::RATE_LIMITED));
    }

    #[test]
    fn watchdog_trips_after_k_silent_periods_and_ramps_to_zero() {
        let mut g = CommandGate::new(config());
        for k in 0..40 {
            g.offer(&cmd(k, k, 0.3), k).unwrap();
            g.tick(DT);
        }
        assert!((g.applied_m() - 0.3).abs() < 1e-12);
        // Silence: periods 1 and 2 hold, period 3 trips.
        assert!(!g.tick(DT).watchdog_tripped);
        assert!(!g.tick(DT).watchdog_tripped);
        let t = g.tick(DT);
        assert!(t.watchdog_tripped);
        assert!(
            (t.applied_m - 0.29).abs() < 1e-12,
            "ramp began in the trip period"
        );
        assert!(g.status().contains(StatusBits::SAFE_STOP));
        assert!((g.time_to_rest_s() - 0.29).abs() < 1e-12);
        let mut periods = 0;
        while g.applied_m() != 0.0 {
            assert!(!g.tick(DT).watchdog_tripped, "trips once");
            periods += 1;
        }
        assert_eq!(periods, 29);
        // A fresh stream resumes, bumplessly through the ramp, even with
        // command numbers that start again (a restarted controller).
        let a = g.offer(&cmd(0, 100, -0.2), 100).unwrap();
        assert!(a.resumed);
        let t = g.tick(DT);
        assert!((t.applied_m + 0.01).abs() < 1e-12);
        assert!(!g.timed_out());
        // Within the new stream, order is enforced again.
        assert_eq!(
            g.offer(&cmd(0, 101, -0.2), 101),
            Err(Rejection::OutOfOrder { last: 0, got: 0 })
        );
    }

    #[test]
    fn neutral_mode_ramps_to_zero_without_a_fault() {
        let mut g = CommandGate::new(config());
        g.offer(&cmd(0, 0, 0.05), 0).unwrap();
        g.tick(DT);
        let neutral = ActuatorCommand {
            mode: CommandMode::Neutral,
            ..cmd(1, 1, 0.3)
        };
        assert_eq!(g.offer(&neutral, 1).unwrap().target_m, 0.0);
        assert!(!g.timed_out());
    }
}
