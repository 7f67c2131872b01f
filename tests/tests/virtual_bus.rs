//! plant-sim's virtual CAN bus through the gateway's socketcand client, and
//! joined by an independent client, python-can's `socketcand` interface.

use std::time::Duration;

use gateway::bus::socketcand::SocketcandBus;
use gateway::bus::CanBus;
use plant_sim::vbus::timing::wire_bits;
use plant_sim::vbus::VirtualBus;
use protocol::can::CanFrame;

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
    let child = std::process::Command::new("python3")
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
        "python-can client failed (is python-can installed? .ci/run installs it):\n{}\n{}",
        stdout,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("got 181 2702a0860100"), "{stdout}");
}
