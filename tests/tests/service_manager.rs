//! The services under a service manager, without one: systemd is not PID 1
//! on these machines, so the units are checked with `systemd-analyze
//! verify`, and the watchdog with a fake NOTIFY_SOCKET, a datagram socket
//! of the test's that receives what the service tells systemd. The
//! watchdog must be fed while the control loop runs and must stop being
//! fed when the loop hangs (a hidden fault-injection flag makes it hang).

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lab::distributed::Children;

fn demo() -> &'static str {
    env!("CARGO_BIN_EXE_rtg-testbed")
}

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// The watchdog period the services are given: a kick every 250 ms.
const WATCHDOG_USEC: u64 = 500_000;

/// The test's side of NOTIFY_SOCKET: what a service tells systemd, each
/// message with when it arrived (a thread reads the socket all along).
struct FakeServiceManager {
    path: PathBuf,
    received: Arc<Mutex<Vec<(Instant, String)>>>,
}

impl FakeServiceManager {
    fn bind(dir: &Path) -> Self {
        let path = dir.join("notify.sock");
        let socket = UnixDatagram::bind(&path).unwrap();
        let received = Arc::new(Mutex::new(Vec::new()));
        let into = received.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = socket.recv(&mut buf) {
                let text = String::from_utf8_lossy(&buf[..n]).into_owned();
                into.lock().unwrap().push((Instant::now(), text));
            }
        });
        FakeServiceManager { path, received }
    }

    /// The environment systemd gives a `Type=notify` service with
    /// `WatchdogSec=`.
    fn environment(&self, command: &mut Command) {
        command
            .env("NOTIFY_SOCKET", &self.path)
            .env("WATCHDOG_USEC", WATCHDOG_USEC.to_string());
    }

    fn times_of(&self, line: &str) -> Vec<Instant> {
        self.received
            .lock()
            .unwrap()
            .iter()
            .filter(|(_, m)| m.lines().any(|l| l == line))
            .map(|(t, _)| *t)
            .collect()
    }
}

/// The service said READY=1, then kicked the watchdog at its rate while
/// the loop ran (never a whole watchdog period without a kick), and
/// stopped within `stall` (how long the service waits before it calls a
/// loop hung) of the hang, for good.
fn assert_fed_then_starved(sm: &FakeServiceManager, hung: Instant, stall: Duration, what: &str) {
    let ready = *sm
        .times_of("READY=1")
        .first()
        .unwrap_or_else(|| panic!("{what}: no READY=1"));
    let kicks = sm.times_of("WATCHDOG=1");
    let before: Vec<_> = kicks.iter().filter(|t| **t < hung).copied().collect();
    assert!(
        before.len() >= 5,
        "{what}: {} kicks while the loop ran",
        before.len()
    );
    assert!(before[0] >= ready, "{what}: kicked before READY=1");
    let period = Duration::from_micros(WATCHDOG_USEC);
    let worst = before
        .windows(2)
        .map(|w| w[1] - w[0])
        .max()
        .unwrap_or_default();
    assert!(
        worst < period,
        "{what}: {worst:?} without a kick while the loop ran (the watchdog period is {period:?})"
    );
    let last = *kicks.last().unwrap();
    let after = last.saturating_duration_since(hung);
    assert!(
        after <= stall + period / 2,
        "{what}: still kicked {after:?} after the loop hung"
    );
    eprintln!(
        "{what}: {} kicks while running (longest gap {worst:?}); the last one {after:?} after the hang",
        before.len()
    );
}

#[test]
fn the_controller_feeds_the_watchdog_from_its_loop_and_starves_it_when_the_loop_hangs() {
    let dir = tempfile::tempdir().unwrap();
    let sm = FakeServiceManager::bind(dir.path());
    let scenario = root().join("scenarios/ci-short.toml");
    let endpoint = format!(
        "unixsock-stream/{}",
        dir.path().join("plant.sock").display()
    );
    let mut children = Children::default();
    let plant = Command::new(demo())
        .args(["plant-sim", "serve", "--crane", "61", "--realtime"])
        .arg("--scenario")
        .arg(&scenario)
        .args(["--listen", &endpoint])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    children.push("plant-sim", plant);
    // The plant's socket before the controller connects to it.
    let sock = dir.path().join("plant.sock");
    let deadline = Instant::now() + Duration::from_secs(20);
    while !sock.exists() {
        assert!(Instant::now() < deadline, "the plant did not listen");
        children.check_running().unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut controller = Command::new(demo());
    controller
        .args(["controller", "--crane", "61", "--law", "lqr"])
        .arg("--config")
        .arg(&scenario)
        .args(["--connect", &endpoint])
        // 3 s of the loop at 100 Hz, then the control thread hangs.
        .args(["--inject-loop-hang-after", "300"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    sm.environment(&mut controller);
    let controller = children.push("controller", controller.spawn().unwrap());
    children
        .wait_for_stderr_line(controller, "loop hangs here", Duration::from_secs(30))
        .unwrap();
    let hung = Instant::now();
    std::thread::sleep(Duration::from_secs(3));
    children.check_running().unwrap();
    assert_fed_then_starved(&sm, hung, Duration::from_secs(1), "controller");
    assert!(
        children
            .stderr_of(controller)
            .contains("systemd watchdog is no longer fed"),
        "the controller did not say why it stopped feeding"
    );
}

#[test]
fn the_gateway_feeds_the_watchdog_from_its_loop_and_starves_it_when_the_loop_hangs() {
    let dir = tempfile::tempdir().unwrap();
    let sm = FakeServiceManager::bind(dir.path());
    let mut children = Children::default();
    let crane = Command::new(demo())
        .args(["plant-sim", "serve-can", "--listen", "127.0.0.1:0"])
        .arg("--scenario")
        .arg(root().join("scenarios/ci-short.toml"))
        .arg("--can-config")
        .arg(root().join("deploy/can/full-size.toml"))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let crane = children.push("plant-sim serve-can", crane);
    let url = children
        .wait_for_stderr_line(crane, "emulated crane on ", Duration::from_secs(20))
        .unwrap();
    // Real time, no controller: the gateway's own safety holds the trolleys
    // at zero skew, and its loop runs on the SYNC clock.
    let mut gateway = Command::new(demo());
    gateway
        .args(["gateway", "run", "--crane", "1"])
        .arg("--config")
        .arg(root().join("deploy/can/full-size.toml"))
        .args(["--bus", url.trim()])
        // 3 s of the loop at 100 Hz, then it hangs.
        .args(["--inject-loop-hang-at", "300"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    sm.environment(&mut gateway);
    let gateway = children.push("gateway", gateway.spawn().unwrap());
    children
        .wait_for_stderr_line(gateway, "loop hangs here", Duration::from_secs(30))
        .unwrap();
    let hung = Instant::now();
    std::thread::sleep(Duration::from_secs(2));
    children.check_running().unwrap();
    // The gateway's loop feeds the watchdog itself: nothing after the hang
    // but what was in flight.
    assert_fed_then_starved(&sm, hung, Duration::ZERO, "gateway");
    let status = sm.received.lock().unwrap().clone();
    assert!(
        status
            .iter()
            .any(|(_, m)| m.contains("STATUS=crane 1: running")),
        "the gateway's status line: {status:?}"
    );
}

/// The shipped units, as `systemd-analyze verify` sees them once
/// installed: its binaries in place (here, links to the test's binary under
/// the installed names), every instance a crane id. A warning is a failure
/// (verify exits 0 on an unknown key, and says so on stderr); a broken
/// unit shows the check can fail.
#[test]
#[ignore = "needs systemd-analyze (Debian's systemd): ./test.sh sets it up"]
fn the_units_pass_systemd_analyze_verify() {
    let dir = tempfile::tempdir().unwrap();
    let bin = dir.path().join("bin");
    std::fs::create_dir(&bin).unwrap();
    for name in [
        "rtg-router",
        "rtg-gateway",
        "rtg-controller",
        "rtg-plant-sim",
    ] {
        std::os::unix::fs::symlink(demo(), bin.join(name)).unwrap();
    }
    let units = root().join("deploy/systemd");
    let mut instances = Vec::new();
    for entry in std::fs::read_dir(&units).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_str().unwrap().to_owned();
        let text = std::fs::read_to_string(&path).unwrap();
        let installed = text.replace("/usr/local/bin/", &format!("{}/", bin.display()));
        std::fs::write(dir.path().join(&name), installed).unwrap();
        instances.push(dir.path().join(name.replace("@.", "@41.")));
    }
    assert_eq!(instances.len(), 4, "router, gateway, controller, plant-sim");
    let verify = |units: &[PathBuf]| {
        Command::new(rtg_tests::external::program("systemd-analyze", "systemd"))
            .arg("verify")
            .args(units)
            .output()
            .expect("systemd-analyze runs")
    };
    let out = verify(&instances);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && stderr.trim().is_empty(), "{stderr}");

    let broken = dir.path().join("broken.service");
    let text = std::fs::read_to_string(dir.path().join("rtg-router.service")).unwrap();
    std::fs::write(&broken, text.replace("WatchdogSec=", "WatchdogSecs=")).unwrap();
    let out = verify(&[broken]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("WatchdogSecs"),
        "a misspelt key passed unnoticed"
    );
}
