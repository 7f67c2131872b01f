//! A TCP link proxy between a service and its peer (or the router), for
//! the link tests: it forwards bytes both ways and, on command, adds
//! latency, stalls (a blackhole: connections stay up, nothing passes),
//! resets (every connection closed at once, new ones accepted), cuts
//! (connections closed and new ones refused) and restores. It counts the
//! bytes it forwarded, so a test can show that the traffic really crosses
//! it and that Zenoh did not find another way.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What the proxy does to the link now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkMode {
    /// Forward everything.
    Up,
    /// Forward nothing, close nothing.
    Stalled,
    /// Close every connection and refuse new ones.
    Cut,
}

#[derive(Default)]
struct Shared {
    mode: Mutex<Option<LinkMode>>,
    latency_us: AtomicU64,
    forwarded: AtomicU64,
    stop: AtomicBool,
    connections: Mutex<Vec<TcpStream>>,
}

impl Shared {
    fn mode(&self) -> LinkMode {
        self.mode
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .unwrap_or(LinkMode::Up)
    }

    fn close_all(&self) {
        for c in self
            .connections
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .drain(..)
        {
            let _ = c.shutdown(Shutdown::Both);
        }
    }
}

/// A running proxy; stopped (and every connection closed) when dropped.
pub struct LinkProxy {
    addr: SocketAddr,
    shared: Arc<Shared>,
}

impl LinkProxy {
    /// Listens on a free loopback port and forwards to `target`.
    pub fn start(target: SocketAddr) -> std::io::Result<Self> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        let addr = listener.local_addr()?;
        listener.set_nonblocking(true)?;
        let shared = Arc::new(Shared::default());
        let s = shared.clone();
        std::thread::Builder::new()
            .name("link-proxy".into())
            .spawn(move || accept_loop(listener, target, s))?;
        Ok(LinkProxy { addr, shared })
    }

    /// Where clients connect.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The proxy's endpoint as Zenoh writes it.
    pub fn endpoint(&self) -> String {
        format!("tcp/{}", self.addr)
    }

    /// Bytes forwarded so far, both directions.
    pub fn forwarded(&self) -> u64 {
        self.shared.forwarded.load(Ordering::Relaxed)
    }

    /// Adds this one-way latency to every chunk forwarded.
    pub fn set_latency(&self, latency: Duration) {
        self.shared
            .latency_us
            .store(latency.as_micros() as u64, Ordering::Relaxed);
    }

    /// Changes what the link does; `Cut` closes every connection now.
    pub fn set_mode(&self, mode: LinkMode) {
        *self.shared.mode.lock().unwrap_or_else(|e| e.into_inner()) = Some(mode);
        if mode == LinkMode::Cut {
            self.shared.close_all();
        }
    }

    /// Closes every connection at once (a reset); new ones are accepted.
    pub fn reset(&self) {
        self.shared.close_all();
    }
}

impl Drop for LinkProxy {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        self.shared.close_all();
    }
}

fn accept_loop(listener: TcpListener, target: SocketAddr, shared: Arc<Shared>) {
    while !shared.stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((client, _)) => {
                if shared.mode() == LinkMode::Cut {
                    let _ = client.shutdown(Shutdown::Both);
                    continue;
                }
                let Ok(server) = TcpStream::connect(target) else {
                    let _ = client.shutdown(Shutdown::Both);
                    continue;
                };
                let _ = client.set_nodelay(true);
                let _ = server.set_nodelay(true);
                let _ = client.set_nonblocking(false);
                let pairs = [
                    (client.try_clone(), server.try_clone()),
                    (server.try_clone(), client.try_clone()),
                ];
                {
                    let mut c = shared.connections.lock().unwrap_or_else(|e| e.into_inner());
                    c.push(client);
                    c.push(server);
                }
                for (from, to) in pairs {
                    if let (Ok(from), Ok(to)) = (from, to) {
                        let s = shared.clone();
                        let _ = std::thread::Builder::new()
                            .name("link-proxy-pipe".into())
                            .spawn(move || pipe(from, to, s));
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(1)),
        }
    }
}

fn pipe(mut from: TcpStream, mut to: TcpStream, shared: Arc<Shared>) {
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        let n = match from.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        // A stalled link holds the bytes until it is up again (or cut).
        loop {
            match shared.mode() {
                LinkMode::Up => break,
                LinkMode::Stalled => std::thread::sleep(Duration::from_micros(200)),
                LinkMode::Cut => {
                    let _ = to.shutdown(Shutdown::Both);
                    return;
                }
            }
        }
        let latency = shared.latency_us.load(Ordering::Relaxed);
        if latency > 0 {
            std::thread::sleep(Duration::from_micros(latency));
        }
        if to.write_all(&buf[..n]).is_err() {
            break;
        }
        shared.forwarded.fetch_add(n as u64, Ordering::Relaxed);
    }
    let _ = to.shutdown(Shutdown::Both);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn echo_server() -> SocketAddr {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        std::thread::spawn(move || {
            for s in l.incoming().flatten() {
                std::thread::spawn(move || {
                    let mut s = s;
                    let mut b = [0u8; 1024];
                    while let Ok(n) = s.read(&mut b) {
                        if n == 0 || s.write_all(&b[..n]).is_err() {
                            break;
                        }
                    }
                });
            }
        });
        addr
    }

    #[test]
    fn forwards_stalls_cuts_and_restores() {
        let proxy = LinkProxy::start(echo_server()).unwrap();
        let mut c = TcpStream::connect(proxy.addr()).unwrap();
        c.set_read_timeout(Some(Duration::from_millis(300)))
            .unwrap();
        let mut b = [0u8; 5];
        c.write_all(b"hello").unwrap();
        c.read_exact(&mut b).unwrap();
        assert_eq!(&b, b"hello");
        // The echo's bytes are counted just after they are written: the
        // client may read them first.
        let deadline = std::time::Instant::now() + Duration::from_secs(2);
        while proxy.forwarded() < 10 && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(proxy.forwarded(), 10);

        proxy.set_mode(LinkMode::Stalled);
        c.write_all(b"later").unwrap();
        assert!(
            c.read_exact(&mut b).is_err(),
            "nothing passes a stalled link"
        );
        proxy.set_mode(LinkMode::Up);
        c.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        c.read_exact(&mut b).unwrap();
        assert_eq!(&b, b"later", "held, then delivered");

        proxy.set_mode(LinkMode::Cut);
        let mut rest = Vec::new();
        let _ = c.read_to_end(&mut rest);
        assert!(rest.is_empty(), "the connection was closed");
        let refused = TcpStream::connect(proxy.addr()).and_then(|mut s| {
            s.set_read_timeout(Some(Duration::from_millis(300)))?;
            s.read(&mut b)
        });
        assert!(matches!(refused, Ok(0) | Err(_)), "new connections refused");
        proxy.set_mode(LinkMode::Up);
        let mut c = TcpStream::connect(proxy.addr()).unwrap();
        c.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        c.write_all(b"again").unwrap();
        c.read_exact(&mut b).unwrap();
        assert_eq!(&b, b"again");
    }
}
