//! The transport's floor: a Zenoh round trip between two processes with
//! nothing else on the path, to compare the loop against in the same run.
//!
//! The echo side republishes each ping from inside Zenoh's receive callback;
//! the measuring side publishes from its own thread and waits on Zenoh's
//! FIFO handler, so one thread hand-off is part of the floor, as it is of
//! any service that does not do its work on Zenoh's thread.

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

/// Round trips of `payload_len` bytes against an echo reachable through
/// `zenoh`, after `warmup` unrecorded ones.
pub fn round_trips(
    id: u32,
    zenoh: &ZenohArgs,
    payload_len: usize,
    warmup: usize,
    count: usize,
) -> anyhow::Result<Histogram<u64>> {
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
    let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).context("histogram")?;
    for i in 0..warmup + count {
        let t = Instant::now();
        ping.put(payload.clone())
            .wait()
            .map_err(|e| anyhow!("{e}"))?;
        pong.recv_timeout(Duration::from_secs(5))
            .map_err(|e| anyhow!("{e}"))?
            .ok_or_else(|| anyhow!("no pong within 5 s"))?;
        if i >= warmup {
            h.saturating_record(t.elapsed().as_nanos() as u64);
        }
    }
    Ok(h)
}
