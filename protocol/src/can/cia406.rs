//! The CiA 406 rotary encoder: the position value (object 0x6004, U32,
//! counts), mapped by default in TPDO1 (`6004 0020h`, Lika IF55 manual,
//! ../shared/notes/canopen.md section 3.3), and its scaling to the twist
//! angle.

use std::f64::consts::PI;

/// Object index of the position value.
pub const POSITION_VALUE: u16 = 0x6004;
/// TPDO1's default mapping entry: position value, 32 bits.
pub const TPDO1_MAPPING: u32 = 0x6004_0020;

/// An encoder's scaling: counts per revolution, the count at zero twist,
/// and its direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderScaling {
    /// Measuring units per revolution (object 0x6001).
    pub counts_per_revolution: u32,
    /// The count that means zero twist.
    pub zero_count: u32,
    /// `true` when counts increase as the twist angle decreases.
    pub inverted: bool,
}

impl EncoderScaling {
    /// The twist angle of a position value, rad, in [-pi, pi): the
    /// difference from the zero count, wrapped once around the revolution.
    pub fn angle_rad(&self, position: u32) -> f64 {
        let cpr = i64::from(self.counts_per_revolution.max(1));
        let mut d = (i64::from(position) - i64::from(self.zero_count)).rem_euclid(cpr);
        if d >= cpr / 2 {
            d -= cpr;
        }
        let angle = d as f64 * 2.0 * PI / cpr as f64;
        if self.inverted {
            -angle
        } else {
            angle
        }
    }

    /// The position value an encoder reports at `angle_rad` (rounded to a
    /// whole count, wrapped into one revolution).
    pub fn position(&self, angle_rad: f64) -> u32 {
        let cpr = i64::from(self.counts_per_revolution.max(1));
        let signed = if self.inverted { -angle_rad } else { angle_rad };
        let counts = (signed * cpr as f64 / (2.0 * PI)).round() as i64;
        (i64::from(self.zero_count) + counts).rem_euclid(cpr) as u32
    }
}

/// The TPDO1 payload of a position value.
pub fn position_payload(position: u32) -> [u8; 4] {
    position.to_le_bytes()
}

/// The position value of a TPDO1 payload, if it has four bytes.
pub fn position_from_payload(data: &[u8]) -> Option<u32> {
    <[u8; 4]>::try_from(data).ok().map(u32::from_le_bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_round_trip_through_counts_and_wrap() {
        let s = EncoderScaling {
            counts_per_revolution: 8192,
            zero_count: 8000,
            inverted: false,
        };
        for deg in [-30.0f64, -6.0, 0.0, 0.1, 6.0, 30.0] {
            let a = deg.to_radians();
            let back = s.angle_rad(s.position(a));
            assert!((back - a).abs() <= PI / 8192.0, "{deg}: {back}");
        }

        assert!(
            s.position(10f64.to_radians()) < 200,
            "10 degrees past a zero count near the top wraps through 0"
        );
        let inv = EncoderScaling {
            inverted: true,
            ..s
        };
        assert!((inv.angle_rad(inv.position(0.1)) - 0.1).abs() < 1e-3);
        assert_eq!(
            position_from_payload(&position_payload(0x0186_a002)),
            Some(0x0186_a002)
        );
        assert_eq!(position_from_payload(&[1, 2, 3]), None);
    }
}
