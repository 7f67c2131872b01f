//! Random frames on the crane's CAN side, in simulated time (the virtual
//! bus's own timing would make 10^6 frames take minutes; the devices and
//! the gateway's cycle are pure and take the time they are given):
//! - the gateway's cycle never panics, publishes no state from an invalid
//!   frame, and counts every frame under one heading;
//! - the emulated CiA 402 drives, which take whatever a frame tells them
//!   (NMT, controlwords, targets, SDO writes), never pass their software
//!   position limits (0x607D).

use std::path::Path;

use gateway::config::GatewayConfig;
use plant_sim::devices::cia402_drive::Cia402Drive;
use plant_sim::devices::BusDevice;
use protocol::can::canopen::NodeId;
use protocol::can::CanFrame;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const FRAMES: u64 = 1_000_000;

fn lab_rig() -> GatewayConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/can/lab-rig.toml");
    GatewayConfig::from_toml_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A frame that no correct node of this crane sends: a known TPDO or
/// service identifier with the wrong length or shape, a remote or extended
/// frame, an error frame, or an identifier none of its nodes uses.
fn invalid_frame(rng: &mut ChaCha8Rng, config: &GatewayConfig, ours: &[u32]) -> CanFrame {
    let can = &config.can;
    let tpdos = [
        (can.drive_tpdo_cob(0), 6),
        (can.drive_tpdo_cob(1), 6),
        (0x180 + u32::from(can.encoder_node().get()), 4),
        (0x180 + u32::from(can.hoist_node().get()), 4),
    ];
    let data = |rng: &mut ChaCha8Rng, len: usize| (0..len).map(|_| rng.gen()).collect::<Vec<u8>>();
    loop {
        let frame = match rng.gen_range(0..6) {
            0 => {
                let (cob, good) = tpdos[rng.gen_range(0..4)];
                let len = loop {
                    let l = rng.gen_range(0..=8);
                    if l != good {
                        break l;
                    }
                };
                CanFrame::new(cob, &data(rng, len))
            }
            1 => CanFrame::new_remote(tpdos[rng.gen_range(0..4)].0, false, rng.gen_range(0..=8)),
            2 => {
                let len = rng.gen_range(0..=8);
                CanFrame::new_extended(tpdos[rng.gen_range(0..4)].0, &data(rng, len))
            }
            3 => CanFrame::new_error(rng.gen_range(1..0x1FFF_FFFF), &data(rng, 8)),
            // An empty heartbeat, or a short EMCY, of one of our nodes.
            4 => {
                let node = ours[rng.gen_range(0..ours.len())];
                if rng.gen_bool(0.5) {
                    CanFrame::new(0x700 + node, &[])
                } else {
                    let len = rng.gen_range(0..8);
                    CanFrame::new(0x080 + node, &data(rng, len))
                }
            }
            _ => {
                let id = rng.gen_range(0x001..0x800);
                let node = id & 0x7F;
                if id == 0x080 || ours.contains(&node) {
                    continue;
                }
                let len = rng.gen_range(0..=8);
                CanFrame::new(id, &data(rng, len))
            }
        };
        if let Ok(frame) = frame {
            return frame;
        }
    }
}

#[test]
fn the_gateway_publishes_no_state_from_invalid_frames_and_counts_each() {
    let config = lab_rig();
    let ours: Vec<u32> = [
        config.can.drive_node(0),
        config.can.drive_node(1),
        config.can.encoder_node(),
        config.can.hoist_node(),
    ]
    .iter()
    .map(|n| u32::from(n.get()))
    .collect();
    let period_ns = config.period_ns();
    let mut cycle = gateway::cycle::Cycle::new(config.clone(), [0, 0]);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let per_sync = 100;
    let mut now = 0;
    let mut published = 0;
    for k in 0..FRAMES / per_sync {
        now = k * period_ns;
        cycle.next_sync(now);
        for i in 0..per_sync {
            let frame = invalid_frame(&mut rng, &config, &ours);
            cycle.on_frame(&frame, now + (i + 1) * period_ns / (per_sync + 1));
        }
        let (sample, _) = cycle.sample(now + period_ns - 1);
        published += u64::from(sample.is_some());
    }
    let counts = cycle.counts();
    assert_eq!(published, 0, "a state from invalid frames: {counts:?}");
    assert_eq!(counts.frames, FRAMES);
    assert_eq!(counts.tpdos, 0, "{counts:?}");
    assert_eq!(
        counts.invalid + counts.unknown + counts.bus_errors,
        FRAMES,
        "every frame counted once, as invalid, not ours, or a bus error: {counts:?}"
    );
    assert!(counts.invalid > 0 && counts.unknown > 0 && counts.bus_errors > 0);
    assert!(now > 0);
}

#[test]
fn the_gateway_takes_fully_random_frames_without_panicking() {
    let config = lab_rig();
    let period_ns = config.period_ns();
    let mut cycle = gateway::cycle::Cycle::new(config, [0, 0]);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for k in 0..FRAMES / 100 {
        let now = k * period_ns;
        cycle.next_sync(now);
        for i in 0..100u64 {
            let len = rng.gen_range(0..=8);
            let data: Vec<u8> = (0..len).map(|_| rng.gen()).collect();
            let frame = match rng.gen_range(0..10) {
                0 => CanFrame::new_extended(rng.gen_range(0..0x2000_0000), &data),
                1 => CanFrame::new_remote(rng.gen_range(0..0x800), false, len as u8),
                _ => CanFrame::new(rng.gen_range(0..0x800), &data),
            };
            if let Ok(frame) = frame {
                cycle.on_frame(&frame, now + i * 1000);
            }
        }
        let _ = cycle.sample(now + period_ns - 1);
        // Commands too, as the gateway receives them.
        let _ = cycle.offer(
            &protocol::ActuatorCommand {
                crane_id: rng.gen_range(0..3),
                seq: k,
                answers_state_seq: rng.gen_range(0..k + 2),
                state_receive_unix_ns: 0,
                publish_unix_ns: 0,
                skew_displacement_m: rng.gen_range(-10.0..10.0),
                mode: protocol::CommandMode::Track,
            },
            k,
        );
    }
    assert!(cycle.counts().frames > FRAMES / 2);
}

/// Frames a master might send a drive, and worse: NMT commands (to it or
/// to all), controlwords that walk the state machine or skip it, targets
/// anywhere, SDO writes (0x607D among them), SYNCs, and random frames.
fn drive_frame(rng: &mut ChaCha8Rng, node: u32) -> CanFrame {
    let data = |rng: &mut ChaCha8Rng, len: usize| (0..len).map(|_| rng.gen()).collect::<Vec<u8>>();
    loop {
        let frame = match rng.gen_range(0..10) {
            0 => CanFrame::new(
                0x000,
                &[
                    [0x01, 0x02, 0x80, 0x81, 0x82][rng.gen_range(0..5)],
                    [0, node as u8][rng.gen_range(0..2)],
                ],
            ),
            1..=4 => {
                let cw: u16 = [0x06, 0x07, 0x0F, 0x80, 0x00, rng.gen()][rng.gen_range(0..6)];
                let target: i32 = match rng.gen_range(0..3) {
                    0 => rng.gen(),
                    1 => rng.gen_range(-100_000..100_000),
                    _ => [i32::MIN, i32::MAX, 0][rng.gen_range(0..3)],
                };
                let mut d = cw.to_le_bytes().to_vec();
                d.extend_from_slice(&target.to_le_bytes());
                CanFrame::new(0x200 + node, &d)
            }
            5 => {
                // SDO download, expedited, to an object a master writes.
                let (index, sub): (u16, u8) = [
                    (0x607D, 1),
                    (0x607D, 2),
                    (0x6060, 0),
                    (0x6040, 0),
                    (0x1017, 0),
                    (0x1016, 1),
                    (0x1400, 5),
                    (0x1600, 0),
                    (rng.gen(), rng.gen()),
                ][rng.gen_range(0..9)];
                let mut d = vec![[0x23, 0x2B, 0x2F, 0x22, 0x40][rng.gen_range(0..5)]];
                d.extend_from_slice(&index.to_le_bytes());
                d.push(sub);
                if index == 0x6060 && rng.gen_bool(0.7) {
                    // Cyclic synchronous position, as a master sets it.
                    d[0] = 0x2F;
                    d.extend_from_slice(&[8, 0, 0, 0]);
                } else {
                    d.extend(data(rng, 4));
                }
                CanFrame::new(0x600 + node, &d)
            }
            6..=7 => CanFrame::new(0x080, &[]),
            _ => {
                let len = rng.gen_range(0..=8);
                CanFrame::new(rng.gen_range(0..0x800), &data(rng, len))
            }
        };
        if let Ok(frame) = frame {
            return frame;
        }
    }
}

#[test]
fn an_emulated_drive_never_passes_its_position_limits_whatever_it_is_told() {
    let node = 2;
    let mut drive = Cia402Drive::new(NodeId::new(node).unwrap(), 10_000, 2_000_000.0);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    // Brought up as a master does (NMT start, CSP mode, 6 -> 7 -> 15 on
    // SYNCs), so that the random frames meet an enabled drive first.
    let bring_up = [
        CanFrame::new(0x000, &[0x01, node]).unwrap(),
        CanFrame::new(0x600 + u32::from(node), &[0x2F, 0x60, 0x60, 0, 8, 0, 0, 0]).unwrap(),
    ];
    // Boot-up: the bus polls each device for what it sends by itself.
    let _ = drive.poll(0);
    let mut t = 0;
    for f in &bring_up {
        let _ = drive.on_frame(f, t);
        t += 1_000_000;
    }
    for cw in [0x06u16, 0x07, 0x0F] {
        let mut d = cw.to_le_bytes().to_vec();
        d.extend_from_slice(&0i32.to_le_bytes());
        let _ = drive.on_frame(&CanFrame::new(0x200 + u32::from(node), &d).unwrap(), t);
        let _ = drive.on_frame(&CanFrame::new(0x080, &[]).unwrap(), t + 1000);
        t += 10_000_000;
    }
    assert!(drive.state().is_enabled(), "bring-up: {:?}", drive.state());
    let (mut widest_min, mut widest_max) = drive.limits();
    let mut enabled_frames = 0u64;
    let mut moved = 0;
    let mut last = drive.position();
    for i in 0..FRAMES {
        let now = t + i * 100_000; // 100 us a frame
        let frame = drive_frame(&mut rng, u32::from(node));
        let _ = drive.on_frame(&frame, now);
        let _ = drive.poll(now);
        // A master may move the limits (0x607D): the drive must stay within
        // what it was told at some point, and at a SYNC within its current
        // limits or on its way back into them.
        let (min, max) = drive.limits();
        widest_min = widest_min.min(min);
        widest_max = widest_max.max(max);
        let p = drive.position();
        assert!(
            (widest_min..=widest_max).contains(&p),
            "frame {i}: position {p} outside every limit it was given ({widest_min}, {widest_max})"
        );
        if p != last {
            let inside = (min..=max).contains(&p);
            let closer = (p - p.clamp(min, max)).abs() < (last - last.clamp(min, max)).abs();
            assert!(
                inside || closer,
                "frame {i}: moved to {p}, limits ({min}, {max})"
            );
            moved += 1;
            last = p;
        }
        enabled_frames += u64::from(drive.state().is_enabled());
    }
    // The random walk did reach Operation enabled and move the trolley,
    // or the test would prove nothing.
    assert!(
        enabled_frames > 1000 && moved > 50,
        "enabled for {enabled_frames} frames, moved {moved} times"
    );
}
