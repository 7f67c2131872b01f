//! The real kernel's CAN stack (issue 20): the HIL chain on Linux's own
//! SocketCAN, in a virtual machine with Debian's kernel (tests/vm/run.sh;
//! this machine's kernel has no CAN), checked against the socketcand run
//! of the same scenario and against can-utils, which we did not write.
//!
//! Every process of the guest's run (the emulated crane on vcan0, the
//! gateway's SocketCAN backend, the controller, candump) runs in the
//! guest; the host compares.

use std::path::{Path, PathBuf};
use std::process::Command;

use protocol::StateSample;

/// One VM at a time: two under software emulation on 2 cores stalled the
/// guests past the drives' timeouts.
static ONE_VM: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The full-size CAN file with `changes` to its `[gateway]` keys, written
/// into `dir`.
fn can_file(dir: &Path, changes: &[(&str, &str)]) -> PathBuf {
    let text = std::fs::read_to_string(root().join("deploy/can/full-size.toml")).unwrap();
    let mut out = text.clone();
    for (key, value) in changes {
        let line = text
            .lines()
            .find(|l| l.starts_with(&format!("{key} =")))
            .unwrap_or_else(|| panic!("{key} in full-size.toml"));
        out = out.replace(line, &format!("{key} = {value}"));
    }
    let path = dir.join("crane.toml");
    std::fs::write(&path, out).unwrap();
    path
}

/// The drives' and the gateway's wall-clock timeouts, five times the
/// shipped ones: under software emulation a guest can stall for more than
/// the shipped 100 ms, and a lockstep run must not trip on it (the
/// samples do not depend on them while nothing trips).
const PATIENT: [(&str, &str); 6] = [
    ("heartbeat_ms", "100"),
    ("node_heartbeat_ms", "100"),
    ("node_loss_ms", "500"),
    ("drive_consumer_heartbeat_ms", "500"),
    ("drive_rpdo_timeout_ms", "500"),
    ("sdo_timeout_ms", "1000"),
];

/// The lockstep chain's: more patient still (as the units test's crane,
/// tests/vm/units.sh). On a slow host the guest's lockstep periods took
/// 0.55-0.75 s of wall time (a CI run's bus log): past PATIENT's 500 ms,
/// both drives raised EMCY 0x8250 (RPDO timeout) at the third SYNC, and
/// the run differed from the host's from its third sample. The samples do
/// not depend on these while nothing trips.
const LOCKSTEP_PATIENT: [(&str, &str); 7] = [
    ("heartbeat_ms", "100"),
    ("node_heartbeat_ms", "100"),
    ("node_loss_ms", "3000"),
    ("drive_consumer_heartbeat_ms", "3000"),
    ("drive_rpdo_timeout_ms", "3000"),
    ("sdo_timeout_ms", "3000"),
    ("bring_up_budget_ms", "4000"),
];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Runs `script` (bash) in the VM with `dir` writable; its output and
/// whether it succeeded. A machine without the VM's packages fails the
/// test naming them (tests/vm/run.sh exits 3).
fn in_vm(dir: &Path, timeout_s: u32, script: &str) -> (bool, String) {
    let out = Command::new(root().join("tests/vm/run.sh"))
        .args(["--timeout", &timeout_s.to_string(), "--rwdir"])
        .arg(dir)
        .args(["--", "bash", "-c", script])
        .output()
        .expect("running tests/vm/run.sh");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert_ne!(out.status.code(), Some(3), "{text}");
    (out.status.success(), text)
}

/// The states and commands of a gateway record, wall times zeroed.
fn samples(record: &Path) -> (Vec<StateSample>, Vec<(u64, u64)>) {
    let (states, commands) = lab::distributed::read_record(record)
        .unwrap_or_else(|e| panic!("{}: {e:#}", record.display()));
    let states = states
        .into_iter()
        .map(|s| StateSample {
            publish_unix_ns: 0,
            ..s
        })
        .collect();
    let commands = commands
        .into_iter()
        .map(|c| (c.answers_state_seq, c.skew_displacement_m.to_bits()))
        .collect();
    (states, commands)
}

/// Lockstep on paper-digital (a short run: software emulation is slow;
/// the full-size CAN file with patient timeouts, [`LOCKSTEP_PATIENT`]), through the
/// gateway's SocketCAN backend and the emulated crane on the
/// guest's vcan0: the same state samples (every field: seq, sample time,
/// twist angle and rate, rope length, both skew positions, status) and the
/// same commands, bit for bit, as through socketcand on the host. can-utils'
/// `candump -l` records the bus independently, without direction marks;
/// `rtg-gateway replay` of that log with the gateway's record reproduces
/// every sample exactly; and can-utils' `canplayer` plays our log back
/// onto vcan0, frame for frame in order.
#[test]
#[ignore = "needs qemu, Debian's kernel, can-utils and virtme-ng: ./test.sh sets it up"]
fn the_hil_chain_over_the_kernels_vcan0_equals_the_socketcand_run() {
    let _one = ONE_VM.lock().unwrap_or_else(|e| e.into_inner());
    let dir = root().join(format!("target/vm/hil-vcan0-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(root().join("scenarios/paper-digital.toml")).unwrap();
    let scenario = dir.join("short.toml");
    std::fs::write(
        &scenario,
        text.replace("duration_s = 45.0", "duration_s = 1.0"),
    )
    .unwrap();
    let demo = env!("CARGO_BIN_EXE_rtg-testbed");
    let can = can_file(&dir, &LOCKSTEP_PATIENT);
    let args = |keep: &Path| {
        format!(
            "{demo} --scenario {} --hil {} --controller irl --deadline-ms 30000 --keep {}",
            scenario.display(),
            can.display(),
            keep.display()
        )
    };

    // The host: socketcand.
    let host = dir.join("host");
    let out = Command::new("bash")
        .args(["-c", &args(&host)])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // The guest: vcan0, candump beside it. The chain's work directory is
    // the guest's own /tmp (a Unix socket does not live on the shared
    // folder), copied out at the end.
    let guest_script = format!(
        "set -e; cd {dir}; candump -l vcan0 & candump=$!; sleep 0.5; \
         {run} --can-interface vcan0 || {{ kill $candump; cp -r /tmp/guest {dir}/guest 2>/dev/null; exit 1; }}; \
         sleep 0.2; kill -INT $candump; wait $candump || true; \
         mv candump-*.log {dir}/candump.log; cp -r /tmp/guest {dir}/guest; \
         candump -L vcan0 > {dir}/played.log & listener=$!; sleep 0.5; \
         canplayer -g 2 -I {dir}/guest/hil-irl/bus.log; sleep 1; kill -INT $listener; wait $listener || true",
        dir = dir.display(),
        run = args(Path::new("/tmp/guest")),
    );
    let (ok, output) = in_vm(&dir, 600, &guest_script);
    assert!(ok, "the guest's run failed:\n{output}");
    eprintln!("{output}");

    let (host_states, host_commands) = samples(&host.join("hil-irl/gateway.rtgrun"));
    let guest_record = dir.join("guest/hil-irl/gateway.rtgrun");
    let (guest_states, guest_commands) = samples(&guest_record);
    assert_eq!(host_states.len(), 101, "every sample of the 1 s run");
    let first_difference = guest_states
        .iter()
        .zip(&host_states)
        .position(|(g, h)| g != h);
    assert_eq!(
        (guest_states.len(), first_difference),
        (host_states.len(), None),
        "the same samples on vcan0; the first that differs, guest then host: {:?}",
        first_difference.map(|i| (guest_states[i], host_states[i]))
    );
    assert_eq!(guest_commands, host_commands, "the same commands on vcan0");

    // candump's log, replayed through the gateway's cycle.
    let config =
        gateway::config::GatewayConfig::from_toml_str(&std::fs::read_to_string(&can).unwrap())
            .unwrap();
    let open = |p: PathBuf| {
        std::io::BufReader::new(
            std::fs::File::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
        )
    };
    let replayed =
        gateway::replay::replay(&config, open(dir.join("candump.log")), open(guest_record))
            .unwrap();
    assert!(replayed.summary.exact(), "{:?}", replayed.summary);
    assert_eq!(replayed.summary.identical, 101, "{:?}", replayed.summary);

    // can-utils' canplayer plays the gateway's own log (its R/T marks
    // included) back onto vcan0, 2 ms apart (as fast as it can, the
    // listener's socket overflows under emulation and drops frames), and
    // a listener sees its frames in order.
    let frames_of = |path: PathBuf| -> Vec<protocol::can::CanFrame> {
        std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| {
                protocol::can::candump::LogLine::parse(l)
                    .unwrap_or_else(|e| panic!("{l}: {e}"))
                    .frame
            })
            .collect()
    };
    let ours = frames_of(dir.join("guest/hil-irl/bus.log"));
    let played = frames_of(dir.join("played.log"));
    // At least a SYNC, two RPDOs and three TPDOs (two drives, the encoder)
    // per period of the 101; how many heartbeats and SDO frames come on
    // top depends on the guest's timing (957 and over 1000 both seen).
    assert!(ours.len() >= 6 * 101, "{}", ours.len());
    assert_eq!(played, ours, "canplayer's frames, as a listener saw them");
    let _ = std::fs::remove_dir_all(&dir);
}

/// What a real bus does to a sender, on the kernel's stack: a transmit
/// queue that refuses frames (ENOBUFS). The master's side and the devices'
/// are the two ends of a vxcan pair (a real bus's nodes each have their
/// own controller and queue), and netem on the master's end makes its
/// queue refuse a burst (vxcan has no queue of its own: `tc qdisc add dev
/// vxcan0 root netem delay 20ms limit 1`, one frame in flight at a time;
/// ../shared/notes). It killed `rtg-ctl scan` ("No buffer space
/// available") and would have killed the gateway. Now: the scan paces itself and finds every node; the running
/// gateway drops and counts the refused frames, latches TransmitFailed
/// after the node loss time, refuses an acknowledge while frames still do
/// not go out, clears on the acknowledge once they do, and runs to its
/// last period. An error frame saying bus-off, written on the devices'
/// end, latches BusOff and is named in the status.
#[test]
#[ignore = "needs qemu, Debian's kernel, can-utils and virtme-ng: ./test.sh sets it up"]
fn a_full_transmit_queue_is_paced_latched_and_acknowledged_not_fatal() {
    let _one = ONE_VM.lock().unwrap_or_else(|e| e.into_inner());
    let dir = root().join(format!("target/vm/txqueue-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let demo = env!("CARGO_BIN_EXE_rtg-testbed");
    let scenario = root().join("scenarios/paper-digital.toml");
    // The full-size crane at a twentieth of its rates: the real-time
    // gateway under software emulation, with rtg-ctl's processes beside it
    // on one CPU, cannot keep a 10 ms period (its TPDOs arrive after their
    // window and every node reads as lost).
    let mut slow = PATIENT.to_vec();
    slow.extend([("period_ms", "50.0"), ("bring_up_budget_ms", "4000")]);
    let can = can_file(&dir, &slow);
    let zenoh = "--connect unixsock-stream//tmp/w/gw.sock";
    // The gateway runs up to 120 s, stopped by SIGTERM (its summary
    // written) once the last status is read, and each status waits up to
    // 20 s: under
    // emulation the acknowledges below were retried for tens of seconds
    // and a 60 s gateway had ended before the last checks (three runs in a
    // row at the end of a session; it passed in the clean-clone runs before).
    // Once the queue is freed, the acknowledge is tried as an operator
    // would: again after a refusal. Under emulation on a loaded host the
    // first one, 3 s after the queue was freed, was refused once ("still
    // refuses the gateway's frames"); what is asserted is that one is
    // taken and clears TransmitFailed.
    let script = format!(
        r#"set -u; D={dir}; mkdir -p /tmp/w
modprobe vxcan; ip link add vxcan0 type vxcan peer name vxcan1
ip link set up vxcan0; ip link set up vxcan1
full() {{ tc qdisc add dev vxcan0 root netem delay $1 limit 1; }}
free() {{ tc qdisc del dev vxcan0 root; }}
{demo} plant-sim serve-can --scenario {scenario} --can-config {can} --can-interface vxcan1 > $D/crane.json 2> $D/crane.err &
crane=$!
for i in $(seq 100); do grep -q "emulated crane on" $D/crane.err && break; sleep 0.2; done
full 20ms
{demo} ctl scan --bus socketcan://vxcan0 --timeout-ms 5000 > $D/scan.txt 2>&1; echo "rc $?" >> $D/scan.txt
free
{demo} gateway run --config {can} --bus socketcan://vxcan0 --periods 2400 --listen unixsock-stream//tmp/w/gw.sock > $D/gateway.json 2> $D/gateway.err &
gateway=$!
for i in $(seq 120); do {demo} ctl status --crane 1 {zenoh} 2>/dev/null | grep -q Running && break; sleep 0.5; done
{demo} ctl status --crane 1 --timeout-s 20 {zenoh} > $D/status-before.txt 2>&1
full 100ms; sleep 3
{demo} ctl status --crane 1 --timeout-s 20 {zenoh} > $D/status-failing.txt 2>&1
{demo} ctl ack --crane 1 {zenoh} > $D/ack-refused.txt 2>&1
free; sleep 3
for i in $(seq 10); do {demo} ctl ack --crane 1 --timeout-s 20 {zenoh} > $D/ack.txt 2>&1 && break; cat $D/ack.txt >> $D/ack-retried.txt; sleep 2; done
{demo} ctl status --crane 1 --timeout-s 20 {zenoh} > $D/status-after.txt 2>&1
/usr/bin/python3 -c "import socket, struct; s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW); s.bind(('vxcan1',)); s.send(struct.pack('=IB3x8s', 0x20000040, 8, bytes(8)))"
sleep 1
{demo} ctl status --crane 1 --timeout-s 20 {zenoh} > $D/status-busoff.txt 2>&1
kill -TERM $gateway; wait $gateway; echo "gateway rc $?" > $D/gateway.rc
kill $crane; wait $crane
exit 0"#,
        dir = dir.display(),
        scenario = scenario.display(),
        can = can.display(),
    );
    let (ok, output) = in_vm(&dir, 600, &script);
    assert!(ok, "{output}");
    let read = |name: &str| {
        std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}\n{output}"))
    };
    let scan = read("scan.txt");
    assert!(scan.contains("rc 0"), "{scan}");
    for node in ["node   2", "node   3", "node   5", "node   6"] {
        assert!(scan.contains(node), "{node} missing from the scan:\n{scan}");
    }
    let before = read("status-before.txt");
    assert!(before.contains("(Running)"), "{before}");
    let failing = read("status-failing.txt");
    assert!(failing.contains("TransmitFailed"), "{failing}");
    let refused = read("ack-refused.txt");
    assert!(refused.contains("transmit queue full"), "{refused}");
    let after = read("status-after.txt");
    assert!(!after.contains("TransmitFailed"), "{after}");
    // An error frame saying bus-off (vcan and vxcan pass error frames
    // written to them): latched, and named in the status.
    let bus_off = read("status-busoff.txt");
    assert!(
        bus_off.contains("BusOff") && bus_off.contains("bus off"),
        "{bus_off}"
    );
    assert_eq!(
        read("gateway.rc").trim(),
        "gateway rc 0",
        "{}",
        read("gateway.err")
    );
    let summary: gateway::service::GatewaySummary =
        serde_json::from_str(read("gateway.json").trim()).unwrap();
    assert!(summary.frames_refused_by_interface > 0, "{summary:?}");
    assert!(
        summary.faults.iter().any(|f| f.contains("TransmitFailed")),
        "{:?}",
        summary.faults
    );
    let _ = std::fs::remove_dir_all(&dir);
}
