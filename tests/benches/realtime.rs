//! The real-time loop's latency against the transport's floor, in one run:
//! raw UDP (the OS floor) and raw Zenoh (an echo on Zenoh's receive thread)
//! round trips of a state-sized payload between two processes, back to back
//! and paced at 100 Hz and 1 kHz, beside our loop's round trip (state
//! published -> its command received at the plant) at the same rates, and
//! the missed-deadline rates of 60 s real-time runs beside raw Zenoh's rate
//! of replies later than the period. The loop runs blocking (the default)
//! and, for comparison, with a 200 us busy-poll window in both services,
//! to show what spinning does about a process descheduled between messages
//! on this machine (it makes the tail worse: the spinning core is one
//! Zenoh's threads need).
//!
//! `cargo bench -p rtg-tests --bench realtime` (about 5 minutes)

use std::io::BufRead;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use controller::LawName;
use lab::distributed::{self, Launcher, LoopSpec};
use lab::floor::{self, Trips};

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

fn row(name: &str, t: &Trips, count: u64) -> String {
    let h = &t.histogram;
    format!(
        "| {name} | {:.1} | {:.1} | {:.1} | {:.1} | {} of {count} |",
        us(h.value_at_quantile(0.5)),
        us(h.value_at_quantile(0.99)),
        us(h.value_at_quantile(0.999)),
        us(h.max()),
        t.late
    )
}

fn main() -> anyhow::Result<()> {
    let demo = PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed"));
    let dir = std::env::temp_dir().join(format!("rtg-bench-realtime-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let id = std::process::id();
    let rates: [(&str, Option<Duration>, usize); 3] = [
        ("back to back", None, 20_000),
        ("100 Hz", Some(Duration::from_millis(10)), 1_500),
        ("1 kHz", Some(Duration::from_millis(1)), 15_000),
    ];

    // UDP floor.
    let mut udp = Command::new(&demo)
        .arg("udp-echo")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()?;
    let mut port = String::new();
    std::io::BufReader::new(udp.stdout.take().expect("piped")).read_line(&mut port)?;
    let port: u16 = port.trim().parse()?;
    let mut udp_rows = Vec::new();
    for (name, period, count) in rates {
        udp_rows.push(row(
            &format!("raw UDP, {name}"),
            &floor::udp_round_trips(port, 72, 200, count, period)?,
            count as u64,
        ));
    }
    drop(udp.stdin.take());
    let _ = udp.wait();

    // Zenoh floor.
    let (mut echo, endpoint) = lab::floor::spawn_echo(&demo, id, &dir)?;
    let mut zenoh_rows = Vec::new();
    let mut zenoh_floor = Vec::new();
    for (name, period, count) in rates {
        let t = floor::paced_round_trips(
            id,
            &net::ZenohArgs::connecting(&endpoint),
            72,
            200,
            count,
            period,
        )?;
        zenoh_rows.push(row(&format!("raw Zenoh, {name}"), &t, count as u64));
        zenoh_floor.push(t);
    }
    drop(echo.stdin.take());
    let _ = echo.wait();

    // Our loop.
    let launcher = Launcher {
        plant: (demo.clone(), vec!["plant-sim".into(), "serve".into()]),
        controller: (demo.clone(), vec!["controller".into()]),
    };
    let mut loop_rows = Vec::new();
    let mut ratios = Vec::new();
    let runs: [(&str, f64, f64, bool, u64, usize); 5] = [
        ("back to back (lockstep)", 0.01, 45.0, false, 0, 0),
        ("100 Hz, 60 s, blocking", 0.01, 60.0, true, 0, 1),
        ("1 kHz, 60 s, blocking", 0.001, 60.0, true, 0, 2),
        ("100 Hz, 20 s, spin 200 us", 0.01, 20.0, true, 200, 1),
        ("1 kHz, 20 s, spin 200 us", 0.001, 20.0, true, 200, 2),
    ];
    for (i, (name, period, duration, realtime, spin_us, floor_index)) in
        runs.into_iter().enumerate()
    {
        let spec = LoopSpec {
            scenario: distributed::scenario_at(&dir, period, duration)?,
            law: LawName::Irl,
            cranes: vec![1],
            deadline_ms: 5000,
            work_dir: dir.join(format!("run-{i}")),
            realtime,
            spin_us,
            realtime_priority: None,
            loop_cpus: None,
            controller_connect: vec![],
            via_router: None,
        };
        let outcome = distributed::run_lockstep(&launcher, &spec, Duration::from_secs(600))?;
        let p = &outcome.plants[0];
        let rt = &p.round_trip;
        loop_rows.push(format!(
            "| our loop, {name} | {:.1} | {:.1} | {:.1} | {:.1} | {} of {} missed, {} overruns | {:.1} / {:.1} |",
            us(rt.p50_ns), us(rt.p99_ns), us(rt.p999_ns), us(rt.max_ns),
            p.missed_deadlines, p.samples - 1, p.overruns,
            us(p.controller_residence.p50_ns), us(p.controller_residence.p99_ns),
        ));
        let f = &zenoh_floor[floor_index].histogram;
        ratios.push(format!(
            "| {name} | {:.2} | {:.2} |",
            rt.p50_ns as f64 / f.value_at_quantile(0.5) as f64,
            rt.p99_ns as f64 / f.value_at_quantile(0.99) as f64
        ));
    }
    println!("| path | p50 / us | p99 / us | p99.9 / us | max / us | late replies / misses | controller residence p50 / p99, us |");
    println!("|---|---|---|---|---|---|---|");
    for r in udp_rows.iter().chain(&zenoh_rows) {
        println!("{r} |");
    }
    for r in &loop_rows {
        println!("{r}");
    }
    println!();
    println!("| our loop vs raw Zenoh at the same rate | p50 ratio (target <= 1.2) | p99 ratio (target <= 1.5) |");
    println!("|---|---|---|");
    for r in &ratios {
        println!("{r}");
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
