//! Bus load of the control cycle on plant-sim's virtual CAN bus at 100 Hz,
//! beside the figure computed from the frames' exact wire lengths and the
//! notes' worst-case bound: one SYNC, two RPDO1 (controlword + target, 6
//! bytes) to the skew drives, and their two TPDO1 (statusword + position, 6
//! bytes), the encoder's and the hoist's TPDO1 (4 bytes), per cycle.
//!
//! `cargo bench -p rtg-tests --bench canbus`

use std::time::{Duration, Instant};

use gateway::bus::socketcand::SocketcandBus;
use gateway::bus::CanBus;
use plant_sim::devices::cia402_drive::Cia402Drive;
use plant_sim::devices::cia406_encoder::PositionNode;
use plant_sim::vbus::timing::wire_bits;
use plant_sim::vbus::VirtualBus;
use protocol::can::canopen::{nmt, sync, NmtCommand, NodeId};
use protocol::can::CanFrame;

fn main() -> anyhow::Result<()> {
    let bitrate = 500_000;
    let bus = VirtualBus::start("127.0.0.1:0", "can0", bitrate)?;
    let node = |n| NodeId::new(n).expect("valid node id");
    bus.attach(Box::new(Cia402Drive::new(node(2), 40_000, 100_000.0)));
    bus.attach(Box::new(Cia402Drive::new(node(3), 40_000, 100_000.0)));
    bus.attach(Box::new(PositionNode::new(node(5), 0)));
    bus.attach(Box::new(PositionNode::new(node(6), 20_000)));
    let mut master = SocketcandBus::connect(bus.addr(), "can0", Duration::from_secs(5))?;
    master.send(&nmt(NmtCommand::Start, None))?;
    let rpdo = |n: u32| CanFrame::new(0x200 + n, &[0x06, 0x00, 0, 0, 0, 0]);
    let cycle: Vec<CanFrame> = vec![rpdo(2)?, rpdo(3)?, sync(None)];
    let tpdo6 = CanFrame::new(0x182, &[0x40, 0x02, 0, 0, 0, 0])?;
    let tpdo4 = CanFrame::new(0x185, &[0, 0, 0, 0])?;
    let bits: u32 =
        cycle.iter().map(wire_bits).sum::<u32>() + 2 * wire_bits(&tpdo6) + 2 * wire_bits(&tpdo4);
    let worst: u32 = cycle.iter().map(CanFrame::worst_case_bits).sum::<u32>()
        + 2 * tpdo6.worst_case_bits()
        + 2 * tpdo4.worst_case_bits();
    // Let the boot-up messages pass, then measure 3 s of cycles.
    std::thread::sleep(Duration::from_millis(100));
    let before = bus.stats();
    let started = Instant::now();
    let period = Duration::from_millis(10);
    let cycles = 300u32;
    for k in 0..cycles {
        let due = started + period * k;
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        for f in &cycle {
            master.send(f)?;
        }
        while master.recv(Duration::ZERO)?.is_some() {}
    }
    std::thread::sleep(Duration::from_millis(20));
    let after = bus.stats();
    let elapsed = started.elapsed().as_secs_f64();
    let frames = after.frames - before.frames;
    let computed = f64::from(bits) * 100.0 / f64::from(bitrate);
    println!("| cycle at 100 Hz, 500 kbit/s | value |");
    println!("|---|---|");
    println!(
        "| frames per cycle (measured) | {:.2} |",
        frames as f64 / f64::from(cycles)
    );
    println!("| bits per cycle, exact (CRC and stuffing of these frames) | {bits} |");
    println!("| bits per cycle, worst-case stuffing | {worst} |");
    println!(
        "| bus load computed from the exact bits | {:.2} % |",
        100.0 * computed
    );
    println!(
        "| bus load worst case | {:.2} % |",
        100.0 * f64::from(worst) * 100.0 / f64::from(bitrate)
    );
    println!(
        "| bus load measured on the virtual bus (whole run, incl. boot-up) | {:.2} % |",
        100.0 * after.load
    );
    println!(
        "| longest wait of a frame for the bus | {:.0} us |",
        after.max_queued_ns as f64 / 1e3
    );
    println!(
        "| ceiling at 100 % load with these frames | {:.0} Hz |",
        f64::from(bitrate) / f64::from(bits)
    );
    println!("(measured over {elapsed:.2} s)");
    Ok(())
}
