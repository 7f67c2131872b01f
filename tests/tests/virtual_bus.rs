//! plant-sim's virtual CAN bus through the gateway's socketcand client, and
//! joined by an independent client, python-can's `socketcand` interface.

use std::time::Duration;

use gateway::bus::socketcand::SocketcandBus;
use gateway::bus::CanBus;
use plant_sim::vbus::timing::wire_bits;
use plant_sim::vbus::VirtualBus;
use protocol::can::CanFrame;

/// Readiness: `n` boot-up messages have been on the bus (a node ignores
/// SDO before it boots, as a real one does).
fn wait_for_boot(bus: &VirtualBus, n: u64) {
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while bus.stats().frames < n {
        assert!(
            std::time::Instant::now() < deadline,
            "the nodes never booted"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The lab rig's scenario and its crane CAN file.
fn lab_rig() -> (
    plant_sim::PlantScenario,
    plant_sim::devices::crane::CraneBusConfig,
) {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let scenario = plant_sim::PlantScenario::from_toml_str(
        &std::fs::read_to_string(format!("{root}/scenarios/lab-rig.toml")).unwrap(),
    )
    .unwrap();
    let config = plant_sim::devices::crane::CraneBusConfig::from_crane_file(
        &std::fs::read_to_string(format!("{root}/deploy/can/lab-rig.toml")).unwrap(),
    )
    .unwrap();
    (scenario, config)
}

fn client(bus: &VirtualBus) -> SocketcandBus {
    SocketcandBus::connect(bus.addr(), "can0", Duration::from_secs(5)).unwrap()
}

#[test]
fn frames_reach_the_others_in_arbitration_order_at_the_bitrate() {
    let bus = VirtualBus::start("127.0.0.1:0", "can0", 500_000).unwrap();
    let mut a = client(&bus);
    let mut b = client(&bus);
    let mut c = client(&bus);
    assert_eq!(
        bus.stats().raw_clients,
        3,
        "connect returns after rawmode is answered"
    );
    let heartbeat = CanFrame::new(0x701, &[0x05]).unwrap();
    let tpdo = CanFrame::new(0x181, &[0x27, 0x02, 0xa0, 0x86, 0x01, 0x00]).unwrap();
    let sync = CanFrame::new(0x080, &[]).unwrap();
    // One write of three elements: the heartbeat takes the idle bus, the
    // other two queue behind it and the SYNC wins arbitration.
    for f in [heartbeat, tpdo, sync] {
        a.send(&f).unwrap();
    }
    let mut got = Vec::new();
    for _ in 0..3 {
        got.push(b.recv(Duration::from_secs(5)).unwrap().expect("a frame"));
    }
    let ids: Vec<u32> = got.iter().map(|r| r.frame.id()).collect();
    assert!(
        ids == vec![0x701, 0x080, 0x181] || ids == vec![0x701, 0x181, 0x080],
        "{ids:x?}"
    );
    assert_eq!(got[0].frame, heartbeat);
    // Back-to-back frames are at least their wire time apart (2 us per bit).
    for w in got.windows(2) {
        let gap = w[1].time.duration_since(w[0].time).unwrap();
        let min = Duration::from_nanos(u64::from(wire_bits(&w[1].frame)) * 2000);
        assert!(gap + Duration::from_micros(1) >= min, "{gap:?} < {min:?}");
    }
    // The third client saw them too; the sender did not get its own.
    assert!(c.recv(Duration::from_secs(5)).unwrap().is_some());
    assert!(a.recv(Duration::from_millis(50)).unwrap().is_none());
    let stats = bus.stats();
    assert_eq!(stats.frames, 3);
    assert!(stats.load > 0.0 && stats.load < 1.0);
    assert_eq!(stats.clients, 3);
}

/// python-can (PyPI) joins the bus through its socketcand interface, sees a
/// frame our client sends, and sends one our client sees.
#[test]
#[ignore = "needs python-can (PyPI): ./test.sh sets it up"]
fn python_can_joins_sees_and_sends() {
    let bus = VirtualBus::start("127.0.0.1:0", "can0", 500_000).unwrap();
    let mut ours = client(&bus);
    let script = r#"
import sys, can
bus = can.Bus(interface="socketcand", host="127.0.0.1", port=int(sys.argv[1]), channel="can0")
print("joined", flush=True)
msg = bus.recv(10.0)
assert msg is not None, "no frame within 10 s"
print("got %03X %s" % (msg.arbitration_id, msg.data.hex()), flush=True)
bus.send(can.Message(arbitration_id=0x702, data=[0x05], is_extended_id=False))
bus.shutdown()
"#;
    let child = std::process::Command::new(rtg_tests::external::python(&["can"]))
        .args(["-c", script, &bus.addr().port().to_string()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("python3 runs");
    // Readiness: python-can is in raw mode (the bus's own count), so the
    // frame below is delivered to it.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while bus.stats().raw_clients < 2 {
        assert!(
            std::time::Instant::now() < deadline,
            "python-can never reached raw mode"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    ours.send(&CanFrame::new(0x181, &[0x27, 0x02, 0xa0, 0x86, 0x01, 0x00]).unwrap())
        .unwrap();
    let back = ours
        .recv(Duration::from_secs(20))
        .unwrap()
        .expect("python-can's frame");
    assert_eq!(back.frame, CanFrame::new(0x702, &[0x05]).unwrap());
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python-can client failed:\n{}\n{}",
        stdout,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("got 181 2702a0860100"), "{stdout}");
}

/// The issue's acceptance check: a python-can client joins plant-sim's
/// virtual bus, brings an emulated CiA 402 drive to Operation enabled by
/// following the standard (SDO mode 8, NMT start, shutdown, switch on,
/// enable operation, each taken on a SYNC) and moves it.
#[test]
#[ignore = "needs python-can (PyPI): ./test.sh sets it up"]
fn python_can_brings_a_drive_to_operation_enabled_and_moves_it() {
    use plant_sim::devices::cia402_drive::Cia402Drive;
    use protocol::can::canopen::NodeId;
    let bus = VirtualBus::start("127.0.0.1:0", "can0", 500_000).unwrap();
    bus.attach(Box::new(Cia402Drive::new(
        NodeId::new(2).unwrap(),
        40_000,
        1_000_000.0,
    )));
    wait_for_boot(&bus, 1);
    let script = r#"
import sys, time, can
bus = can.Bus(interface="socketcand", host="127.0.0.1", port=int(sys.argv[1]), channel="can0")
def send(cob, data):
    bus.send(can.Message(arbitration_id=cob, data=bytes(data), is_extended_id=False))
def wait_for(cob, timeout=5.0):
    end = time.time() + timeout
    while time.time() < end:
        m = bus.recv(max(0.0, end - time.time()))
        if m is not None and m.arbitration_id == cob:
            return m
    raise SystemExit("no frame 0x%03X within %.0f s" % (cob, timeout))
send(0x602, [0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0])   # SDO: 0x6060 = 8 (CSP)
assert wait_for(0x582).data[0] == 0x60, "SDO download refused"
send(0x000, [0x01, 0x02])                               # NMT start node 2
states = []
for cw in [0x06, 0x07, 0x0F] + [0x0F] * 10:
    send(0x202, list(cw.to_bytes(2, "little")) + list((20000).to_bytes(4, "little", signed=True)))
    send(0x080, [])                                      # SYNC
    t = wait_for(0x182)                                   # TPDO1: statusword + position
    sw = int.from_bytes(t.data[0:2], "little")
    pos = int.from_bytes(t.data[2:6], "little", signed=True)
    states.append(sw)
print("statuswords", " ".join("%04X" % s for s in states[:4]), "position", pos, flush=True)
assert sw & 0x6F == 0x27, "not Operation enabled: %04X" % sw
assert pos == 20000, "did not move to the target: %d" % pos
bus.shutdown()
"#;
    let out = std::process::Command::new(rtg_tests::external::python(&["can"]))
        .args(["-c", script, &bus.addr().port().to_string()])
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python-can bring-up failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Switch on disabled -> Ready to switch on -> Switched on -> Operation
    // enabled, with bit 9 (remote) set, and bit 12 once enabled in CSP
    // ("drive follows the command value").
    assert!(
        stdout.contains("statuswords 0221 0233 1237 1237"),
        "{stdout}"
    );
}

/// An independent CANopen implementation, python canopen (PyPI), as the
/// master of the emulated drive through python-can's socketcand interface:
/// its SDO client and NMT against our SDO server and NMT handling, so that
/// our codecs cannot simply agree with their own mistakes.
#[test]
#[ignore = "needs python-can and canopen (PyPI): ./test.sh sets it up"]
fn python_canopen_configures_the_emulated_drive() {
    use plant_sim::devices::cia402_drive::Cia402Drive;
    use protocol::can::canopen::NodeId;
    let bus = VirtualBus::start("127.0.0.1:0", "can0", 500_000).unwrap();
    bus.attach(Box::new(Cia402Drive::new(
        NodeId::new(2).unwrap(),
        40_000,
        1_000_000.0,
    )));
    wait_for_boot(&bus, 1);
    let script = r#"
import sys, canopen
network = canopen.Network()
network.connect(interface="socketcand", host="127.0.0.1", port=int(sys.argv[1]), channel="can0")
node = canopen.RemoteNode(2, canopen.ObjectDictionary())
network.add_node(node)
sw = int.from_bytes(node.sdo.upload(0x6041, 0), "little")
node.sdo.download(0x6060, 0, bytes([8]))
mode = node.sdo.upload(0x6061, 0)[0]
node.sdo.download(0x1017, 0, (100).to_bytes(2, "little"))
hb = int.from_bytes(node.sdo.upload(0x1017, 0), "little")
try:
    node.sdo.upload(0x2000, 0)
    aborted = None
except canopen.SdoAbortedError as e:
    aborted = e.code
# TPDO1 remapped to position actual alone, by CiA 301's procedure; a
# mapping change on a valid PDO is refused first.
try:
    node.sdo.download(0x1A00, 0, bytes([0]))
    refused = None
except canopen.SdoAbortedError as e:
    refused = e.code
node.sdo.download(0x1800, 1, (0x80000182).to_bytes(4, "little"))
node.sdo.download(0x1A00, 0, bytes([0]))
node.sdo.download(0x1A00, 1, (0x60640020).to_bytes(4, "little"))
node.sdo.download(0x1A00, 0, bytes([1]))
node.sdo.download(0x1800, 1, (0x182).to_bytes(4, "little"))
tpdos = []
network.subscribe(0x182, lambda cob, data, ts: tpdos.append(bytes(data)))
node.nmt.state = "OPERATIONAL"
node.nmt.wait_for_heartbeat(2.0)
network.sync.transmit()
import time
deadline = time.time() + 2.0
while not tpdos and time.time() < deadline:
    time.sleep(0.01)
print("sw %04X mode %d hb %d abort %08X nmt %s" % (sw, mode, hb, aborted, node.nmt.state), flush=True)
print("refused %08X tpdo %s" % (refused, tpdos[0].hex() if tpdos else None), flush=True)
network.disconnect()
"#;
    let out = std::process::Command::new(rtg_tests::external::python(&["can", "canopen"]))
        .args(["-c", script, &bus.addr().port().to_string()])
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python canopen failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("sw 0240 mode 8 hb 100 abort 06020000 nmt OPERATIONAL"),
        "{stdout}"
    );
    assert!(
        stdout.contains("refused 06010000 tpdo 00000000"),
        "TPDO1 remapped to the 4-byte position: {stdout}"
    );
}

/// The independent master's strictness checks on our emulated drive (issue
/// 18): an SDO write of 0x6060 made between an RPDO that does not map it
/// and the SYNC sticks (a PDO writes only the objects it maps); in cyclic
/// synchronous position mode the statusword's bit 12 is set and the
/// position actual follows a target ramp; a fault reset out of Fault is
/// said with an EMCY of error code 0000 (CiA 301's error reset).
#[test]
#[ignore = "needs python-can and canopen (PyPI): ./test.sh sets it up"]
fn python_canopen_finds_the_emulated_drive_strict() {
    use plant_sim::devices::cia402_drive::Cia402Drive;
    use protocol::can::canopen::NodeId;
    let bus = VirtualBus::start("127.0.0.1:0", "can0", 500_000).unwrap();
    bus.attach(Box::new(Cia402Drive::new(
        NodeId::new(2).unwrap(),
        400_000,
        10_000_000.0,
    )));
    wait_for_boot(&bus, 1);
    let script = r#"
import sys, time, canopen
network = canopen.Network()
network.connect(interface="socketcand", host="127.0.0.1", port=int(sys.argv[1]), channel="can0")
node = canopen.RemoteNode(2, canopen.ObjectDictionary())
network.add_node(node)
u8 = lambda v: bytes([v & 0xFF])
u16 = lambda v: (v & 0xFFFF).to_bytes(2, "little")
i32 = lambda v: (v & 0xFFFFFFFF).to_bytes(4, "little")
sw = lambda: int.from_bytes(node.sdo.upload(0x6041, 0), "little")
emcys, tpdos = [], []
network.subscribe(0x082, lambda cob, data, ts: emcys.append(bytes(data)))
network.subscribe(0x182, lambda cob, data, ts: tpdos.append(bytes(data)))
def rpdo(cw, target):
    network.send_message(0x202, u16(cw) + i32(target))
def sync_and_tpdo():
    n = len(tpdos)
    network.sync.transmit()
    deadline = time.time() + 2.0
    while len(tpdos) == n and time.time() < deadline:
        time.sleep(0.002)
    d = tpdos[-1]
    return int.from_bytes(d[0:2], "little"), int.from_bytes(d[2:6], "little", signed=True)
node.sdo.download(0x6060, 0, u8(8))
node.nmt.state = "OPERATIONAL"
time.sleep(0.05)
for cw in (0x06, 0x07, 0x0F):
    node.sdo.download(0x6040, 0, u16(cw))
status, _ = sync_and_tpdo()
print("csp sw %04X bit12 %d" % (status, (status >> 12) & 1), flush=True)
# An RPDO without 0x6060, then an SDO write of 0x6060, then the SYNC.
rpdo(0x0F, 0)
node.sdo.download(0x6060, 0, u8(1))
sync_and_tpdo()
print("mode after sync %d" % node.sdo.upload(0x6061, 0)[0], flush=True)
node.sdo.download(0x6060, 0, u8(8))
# A target ramp in CSP: the position actual follows it.
followed = []
for k in range(1, 21):
    rpdo(0x0F, 500 * k)
    _, pos = sync_and_tpdo()
    followed.append(pos)
print("ramp %s" % ",".join(str(p) for p in followed), flush=True)
# A fault (the RPDO timeout trips it), then a fault reset: EMCY 0000.
node.sdo.download(0x1400, 5, u16(30))
rpdo(0x0F, 10000)
time.sleep(0.3)
print("faulted sw %04X" % sw(), flush=True)
n = len(emcys)
node.sdo.download(0x6040, 0, u16(0x00))
node.sdo.download(0x6040, 0, u16(0x80))
deadline = time.time() + 2.0
while len(emcys) == n and time.time() < deadline:
    time.sleep(0.005)
print("after reset sw %04X emcy %s" % (sw(), emcys[-1].hex() if len(emcys) > n else None), flush=True)
network.disconnect()
"#;
    let out = std::process::Command::new(rtg_tests::external::python(&["can", "canopen"]))
        .args(["-c", script, &bus.addr().port().to_string()])
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python canopen failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("bit12 1"), "CSP's bit 12: {stdout}");
    assert!(
        stdout.contains("mode after sync 1"),
        "the SDO write of 0x6060 stuck: {stdout}"
    );
    let ramp: Vec<i64> = stdout
        .lines()
        .find_map(|l| l.strip_prefix("ramp "))
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    let expected: Vec<i64> = (1..=20).map(|k| 500 * k).collect();
    assert_eq!(ramp, expected, "the position follows the target ramp");
    assert!(stdout.contains("faulted sw 0"), "{stdout}");
    let reset = stdout
        .lines()
        .find(|l| l.starts_with("after reset"))
        .unwrap();
    assert!(
        reset.contains("emcy 0000000000000000"),
        "EMCY 0000 with a clear error register after the fault reset: {reset}"
    );
}

/// The emulated crane on the virtual bus, driven by a CANopen master of our
/// own (the gateway's socketcand client and protocol's codecs): after the
/// bring-up, every SYNC advances the physics one period, and the encoder's
/// TPDO reports exactly the twist angle of the in-process simulation.
#[test]
fn the_emulated_crane_steps_its_physics_per_sync() {
    use plant_sim::devices::crane::EmulatedCrane;
    use plant_sim::simulate::simulate;
    use plant_sim::Simulation;
    use protocol::can::canopen::{nmt, sync, NmtCommand};
    use protocol::can::cia406::EncoderScaling;

    let (scenario, config) = lab_rig();
    let bus = VirtualBus::start("127.0.0.1:0", "can0", 500_000).unwrap();
    bus.attach(Box::new(EmulatedCrane::new(
        Simulation::new(&scenario).expect("a native plant loads"),
        config.clone(),
    )));
    wait_for_boot(&bus, 4);
    let mut master = client(&bus);
    let wait_for = |m: &mut SocketcandBus, cob: u32| -> CanFrame {
        loop {
            let r = m
                .recv(Duration::from_secs(5))
                .unwrap()
                .expect("a frame within 5 s");
            if r.frame.id() == cob {
                return r.frame;
            }
        }
    };
    for node in [2u32, 3] {
        master
            .send(&CanFrame::new(0x600 + node, &[0x2f, 0x60, 0x60, 0, 8, 0, 0, 0]).unwrap())
            .unwrap();
        assert_eq!(wait_for(&mut master, 0x580 + node).data()[0], 0x60);
    }
    master.send(&nmt(NmtCommand::Start, None)).unwrap();
    let rpdo = |node: u32, cw: u16| {
        let mut d = cw.to_le_bytes().to_vec();
        d.extend_from_slice(&0i32.to_le_bytes());
        CanFrame::new(0x200 + node, &d).unwrap()
    };
    let mut angles = Vec::new();
    let cycles = 300;
    for k in 0..cycles {
        let cw = [0x06, 0x07, 0x0f].get(k).copied().unwrap_or(0x0f);
        master.send(&rpdo(2, cw)).unwrap();
        master.send(&rpdo(3, cw)).unwrap();
        master.send(&sync(None)).unwrap();
        let enc = wait_for(&mut master, 0x185);
        angles.push(u32::from_le_bytes(enc.data().try_into().unwrap()));
    }
    let scaling = EncoderScaling {
        counts_per_revolution: config.encoder_counts_per_revolution,
        zero_count: config.encoder_zero_count,
        inverted: config.encoder_inverted,
    };
    let mut reference = Vec::new();
    simulate(&scenario, &plant_sim::simulate::SkewInput::Hold(0.0), |r| {
        reference.push(scaling.position(r.twist_angle_deg.to_radians()))
    })
    .unwrap();
    // The same physics, period by period, to the encoder's count.
    for (k, (got, want)) in angles.iter().zip(&reference).enumerate() {
        assert!(
            got.abs_diff(*want) <= 1,
            "period {k}: encoder {got}, simulation {want}"
        );
    }
    // And it twists: the uncontrolled rig oscillates through zero.
    let first = scaling.angle_rad(angles[0]).to_degrees();
    let min = angles
        .iter()
        .map(|a| scaling.angle_rad(*a).to_degrees())
        .fold(f64::MAX, f64::min);
    assert!(
        (first - 6.0).abs() < 0.05 && min < -3.0,
        "first {first}, min {min}"
    );
}

/// Injected bus faults reach a client as a real bus shows them (an error
/// frame flagged as such, malformed frames as they are), and the bus's
/// candump -l recording holds every frame it carried, readable by an
/// independent tool (python-can's log reader).
#[test]
#[ignore = "needs python-can (PyPI): ./test.sh sets it up"]
fn bus_faults_reach_clients_and_the_candump_log_holds_every_frame() {
    use plant_sim::devices::crane::EmulatedCrane;
    use plant_sim::Simulation;
    use protocol::can::canopen::{nmt, sync, NmtCommand};

    let (scenario, config) = lab_rig();
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("bus.log");
    let bus = VirtualBus::start("127.0.0.1:0", "can0", 500_000).unwrap();
    bus.record(Box::new(std::fs::File::create(&log).unwrap()));
    let mut crane = EmulatedCrane::new(
        Simulation::new(&scenario).expect("a native plant loads"),
        config,
    );
    crane.schedule(&[
        "2:bus-error".parse().unwrap(),
        "3:malformed".parse().unwrap(),
    ]);
    bus.attach(Box::new(crane));
    wait_for_boot(&bus, 4);
    let mut master = client(&bus);
    master.send(&nmt(NmtCommand::Start, None)).unwrap();
    let mut seen = Vec::new();
    for _ in 0..4 {
        master.send(&sync(None)).unwrap();
        // Each SYNC answers with the two drives', the encoder's and the
        // hoist's TPDOs, plus what the faults add.
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        let before = seen.len();
        while seen.len() < before + 4 && std::time::Instant::now() < deadline {
            if let Some(r) = master.recv(Duration::from_millis(50)).unwrap() {
                seen.push(r.frame);
            }
        }
    }
    while let Some(r) = master.recv(Duration::from_millis(100)).unwrap() {
        seen.push(r.frame);
    }
    assert!(
        seen.iter().any(|f| f.is_error()),
        "an error frame: {seen:?}"
    );
    assert!(seen.iter().any(|f| f.is_extended() && !f.is_error()));
    assert!(seen.iter().any(|f| f.id() == 0x185 && f.len() == 2));
    let lines = bus.finish_recording().unwrap();
    // The master's own frames are on the bus too: 1 NMT + 4 SYNC.
    let expected = bus.stats().frames;
    assert_eq!(lines, expected, "every frame carried is in the log");
    let text = std::fs::read_to_string(&log).unwrap();
    for line in text.lines() {
        protocol::can::candump::LogLine::parse(line).unwrap_or_else(|e| panic!("{line}: {e}"));
    }
    let script = r#"
import sys, can
frames = list(can.CanutilsLogReader(sys.argv[1]))
print("frames %d errors %d extended %d" % (len(frames), sum(f.is_error_frame for f in frames), sum(f.is_extended_id and not f.is_error_frame for f in frames)))
"#;
    let out = std::process::Command::new(rtg_tests::external::python(&["can"]))
        .args(["-c", script, log.to_str().unwrap()])
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python-can failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        stdout.trim(),
        format!("frames {expected} errors 1 extended 1"),
        "python-can reads the log"
    );
}
