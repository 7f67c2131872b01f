//! Messages the unit tests feed the views and the recorder.

use protocol::{CraneId, StateSample, StatusBits};

/// A crane's sample `seq` at 100 Hz with the given twist angle, the rest
/// at rest on a 20 m rope.
pub fn state(crane_id: CraneId, seq: u64, twist_angle_rad: f64) -> StateSample {
    StateSample {
        crane_id,
        seq,
        sample_time_ns: seq * 10_000_000,
        publish_unix_ns: 0,
        twist_angle_rad,
        twist_rate_rad_s: 0.0,
        rope_length_m: 20.0,
        skew_position_1_m: 0.0,
        skew_position_2_m: 0.0,
        status: StatusBits::empty(),
    }
}
