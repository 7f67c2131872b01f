//! The virtual bus served over the socketcand protocol: any number of TCP
//! clients share one bus; what one sends, all the others receive, with a
//! real bus's timing ([`BusCore`]). Users point their own tools at it
//! (python-can's `socketcand` interface joins it).
//!
//! Threads: one acceptor, one reader per client (handshake, then `send`
//! elements into the bus), and the bus thread, which wakes when a frame's
//! last bit is due and writes it to every other client in raw mode. Each
//! handshake reply is its own write with TCP_NODELAY, and a client gets no
//! frame before its `rawmode` is answered, so no reply shares a TCP segment
//! with frames (python-can reads each reply in a single read).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use protocol::can::candump::LogLine;
use protocol::can::socketcand::{Decoder, Element};

use super::core::{BusCore, Delivered};
use crate::devices::BusDevice;

/// Counters of the bus.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BusStats {
    /// Frames carried.
    pub frames: u64,
    /// Fraction of time the bus was busy since it started.
    pub load: f64,
    /// Longest wait of a frame for the bus, ns.
    pub max_queued_ns: u64,
    /// Clients connected now.
    pub clients: usize,
    /// Clients in raw mode (receiving frames) now.
    pub raw_clients: usize,
    /// Elements from clients that did not parse.
    pub malformed: u64,
}

struct Client {
    id: usize,
    writer: TcpStream,
    raw: bool,
}

struct State {
    core: BusCore,
    clients: Vec<Client>,
    devices: Vec<(usize, Box<dyn BusDevice>)>,
    next_client: usize,
    max_queued_ns: u64,
    malformed: u64,
    recorder: Option<Recorder>,
}

/// Every frame the bus carries, as a candump -l log.
struct Recorder {
    out: Box<dyn Write + Send>,
    lines: u64,
    failed: Option<std::io::Error>,
}

struct Shared {
    state: Mutex<State>,
    wake: Condvar,
    epoch: Instant,
    epoch_wall: SystemTime,
    stop: AtomicBool,
    bus_name: String,
}

impl Shared {
    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn now_ns(&self) -> u64 {
        self.epoch.elapsed().as_nanos() as u64
    }

    /// Writes finished frames to every raw-mode client but the sender, and
    /// hands them to the attached devices, whose answers go on the bus.
    fn deliver(&self, state: &mut State, delivered: Vec<Delivered>) {
        let mut work: std::collections::VecDeque<Delivered> = delivered.into();
        while let Some(d) = work.pop_front() {
            let mut answers = Vec::new();
            for (id, device) in &mut state.devices {
                if *id != d.from {
                    answers.extend(
                        device
                            .on_frame(&d.frame, d.end_ns)
                            .into_iter()
                            .map(|f| (*id, f)),
                    );
                }
            }
            let now = self.now_ns();
            for (id, frame) in answers {
                work.extend(state.core.submit(now, id, frame));
            }
            state.max_queued_ns = state.max_queued_ns.max(d.queued_ns);
            let at = self.epoch_wall + Duration::from_nanos(d.end_ns);
            let since = at.duration_since(UNIX_EPOCH).unwrap_or_default();
            let (secs, usecs) = (since.as_secs(), since.subsec_micros());
            if let Some(r) = state.recorder.as_mut().filter(|r| r.failed.is_none()) {
                let line = LogLine {
                    secs,
                    nanos: since.subsec_nanos(),
                    interface: self.bus_name.clone(),
                    frame: d.frame,
                };
                match writeln!(r.out, "{}", line.format()) {
                    Ok(()) => r.lines += 1,
                    Err(e) => r.failed = Some(e),
                }
            }
            let text = if d.frame.is_error() {
                Element::ErrorFrame {
                    frame: d.frame,
                    secs,
                    usecs,
                }
            } else {
                Element::Frame {
                    frame: d.frame,
                    secs,
                    usecs,
                }
            }
            .encode();
            state.clients.retain_mut(|c| {
                if c.id == d.from || !c.raw {
                    return true;
                }
                // A client that cannot take a frame is gone.
                match c.writer.write_all(text.as_bytes()) {
                    Ok(()) => true,
                    Err(e) => {
                        tracing::warn!(client = c.id, error = %e, "virtual bus client dropped");
                        false
                    }
                }
            });
        }
    }
}

/// A running virtual bus.
pub struct VirtualBus {
    shared: Arc<Shared>,
    addr: SocketAddr,
}

impl VirtualBus {
    /// Serves a bus named `bus_name` at `bitrate` on `bind` (port 0: the OS
    /// picks one, see [`Self::addr`]).
    pub fn start(bind: &str, bus_name: &str, bitrate: u32) -> std::io::Result<VirtualBus> {
        let listener = TcpListener::bind(bind)?;
        let addr = listener.local_addr()?;
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                core: BusCore::new(bitrate),
                clients: Vec::new(),
                devices: Vec::new(),
                next_client: 0,
                max_queued_ns: 0,
                malformed: 0,
                recorder: None,
            }),
            wake: Condvar::new(),
            epoch: Instant::now(),
            epoch_wall: SystemTime::now(),
            stop: AtomicBool::new(false),
            bus_name: bus_name.to_owned(),
        });
        let bus = shared.clone();
        std::thread::Builder::new()
            .name("vbus".into())
            .spawn(move || bus_thread(&bus))?;
        let accept = shared.clone();
        std::thread::Builder::new()
            .name("vbus-accept".into())
            .spawn(move || {
                for stream in listener.incoming() {
                    if accept.stop.load(Ordering::SeqCst) {
                        break;
                    }
                    if let Ok(stream) = stream {
                        let shared = accept.clone();
                        let _ = std::thread::Builder::new()
                            .name("vbus-client".into())
                            .spawn(move || client_thread(&shared, stream));
                    }
                }
            })?;
        Ok(VirtualBus { shared, addr })
    }

    /// Attaches an emulated device: it sees every frame on the bus and its
    /// answers are sent like any client's.
    pub fn attach(&self, device: Box<dyn BusDevice>) {
        let mut state = self.shared.lock();
        let id = state.next_client;
        state.next_client += 1;
        state.devices.push((id, device));
        drop(state);
        self.shared.wake.notify_one();
    }

    /// Records every frame the bus carries from now on to `out`, one
    /// candump -l line each (its bus time as the timestamp), so can-utils,
    /// python-can and our gateway's replay read it.
    pub fn record(&self, out: Box<dyn Write + Send>) {
        self.shared.lock().recorder = Some(Recorder {
            out,
            lines: 0,
            failed: None,
        });
    }

    /// Flushes the recording; returns the lines written, or the first
    /// write error (after which nothing more was recorded).
    pub fn finish_recording(&self) -> std::io::Result<u64> {
        let mut state = self.shared.lock();
        let Some(r) = state.recorder.as_mut() else {
            return Ok(0);
        };
        if let Some(e) = r.failed.take() {
            return Err(e);
        }
        r.out.flush()?;
        Ok(r.lines)
    }

    /// Where it listens.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The counters.
    pub fn stats(&self) -> BusStats {
        let state = self.shared.lock();
        let (busy, frames) = state.core.busy();
        let elapsed = self.shared.now_ns().max(1);
        BusStats {
            frames,
            load: busy as f64 / elapsed as f64,
            max_queued_ns: state.max_queued_ns,
            clients: state.clients.len(),
            raw_clients: state.clients.iter().filter(|c| c.raw).count(),
            malformed: state.malformed,
        }
    }
}

impl Drop for VirtualBus {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.wake.notify_all();
        // Unblock the acceptor.
        let _ = TcpStream::connect(self.addr);
        for c in &self.shared.lock().clients {
            let _ = c.writer.shutdown(std::net::Shutdown::Both);
        }
    }
}

fn bus_thread(shared: &Shared) {
    let mut state = shared.lock();
    while !shared.stop.load(Ordering::SeqCst) {
        let now = shared.now_ns();
        let delivered = state.core.advance(now);
        shared.deliver(&mut state, delivered);
        // Device timers (boot-up, heartbeats, watchdogs).
        let mut timed = Vec::new();
        for (id, device) in &mut state.devices {
            if device.next_poll_ns().is_some_and(|t| t <= now) {
                timed.extend(device.poll(now).into_iter().map(|f| (*id, f)));
            }
        }
        for (id, frame) in timed {
            let delivered = state.core.submit(now, id, frame);
            shared.deliver(&mut state, delivered);
        }
        let next = state
            .devices
            .iter()
            .filter_map(|(_, d)| d.next_poll_ns())
            .chain(state.core.next_event_ns())
            .min();
        let wait = match next {
            Some(t) => Duration::from_nanos(t.saturating_sub(shared.now_ns()).max(1)),
            None => Duration::from_millis(100),
        };
        state = shared
            .wake
            .wait_timeout(state, wait)
            .unwrap_or_else(|e| e.into_inner())
            .0;
    }
}

fn client_thread(shared: &Shared, mut stream: TcpStream) {
    let _ = stream.set_nodelay(true);
    let Ok(writer) = stream.try_clone() else {
        return;
    };
    let id = {
        let mut state = shared.lock();
        let id = state.next_client;
        state.next_client += 1;
        state.clients.push(Client {
            id,
            writer,
            raw: false,
        });
        id
    };
    let reply = |shared: &Shared, text: &str| {
        let mut state = shared.lock();
        if let Some(c) = state.clients.iter_mut().find(|c| c.id == id) {
            let _ = c.writer.write_all(text.as_bytes());
        }
    };
    reply(shared, &Element::Hi.encode());
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 4096];
    while !shared.stop.load(Ordering::SeqCst) {
        let n = match stream.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        decoder.feed(&buf[..n]);
        while let Some(element) = decoder.next_element() {
            match element {
                Ok(Element::Open(name)) if name == shared.bus_name => {
                    reply(shared, &Element::Ok.encode())
                }
                Ok(Element::Open(name)) => reply(
                    shared,
                    &Element::Error(format!("no bus named {name}")).encode(),
                ),
                Ok(Element::RawMode) => {
                    // The reply and the switch to raw mode under one lock:
                    // no frame can be written between them, in either order.
                    let mut state = shared.lock();
                    if let Some(c) = state.clients.iter_mut().find(|c| c.id == id) {
                        let _ = c.writer.write_all(Element::Ok.encode().as_bytes());
                        c.raw = true;
                    }
                }
                Ok(Element::Send(frame)) => {
                    let mut state = shared.lock();
                    let now = shared.now_ns();
                    let delivered = state.core.submit(now, id, frame);
                    shared.deliver(&mut state, delivered);
                    shared.wake.notify_one();
                }
                Ok(_) => reply(
                    shared,
                    &Element::Error("unsupported in raw mode".into()).encode(),
                ),
                Err(_) => shared.lock().malformed += 1,
            }
        }
    }
    shared.lock().clients.retain(|c| c.id != id);
}
