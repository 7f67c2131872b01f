//! The crane's CAN side: which node is which, how the drives' PDOs are
//! mapped, and how counts become metres and radians. One description (the
//! `[can]` section of a crane's file in deploy/can/) serves both ends: the
//! gateway configures the real (or emulated) devices from it, and
//! plant-sim's emulated crane presents its devices by it, so the two agree
//! by construction.

use serde::Deserialize;

use super::canopen::{self, MappedObject, NodeId, PdoMapping};
use super::cia406::EncoderScaling;
use crate::sections::{require_positive, ConfigError};

/// 0x6040 controlword, 16 bits.
pub const CONTROLWORD: MappedObject = object(0x6040, 16);
/// 0x6041 statusword, 16 bits.
pub const STATUSWORD: MappedObject = object(0x6041, 16);
/// 0x607A target position, 32 bits.
pub const TARGET_POSITION: MappedObject = object(0x607A, 32);
/// 0x6064 position actual value, 32 bits.
pub const POSITION_ACTUAL: MappedObject = object(0x6064, 32);

const fn object(index: u16, bits: u8) -> MappedObject {
    MappedObject {
        index,
        sub_index: 0,
        bits,
    }
}

fn default_rpdo_mapping() -> Vec<u32> {
    vec![CONTROLWORD.entry(), TARGET_POSITION.entry()]
}

fn default_tpdo_mapping() -> Vec<u32> {
    vec![STATUSWORD.entry(), POSITION_ACTUAL.entry()]
}

/// The `[can]` section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CraneBus {
    /// Skew drive of trolley 1 (the +a end) and 2.
    pub drive_node_ids: [u8; 2],
    /// Drive scaling, counts per metre of trolley travel.
    pub drive_counts_per_m: f64,
    /// +1 where the drive's counts grow with x_s, -1 where they shrink.
    pub drive_polarity: [i8; 2],
    /// The drive's count at x_s = 0 (its own zero is where it was homed).
    #[serde(default)]
    pub drive_offset_counts: [i32; 2],
    /// Software position limit of each drive, metres either side of x_s = 0
    /// (written to 0x607D; the drive enforces it whatever it is told).
    pub drive_limit_m: f64,
    /// The drives' RPDO1 mapping, 0xIIIISSLL entries; must hold the
    /// controlword and the target position.
    #[serde(default = "default_rpdo_mapping")]
    pub drive_rpdo_mapping: Vec<u32>,
    /// The drives' TPDO1 mapping; must hold the statusword and the position
    /// actual value.
    #[serde(default = "default_tpdo_mapping")]
    pub drive_tpdo_mapping: Vec<u32>,
    /// The twist encoder's node id.
    pub encoder_node_id: u8,
    /// Encoder counts per revolution.
    pub encoder_counts_per_revolution: u32,
    /// The encoder count at zero twist.
    pub encoder_zero_count: u32,
    /// Counts grow as the twist angle decreases.
    pub encoder_inverted: bool,
    /// The hoist's position node id.
    pub hoist_node_id: u8,
    /// Hoist scaling, counts per metre of rope.
    pub hoist_counts_per_m: f64,
    /// The bus bitrate, bit/s (CiA 301's usual 500 kbit/s when absent): the
    /// gateway refuses a period shorter than one cycle's frames take at it.
    #[serde(default = "default_bitrate")]
    pub bitrate_bit_s: u32,
}

fn default_bitrate() -> u32 {
    500_000
}

fn mapping(
    key: &str,
    entries: &[u32],
    required: [MappedObject; 2],
) -> Result<PdoMapping, ConfigError> {
    let objects: Vec<MappedObject> = entries
        .iter()
        .map(|e| MappedObject::from_entry(*e))
        .collect();
    for r in required {
        if !objects.contains(&r) {
            return Err(ConfigError::new(
                key,
                format!("must map object 0x{:04X} ({} bits)", r.index, r.bits),
            ));
        }
    }
    PdoMapping::new(objects).map_err(|e| ConfigError::new(key, e.to_string()))
}

/// The sections a crane's CAN file may hold: `[can]` (this), `[gateway]`
/// (the gateway's own settings) and, optionally, `[impairment]` (the
/// network at the gateway's Zenoh edge, see `plant_edge::impairment`); the
/// emulated crane ignores the last two.
pub const CRANE_FILE_SECTIONS: [&str; 3] = ["can", "gateway", "impairment"];

impl CraneBus {
    /// The `[can]` section of a crane's file (deploy/can/), checked; an
    /// unknown section or key is refused by name.
    pub fn from_crane_file(text: &str) -> Result<Self, ConfigError> {
        let table: toml::Table =
            toml::from_str(text).map_err(|e| ConfigError::toml_syntax(text, &e))?;
        if let Some(name) = table
            .keys()
            .find(|k| !CRANE_FILE_SECTIONS.contains(&k.as_str()))
        {
            return Err(ConfigError::new(
                name.as_str(),
                "unknown section; a crane's CAN file has [can], [gateway] and [impairment]",
            ));
        }
        let can = table
            .get("can")
            .cloned()
            .ok_or_else(|| ConfigError::new("can", "missing section"))?;
        let bus: CraneBus = crate::sections::parse_section("can", can)?;
        bus.validate()?;
        Ok(bus)
    }

    /// Checks the section: distinct node ids in 1..=127, polarities of +-1,
    /// positive scalings, mappings that fit and hold what the loop needs.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let ids = [
            ("can.drive_node_ids", self.drive_node_ids[0]),
            ("can.drive_node_ids", self.drive_node_ids[1]),
            ("can.encoder_node_id", self.encoder_node_id),
            ("can.hoist_node_id", self.hoist_node_id),
        ];
        for (key, id) in ids {
            if NodeId::new(id).is_none() {
                return Err(ConfigError::new(
                    key,
                    format!("node id {id} is outside 1..=127"),
                ));
            }
        }
        let mut sorted = ids.map(|(_, id)| id);
        sorted.sort_unstable();
        if sorted.windows(2).any(|w| w[0] == w[1]) {
            return Err(ConfigError::new(
                "can",
                format!("node ids {:?} are not distinct", ids.map(|(_, id)| id)),
            ));
        }
        if self.drive_polarity.iter().any(|p| p.abs() != 1) {
            return Err(ConfigError::new(
                "can.drive_polarity",
                "entries must be 1 or -1",
            ));
        }
        require_positive("can.drive_counts_per_m", self.drive_counts_per_m)?;
        require_positive("can.drive_limit_m", self.drive_limit_m)?;
        require_positive("can.hoist_counts_per_m", self.hoist_counts_per_m)?;
        if !(10_000..=1_000_000).contains(&self.bitrate_bit_s) {
            return Err(ConfigError::new(
                "can.bitrate_bit_s",
                format!(
                    "{} bit/s is not a CAN bitrate (10 kbit/s to 1 Mbit/s)",
                    self.bitrate_bit_s
                ),
            ));
        }
        if self.encoder_counts_per_revolution < 2 {
            return Err(ConfigError::new(
                "can.encoder_counts_per_revolution",
                "must be at least 2",
            ));
        }
        let limit = self.drive_limit_m * self.drive_counts_per_m;
        for i in 0..2 {
            let offset = f64::from(self.drive_offset_counts[i]);
            if (offset - limit) < f64::from(i32::MIN) || (offset + limit) > f64::from(i32::MAX) {
                return Err(ConfigError::new(
                    "can.drive_limit_m",
                    "the travel in counts does not fit the drive's 32-bit position",
                ));
            }
        }
        self.rpdo_mapping()?;
        self.tpdo_mapping()?;
        Ok(())
    }

    /// The drives' RPDO1 mapping.
    pub fn rpdo_mapping(&self) -> Result<PdoMapping, ConfigError> {
        mapping(
            "can.drive_rpdo_mapping",
            &self.drive_rpdo_mapping,
            [CONTROLWORD, TARGET_POSITION],
        )
    }

    /// The drives' TPDO1 mapping.
    pub fn tpdo_mapping(&self) -> Result<PdoMapping, ConfigError> {
        mapping(
            "can.drive_tpdo_mapping",
            &self.drive_tpdo_mapping,
            [STATUSWORD, POSITION_ACTUAL],
        )
    }

    /// Node id of drive `i` (validated).
    pub fn drive_node(&self, i: usize) -> NodeId {
        NodeId::new(self.drive_node_ids[i]).expect("validated node id")
    }

    /// Node id of the encoder (validated).
    pub fn encoder_node(&self) -> NodeId {
        NodeId::new(self.encoder_node_id).expect("validated node id")
    }

    /// Node id of the hoist (validated).
    pub fn hoist_node(&self) -> NodeId {
        NodeId::new(self.hoist_node_id).expect("validated node id")
    }

    /// Drive `i`'s count for trolley position `x_m`.
    pub fn drive_counts(&self, i: usize, x_m: f64) -> i32 {
        let c = f64::from(self.drive_polarity[i]) * x_m * self.drive_counts_per_m
            + f64::from(self.drive_offset_counts[i]);
        c.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    }

    /// Trolley position of drive `i`'s count.
    pub fn drive_metres(&self, i: usize, counts: i32) -> f64 {
        f64::from(self.drive_polarity[i])
            * (f64::from(counts) - f64::from(self.drive_offset_counts[i]))
            / self.drive_counts_per_m
    }

    /// Drive `i`'s software limits (0x607D:1 min, :2 max), counts.
    pub fn drive_limits_counts(&self, i: usize) -> (i32, i32) {
        let a = self.drive_counts(i, -self.drive_limit_m);
        let b = self.drive_counts(i, self.drive_limit_m);
        (a.min(b), a.max(b))
    }

    /// The encoder's scaling.
    pub fn encoder_scaling(&self) -> EncoderScaling {
        EncoderScaling {
            counts_per_revolution: self.encoder_counts_per_revolution,
            zero_count: self.encoder_zero_count,
            inverted: self.encoder_inverted,
        }
    }

    /// The hoist's count for rope length `l_m`.
    pub fn hoist_counts(&self, l_m: f64) -> u32 {
        (l_m * self.hoist_counts_per_m)
            .round()
            .clamp(0.0, f64::from(u32::MAX)) as u32
    }

    /// Rope length of the hoist's count.
    pub fn hoist_metres(&self, counts: u32) -> f64 {
        f64::from(counts) / self.hoist_counts_per_m
    }

    /// The drives' TPDO1 COB-ID (predefined connection set).
    pub fn drive_tpdo_cob(&self, i: usize) -> u32 {
        canopen::tpdo_cob(1, self.drive_node(i)).expect("TPDO1 exists")
    }

    /// The drives' RPDO1 COB-ID (predefined connection set).
    pub fn drive_rpdo_cob(&self, i: usize) -> u32 {
        canopen::rpdo_cob(1, self.drive_node(i)).expect("RPDO1 exists")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rig() -> CraneBus {
        CraneBus {
            drive_node_ids: [2, 3],
            drive_counts_per_m: 1e6,
            drive_polarity: [1, -1],
            drive_offset_counts: [100, -50],
            drive_limit_m: 0.02,
            drive_rpdo_mapping: default_rpdo_mapping(),
            drive_tpdo_mapping: vec![POSITION_ACTUAL.entry(), STATUSWORD.entry()],
            encoder_node_id: 5,
            encoder_counts_per_revolution: 8192,
            encoder_zero_count: 0,
            encoder_inverted: false,
            hoist_node_id: 6,
            hoist_counts_per_m: 1e4,
            bitrate_bit_s: 500_000,
        }
    }

    #[test]
    fn scaling_polarity_and_offsets_round_trip_and_bad_sections_are_named() {
        let c = rig();
        c.validate().unwrap();
        assert_eq!(c.drive_counts(0, 0.01), 10_100);
        assert_eq!(c.drive_counts(1, 0.01), -10_050);
        assert_eq!(c.drive_metres(1, -10_050), 0.01);
        assert_eq!(c.drive_limits_counts(1), (-20_050, 19_950));
        let mut bad = rig();
        bad.drive_node_ids = [2, 5];
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("not distinct"));
        let mut bad = rig();
        bad.drive_tpdo_mapping = vec![STATUSWORD.entry()];
        let e = bad.validate().unwrap_err();
        assert_eq!(e.key, "can.drive_tpdo_mapping");
        assert!(e.reason.contains("0x6064"), "{e}");
        let mut bad = rig();
        bad.drive_polarity = [1, 2];
        assert_eq!(bad.validate().unwrap_err().key, "can.drive_polarity");
        let mut bad = rig();
        bad.bitrate_bit_s = 5_000_000;
        assert_eq!(bad.validate().unwrap_err().key, "can.bitrate_bit_s");
    }
}
