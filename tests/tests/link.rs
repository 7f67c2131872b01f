//! The loop through a TCP link proxy (rtg_tests::proxy), in real time at
//! 100 Hz: the plant listens on TCP, the controller reaches it only
//! through the proxy. The proxy cuts the link (connections closed, new
//! ones refused) and restores it: the traffic really crosses the proxy
//! (a cut stops the loop), the plant's watchdog brings the trolleys to a
//! safe stop within k = 3 periods of the last command, the loop resumes
//! after the restore, and the plant's record accounts for every sample
//! (answered, or missed and counted). 100 ms and 1 s cuts run by default,
//! the 10 s one with `--ignored`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lab::distributed::{read_record, Children};
use protocol::StatusBits;
use rtg_tests::proxy::{LinkMode, LinkProxy};
use rtg_tests::site::terminate;

fn demo() -> &'static str {
    env!("CARGO_BIN_EXE_rtg-testbed")
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// What one cut did to the loop.
#[derive(Debug)]
struct CutOutcome {
    /// Periods from the last answered sample before the cut to the first
    /// sample in safe stop.
    reaction_periods: u64,
    /// From the restore to the first answered sample after it.
    resume: Duration,
    /// Samples in the record, answered, and missed as counted by the plant.
    samples: u64,
    answered: u64,
    missed: u64,
}

fn cut_the_link_for(cut: Duration, crane: u32) -> CutOutcome {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/ci-short.toml"),
    )
    .unwrap();
    // Long enough for the cut, the reconnection and a tail of control.
    let duration_s = 6.0 + cut.as_secs_f64() + 4.0;
    let scenario = dir.path().join("link.toml");
    std::fs::write(
        &scenario,
        text.replace("duration_s = 6.0", &format!("duration_s = {duration_s:.1}")),
    )
    .unwrap();
    let port = free_port();
    let record: PathBuf = dir.path().join("plant.rtgrun");
    let mut children = Children::default();
    let plant = Command::new(demo())
        .args([
            "plant-sim",
            "serve",
            "--realtime",
            "--crane",
            &crane.to_string(),
        ])
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(["--give-up-after-s", "60"])
        .arg("--scenario")
        .arg(&scenario)
        .arg("--record")
        .arg(&record)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let plant = children.push("plant-sim", plant);
    // The plant listens once its session is open; the proxy connects to it
    // for each client.
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "the plant never listened");
        children.check_running().unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let proxy = LinkProxy::start(([127, 0, 0, 1], port).into()).unwrap();
    let controller = Command::new(demo())
        .args(["controller", "--crane", &crane.to_string(), "--law", "irl"])
        .args(["--connect", &proxy.endpoint()])
        .arg("--config")
        .arg(&scenario)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let controller_pid = controller.id();
    let controller = children.push("controller", controller);

    // Let the loop run 3 s, then cut.
    let deadline = Instant::now() + Duration::from_secs(30);
    while proxy.forwarded() < 10_000 {
        assert!(Instant::now() < deadline, "no traffic through the proxy");
        children.check_running().unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_secs(3));
    proxy.set_mode(LinkMode::Cut);
    // A chunk already past the mode check when the cut came may still be
    // counted; what crosses after that is the cut failing.
    std::thread::sleep(Duration::from_millis(10));
    let before_cut = proxy.forwarded();
    std::thread::sleep(cut.saturating_sub(Duration::from_millis(10)));
    let during_cut = proxy.forwarded() - before_cut;
    let restored_unix_ns = protocol::unix_now_ns();
    proxy.set_mode(LinkMode::Up);
    let out = children
        .wait_output(plant, Duration::from_secs(120))
        .unwrap();
    terminate(controller_pid).unwrap();
    let _ = children.wait_output(controller, Duration::from_secs(20));
    let summary: plant_sim::service::ServeSummary = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(during_cut, 0, "bytes crossed a cut link");

    let (states, commands) = read_record(&record).unwrap();
    assert_eq!(states.len() as u64, summary.samples);
    let answered: std::collections::BTreeSet<u64> =
        commands.iter().map(|c| c.answers_state_seq).collect();
    let first_stop = states
        .iter()
        .find(|s| s.status.contains(StatusBits::SAFE_STOP))
        .expect("the cut brought the plant to a safe stop")
        .seq;
    let last_before = *answered
        .range(..first_stop)
        .next_back()
        .expect("commands before the cut");
    let first_after = states
        .iter()
        .find(|s| s.publish_unix_ns >= restored_unix_ns && answered.contains(&s.seq))
        .expect("the loop resumed after the restore");
    CutOutcome {
        reaction_periods: first_stop - last_before,
        resume: Duration::from_nanos(first_after.publish_unix_ns - restored_unix_ns),
        samples: summary.samples,
        answered: summary.commands_accepted,
        missed: summary.missed_deadlines,
    }
}

fn check(cut: Duration, crane: u32) {
    let o = cut_the_link_for(cut, crane);
    eprintln!("link cut for {cut:?}: {o:?}");
    // k = 3 periods without a command, then the safe stop's sample (the
    // watchdog acts at the end of the third period).
    assert!(o.reaction_periods <= 4, "{o:?}");
    // Every sample but the last is answered or counted as missed (a
    // command that came too late for its period is counted missed and may
    // still be accepted later, so the sum may exceed the samples).
    assert!(o.answered + o.missed >= o.samples - 1, "{o:?}");
    assert!(o.resume < Duration::from_secs(10), "{o:?}");
}

#[test]
fn a_link_cut_for_100_ms_stops_the_trolleys_safely_and_the_loop_resumes() {
    check(Duration::from_millis(100), 70_001);
}

#[test]
fn a_link_cut_for_1_s_stops_the_trolleys_safely_and_the_loop_resumes() {
    check(Duration::from_secs(1), 70_002);
}

#[test]
#[ignore = "20 s of wall time: ./test.sh runs it, or cargo test --test link -- --ignored"]
fn a_link_cut_for_10_s_stops_the_trolleys_safely_and_the_loop_resumes() {
    check(Duration::from_secs(10), 70_003);
}
