//! A classic CAN frame (CAN 2.0A/B): 11- or 29-bit identifier, up to 8 data
//! bytes, remote and error flags.

use thiserror::Error;

/// Largest standard (11-bit) identifier.
pub const MAX_STANDARD_ID: u32 = 0x7ff;
/// Largest extended (29-bit) identifier.
pub const MAX_EXTENDED_ID: u32 = 0x1fff_ffff;

/// A frame that cannot exist on a classic CAN bus.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameError {
    /// The identifier does not fit its format.
    #[error("identifier {id:#x} does not fit {bits} bits")]
    IdTooLarge {
        /// The identifier.
        id: u32,
        /// 11 or 29.
        bits: u8,
    },
    /// More than 8 data bytes.
    #[error("{0} data bytes; a classic CAN frame carries at most 8")]
    TooLong(usize),
}

/// A classic CAN frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: u32,
    extended: bool,
    remote: bool,
    error: bool,
    len: u8,
    data: [u8; 8],
}

impl CanFrame {
    /// A data frame with a standard (11-bit) identifier.
    pub fn new(id: u32, data: &[u8]) -> Result<Self, FrameError> {
        Self::build(id, false, false, data)
    }

    /// A data frame with an extended (29-bit) identifier.
    pub fn new_extended(id: u32, data: &[u8]) -> Result<Self, FrameError> {
        Self::build(id, true, false, data)
    }

    /// A remote (RTR) frame requesting `len` bytes.
    pub fn new_remote(id: u32, extended: bool, len: u8) -> Result<Self, FrameError> {
        if len > 8 {
            return Err(FrameError::TooLong(len.into()));
        }
        let mut f = Self::build(id, extended, true, &[])?;
        f.len = len;
        Ok(f)
    }

    /// An error frame (SocketCAN's CAN_ERR_FLAG); `class` is the error
    /// class mask of linux/can/error.h, in the identifier.
    pub fn new_error(class: u32, data: &[u8]) -> Result<Self, FrameError> {
        let mut f = Self::build(class, true, false, data)?;
        f.error = true;
        Ok(f)
    }

    fn build(id: u32, extended: bool, remote: bool, data: &[u8]) -> Result<Self, FrameError> {
        let (max, bits) = if extended {
            (MAX_EXTENDED_ID, 29)
        } else {
            (MAX_STANDARD_ID, 11)
        };
        if id > max {
            return Err(FrameError::IdTooLarge { id, bits });
        }
        if data.len() > 8 {
            return Err(FrameError::TooLong(data.len()));
        }
        let mut bytes = [0u8; 8];
        bytes[..data.len()].copy_from_slice(data);
        Ok(CanFrame {
            id,
            extended,
            remote,
            error: false,
            len: data.len() as u8,
            data: bytes,
        })
    }

    /// The identifier (the error class for error frames).
    pub fn id(&self) -> u32 {
        self.id
    }

    /// Whether the identifier is 29-bit.
    pub fn is_extended(&self) -> bool {
        self.extended
    }

    /// Whether this is a remote (RTR) frame.
    pub fn is_remote(&self) -> bool {
        self.remote
    }

    /// Whether this is an error frame.
    pub fn is_error(&self) -> bool {
        self.error
    }

    /// The data length code (for remote frames, the requested length).
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    /// Whether the frame has no data bytes.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The data bytes (empty for remote frames).
    pub fn data(&self) -> &[u8] {
        if self.remote {
            &[]
        } else {
            &self.data[..usize::from(self.len)]
        }
    }

    /// Bits on the wire without stuffing: 47 + 8 n for a base frame, 67 + 8 n
    /// extended (SOF, arbitration, control, data, CRC, ACK, EOF and the
    /// 3-bit intermission; ../shared/notes/canopen.md section 4).
    pub fn nominal_bits(&self) -> u32 {
        let data = if self.remote {
            0
        } else {
            8 * u32::from(self.len)
        };
        (if self.extended { 67 } else { 47 }) + data
    }

    /// Bits on the wire with the worst-case stuffing: one stuff bit per four
    /// bits after the first over the stuffed region (SOF to the CRC end,
    /// 34 + 8 n bits for a base frame, 54 + 8 n extended).
    pub fn worst_case_bits(&self) -> u32 {
        let data = if self.remote {
            0
        } else {
            8 * u32::from(self.len)
        };
        let stuffed_region = (if self.extended { 54 } else { 34 }) + data;
        self.nominal_bits() + (stuffed_region - 1) / 4
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_are_enforced() {
        assert!(CanFrame::new(0x7ff, &[0; 8]).is_ok());
        assert_eq!(
            CanFrame::new(0x800, &[]),
            Err(FrameError::IdTooLarge {
                id: 0x800,
                bits: 11
            })
        );
        assert_eq!(CanFrame::new(0x100, &[0; 9]), Err(FrameError::TooLong(9)));
        assert!(CanFrame::new_extended(0x1fff_ffff, &[]).is_ok());
    }

    /// The bit counts of ../shared/notes/canopen.md section 4 (after Davis
    /// et al. 2007): SYNC 47/55, 4 bytes 79/95, 6 bytes 95/115, 8 bytes 111/135.
    #[test]
    fn frame_lengths_match_the_notes() {
        for (n, nominal, worst) in [(0, 47, 55), (4, 79, 95), (6, 95, 115), (8, 111, 135)] {
            let f = CanFrame::new(0x181, &vec![0u8; n]).unwrap();
            assert_eq!(
                (f.nominal_bits(), f.worst_case_bits()),
                (nominal, worst),
                "{n} bytes"
            );
        }
    }
}
