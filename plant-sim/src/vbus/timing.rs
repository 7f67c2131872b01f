//! A CAN bus's timing, exactly: the bits a frame occupies on the wire with
//! its real CRC-15 and bit stuffing, and arbitration (the lowest identifier
//! wins), so that the virtual bus queues and delays frames as a real one
//! does.

use protocol::can::CanFrame;

/// CRC-15/CAN (polynomial 0x4599) over a bit sequence.
fn crc15(bits: &[bool]) -> u16 {
    let mut crc: u16 = 0;
    for &bit in bits {
        let next = bit ^ ((crc >> 14) & 1 == 1);
        crc = (crc << 1) & 0x7fff;
        if next {
            crc ^= 0x4599;
        }
    }
    crc
}

fn push(bits: &mut Vec<bool>, value: u32, width: u32) {
    for i in (0..width).rev() {
        bits.push((value >> i) & 1 == 1);
    }
}

/// The bits of a frame from SOF to the end of the CRC, before stuffing.
pub fn unstuffed_bits(frame: &CanFrame) -> Vec<bool> {
    let mut bits = Vec::with_capacity(160);
    bits.push(false); // SOF (dominant)
    if frame.is_extended() || frame.is_error() {
        let id = frame.id();
        push(&mut bits, id >> 18, 11); // base identifier
        bits.push(true); // SRR
        bits.push(true); // IDE
        push(&mut bits, id & 0x3ffff, 18);
        bits.push(frame.is_remote()); // RTR
        bits.push(false); // r1
        bits.push(false); // r0
    } else {
        push(&mut bits, frame.id(), 11);
        bits.push(frame.is_remote()); // RTR
        bits.push(false); // IDE
        bits.push(false); // r0
    }
    push(&mut bits, frame.len() as u32, 4);
    for b in frame.data() {
        push(&mut bits, u32::from(*b), 8);
    }
    let crc = crc15(&bits);
    push(&mut bits, u32::from(crc), 15);
    bits
}

/// Stuff bits: after five equal bits the transmitter inserts their
/// complement (which itself counts toward the next run).
pub fn stuff_bits(bits: &[bool]) -> u32 {
    let mut stuffed = 0;
    let mut run = 0;
    let mut last = None;
    for &bit in bits {
        if Some(bit) == last {
            run += 1;
        } else {
            run = 1;
            last = Some(bit);
        }
        if run == 5 {
            stuffed += 1;
            last = Some(!bit);
            run = 1;
        }
    }
    stuffed
}

/// Bits the frame occupies on the bus: the stuffed SOF..CRC, then CRC
/// delimiter, ACK slot and delimiter, EOF (7) and intermission (3).
pub fn wire_bits(frame: &CanFrame) -> u32 {
    let bits = unstuffed_bits(frame);
    bits.len() as u32 + stuff_bits(&bits) + 1 + 2 + 7 + 3
}

/// The arbitration key: lower wins. A standard frame beats an extended one
/// with the same 11 base bits (its IDE bit is dominant), a data frame a
/// remote one with the same identifier.
pub fn arbitration_key(frame: &CanFrame) -> u64 {
    let (base, ext, ide) = if frame.is_extended() || frame.is_error() {
        (frame.id() >> 18, frame.id() & 0x3ffff, 1u32)
    } else {
        (frame.id(), 0, 0u32)
    };
    (u64::from(base) << 21)
        | (u64::from(ide) << 20)
        | (u64::from(ext) << 1)
        | u64::from(frame.is_remote())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every frame lies between the nominal and the worst-case lengths of
    /// ../shared/notes/canopen.md section 4, and typical 8-byte frames are
    /// near its Monte Carlo figure (about 115 bits).
    #[test]
    fn lengths_between_nominal_and_worst_case() {
        let mut total = 0u32;
        let mut n = 0u32;
        for id in (0x100..0x7ff).step_by(37) {
            for len in 0..=8usize {
                let data: Vec<u8> = (0..len)
                    .map(|i| ((id as usize * 31 + i * 97) % 256) as u8)
                    .collect();
                let f = CanFrame::new(id, &data).unwrap();
                let bits = wire_bits(&f);
                assert!(
                    bits >= f.nominal_bits() && bits <= f.worst_case_bits(),
                    "{id:#x} {len}: {bits}"
                );
                if len == 8 {
                    total += bits;
                    n += 1;
                }
            }
        }
        let mean = f64::from(total) / f64::from(n);
        assert!(
            (111.0..122.0).contains(&mean),
            "mean 8-byte frame {mean} bits"
        );
        // All-zero data stuffs heavily.
        let zeros = CanFrame::new(0x000, &[0; 8]).unwrap();
        assert!(wire_bits(&zeros) > 125);
    }

    #[test]
    fn stuffing_counts_runs_of_five() {
        assert_eq!(stuff_bits(&[false; 5]), 1);
        assert_eq!(stuff_bits(&[false; 4]), 0);
        // 00000 (stuff 1) 0000 -> the stuffed 1 starts a new run, so the
        // next four 0s make a run of four: one stuff bit in all.
        assert_eq!(stuff_bits(&[false; 9]), 1);
        assert_eq!(stuff_bits(&[false; 10]), 2);
    }

    #[test]
    fn arbitration_prefers_low_ids_and_standard_frames() {
        let sync = CanFrame::new(0x080, &[]).unwrap();
        let tpdo = CanFrame::new(0x181, &[0; 6]).unwrap();
        let ext = CanFrame::new_extended(0x080 << 18, &[]).unwrap();
        assert!(arbitration_key(&sync) < arbitration_key(&tpdo));
        assert!(arbitration_key(&sync) < arbitration_key(&ext));
        let remote = CanFrame::new_remote(0x080, false, 0).unwrap();
        assert!(arbitration_key(&sync) < arbitration_key(&remote));
    }
}
