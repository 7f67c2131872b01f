//! Lockstep throughput of the distributed loop against the transport's
//! floor, measured in the same run: the raw Zenoh round trip of a
//! state-sized payload between two processes, and the control steps per
//! second of plant-sim and the controller in lockstep on paper-digital,
//! both over the same kind of link (a Unix socket) on this machine.
//! Target (issue 34): the median over the runs of steps/s x the raw round
//! trip's p50 >= 0.95 (the loop adds at most 5 % to the transport's floor),
//! each run against a floor measured just before it; the bench prints the
//! median and the best. That floor's measuring side waits on Zenoh's FIFO
//! handler (one thread hand-off per round trip); the bench also prints the
//! ratio against the transport alone (a ping-pong between two receive
//! callbacks), and where each step's time goes.
//!
//! `cargo bench -p rtg-tests --bench lockstep`

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use controller::LawName;
use lab::distributed::{self, Launcher, LoopSpec};

fn main() -> anyhow::Result<()> {
    // `cargo bench` passes --bench; nothing else to parse.
    let demo = PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed"));
    let dir = std::env::temp_dir().join(format!("rtg-bench-lockstep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let id = std::process::id();

    // The floor: 72-byte round trips through an echo process, kept up for
    // the whole bench so that each loop run is paired with a floor
    // measured just before it (this machine's speed drifts 20-30 % between
    // runs: a ratio of two numbers taken minutes apart measures the drift).
    let (mut echo, endpoint) = lab::floor::spawn_echo(&demo, id, &dir)?;
    let floor_args = net::ZenohArgs::connecting(&endpoint);
    let h = lab::floor::round_trips(id, &floor_args, 72, 2000, 20_000)?;
    let raw_p50_s = h.value_at_quantile(0.5) as f64 * 1e-9;

    // For reference, the same floor over TCP on loopback (a port the OS
    // assigns to a probe socket, released just before the echo binds it).
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let tcp = format!("tcp/127.0.0.1:{port}");
    let mut tcp_echo = Command::new(&demo)
        .args(["echo", "--id", &(id + 1).to_string(), "--listen", &tcp])
        .stdin(Stdio::piped())
        .spawn()?;
    let h_tcp =
        lab::floor::round_trips(id + 1, &net::ZenohArgs::connecting(&tcp), 72, 2000, 20_000)?;
    drop(tcp_echo.stdin.take());
    let _ = tcp_echo.wait();

    // The loop, five runs of the 45 s scenario (4500 steps each).
    let launcher = Launcher {
        plant: (demo.clone(), vec!["plant-sim".into(), "serve".into()]),
        controller: (demo.clone(), vec!["controller".into()]),
    };
    let scenario = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper-digital.toml"
    ));
    let mut rates = Vec::new();
    let mut loop_p50 = Vec::new();
    let mut paired = Vec::new();
    let mut breakdowns = Vec::new();
    let mut bare_paired = Vec::new();
    for (i, law) in [
        LawName::Lqr,
        LawName::Irl,
        LawName::Lqr,
        LawName::Irl,
        LawName::Lqr,
    ]
    .into_iter()
    .enumerate()
    {
        let floor = lab::floor::round_trips(id, &floor_args, 72, 1000, 5000)?;
        let floor_p50_s = floor.value_at_quantile(0.5) as f64 * 1e-9;
        let bare = lab::floor::callback_round_trips(id, &floor_args, 72, 1000, 5000)?;
        let bare_p50_s = bare.value_at_quantile(0.5) as f64 * 1e-9;
        let spec = LoopSpec::lockstep(scenario.clone(), law, vec![1], dir.join(format!("run-{i}")));
        let outcome = distributed::run_lockstep(&launcher, &spec, Duration::from_secs(300))?;
        let plant = &outcome.plants[0];
        anyhow::ensure!(plant.deterministic, "run {i} missed deadlines: {plant:?}");
        let rate = (plant.samples - 1) as f64 / plant.loop_wall_s;
        rates.push(rate);
        loop_p50.push(plant.round_trip.p50_ns as f64 * 1e-3);
        paired.push((floor_p50_s * 1e6, rate * floor_p50_s));
        breakdowns.push(step_breakdown(&spec.record(1))?);
        bare_paired.push((bare_p50_s * 1e6, rate * bare_p50_s));
    }
    drop(echo.stdin.take());
    let _ = echo.wait();
    let rate = rates.iter().copied().fold(0.0, f64::max);
    let mut sorted = rates.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    println!("raw zenoh round trip (72 B, unix socket, 2 processes): p50 {:.1} us, p99 {:.1} us, max {:.1} us",
        raw_p50_s * 1e6, h.value_at_quantile(0.99) as f64 * 1e-3, h.max() as f64 * 1e-3);
    println!(
        "raw zenoh round trip (72 B, tcp loopback, 2 processes): p50 {:.1} us, p99 {:.1} us",
        h_tcp.value_at_quantile(0.5) as f64 * 1e-3,
        h_tcp.value_at_quantile(0.99) as f64 * 1e-3
    );
    println!("lockstep loop (paper-digital, 4500 steps): {:.0} steps/s best of {:?}; loop round trip p50 {:?} us",
        rate, rates.iter().map(|r| r.round()).collect::<Vec<_>>(), loop_p50.iter().map(|r| (r * 10.0).round() / 10.0).collect::<Vec<_>>());
    println!(
        "ratio steps/s x the first raw round trip: median {:.3}, best {:.3}",
        median * raw_p50_s,
        rate * raw_p50_s
    );
    let mut ratios: Vec<f64> = paired.iter().map(|(_, r)| *r).collect();
    ratios.sort_by(f64::total_cmp);
    println!(
        "each run against the floor measured just before it (floor p50 us, ratio): {:?}",
        paired
            .iter()
            .map(|(f, r)| ((f * 10.0).round() / 10.0, (r * 1000.0).round() / 1000.0))
            .collect::<Vec<_>>()
    );
    println!(
        "paired ratio: median {:.3}, best {:.3} (target: median >= 0.95)",
        ratios[ratios.len() / 2],
        ratios[ratios.len() - 1]
    );
    let mut bare: Vec<f64> = bare_paired.iter().map(|(_, r)| *r).collect();
    bare.sort_by(f64::total_cmp);
    println!(
        "against the transport alone, no hand-off on either side (callback ping-pong p50 us, \
         ratio): {:?}; median {:.3}",
        bare_paired
            .iter()
            .map(|(f, r)| ((f * 10.0).round() / 10.0, (r * 1000.0).round() / 1000.0))
            .collect::<Vec<_>>(),
        bare[bare.len() / 2]
    );
    println!(
        "where a step goes, p50 per run, us (plant -> controller's callback, the law, \
         controller -> plant's callback, the plant's turn to its next state):"
    );
    for (i, b) in breakdowns.iter().enumerate() {
        println!(
            "  run {}: {:.1} + {:.1} + {:.1} + {:.1}",
            i + 1,
            b[0],
            b[1],
            b[2],
            b[3]
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// The p50 of each part of a step, us, from the plant's record: a state's
/// publication to the controller's receive callback (`state_receive_unix_ns`
/// in the command), the controller's residence, the command's publication
/// to the plant's receive callback (the command's entry in the record), and
/// from there to the next state's publication (the plant's wake-up, its
/// gate, its physics and its sample). All four are stamps of one wall clock
/// (both processes on this machine).
fn step_breakdown(plant_record: &std::path::Path) -> anyhow::Result<[f64; 4]> {
    use protocol::record::RecordReader;
    use protocol::Message;
    let file = std::fs::File::open(plant_record)?;
    let mut published = std::collections::HashMap::new();
    let mut parts: [Vec<u64>; 4] = Default::default();
    let mut last_command_entry = None;
    for entry in RecordReader::new(std::io::BufReader::new(file))? {
        let entry = entry?;
        match entry.message()? {
            Message::State(s) => {
                if let Some(t) = last_command_entry.take() {
                    parts[3].push(s.publish_unix_ns.saturating_sub(t));
                }
                published.insert(s.seq, s.publish_unix_ns);
            }
            Message::Command(c) => {
                if let Some(t) = published.get(&c.answers_state_seq) {
                    parts[0].push(c.state_receive_unix_ns.saturating_sub(*t));
                    parts[1].push(c.publish_unix_ns.saturating_sub(c.state_receive_unix_ns));
                    parts[2].push(entry.receive_time_ns.saturating_sub(c.publish_unix_ns));
                    last_command_entry = Some(entry.receive_time_ns);
                }
            }
            _ => {}
        }
    }
    Ok(parts.map(|mut v| {
        v.sort_unstable();
        v.get(v.len() / 2).copied().unwrap_or(0) as f64 * 1e-3
    }))
}
