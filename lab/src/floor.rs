//! The transport's floor: a Zenoh round trip between two processes with
//! nothing else on the path, to compare the loop against in the same run.
//!
//! The echo side republishes each ping from inside Zenoh's receive callback;
//! the measuring side publishes from its own thread and waits on Zenoh's
//! FIFO handler, so one thread hand-off is part of the floor, as it is of
//! any service that does not do its work on Zenoh's thread;
//! [`callback_round_trips`] measures the transport with no hand-off on
//! either side.

use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use hdrhistogram::Histogram;
use net::zenoh::Wait;
use net::{Flow, ZenohArgs};

/// The ping key of a benchmark.
pub fn ping_key(id: u32) -> String {
    format!("rtg/bench/{id}/ping")
}

/// The pong key of a benchmark.
pub fn pong_key(id: u32) -> String {
    format!("rtg/bench/{id}/pong")
}

/// Runs the echo until its parent goes (stdin closes).
pub fn echo(id: u32, zenoh: &ZenohArgs) -> anyhow::Result<()> {
    let session = net::open(zenoh)?;
    let pong = net::publisher(&session, pong_key(id), Flow::Loop)?;
    let _sub = session
        .declare_subscriber(ping_key(id))
        .callback(move |sample| {
            let _ = pong.put(sample.payload().clone()).wait();
        })
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    let _token = session
        .liveliness()
        .declare_token(format!("rtg/bench/{id}/alive"))
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    // Block until the parent closes our stdin (or dies).
    let mut buf = String::new();
    let _ = std::io::stdin().read_line(&mut buf);
    Ok(())
}

/// Round trips and how many replies came later than the send period.
#[derive(Debug, Clone)]
pub struct Trips {
    /// Round trip times, ns.
    pub histogram: Histogram<u64>,
    /// Replies that arrived after the next send was due (paced runs only).
    pub late: u64,
}

/// Sleeps until `until` (paced senders sleep between messages, as a
/// sampled loop does).
fn pace(until: Instant) {
    let now = Instant::now();
    if until > now {
        std::thread::sleep(until - now);
    }
}

/// Times `count` round trips after `warmup` unrecorded ones, one per
/// `period` when given, counting the replies later than the period. The
/// one loop both floors (Zenoh, UDP) are measured with.
fn measure(
    warmup: usize,
    count: usize,
    period: Option<Duration>,
    mut round_trip: impl FnMut() -> anyhow::Result<()>,
) -> anyhow::Result<Trips> {
    let mut histogram =
        Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).context("histogram")?;
    let mut late = 0;
    let start = Instant::now();
    for i in 0..warmup + count {
        if let Some(p) = period {
            pace(start + p * (i as u32));
        }
        let t = Instant::now();
        round_trip()?;
        let rtt = t.elapsed();
        if i >= warmup {
            histogram.saturating_record(rtt.as_nanos() as u64);
            if period.is_some_and(|p| rtt > p) {
                late += 1;
            }
        }
    }
    Ok(Trips { histogram, late })
}

/// An echo process of this benchmark suite (`rtg-demo echo`) listening on
/// a Unix socket in `dir`, started and ready; returns it and its endpoint.
/// Closing its stdin ends it.
pub fn spawn_echo(
    demo: &std::path::Path,
    id: u32,
    dir: &std::path::Path,
) -> anyhow::Result<(std::process::Child, String)> {
    let socket = dir.join(format!("echo-{id}.sock"));
    let endpoint = format!("unixsock-stream/{}", socket.display());
    let mut child = std::process::Command::new(demo)
        .args(["echo", "--id", &id.to_string(), "--listen", &endpoint])
        .stdin(std::process::Stdio::piped())
        .spawn()
        .context("starting the echo")?;
    // Readiness: its listener exists.
    let deadline = Instant::now() + Duration::from_secs(20);
    while !socket.exists() {
        if let Some(status) = child.try_wait()? {
            anyhow::bail!("the echo exited: {status}");
        }
        anyhow::ensure!(Instant::now() < deadline, "the echo never listened");
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok((child, endpoint))
}

/// Round trips of `payload_len` bytes against an echo reachable through
/// `zenoh`, after `warmup` unrecorded ones, back to back.
pub fn round_trips(
    id: u32,
    zenoh: &ZenohArgs,
    payload_len: usize,
    warmup: usize,
    count: usize,
) -> anyhow::Result<Histogram<u64>> {
    Ok(paced_round_trips(id, zenoh, payload_len, warmup, count, None)?.histogram)
}

/// As [`round_trips`], one ping per `period` when given (sleeping between),
/// counting the replies later than the period.
pub fn paced_round_trips(
    id: u32,
    zenoh: &ZenohArgs,
    payload_len: usize,
    warmup: usize,
    count: usize,
    period: Option<Duration>,
) -> anyhow::Result<Trips> {
    let session = net::open(zenoh)?;
    net::wait_for_liveliness(
        &session,
        &format!("rtg/bench/{id}/alive"),
        Duration::from_secs(20),
    )?;
    let ping = net::publisher(&session, ping_key(id), Flow::Loop)?;
    let pong = session
        .declare_subscriber(pong_key(id))
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    net::wait_for_subscriber(&ping, Duration::from_secs(20))?;
    let payload = vec![0x5a; payload_len];
    measure(warmup, count, period, || {
        ping.put(payload.clone())
            .wait()
            .map_err(|e| anyhow!("{e}"))?;
        pong.recv_timeout(Duration::from_secs(5))
            .map_err(|e| anyhow!("{e}"))?
            .ok_or_else(|| anyhow!("no pong within 5 s"))?;
        Ok(())
    })
}

/// Round trips as [`round_trips`], but with no thread hand-off on either
/// side: the measuring side's pong callback sends the next ping itself, so
/// that each round trip is timed on Zenoh's receive thread from one pong to
/// the next. The transport alone; a loop whose both ends work on Zenoh's
/// threads (lockstep with `--law-on-receive` and `--period-on-receive`)
/// has this and its own work per step.
pub fn callback_round_trips(
    id: u32,
    zenoh: &ZenohArgs,
    payload_len: usize,
    warmup: usize,
    count: usize,
) -> anyhow::Result<Histogram<u64>> {
    use std::sync::{mpsc, Arc, Mutex};
    let session = net::open(zenoh)?;
    net::wait_for_liveliness(
        &session,
        &format!("rtg/bench/{id}/alive"),
        Duration::from_secs(20),
    )?;
    let ping = Arc::new(net::publisher(&session, ping_key(id), Flow::Loop)?);
    let payload = vec![0x5a; payload_len];
    let histogram = Arc::new(Mutex::new(
        Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).context("histogram")?,
    ));
    let (done_tx, done_rx) = mpsc::channel();
    let (sender, recorded) = (ping.clone(), histogram.clone());
    let next = payload.clone();
    let mut pongs = 0usize;
    let mut last: Option<Instant> = None;
    let _pong = session
        .declare_subscriber(pong_key(id))
        .callback_mut(move |_| {
            let now = Instant::now();
            pongs += 1;
            if pongs > warmup {
                if let Some(at) = last {
                    let mut h = recorded.lock().unwrap_or_else(|e| e.into_inner());
                    h.saturating_record(now.duration_since(at).as_nanos() as u64);
                }
            }
            last = Some(now);
            if pongs > warmup + count {
                let _ = done_tx.send(());
            } else {
                let _ = sender.put(next.clone()).wait();
            }
        })
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    net::wait_for_subscriber(&ping, Duration::from_secs(20))?;
    ping.put(payload).wait().map_err(|e| anyhow!("{e}"))?;
    done_rx
        .recv_timeout(Duration::from_secs(60))
        .map_err(|_| anyhow!("the callback ping-pong did not finish within 60 s"))?;
    let h = histogram.lock().unwrap_or_else(|e| e.into_inner()).clone();
    Ok(h)
}

/// A UDP echo on loopback (the OS floor): prints its port, then echoes
/// until its parent closes stdin.
pub fn udp_echo() -> anyhow::Result<()> {
    let socket = std::net::UdpSocket::bind("127.0.0.1:0")?;
    println!("{}", socket.local_addr()?.port());
    use std::io::Write;
    std::io::stdout().flush()?;
    let echo = socket.try_clone()?;
    std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        while let Ok((n, from)) = echo.recv_from(&mut buf) {
            let _ = echo.send_to(&buf[..n], from);
        }
    });
    let mut line = String::new();
    let _ = std::io::stdin().read_line(&mut line);
    Ok(())
}

/// Round trips against a UDP echo on `port`, paced like
/// [`paced_round_trips`].
pub fn udp_round_trips(
    port: u16,
    payload_len: usize,
    warmup: usize,
    count: usize,
    period: Option<Duration>,
) -> anyhow::Result<Trips> {
    let socket = std::net::UdpSocket::bind("127.0.0.1:0")?;
    socket.connect(("127.0.0.1", port))?;
    socket.set_read_timeout(Some(Duration::from_secs(5)))?;
    let payload = vec![0x5a; payload_len];
    let mut buf = [0u8; 2048];
    measure(warmup, count, period, || {
        socket.send(&payload)?;
        socket.recv(&mut buf)?;
        Ok(())
    })
}
