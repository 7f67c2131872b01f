//! A PDO's communication and mapping objects as a device holds them
//! (CiA 301 7.5.2.35-38: 0x1400/0x1800 communication, 0x1600/0x1A00
//! mapping), with the standard's remapping procedure enforced:
//!
//! 1. invalidate the PDO: COB-ID (sub 1) with bit 31 set;
//! 2. disable the mapping: sub 0 = 0;
//! 3. write the entries (sub 1..8), each an object the device can map in
//!    that direction;
//! 4. enable the mapping: sub 0 = n, checked to fit 64 bits;
//! 5. validate the PDO: COB-ID with bit 31 clear.
//!
//! A master that skips a step gets the abort a real device gives. The abort
//! codes follow CANopenNode's CO_PDO.c (0x06010000 for a write the
//! present state does not allow, 0x06040041 for an object that cannot be
//! mapped, 0x06040042 for a mapping too long, 0x06090030 for a value out
//! of range).

use protocol::can::canopen::{MappedObject, PdoMapping};

/// Unsupported access: the PDO is valid or its mapping enabled.
pub const ABORT_ACCESS: u32 = 0x0601_0000;
/// The object cannot be mapped to this PDO.
pub const ABORT_NOT_MAPPABLE: u32 = 0x0604_0041;
/// The mapped objects exceed the PDO's 64 bits.
pub const ABORT_MAP_LENGTH: u32 = 0x0604_0042;
/// Value range of the parameter exceeded.
pub const ABORT_RANGE: u32 = 0x0609_0030;
/// Sub-index does not exist.
pub const ABORT_NO_SUB: u32 = 0x0609_0011;

/// COB-ID bit 31: the PDO does not exist / is not valid.
const INVALID: u32 = 0x8000_0000;
/// COB-ID bit 29: 29-bit identifier (not supported here).
const EXTENDED: u32 = 0x2000_0000;

/// One PDO's objects.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PdoObjects {
    cob_id: u32,
    transmission_type: u8,
    entries: [u32; 8],
    count: u8,
    mappable: &'static [MappedObject],
    mapping: PdoMapping,
}

impl PdoObjects {
    /// A valid PDO on `cob`, sent/taken on every SYNC (type 1), mapped to
    /// `default` and able to map any of `mappable`.
    pub fn new(cob: u32, default: &[MappedObject], mappable: &'static [MappedObject]) -> Self {
        let mut entries = [0u32; 8];
        for (e, o) in entries.iter_mut().zip(default) {
            *e = o.entry();
        }
        PdoObjects {
            cob_id: cob,
            transmission_type: 1,
            entries,
            count: default.len() as u8,
            mappable,
            mapping: PdoMapping::new(default.to_vec()).expect("a default mapping fits"),
        }
    }

    /// The identifier the PDO uses, if it is valid.
    pub fn cob(&self) -> Option<u32> {
        (self.cob_id & INVALID == 0).then_some(self.cob_id & 0x7FF)
    }

    /// The active mapping.
    pub fn mapping(&self) -> &PdoMapping {
        &self.mapping
    }

    /// Whether this SYNC (counted from 1) is one the PDO is sent or applied
    /// on: every n-th for transmission type n.
    pub fn on_sync(&self, sync_count: u64) -> bool {
        sync_count.is_multiple_of(u64::from(self.transmission_type.max(1)))
    }

    /// Reads communication sub-index `sub` (of 0x14xx/0x18xx).
    pub fn read_communication(&self, sub: u8) -> Result<u32, u32> {
        match sub {
            1 => Ok(self.cob_id),
            2 => Ok(u32::from(self.transmission_type)),
            _ => Err(ABORT_NO_SUB),
        }
    }

    /// Writes communication sub-index 1 (COB-ID) or 2 (transmission type:
    /// synchronous types 1..=240 only, the ones a cyclic loop uses).
    pub fn write_communication(&mut self, sub: u8, value: u32) -> Result<(), u32> {
        match sub {
            1 => {
                let valid_now = self.cob_id & INVALID == 0;
                let valid_next = value & INVALID == 0;
                if value & EXTENDED != 0 || (valid_next && (value & 0x7FF == 0)) {
                    return Err(ABORT_RANGE);
                }
                // CiA 301: a valid PDO's identifier changes only through
                // invalid.
                if valid_now && valid_next && value & 0x7FF != self.cob_id & 0x7FF {
                    return Err(ABORT_RANGE);
                }
                self.cob_id = value & (INVALID | 0x7FF);
                Ok(())
            }
            2 => match value {
                1..=240 => {
                    self.transmission_type = value as u8;
                    Ok(())
                }
                _ => Err(ABORT_RANGE),
            },
            _ => Err(ABORT_NO_SUB),
        }
    }

    /// Reads mapping sub-index `sub` (of 0x16xx/0x1Axx).
    pub fn read_mapping(&self, sub: u8) -> Result<u32, u32> {
        match sub {
            0 => Ok(u32::from(self.count)),
            1..=8 => Ok(self.entries[usize::from(sub - 1)]),
            _ => Err(ABORT_NO_SUB),
        }
    }

    /// Writes mapping sub-index `sub`, following the remapping procedure.
    pub fn write_mapping(&mut self, sub: u8, value: u32) -> Result<(), u32> {
        if self.cob_id & INVALID == 0 {
            return Err(ABORT_ACCESS);
        }
        match sub {
            0 => {
                let n = usize::try_from(value).map_err(|_| ABORT_MAP_LENGTH)?;
                if n > 8 {
                    return Err(ABORT_MAP_LENGTH);
                }
                let objects: Vec<MappedObject> = self.entries[..n]
                    .iter()
                    .map(|e| MappedObject::from_entry(*e))
                    .collect();
                if objects.iter().any(|o| !self.mappable.contains(o)) {
                    return Err(ABORT_NOT_MAPPABLE);
                }
                self.mapping = PdoMapping::new(objects).map_err(|_| ABORT_MAP_LENGTH)?;
                self.count = n as u8;
                Ok(())
            }
            1..=8 => {
                if self.count != 0 {
                    return Err(ABORT_ACCESS);
                }
                if !self.mappable.contains(&MappedObject::from_entry(value)) {
                    return Err(ABORT_NOT_MAPPABLE);
                }
                self.entries[usize::from(sub - 1)] = value;
                Ok(())
            }
            _ => Err(ABORT_NO_SUB),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CW: MappedObject = MappedObject {
        index: 0x6040,
        sub_index: 0,
        bits: 16,
    };
    const TARGET: MappedObject = MappedObject {
        index: 0x607A,
        sub_index: 0,
        bits: 32,
    };
    const MAPPABLE: &[MappedObject] = &[CW, TARGET];

    #[test]
    fn remapping_follows_the_standard_procedure_and_nothing_else() {
        let mut p = PdoObjects::new(0x202, &[CW, TARGET], MAPPABLE);
        // Skipping step 1: the mapping of a valid PDO cannot change.
        assert_eq!(p.write_mapping(0, 0), Err(ABORT_ACCESS));
        assert_eq!(p.write_communication(1, 0x203), Err(ABORT_RANGE));
        p.write_communication(1, 0x8000_0202).unwrap();
        assert_eq!(p.cob(), None);
        // Skipping step 2: entries only while the mapping is disabled.
        assert_eq!(p.write_mapping(1, TARGET.entry()), Err(ABORT_ACCESS));
        p.write_mapping(0, 0).unwrap();
        p.write_mapping(1, TARGET.entry()).unwrap();
        p.write_mapping(2, CW.entry()).unwrap();
        assert_eq!(
            p.write_mapping(3, 0x6064_0020),
            Err(ABORT_NOT_MAPPABLE),
            "position actual is not an RPDO object"
        );
        p.write_mapping(0, 2).unwrap();
        p.write_communication(1, 0x302).unwrap();
        assert_eq!(p.cob(), Some(0x302));
        assert_eq!(p.mapping().objects(), &[TARGET, CW]);
        assert_eq!(p.read_mapping(1), Ok(0x607A_0020));
        // Three 32-bit objects do not fit 64 bits.
        p.write_communication(1, 0x8000_0302).unwrap();
        p.write_mapping(0, 0).unwrap();
        for sub in 1..=3 {
            p.write_mapping(sub, TARGET.entry()).unwrap();
        }
        assert_eq!(p.write_mapping(0, 3), Err(ABORT_MAP_LENGTH));
        assert_eq!(p.write_communication(2, 0), Err(ABORT_RANGE));
    }
}
