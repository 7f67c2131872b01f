//! The Foxglove WebSocket protocol under all its names. Its v1 was
//! negotiated as `foxglove.websocket.v1`, the name the protocol's
//! reference client (@foxglove/ws-protocol, embedded by Lichtblick and
//! other tools) offers; the Foxglove SDK renamed it `foxglove.sdk.v1`
//! (and added `foxglove.sdk.v1.1`) and answers the old name with HTTP 400
//! (foxglove-0.30.3/src/websocket/handshake.rs). Foxglove's own stance is
//! that the two names are one protocol (github.com/orgs/foxglove/
//! discussions/1131; Lichtblick PR 819 accepts both on the client side).
//!
//! So the monitor keeps the SDK as its server and puts this front in
//! front of it: it accepts each TCP connection, renames the old
//! subprotocol to the SDK's in the client's handshake request and back in
//! the SDK's answer, then copies bytes both ways untouched. A client that
//! offers an SDK name gets the SDK's choice unchanged. Chosen over an
//! older SDK (one that still took the old name would bring back a second
//! mcap and an older protocol) and over a server of our own (the SDK is
//! the well-kept implementation; only the handshake's header needs
//! translating, since WebSocket framing does not depend on the
//! subprotocol). The handshake is bounded (its size and its time), so a
//! client that never finishes one holds a thread for seconds, not for
//! ever; the front is on loopback, as the server is.

use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// The protocol's v1 under its first name, the reference client's.
pub const LEGACY_V1: &str = "foxglove.websocket.v1";
/// The same v1 under the SDK's name.
pub const SDK_V1: &str = "foxglove.sdk.v1";
/// The SDK's v1.1 (a schema table instead of inline schemas).
pub const SDK_V1_1: &str = "foxglove.sdk.v1.1";

const HEADER: &str = "sec-websocket-protocol";
/// A handshake head longer than this is not a browser's or a tool's.
const MAX_HEAD_BYTES: usize = 16 * 1024;
/// A handshake not complete by then is dropped.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);

/// The front while it runs: where clients connect, and how many used the
/// old name.
pub struct Front {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    legacy_clients: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl Front {
    /// Listens on `bind` and relays each connection to the SDK's server at
    /// `sdk`.
    pub fn start(bind: SocketAddr, sdk: SocketAddr) -> io::Result<Front> {
        let listener = TcpListener::bind(bind)?;
        let addr = listener.local_addr()?;
        // Non-blocking, polled: the front stops within a poll of being told.
        listener.set_nonblocking(true)?;
        let stop = Arc::new(AtomicBool::new(false));
        let legacy_clients = Arc::new(AtomicU64::new(0));
        let thread = {
            let stop = stop.clone();
            let legacy = legacy_clients.clone();
            std::thread::Builder::new()
                .name("foxglove-front".into())
                .spawn(move || accept(&listener, sdk, &stop, &legacy))?
        };
        Ok(Front {
            addr,
            stop,
            legacy_clients,
            thread: Some(thread),
        })
    }

    /// Where clients connect.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Clients that offered only the old name so far.
    pub fn legacy_clients(&self) -> u64 {
        self.legacy_clients.load(Ordering::Relaxed)
    }
}

impl Drop for Front {
    fn drop(&mut self) {
        // Connections already relayed end when the SDK's server closes them.
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn accept(listener: &TcpListener, sdk: SocketAddr, stop: &AtomicBool, legacy: &Arc<AtomicU64>) {
    while !stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((client, peer)) => {
                let legacy = legacy.clone();
                let spawned = std::thread::Builder::new()
                    .name("foxglove-relay".into())
                    .spawn(move || {
                        if let Err(e) = relay(client, sdk, &legacy) {
                            tracing::debug!("Foxglove client {peer}: {e}");
                        }
                    });
                if let Err(e) = spawned {
                    tracing::warn!("Foxglove client {peer} refused: no thread for it: {e}");
                }
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                tracing::warn!("accepting a Foxglove client: {e}");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

/// One client: its handshake translated, then its bytes copied both ways.
fn relay(mut client: TcpStream, sdk: SocketAddr, legacy: &AtomicU64) -> io::Result<()> {
    client.set_nonblocking(false)?;
    client.set_read_timeout(Some(HANDSHAKE_TIMEOUT))?;
    let (request, early) = read_head(&mut client)?;
    let (request, renamed) = rename_request(&request);
    if renamed {
        legacy.fetch_add(1, Ordering::Relaxed);
        tracing::info!(
            "a Foxglove client offered {LEGACY_V1}: served as {SDK_V1}, the same protocol"
        );
    }
    let mut server = TcpStream::connect(sdk)?;
    server.set_read_timeout(Some(HANDSHAKE_TIMEOUT))?;
    server.write_all(request.as_bytes())?;
    server.write_all(&early)?;
    let (response, early) = read_head(&mut server)?;
    let response = if renamed {
        rename_response(&response)
    } else {
        response
    };
    client.write_all(response.as_bytes())?;
    client.write_all(&early)?;
    client.set_read_timeout(None)?;
    server.set_read_timeout(None)?;
    let (mut client_in, mut server_out) = (client.try_clone()?, server.try_clone()?);
    let upstream = std::thread::Builder::new()
        .name("foxglove-relay-up".into())
        .spawn(move || {
            let _ = io::copy(&mut client_in, &mut server_out);
            let _ = server_out.shutdown(Shutdown::Write);
        })?;
    let _ = io::copy(&mut server, &mut client);
    let _ = client.shutdown(Shutdown::Both);
    let _ = upstream.join();
    Ok(())
}

/// Reads an HTTP head (up to its blank line) and whatever came after it in
/// the same reads.
fn read_head(stream: &mut TcpStream) -> io::Result<(String, Vec<u8>)> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            let head = String::from_utf8(buf).map_err(|_| {
                io::Error::new(io::ErrorKind::InvalidData, "handshake head is not UTF-8")
            })?;
            return Ok((head, rest));
        }
        if buf.len() > MAX_HEAD_BYTES {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!("handshake head longer than {MAX_HEAD_BYTES} bytes"),
            ));
        }
        let n = stream.read(&mut chunk)?;
        if n == 0 {
            return Err(io::ErrorKind::UnexpectedEof.into());
        }
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// The subprotocols a head's `Sec-WebSocket-Protocol` lines offer.
fn offered(head: &str) -> Vec<&str> {
    head.split("\r\n")
        .filter_map(|line| line.split_once(':'))
        .filter(|(name, _)| name.trim().eq_ignore_ascii_case(HEADER))
        .flat_map(|(_, value)| value.split(','))
        .map(str::trim)
        .collect()
}

/// The request with the old name replaced by the SDK's, and whether it
/// was: only when the client offers the old name and none of the SDK's
/// (one that offers an SDK name gets the SDK's own choice).
pub fn rename_request(head: &str) -> (String, bool) {
    let names = offered(head);
    let sdk_named = names.iter().any(|n| *n == SDK_V1 || *n == SDK_V1_1);
    if sdk_named || !names.contains(&LEGACY_V1) {
        return (head.to_owned(), false);
    }
    (rename_header(head, LEGACY_V1, SDK_V1), true)
}

/// The SDK's answer to a renamed request, the name turned back.
pub fn rename_response(head: &str) -> String {
    rename_header(head, SDK_V1, LEGACY_V1)
}

fn rename_header(head: &str, from: &str, to: &str) -> String {
    head.split("\r\n")
        .map(|line| match line.split_once(':') {
            Some((name, value)) if name.trim().eq_ignore_ascii_case(HEADER) => {
                let value: Vec<&str> = value
                    .split(',')
                    .map(str::trim)
                    .map(|n| if n == from { to } else { n })
                    .collect();
                format!("{name}: {}", value.join(", "))
            }
            _ => line.to_owned(),
        })
        .collect::<Vec<_>>()
        .join("\r\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(protocols: &str) -> String {
        format!(
            "GET / HTTP/1.1\r\nHost: 127.0.0.1:8765\r\nUpgrade: websocket\r\n\
             Sec-WebSocket-Protocol: {protocols}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        )
    }

    #[test]
    fn the_old_name_alone_is_renamed_and_turned_back() {
        let (renamed, was) = rename_request(&request(LEGACY_V1));
        assert!(was);
        assert_eq!(offered(&renamed), vec![SDK_V1]);
        let answer =
            "HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n";
        assert_eq!(offered(&rename_response(answer)), vec![LEGACY_V1]);
        assert!(rename_response(answer).ends_with("\r\n\r\n"));
    }

    #[test]
    fn a_client_that_offers_an_sdk_name_is_passed_unchanged() {
        for protocols in [SDK_V1, SDK_V1_1, "foxglove.websocket.v1, foxglove.sdk.v1.1"] {
            let head = request(protocols);
            assert_eq!(rename_request(&head), (head.clone(), false), "{protocols}");
        }
    }

    #[test]
    fn other_names_and_none_are_left_for_the_sdk_to_refuse() {
        for head in [
            request("foxglove.websocket.v2"),
            "GET / HTTP/1.1\r\nHost: x\r\n\r\n".to_owned(),
        ] {
            assert_eq!(rename_request(&head), (head.clone(), false));
        }
    }
}
