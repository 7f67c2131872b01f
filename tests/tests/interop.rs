//! The gateway against CANopen devices written independently of this
//! project (tests/python/independent_crane.py, on python canopen's
//! LocalNode: CiA 402 drives and CiA 406 position nodes written from the
//! standards), on our virtual bus over socketcand, in real time, with the
//! controller closing the loop on a synthetic twist. Two personalities
//! that CiA 301/402 allow and our emulator is not: read-only PDO mappings
//! that match the crane file with no software limits (0x607D), and
//! remappable ones with no RPDO timeout, no consumer heartbeat and the
//! heartbeat off by default. Against each: the bring-up within its budget,
//! the loop, a drive trip, a silent drive (with an acknowledge refused
//! while it is missing), a silent encoder, a reboot recovered by the
//! acknowledge, a dead controller (the watchdog holds) and a gateway that
//! stops (the drives stop by themselves where they can). And what a real
//! device does that a tidy one does not: a drive powered up outside the
//! travel, one that comes back from a reboot at another position, an
//! encoder back with its preset lost.

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::time::{Duration, Instant};

use lab::distributed::Children;
use plant_sim::vbus::VirtualBus;

fn demo() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rtg-testbed"));
    c.env("RUST_BACKTRACE", "0");
    c
}

/// The independent devices, driven through their standard input.
struct Devices {
    child: Child,
    stdin: ChildStdin,
    lines: std::sync::mpsc::Receiver<String>,
}

impl Devices {
    fn start(port: u16, personality: &str) -> Self {
        Devices::start_with(port, personality, &[])
    }

    /// With extra arguments (`--drive-start NODE:COUNTS`).
    fn start_with(port: u16, personality: &str, extra: &[&str]) -> Self {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/python/independent_crane.py");
        let mut child = Command::new(rtg_tests::external::python(&["can", "canopen"]))
            .args([
                script,
                "--port",
                &port.to_string(),
                "--personality",
                personality,
            ])
            .args(extra)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("python runs");
        let stdin = child.stdin.take().unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let devices = Devices {
            child,
            stdin,
            lines,
        };
        devices.expect_line("ready", Duration::from_secs(30));
        devices
    }

    fn expect_line(&self, prefix: &str, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) if line.starts_with(prefix) => return line,
                Ok(_) => {}
                Err(e) => panic!("the devices did not say {prefix:?}: {e}"),
            }
        }
    }

    fn command(&mut self, line: &str) {
        writeln!(self.stdin, "{line}").unwrap();
        self.expect_line(&format!("done {line}"), Duration::from_secs(5));
    }

    fn quit(mut self) -> Vec<serde_json::Value> {
        writeln!(self.stdin, "quit").unwrap();
        let mut nodes = Vec::new();
        while nodes.len() < 4 {
            let line = self.expect_line("{", Duration::from_secs(10));
            nodes.push(serde_json::from_str(&line).unwrap());
        }
        let _ = self.child.wait();
        nodes
    }
}

fn ctl(verb: &str, endpoint: &str) -> Result<String, String> {
    ctl_with(&[verb], endpoint)
}

/// `rtg-ctl` with a verb and its arguments.
fn ctl_with(verb: &[&str], endpoint: &str) -> Result<String, String> {
    let mut command = demo();
    command.arg("ctl").args(verb);
    command.args(["--crane", "1", "--connect", endpoint]);
    rtg_tests::emulated::console_output(command)
}

/// Polls `rtg-ctl status` until it contains `text`.
fn status_shows(endpoint: &str, text: &str, children: &mut Children) -> String {
    status_until(endpoint, children, text, |s| s.contains(text))
}

/// Polls `rtg-ctl status` until `shows` holds (`what` names it).
fn status_until(
    endpoint: &str,
    children: &mut Children,
    what: &str,
    shows: impl Fn(&str) -> bool,
) -> String {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        children.check_running().unwrap();
        if let Ok(s) = ctl("status", endpoint) {
            if shows(&s) {
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "status never showed {what:?}:\n{s}"
            );
        }
        assert!(Instant::now() < deadline, "no status showing {what:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The couple `rtg-ctl status` reports (its "couple at +0.0123 m").
fn couple_m(status: &str) -> Option<f64> {
    let after = status.split("couple at ").nth(1)?;
    after.split(" m").next()?.trim().parse().ok()
}

/// The gateway on full-size.toml and an LQR controller on paper-digital,
/// in real time on the virtual bus, the gateway running `periods`.
struct Chain {
    children: Children,
    /// The gateway's Zenoh endpoint (its Unix socket).
    endpoint: String,
    gateway: usize,
    controller: usize,
}

impl Chain {
    fn start(dir: &std::path::Path, bus: &VirtualBus, periods: u32) -> Self {
        let can = lab::presets::Source::resolve(lab::presets::Kind::CanFile, "full-size")
            .unwrap()
            .to_file(dir)
            .unwrap();
        let scenario = lab::presets::Source::resolve(lab::presets::Kind::Scenario, "paper-digital")
            .unwrap()
            .to_file(dir)
            .unwrap();
        let socket = dir.join("gateway.sock");
        let endpoint = format!("unixsock-stream/{}", socket.display());
        let mut children = Children::default();
        let gateway = demo()
            .args(["gateway", "run", "--config"])
            .arg(&can)
            .args(["--bus", &format!("socketcand://{}/can0", bus.addr())])
            .args(["--periods", &periods.to_string(), "--listen", &endpoint])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let gateway = children.push("gateway", gateway);
        let deadline = Instant::now() + Duration::from_secs(20);
        while !socket.exists() {
            children.check_running().unwrap();
            assert!(Instant::now() < deadline, "no gateway socket");
            std::thread::sleep(Duration::from_millis(5));
        }
        let controller = demo()
            .args(["controller", "--config"])
            .arg(&scenario)
            .args(["--law", "lqr", "--crane", "1", "--connect", &endpoint])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let controller = children.push("controller", controller);
        Chain {
            children,
            endpoint,
            gateway,
            controller,
        }
    }
}

/// One personality at a time: each runs four Python devices, a gateway and
/// a controller in real time, and two at once on two cores would starve
/// the devices' answers to SYNC.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn the_gateway_runs_independent_devices(personality: &str, warning: &str, after_the_gateway: &str) {
    let _alone = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let bus = VirtualBus::start("127.0.0.1:0", "can0", 500_000).unwrap();
    let mut devices = Devices::start(bus.addr().port(), personality);
    let Chain {
        mut children,
        endpoint,
        gateway,
        controller,
    } = Chain::start(dir.path(), &bus, 2000);

    // Bring-up, and what the drive lacks said in the status.
    let running = status_shows(&endpoint, "(Running)", &mut children);
    assert!(running.contains(warning), "{running}");

    // A drive trips: latched, and the acknowledge brings it back.
    devices.command("fault 3");
    status_shows(&endpoint, "FAULT Drive node 3", &mut children);
    let ack = ctl("ack", &endpoint).unwrap_or_else(|e| panic!("ack after a trip: {e}"));
    assert!(
        ack.contains("node   3 Drive    ok    OperationEnabled"),
        "{ack}"
    );

    // A drive falls silent: lost; an acknowledge is refused while it is
    // missing, and taken once it is back.
    devices.command("silence 3");
    status_shows(&endpoint, "NodeLost", &mut children);
    let refused = ctl("ack", &endpoint).unwrap_err();
    assert!(
        refused.contains("Drive node 3 is still missing"),
        "{refused}"
    );
    devices.command("restore 3");
    std::thread::sleep(Duration::from_millis(200));
    ctl("ack", &endpoint).unwrap_or_else(|e| panic!("ack after the return: {e}"));

    // The encoder falls silent and comes back.
    devices.command("silence 5");
    status_shows(&endpoint, "EncoderSilent", &mut children);
    devices.command("restore 5");
    std::thread::sleep(Duration::from_millis(200));
    ctl("ack", &endpoint).unwrap_or_else(|e| panic!("ack after the encoder: {e}"));

    // A drive reboots (defaults restored): latched as such; the acknowledge
    // configures and starts it again, and the drives come back.
    devices.command("reboot 3");
    status_shows(&endpoint, "NodeRebooted", &mut children);
    let ack = ctl("ack", &endpoint).unwrap_or_else(|e| panic!("ack after the reboot: {e}"));
    assert!(
        ack.contains("node   3 Drive    ok    OperationEnabled"),
        "{ack}"
    );
    assert!(ack.contains("no fault latched"), "{ack}");

    // The loop runs on (2 s at 100 Hz), then the controller dies: the
    // gateway's command watchdog trips and holds the trolleys (not
    // latched).
    std::thread::sleep(Duration::from_secs(2));
    children.kill(controller);

    // The gateway stops (its periods run out, as a dead gateway would):
    // drives with a consumer heartbeat or an RPDO timeout fault by
    // themselves; drives without either stay enabled, which is what the
    // start-up warning said.
    let out = children
        .wait_output(gateway, Duration::from_secs(60))
        .unwrap();
    let summary: gateway::service::GatewaySummary = serde_json::from_str(out.trim()).unwrap();
    std::thread::sleep(Duration::from_millis(400));
    let nodes = devices.quit();
    println!(
        "interop {personality}: bring-up per drive {:.1} / {:.1} ms; {} samples, {} commands accepted, {} acknowledges; faults {:?}",
        summary.bring_up_ms[0],
        summary.bring_up_ms[1],
        summary.edge.samples,
        summary.edge.commands_accepted,
        summary.acknowledges,
        summary.faults
    );
    assert!(
        summary.bring_up_ms.iter().all(|ms| *ms < 800.0),
        "bring-up within full-size's 800 ms budget: {:?}",
        summary.bring_up_ms
    );
    assert!(
        summary.edge.commands_accepted > 50,
        "the loop ran for the 2 s after the last acknowledge: {:?}",
        summary.edge
    );
    assert!(summary.edge.watchdog_trips >= 1, "{:?}", summary.edge);
    for n in nodes.iter().filter(|n| n["state"].is_string()) {
        assert_eq!(n["state"], after_the_gateway, "{n}");
    }
}

#[test]
#[ignore = "needs python-can and canopen (PyPI): ./test.sh sets it up"]
fn static_mappings_without_software_limits() {
    the_gateway_runs_independent_devices(
        "static",
        "WARNING node 2: no software position limits (0x607D)",
        "fault",
    );
}

#[test]
#[ignore = "needs python-can and canopen (PyPI): ./test.sh sets it up"]
fn remappable_without_rpdo_timeout_or_consumer_heartbeat() {
    the_gateway_runs_independent_devices(
        "minimal",
        "WARNING node 3: no RPDO timeout (0x1400:5)",
        "operation_enabled",
    );
}

/// A read-only mapping that differs from the crane file's is refused at
/// bring-up, naming the object and both mappings, and nothing is enabled:
/// the lab rig's file wants TPDO1 as position then statusword, the static
/// drives map statusword then position.
#[test]
#[ignore = "needs python-can and canopen (PyPI): ./test.sh sets it up"]
fn a_read_only_mapping_that_differs_is_refused_naming_both() {
    let _alone = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let bus = VirtualBus::start("127.0.0.1:0", "can0", 500_000).unwrap();
    let devices = Devices::start(bus.addr().port(), "static");
    let can = lab::presets::Source::resolve(lab::presets::Kind::CanFile, "lab-rig")
        .unwrap()
        .to_file(dir.path())
        .unwrap();
    let socket = dir.path().join("gateway.sock");
    let out = demo()
        .args(["gateway", "run", "--config"])
        .arg(&can)
        .args(["--bus", &format!("socketcand://{}/can0", bus.addr())])
        .args(["--periods", "10"])
        .args(["--listen", &format!("unixsock-stream/{}", socket.display())])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(
            "node 2: TPDO1 mapping 1A00 is read-only and maps [60410010, 60640020], but the crane file wants [60640020, 60410010]"
        ),
        "{stderr}"
    );
    for n in devices.quit().iter().filter(|n| n["state"].is_string()) {
        assert_eq!(n["state"], "switch_on_disabled", "nothing enabled: {n}");
    }
}

/// Issues 31 and 36 against devices written apart from this project: a
/// drive that powers up outside the travel (python canopen's default
/// position, 0 counts: -0.5 m on full-size.toml's +-0.4 m), one that loses
/// its position across a reboot, and a twist encoder back from a reboot
/// 1000 counts (5.5 deg) off. Nothing is enabled toward a stepped target:
/// the independent drives' own record of the largest step between their
/// targets and of the targets their 0x607D clamped says so.
#[test]
#[ignore = "needs python-can and canopen (PyPI): ./test.sh sets it up"]
fn drives_powered_up_anywhere_a_lost_position_and_a_shifted_encoder() {
    let _alone = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let bus = VirtualBus::start("127.0.0.1:0", "can0", 500_000).unwrap();
    // The container at rest under control (issue 36's case): the twist
    // encoder reads zero until it reboots.
    let mut devices = Devices::start_with(
        bus.addr().port(),
        "minimal",
        &["--drive-start", "2:0", "--twist-deg", "0"],
    );
    let Chain {
        mut children,
        endpoint,
        gateway,
        ..
    } = Chain::start(dir.path(), &bus, 12_000);

    // Drive 2 stands outside: not enabled, named; the acknowledge refused.
    let outside = status_shows(&endpoint, "OutsideTravel", &mut children);
    assert!(
        outside.contains("drive node 2 stands at -0.500 m (0 counts), outside the travel ±0.400 m"),
        "{outside}"
    );
    let refused = ctl("ack", &endpoint).unwrap_err();
    assert!(
        refused.contains("rtg-ctl bring-inside --node 2"),
        "{refused}"
    );
    // Brought inside, alone, at the jog's speed; then the couple.
    let inside = ctl_with(&["bring-inside", "--node", "2"], &endpoint)
        .unwrap_or_else(|e| panic!("bring-inside: {e}"));
    assert!(inside.contains("no fault latched"), "{inside}");

    // Drive 3 reboots and comes back at 0: its position lost, latched
    // after the acknowledge that configures it again, and a plain
    // acknowledge refused.
    devices.command("reboot-lose 3");
    status_shows(&endpoint, "NodeRebooted", &mut children);
    let lost = ctl("ack", &endpoint).unwrap_err();
    assert!(lost.contains("PositionLost"), "{lost}");
    assert!(
        lost.contains("drive node 3 came back from its reboot at -0.5000 m"),
        "{lost}"
    );
    let refused = ctl("ack", &endpoint).unwrap_err();
    assert!(refused.contains("rtg-ctl confirm --node 3"), "{refused}");
    // Confirmed: now it stands outside the travel, so its enable is refused
    // there, and it is brought in.
    let confirmed = ctl_with(&["confirm", "--node", "3"], &endpoint).unwrap_err();
    assert!(confirmed.contains("OutsideTravel"), "{confirmed}");
    ctl_with(&["bring-inside", "--node", "3"], &endpoint)
        .unwrap_or_else(|e| panic!("bring-inside 3: {e}"));

    // The encoder reboots and comes back 1000 counts off: latched once it
    // is back, no command taken on it, cleared only by a confirmation.
    std::thread::sleep(Duration::from_secs(1));
    devices.command("reboot-shift 5 1000");
    status_shows(&endpoint, "NodeRebooted", &mut children);
    let jumped = ctl("ack", &endpoint).unwrap_err();
    assert!(jumped.contains("SensorJump"), "{jumped}");
    assert!(
        jumped.contains("encoder node 5 came back after"),
        "{jumped}"
    );
    ctl_with(&["confirm", "--node", "5"], &endpoint).unwrap_or_else(|e| panic!("confirm 5: {e}"));
    // The loop runs again: the couple moves under no latched fault (the
    // controller answers the 5.5 deg the encoder now reads). These devices
    // have no physics, so the encoder's count stays put under the skew and
    // the gateway's frozen-encoder rule latches EncoderSilent after
    // `encoder_freeze_periods`, as the faults below show: the commands
    // accepted are about that many, whatever the run's length, so the
    // gateway is stopped (as systemd stops it) once the couple was seen
    // moving, and its periods are only the test's bound.
    let moving = status_until(
        &endpoint,
        &mut children,
        "the couple moving, no fault latched",
        |s| s.contains("no fault latched") && couple_m(s).is_some_and(|m| m.abs() > 1e-4),
    );
    println!("after the last confirmation: {moving}");
    std::thread::sleep(Duration::from_secs(1));
    rtg_tests::site::terminate(children.pid(gateway)).unwrap();

    let out = children
        .wait_output(gateway, Duration::from_secs(90))
        .unwrap();
    let summary: gateway::service::GatewaySummary = serde_json::from_str(out.trim()).unwrap();
    let nodes = devices.quit();
    println!(
        "independent drives powered up anywhere: {} samples, {} commands accepted, {} acknowledges; faults {:?}; drives {:?}",
        summary.edge.samples,
        summary.edge.commands_accepted,
        summary.acknowledges,
        summary.faults,
        nodes
            .iter()
            .filter(|n| n["state"].is_string())
            .map(|n| (n["node"].clone(), n["largest_step"].clone(), n["clamped"].clone()))
            .collect::<Vec<_>>()
    );
    assert!(summary.edge.commands_accepted > 50, "{:?}", summary.edge);
    for n in nodes.iter().filter(|n| n["state"].is_string()) {
        // Full size: 1 m/s at 10 ms and 100 000 counts per metre.
        assert!(
            n["largest_step"].as_i64().unwrap() <= 1000,
            "a target stepped: {n}"
        );
        assert_eq!(n["clamped"], 0, "a target outside the drive's limits: {n}");
    }
}
