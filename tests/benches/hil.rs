//! The HIL chain on the bus: controller <-> Zenoh <-> gateway <-> virtual
//! CAN bus (500 kbit/s, real arbitration and wire lengths) <-> emulated
//! drives and encoder, as three processes (`rtg-demo`'s subcommands).
//!
//! Measured from the virtual bus's own candump log (the bus's clock):
//! - the chain's latency, encoder TPDO of SYNC k on the bus -> the drives'
//!   RPDO carrying the answer to it on the bus, in lockstep (the next
//!   cycle goes out as soon as the answer is in: the chain's own latency)
//!   and in real time at 100 Hz (the RPDO waits for its SYNC slot: CiA 402
//!   CSP latches targets at SYNC, so sending it earlier would change
//!   nothing);
//! - the highest cycle rate the chain sustains (lockstep periods per
//!   second) beside the bus's ceiling for this cycle's frames;
//! - the bus load at 100 Hz, measured and computed (nominal and worst-case
//!   stuffing; an 8-byte frame is 111 and 135 bits), and the ceiling at
//!   500 kbit/s and 1 Mbit/s.
//!
//! `cargo bench -p rtg-tests --bench hil` (about a minute; `--periods N`
//! after `--` for a longer run).

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use controller::LawName;
use gateway::config::GatewayConfig;
use lab::hil::{run_hil, HilLauncher, HilSpec};
use protocol::can::candump::LogLine;
use protocol::can::canopen::SYNC_COB;
use protocol::can::CanFrame;

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// Percentile of sorted values.
fn pct(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

struct BusTrace {
    lines: Vec<LogLine>,
}

impl BusTrace {
    fn read(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
        let lines = text
            .lines()
            .map(LogLine::parse)
            .collect::<Result<_, _>>()
            .context("the bus log")?;
        Ok(BusTrace { lines })
    }

    /// Per period: encoder TPDO after SYNC k -> the last drive-1 RPDO
    /// before SYNC k+1 (the one that SYNC latches), microseconds.
    fn tpdo_to_rpdo_us(&self, encoder_tpdo: u32, drive_rpdo: u32) -> Vec<f64> {
        let syncs: Vec<usize> = (0..self.lines.len())
            .filter(|&i| self.lines[i].frame.id() == SYNC_COB)
            .collect();
        let mut out = Vec::new();
        for w in syncs.windows(2) {
            let span = &self.lines[w[0]..w[1]];
            let tpdo = span.iter().find(|l| l.frame.id() == encoder_tpdo);
            let rpdo = span.iter().rev().find(|l| l.frame.id() == drive_rpdo);
            if let (Some(t), Some(r)) = (tpdo, rpdo) {
                if r.time_ns() > t.time_ns() {
                    out.push((r.time_ns() - t.time_ns()) as f64 * 1e-3);
                }
            }
        }
        out.sort_by(f64::total_cmp);
        out
    }

    /// Bits carried between the first and the last SYNC, and that span, s.
    fn load(&self) -> (f64, f64) {
        let syncs: Vec<usize> = (0..self.lines.len())
            .filter(|&i| self.lines[i].frame.id() == SYNC_COB)
            .collect();
        let (a, b) = (syncs[0], *syncs.last().expect("SYNCs"));
        let bits: u64 = self.lines[a..b]
            .iter()
            .map(|l| u64::from(plant_sim::vbus::timing::wire_bits(&l.frame)))
            .sum();
        let span = (self.lines[b].time_ns() - self.lines[a].time_ns()) as f64 * 1e-9;
        (bits as f64, span)
    }
}

fn run(
    name: &str,
    scenario: &Path,
    can: &Path,
    periods: u64,
    realtime: bool,
) -> anyhow::Result<(lab::hil::HilOutcome, HilSpec)> {
    let spec = HilSpec {
        scenario: scenario.to_owned(),
        can_config: can.to_owned(),
        law: LawName::Irl,
        periods,
        work_dir: std::env::temp_dir().join(format!("rtg-bench-hil-{}-{name}", std::process::id())),
        inject: vec![],
        deadline_ms: 1000,
        realtime,
        can_interface: None,
        realtime_priority: None,
        loop_cpus: None,
        via_router: None,
    };
    let launcher = HilLauncher::demo(Path::new(env!("CARGO_BIN_EXE_rtg-testbed")));
    let outcome = run_hil(&launcher, &spec, Duration::from_secs(600))?;
    Ok((outcome, spec))
}

fn main() -> anyhow::Result<()> {
    let periods: u64 = std::env::args()
        .skip_while(|a| a != "--periods")
        .nth(1)
        .map(|p| p.parse())
        .transpose()?
        .unwrap_or(4500);
    let scenario = root().join("scenarios/paper-digital.toml");
    let can = root().join("deploy/can/full-size.toml");
    let config = GatewayConfig::from_toml_str(&std::fs::read_to_string(&can)?)?;
    let encoder_tpdo = 0x180 + u32::from(config.can.encoder_node_id);
    let drive_rpdo = config.can.drive_rpdo_cob(0);

    println!(
        "| HIL chain, paper-digital, IRL, full-size crane file | lockstep | real time, 100 Hz |"
    );
    println!("|---|---|---|");
    let (lock, lock_spec) = run("lockstep", &scenario, &can, periods, false)?;
    let (rt, rt_spec) = run("realtime", &scenario, &can, periods.min(3000), true)?;
    let lg = lock.gateway.as_ref().context("lockstep gateway summary")?;
    let rg = rt.gateway.as_ref().context("real-time gateway summary")?;
    let lt = BusTrace::read(&lock_spec.bus_log())?;
    let rtt = BusTrace::read(&rt_spec.bus_log())?;
    let ll = lt.tpdo_to_rpdo_us(encoder_tpdo, drive_rpdo);
    let rl = rtt.tpdo_to_rpdo_us(encoder_tpdo, drive_rpdo);
    println!(
        "| encoder TPDO -> RPDO on the bus, p50 / p99 / max, us | {:.0} / {:.0} / {:.0} | {:.0} / {:.0} / {:.0} |",
        pct(&ll, 0.5),
        pct(&ll, 0.99),
        pct(&ll, 1.0),
        pct(&rl, 0.5),
        pct(&rl, 0.99),
        pct(&rl, 1.0)
    );
    println!(
        "| state published -> command accepted (gateway), p50 / p99, us | {:.0} / {:.0} | {:.0} / {:.0} |",
        lg.edge.round_trip.p50_ns as f64 * 1e-3,
        lg.edge.round_trip.p99_ns as f64 * 1e-3,
        rg.edge.round_trip.p50_ns as f64 * 1e-3,
        rg.edge.round_trip.p99_ns as f64 * 1e-3
    );
    println!(
        "| periods, missed deadlines, incomplete SYNCs | {}, {}, {} | {}, {}, {} |",
        lg.edge.samples,
        lg.edge.missed_deadlines,
        lg.frames.incomplete_syncs,
        rg.edge.samples,
        rg.edge.missed_deadlines,
        rg.frames.incomplete_syncs
    );
    let lock_rate = lg.edge.samples as f64 / lg.edge.loop_wall_s;
    println!(
        "| cycle rate sustained, Hz | {lock_rate:.0} (the chain's ceiling) | {:.1} |",
        rg.edge.samples as f64 / rg.edge.loop_wall_s
    );
    let (bits, span) = rtt.load();
    let bitrate = 500_000.0;
    println!(
        "| bus load measured at 500 kbit/s | {:.1} % | {:.2} % |",
        {
            let (b, s) = lt.load();
            b / s / bitrate * 100.0
        },
        bits / span / bitrate * 100.0
    );

    // The cycle's frames, computed: SYNC, two RPDO1, two drive TPDO1, the
    // encoder's and the hoist's TPDO1, and the heartbeats that fall in a
    // period (the gateway's and the four nodes').
    let f = |len: usize| CanFrame::new(0x200, &[0u8; 8][..len]).expect("a frame");
    let cycle = [f(0), f(6), f(6), f(6), f(6), f(4), f(4)];
    let period_ms = config.period_ns() as f64 * 1e-6;
    let heartbeats_per_cycle = period_ms / f64::from(config.gateway.heartbeat_ms)
        + 4.0 * period_ms / f64::from(config.gateway.node_heartbeat_ms);
    let hb = f(1);
    let nominal = cycle
        .iter()
        .map(|c| f64::from(c.nominal_bits()))
        .sum::<f64>()
        + heartbeats_per_cycle * f64::from(hb.nominal_bits());
    let worst = cycle
        .iter()
        .map(|c| f64::from(c.worst_case_bits()))
        .sum::<f64>()
        + heartbeats_per_cycle * f64::from(hb.worst_case_bits());
    println!();
    println!("| the cycle's frames (7 PDO/SYNC + {heartbeats_per_cycle:.1} heartbeats) | nominal | worst-case stuffing |");
    println!("|---|---|---|");
    println!("| bits per cycle | {nominal:.0} | {worst:.0} |");
    println!(
        "| bus load at 100 Hz, 500 kbit/s | {:.2} % | {:.2} % |",
        nominal * 100.0 / 500_000.0 * 100.0,
        worst * 100.0 / 500_000.0 * 100.0
    );
    println!(
        "| bus load at 100 Hz, 1 Mbit/s | {:.2} % | {:.2} % |",
        nominal * 100.0 / 1e6 * 100.0,
        worst * 100.0 / 1e6 * 100.0
    );
    println!(
        "| ceiling (100 % load), 500 kbit/s | {:.0} Hz | {:.0} Hz |",
        500_000.0 / nominal,
        500_000.0 / worst
    );
    println!(
        "| ceiling (100 % load), 1 Mbit/s | {:.0} Hz | {:.0} Hz |",
        1e6 / nominal,
        1e6 / worst
    );
    let _ = std::fs::remove_dir_all(&lock_spec.work_dir);
    let _ = std::fs::remove_dir_all(&rt_spec.work_dir);
    Ok(())
}
