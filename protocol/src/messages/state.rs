//! Plant -> controller: one sampled state of the crane's twist.

use serde::{Deserialize, Serialize};

use super::CraneId;
use crate::wire::{MessageKind, WireMessage};

/// One sample of the twist state, published on `rtg/<crane>/state` once per
/// control period by plant-sim (direct mode) or the gateway (on each SYNC).
///
/// Wire cost (postcard): the five physical values are 8 bytes each (40);
/// `crane_id`, `seq`, the two times and `status` are varints: 1-5, 1-10,
/// 1-10, 1-10 and 1-3 bytes. A year of running at 1 kHz keeps `seq` within 5
/// bytes and `sample_time_ns` within 8; `publish_unix_ns` is 9 bytes until
/// 2262. With the 2-byte envelope the sample is 72 bytes at most in service
/// (see the size test in `tests/golden.rs`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct StateSample {
    /// The crane this sample belongs to.
    pub crane_id: CraneId,
    /// Sample number, contiguous from 0 within a run: a gap is a lost sample.
    pub seq: u64,
    /// Sample time on the plant's clock (simulated time, or the gateway's SYNC
    /// clock), nanoseconds since the start of the run.
    pub sample_time_ns: u64,
    /// Wall-clock time at publication, nanoseconds since the Unix epoch: with
    /// the command's times it gives the loop's latency.
    pub publish_unix_ns: u64,
    /// Twist angle phi of the container about the vertical axis, radians.
    pub twist_angle_rad: f64,
    /// Angular rate d(phi)/dt, rad/s: estimated from the encoder by
    /// `plant_edge::rate_estimator`, or the true rate when `status` says so.
    pub twist_rate_rad_s: f64,
    /// Rope length l from the hoist, metres.
    pub rope_length_m: f64,
    /// Measured position of skew trolley 1, x_s1, metres.
    pub skew_position_1_m: f64,
    /// Measured position of skew trolley 2, x_s2, metres (x_s2 = -x_s1 when
    /// the couple is tracked exactly).
    pub skew_position_2_m: f64,
    /// Condition flags, see [`StatusBits`].
    pub status: StatusBits,
}

impl WireMessage for StateSample {
    const KIND: MessageKind = MessageKind::State;
}

/// Condition flags carried with each state sample (a bit set, `u16` on the
/// wire). Bits not named here are reserved and must be zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(transparent)]
pub struct StatusBits(pub u16);

impl StatusBits {
    /// The rate is the simulator's true rate, not the encoder estimate.
    pub const TRUE_RATE: StatusBits = StatusBits(1 << 0);
    /// The source is simulated (plant-sim), not a crane.
    pub const SIMULATED: StatusBits = StatusBits(1 << 1);
    /// A fault is latched at the plant edge; the trolley is in (or ramping to)
    /// its safe state.
    pub const FAULT_LATCHED: StatusBits = StatusBits(1 << 2);
    /// The applied setpoint is being ramped to zero skew (safe stop).
    pub const SAFE_STOP: StatusBits = StatusBits(1 << 3);
    /// The last accepted command was clamped to the travel limit.
    pub const TRAVEL_CLAMPED: StatusBits = StatusBits(1 << 4);
    /// The applied setpoint is limited by the setpoint rate limit.
    pub const RATE_LIMITED: StatusBits = StatusBits(1 << 5);
    /// The command answering the previous sample missed its deadline.
    pub const DEADLINE_MISSED: StatusBits = StatusBits(1 << 6);
    /// The plant runs in lockstep (waits for each command) rather than real time.
    pub const LOCKSTEP: StatusBits = StatusBits(1 << 7);
    /// An operator's twist test has the couple (the gateway's own
    /// excitation, then the observation after it): the commissioning's
    /// identification takes these samples.
    pub const TWIST_TEST: StatusBits = StatusBits(1 << 8);

    /// No flag set.
    pub const fn empty() -> Self {
        StatusBits(0)
    }

    /// Whether every flag of `other` is set.
    pub const fn contains(self, other: StatusBits) -> bool {
        self.0 & other.0 == other.0
    }

    /// Sets or clears the flags of `other`.
    pub fn set(&mut self, other: StatusBits, on: bool) {
        if on {
            self.0 |= other.0;
        } else {
            self.0 &= !other.0;
        }
    }
}

impl std::ops::BitOr for StatusBits {
    type Output = StatusBits;
    fn bitor(self, rhs: StatusBits) -> StatusBits {
        StatusBits(self.0 | rhs.0)
    }
}
