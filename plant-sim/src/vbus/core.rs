//! The virtual bus itself, pure and clocked from outside: frames are
//! queued per sender in order, the lowest arbitration key among the
//! senders' first frames when the bus goes idle is sent next, and each occupies the bus for its exact wire
//! length at the bitrate. The server drives it from the wall clock.

use protocol::can::CanFrame;

use super::timing::{arbitration_key, wire_bits};

/// A frame that finished transmission.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Delivered {
    /// The frame.
    pub frame: CanFrame,
    /// Who sent it (the server's client number).
    pub from: usize,
    /// When its last bit left the bus, ns on the bus clock.
    pub end_ns: u64,
    /// Time it waited for the bus before its first bit, ns.
    pub queued_ns: u64,
}

#[derive(Debug, Clone)]
struct Pending {
    key: u64,
    order: u64,
    from: usize,
    frame: CanFrame,
    submitted_ns: u64,
}

/// A CAN bus at a bitrate.
#[derive(Debug, Clone)]
pub struct BusCore {
    ns_per_bit: f64,
    pending: Vec<Pending>,
    current: Option<(Pending, u64, u64)>, // (frame, start, end)
    idle_from_ns: u64,
    busy_ns: u64,
    order: u64,
    frames: u64,
}

impl BusCore {
    /// An idle bus at `bitrate` bit/s.
    pub fn new(bitrate: u32) -> Self {
        BusCore {
            ns_per_bit: 1e9 / f64::from(bitrate.max(1)),
            pending: Vec::new(),
            current: None,
            idle_from_ns: 0,
            busy_ns: 0,
            order: 0,
            frames: 0,
        }
    }

    /// Queues a frame from client `from` at `now_ns`.
    pub fn submit(&mut self, now_ns: u64, from: usize, frame: CanFrame) -> Vec<Delivered> {
        let mut out = self.advance(now_ns);
        self.pending.push(Pending {
            key: arbitration_key(&frame),
            order: self.order,
            from,
            frame,
            submitted_ns: now_ns,
        });
        self.order += 1;
        if self.current.is_none() {
            self.idle_from_ns = self.idle_from_ns.max(now_ns);
            self.start_next();
            out.extend(self.advance(now_ns));
        }
        out
    }

    fn start_next(&mut self) {
        let at = self.idle_from_ns;
        // Arbitration is between nodes: each sender's controller offers its
        // oldest frame (a SocketCAN interface sends in queue order), and the
        // lowest identifier among those wins.
        let head_of_queue = |p: &Pending| {
            !self
                .pending
                .iter()
                .any(|q| q.from == p.from && q.order < p.order)
        };
        let Some(i) = self
            .pending
            .iter()
            .enumerate()
            .filter(|(_, p)| p.submitted_ns <= at && head_of_queue(p))
            .min_by_key(|(_, p)| (p.key, p.order))
            .map(|(i, _)| i)
        else {
            return;
        };
        let p = self.pending.remove(i);
        let duration = (f64::from(wire_bits(&p.frame)) * self.ns_per_bit).round() as u64;
        self.current = Some((p, at, at + duration));
    }

    /// Completes every transmission that ends by `now_ns`.
    pub fn advance(&mut self, now_ns: u64) -> Vec<Delivered> {
        let mut out = Vec::new();
        while let Some((p, start, end)) = self.current.take() {
            if end > now_ns {
                self.current = Some((p, start, end));
                break;
            }
            self.busy_ns += end - start;
            self.frames += 1;
            out.push(Delivered {
                frame: p.frame,
                from: p.from,
                end_ns: end,
                queued_ns: start - p.submitted_ns,
            });
            // Every pending frame was submitted before this advance began
            // (submit advances first), so the next one starts at `end`.
            self.idle_from_ns = end;
            self.start_next();
        }
        out
    }

    /// When the frame on the bus will end, if one is.
    pub fn next_event_ns(&self) -> Option<u64> {
        self.current.as_ref().map(|(_, _, end)| *end)
    }

    /// Busy time so far, ns, and frames sent.
    pub fn busy(&self) -> (u64, u64) {
        (self.busy_ns, self.frames)
    }

    /// Frames waiting for the bus.
    pub fn queued(&self) -> usize {
        self.pending.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_take_their_wire_time_and_low_ids_win() {
        let mut bus = BusCore::new(500_000);
        let tpdo = CanFrame::new(0x181, &[0x27, 0x02, 0xa0, 0x86, 0x01, 0x00]).unwrap();
        let sync = CanFrame::new(0x080, &[]).unwrap();
        let hb = CanFrame::new(0x701, &[0x05]).unwrap();
        // A heartbeat starts at once; while it is on the bus a TPDO and a
        // SYNC queue up; the SYNC (lower id) goes first even though it came
        // second.
        assert!(bus.submit(0, 0, hb).is_empty());
        bus.submit(10_000, 1, tpdo);
        bus.submit(20_000, 2, sync);
        let out = bus.advance(10_000_000);
        let ids: Vec<u32> = out.iter().map(|d| d.frame.id()).collect();
        assert_eq!(ids, vec![0x701, 0x080, 0x181]);
        let hb_ns = u64::from(wire_bits(&hb)) * 2000;
        assert_eq!(out[0].end_ns, hb_ns);
        assert_eq!(out[1].end_ns, hb_ns + u64::from(wire_bits(&sync)) * 2000);
        assert_eq!(out[2].queued_ns, out[1].end_ns - 10_000);
        let (busy, frames) = bus.busy();
        assert_eq!(frames, 3);
        assert_eq!(busy, out[2].end_ns);
    }

    #[test]
    fn an_idle_bus_starts_a_frame_when_it_is_submitted() {
        let mut bus = BusCore::new(1_000_000);
        let f = CanFrame::new(0x100, &[1]).unwrap();
        bus.submit(5_000_000, 0, f);
        assert_eq!(
            bus.next_event_ns(),
            Some(5_000_000 + u64::from(wire_bits(&f)) * 1000)
        );
        assert!(bus.advance(5_000_000).is_empty());
        assert_eq!(bus.advance(6_000_000).len(), 1);
    }
}
