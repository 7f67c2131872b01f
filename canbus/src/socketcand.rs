//! A socketcand client: a CAN interface reached over TCP through a
//! socketcand server (linux-can/socketcand), in raw mode. TCP_NODELAY is
//! set: with Nagle's algorithm and delayed ACKs, back-to-back frames would
//! otherwise wait about 40 ms.

use std::io::{Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use protocol::can::socketcand::{Decoder, Element};
use protocol::can::CanFrame;

use super::{BusError, CanBus, Received};

/// A bus behind a socketcand server.
pub struct SocketcandBus {
    stream: TcpStream,
    decoder: Decoder,
    malformed: u64,
}

impl SocketcandBus {
    /// Connects to `addr`, opens `bus` and enters raw mode, each step
    /// within `timeout`.
    pub fn connect(
        addr: impl ToSocketAddrs,
        bus: &str,
        timeout: Duration,
    ) -> Result<Self, BusError> {
        let stream = TcpStream::connect(addr)?;
        stream.set_nodelay(true)?;
        let mut me = SocketcandBus {
            stream,
            decoder: Decoder::new(),
            malformed: 0,
        };
        me.expect(Element::Hi, timeout)?;
        me.write(&Element::Open(bus.to_owned()))?;
        me.expect(Element::Ok, timeout)?;
        me.write(&Element::RawMode)?;
        me.expect(Element::Ok, timeout)?;
        Ok(me)
    }

    /// Elements from the server that did not parse, so far.
    pub fn malformed(&self) -> u64 {
        self.malformed
    }

    fn write(&mut self, element: &Element) -> Result<(), BusError> {
        self.stream.write_all(element.encode().as_bytes())?;
        Ok(())
    }

    fn expect(&mut self, wanted: Element, timeout: Duration) -> Result<(), BusError> {
        match self.next(timeout)? {
            Some(e) if e == wanted => Ok(()),
            Some(Element::Error(text)) => Err(BusError::Remote(text)),
            Some(other) => Err(BusError::Protocol(format!(
                "expected {}, got {}",
                wanted.encode(),
                other.encode()
            ))),
            None => Err(BusError::Protocol(format!(
                "no {} within {timeout:?}",
                wanted.encode()
            ))),
        }
    }

    /// The next well-formed element, reading as needed, up to `timeout`.
    fn next(&mut self, timeout: Duration) -> Result<Option<Element>, BusError> {
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; 4096];
        loop {
            while let Some(result) = self.decoder.next_element() {
                match result {
                    Ok(element) => return Ok(Some(element)),
                    Err(e) => {
                        self.malformed += 1;
                        tracing::debug!(error = %e, "malformed socketcand element skipped");
                    }
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let polled = if timeout.is_zero() {
                // A poll: what the socket holds now, without waiting (a
                // socket timeout is rounded up to a scheduler tick, 4 ms).
                self.stream.set_nonblocking(true)?;
                let r = self.stream.read(&mut buf);
                self.stream.set_nonblocking(false)?;
                Some(r)
            } else if left.is_zero() {
                return Ok(None);
            } else {
                None
            };
            let result = match polled {
                Some(r) => r,
                None => {
                    self.stream.set_read_timeout(Some(left))?;
                    self.stream.read(&mut buf)
                }
            };
            match result {
                Ok(0) => return Err(BusError::Closed),
                Ok(n) => self.decoder.feed(&buf[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(None)
                }
                // A signal (SIGTERM, systemd's stop) is not a bus event:
                // the read goes on until its deadline, and the caller sees
                // the stop between periods (it was the gateway's exit with
                // "Interrupted system call" instead of its summary).
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(BusError::Io(e)),
            }
        }
    }
}

impl CanBus for SocketcandBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.write(&Element::Send(*frame))
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, BusError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.next(left)? {
                Some(Element::Frame { frame, secs, usecs }) => {
                    let time = UNIX_EPOCH + Duration::new(secs, usecs.saturating_mul(1000));
                    let time = if secs == 0 { SystemTime::now() } else { time };
                    return Ok(Some(Received { frame, time }));
                }
                Some(Element::ErrorFrame { frame, secs, usecs }) => {
                    let time = UNIX_EPOCH + Duration::new(secs, usecs.saturating_mul(1000));
                    return Ok(Some(Received { frame, time }));
                }
                Some(Element::Error(text)) => return Err(BusError::Remote(text)),
                Some(_) => continue,
                None => return Ok(None),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;

    /// A scripted socketcand server: greets, accepts `open` and `rawmode`,
    /// then sends two frames in awkward TCP pieces and echoes what it gets.
    fn server() -> (std::net::SocketAddr, std::thread::JoinHandle<Vec<String>>) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let handle = std::thread::spawn(move || {
            let (mut s, _) = listener.accept().unwrap();
            s.set_nodelay(true).unwrap();
            let mut d = Decoder::new();
            let mut got = Vec::new();
            let mut buf = [0u8; 1024];
            s.write_all(b"< hi >").unwrap();
            let mut answered = 0;
            while got.len() < 3 {
                let n = s.read(&mut buf).unwrap();
                if n == 0 {
                    break;
                }
                d.feed(&buf[..n]);
                while let Some(Ok(e)) = d.next_element() {
                    got.push(e.encode());
                    if answered < 2 {
                        s.write_all(b"< ok >").unwrap();
                        answered += 1;
                        if answered == 2 {
                            let wire = b"< frame 181 1436509052.249713 2702A0860100 >garbage< frame 702 1.000001 05 >";
                            for chunk in wire.chunks(7) {
                                s.write_all(chunk).unwrap();
                                std::thread::sleep(Duration::from_millis(1));
                            }
                        }
                    }
                }
            }
            got
        });
        (addr, handle)
    }

    #[test]
    fn handshake_frames_in_pieces_and_send() {
        let (addr, server) = server();
        let mut bus = SocketcandBus::connect(addr, "can0", Duration::from_secs(5)).unwrap();
        assert!(bus.stream.nodelay().unwrap(), "TCP_NODELAY must be set");
        let a = bus.recv(Duration::from_secs(5)).unwrap().unwrap();
        assert_eq!(
            a.frame,
            CanFrame::new(0x181, &[0x27, 0x02, 0xa0, 0x86, 0x01, 0x00]).unwrap()
        );
        assert_eq!(a.time, UNIX_EPOCH + Duration::new(1436509052, 249_713_000));
        let b = bus.recv(Duration::from_secs(5)).unwrap().unwrap();
        assert_eq!(b.frame, CanFrame::new(0x702, &[0x05]).unwrap());
        assert_eq!(bus.malformed(), 1, "the garbage between frames was counted");
        bus.send(&CanFrame::new(0x000, &[0x01, 0x05]).unwrap())
            .unwrap();
        let got = server.join().unwrap();
        assert_eq!(
            got,
            vec!["< open can0 >", "< rawmode >", "< send 000 2 01 05 >"]
        );
        assert!(
            bus.recv(Duration::from_millis(20)).is_err()
                || bus.recv(Duration::from_millis(20)).unwrap().is_none()
        );
    }

    /// A signal while a read waits (SIGTERM, systemd's stop, to a gateway
    /// on socketcand) is not a bus error: the read goes on to its deadline.
    /// A socket read with a timeout returns EINTR whatever SA_RESTART says
    /// (signal(7)), which the gateway took for "CAN I/O" and exited on.
    #[test]
    fn a_signal_during_a_read_is_not_a_bus_error() {
        extern "C" fn ignore(_: libc::c_int) {}
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let (quiet_tx, quiet_rx) = std::sync::mpsc::channel::<()>();
        let server = std::thread::spawn(move || {
            let (mut s, _) = listener.accept().unwrap();
            s.write_all(b"< hi >").unwrap();
            let mut d = Decoder::new();
            let (mut buf, mut answered) = ([0u8; 256], 0);
            while answered < 2 {
                let n = s.read(&mut buf).unwrap();
                d.feed(&buf[..n]);
                while let Some(Ok(_)) = d.next_element() {
                    s.write_all(b"< ok >").unwrap();
                    answered += 1;
                }
            }
            // Quiet until the test is done: no frame arrives.
            let _ = quiet_rx.recv();
        });
        let mut bus = SocketcandBus::connect(addr, "can0", Duration::from_secs(5)).unwrap();
        // SAFETY: a handler that does nothing, for a signal nothing else in
        // this test binary uses; no SA_RESTART, as a plain handler has.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = ignore as extern "C" fn(libc::c_int) as usize;
            libc::sigemptyset(&mut action.sa_mask);
            assert_eq!(
                libc::sigaction(libc::SIGUSR1, &action, std::ptr::null_mut()),
                0
            );
        }
        // SAFETY: this thread's own handle, valid while it runs (it waits
        // for the signaller below to be joined).
        let reader = unsafe { libc::pthread_self() } as usize;
        let signaller = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(100));
            // SAFETY: the reading thread is blocked in recv, alive.
            unsafe { libc::pthread_kill(reader as libc::pthread_t, libc::SIGUSR1) };
        });
        let started = Instant::now();
        let got = bus.recv(Duration::from_millis(500));
        let waited = started.elapsed();
        signaller.join().unwrap();
        assert!(matches!(got, Ok(None)), "{got:?}");
        assert!(
            waited >= Duration::from_millis(450),
            "returned after {waited:?}"
        );
        let _ = quiet_tx.send(());
        server.join().unwrap();
    }

    #[test]
    fn a_refusing_server_is_a_clear_error() {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let t = std::thread::spawn(move || {
            let (mut s, _) = listener.accept().unwrap();
            s.write_all(b"< hi >").unwrap();
            let mut buf = [0u8; 64];
            let _ = s.read(&mut buf);
            s.write_all(b"< error could not open bus >").unwrap();
        });
        let e = SocketcandBus::connect(addr, "can9", Duration::from_secs(5))
            .err()
            .unwrap();
        assert!(
            matches!(e, BusError::Remote(ref t) if t.contains("could not open")),
            "{e}"
        );
        t.join().unwrap();
    }
}
