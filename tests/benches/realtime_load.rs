//! Real time under load (issue 24), through three chains:
//! - direct: `plant-sim serve --realtime` and the controller over Unix
//!   sockets;
//! - HIL: the emulated crane on its virtual CAN bus, the gateway (CANopen
//!   master, real time, SYNC on the period) and the controller over the
//!   gateway's Unix socket;
//! - deployed: the HIL chain with every service a client of rtg-router's
//!   Unix socket (a site made for the run, access control on), as the
//!   units run them; the router at the same priority.
//!
//! paper-digital with the IRL law at 100 Hz and 1 kHz, idle and with a
//! busy process on every core at normal priority (what an HMI, logging or
//! a monitoring burst does to an IPC), without and with
//! `--realtime-priority` (SCHED_FIFO for the loop's threads and Zenoh's on
//! their path, as the units run them). Round trip: the plant edge's state
//! published -> its command received there (plant-sim's, or the gateway's
//! for the HIL chains); a miss is a command not there when the next sample
//! is due.
//!
//! The emulated crane stands for the drives and the encoder, which on a
//! crane are hardware of their own that the IPC's load never reaches: it
//! runs under SCHED_FIFO in every setting (chrt), so that what is measured
//! is the IPC's chain, not a starved emulator. The HIL chains' fast rate
//! is 500 Hz on a 1 Mbit/s bus: a cycle's frames take 1.03 ms there with
//! worst-case stuffing (2.06 ms at 500 kbit/s), so 1 kHz does not fit a
//! classic CAN bus and the gateway refuses that period. Their misses are
//! counted from the first answered sample (see misses_once_answered).
//!
//! p99 varies by tens of percent from run to run on this machine, so each
//! setting is measured as PAIRS idle/loaded pairs in one series and the
//! ratio reported is the median over the pairs of loaded p99 / idle p99.
//!
//! Three settings: normal scheduling; `--realtime-priority 50`; and that
//! with `--loop-cpus 1` (the loop's threads on CPU 1, the rest of each
//! process on the others; the load runs everywhere).
//!
//! `cargo bench -p rtg-tests --bench realtime_load` (10 s per run, 3 pairs,
//! three chains: 108 runs, about 30 minutes); `RTG_RT_LOAD_SECONDS=60` for
//! the long version. `RTG_RT_LOAD_PAIRS` sets the pairs,
//! `RTG_RT_LOAD_CHAINS` the chains (`direct,hil,deployed`).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use controller::LawName;
use lab::distributed::{self, Launcher, LoopSpec};
use lab::hil::{HilLauncher, HilRouterClients, HilSpec};
use plant_edge::summary::EdgeSummary;
use rtg_tests::site::TestSite;

/// The priority the bench gives both services (the units give the
/// controller 70 and the gateway 80; any value above the load's 0 shows
/// the same).
const PRIORITY: i32 = 50;

fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A busy process per core at normal priority, until dropped.
struct Load(Vec<Child>);

impl Load {
    fn start() -> anyhow::Result<Self> {
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        let children = (0..cores)
            .map(|_| {
                Command::new("sh")
                    .args(["-c", "while :; do :; done"])
                    .stdout(Stdio::null())
                    .spawn()
            })
            .collect::<Result<_, _>>()?;
        Ok(Load(children))
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// One run's figures, µs and counts.
#[derive(Clone, Copy)]
struct Run {
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
    missed: u64,
    periods: u64,
}

impl Run {
    /// The plant edge's figures (plant-sim's or the gateway's).
    fn of(edge: &EdgeSummary) -> Self {
        let rt = &edge.round_trip;
        let us = |ns: u64| ns as f64 / 1e3;
        Run {
            p50: us(rt.p50_ns),
            p99: us(rt.p99_ns),
            p999: us(rt.p999_ns),
            max: us(rt.max_ns),
            missed: edge.missed_deadlines,
            periods: edge.samples.saturating_sub(1),
        }
    }
}

/// The chain a run goes through.
#[derive(Clone, Copy, PartialEq)]
enum Chain {
    Direct,
    Hil,
    Deployed,
}

impl Chain {
    fn name(self) -> &'static str {
        match self {
            Chain::Direct => "direct",
            Chain::Hil => "hil",
            Chain::Deployed => "deployed",
        }
    }
}

/// One run's setting.
struct Setting<'a> {
    chain: Chain,
    period_s: f64,
    priority: Option<i32>,
    loop_cpus: Option<&'a str>,
    loaded: bool,
}

/// The full-size crane's CAN file at `period_s` (1 Mbit/s below 5 ms).
fn can_file_at(dir: &Path, period_s: f64) -> anyhow::Result<PathBuf> {
    let base = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/can/full-size.toml"
    ))?;
    let mut text = String::new();
    for line in base.lines() {
        let line = if line.starts_with("period_ms = ") {
            format!("period_ms = {}", period_s * 1e3)
        } else if line.starts_with("bitrate_bit_s = ") && period_s < 0.005 {
            "bitrate_bit_s = 1000000".to_owned()
        } else if line.starts_with("encoder_freeze_periods = ") {
            // The file's 50 periods are 0.5 s at its 10 ms: the same time
            // at every rate (at 500 Hz, 50 periods of a settled twist's
            // quantized angle read as a frozen encoder and latched).
            format!("encoder_freeze_periods = {}", (0.5 / period_s).round())
        } else {
            line.to_owned()
        };
        text.push_str(&line);
        text.push('\n');
    }
    let path = dir.join(format!("full-size-{}hz.toml", (1.0 / period_s).round()));
    std::fs::write(&path, text)?;
    Ok(path)
}

/// The bench's runs, numbered for their work directories.
struct Bench {
    demo: PathBuf,
    dir: PathBuf,
    seconds: f64,
    n: usize,
}

impl Bench {
    fn run(&mut self, s: &Setting<'_>) -> anyhow::Result<Run> {
        self.n += 1;
        let work_dir = self.dir.join(format!("run-{}", self.n));
        let scenario = distributed::scenario_at(&self.dir, s.period_s, self.seconds)?;
        let timeout = Duration::from_secs_f64(self.seconds * 3.0 + 60.0);
        if s.chain == Chain::Direct {
            let launcher = Launcher {
                plant: (self.demo.clone(), vec!["plant-sim".into(), "serve".into()]),
                controller: (self.demo.clone(), vec!["controller".into()]),
            };
            let spec = LoopSpec {
                scenario,
                law: LawName::Irl,
                cranes: vec![1],
                deadline_ms: 5000,
                work_dir,
                realtime: true,
                spin_us: 0,
                realtime_priority: s.priority,
                loop_cpus: s.loop_cpus.map(str::to_owned),
                controller_connect: vec![],
                via_router: None,
            };
            let _load = if s.loaded { Some(Load::start()?) } else { None };
            let outcome = distributed::run_lockstep(&launcher, &spec, timeout)?;
            return Ok(Run::of(&outcome.plants[0]));
        }
        let mut launcher = HilLauncher::demo(&self.demo);
        let crane = &mut launcher.emulated_crane;
        let mut chrt = vec!["-f".to_owned(), PRIORITY.to_string()];
        chrt.push(crane.0.display().to_string());
        chrt.append(&mut crane.1);
        *crane = (PathBuf::from("chrt"), chrt);
        // A site of its own per run, its router at the loop's priority.
        let site = if s.chain == Chain::Deployed {
            Some(TestSite::for_cranes(&format!("rt-load-{}", self.n), &[1])?)
        } else {
            None
        };
        let mut router = distributed::Children::default();
        if let Some(site) = &site {
            let flags = distributed::realtime_flags(s.priority, s.loop_cpus);
            site.start_router_with(&mut router, &self.demo, &flags)?;
        }
        let spec = HilSpec {
            scenario,
            can_config: can_file_at(&self.dir, s.period_s)?,
            law: LawName::Irl,
            periods: (self.seconds / s.period_s).round() as u64,
            work_dir,
            inject: vec![],
            deadline_ms: 5000,
            realtime: true,
            can_interface: None,
            realtime_priority: s.priority,
            loop_cpus: s.loop_cpus.map(str::to_owned),
            via_router: site.as_ref().map(|t| HilRouterClients {
                gateway: t.site.crane_client_config("gateway", 1),
                controller: t.site.crane_client_config("controller", 1),
            }),
        };
        let _load = if s.loaded { Some(Load::start()?) } else { None };
        let outcome = lab::hil::run_hil(&launcher, &spec, timeout)?;
        let gateway = outcome
            .gateway
            .ok_or_else(|| anyhow::anyhow!("the gateway left no summary"))?;
        let mut run = Run::of(&gateway.edge);
        (run.missed, run.periods) = misses_once_answered(&spec.gateway_record())?;
        Ok(run)
    }
}

/// The gateway's missed periods from the first sample a command answered
/// on, and the periods since, from its run record. In real time the
/// gateway runs its SYNCs from the drives' bring-up on, whether a
/// controller is there yet or not (a crane's mode: its watchdog holds the
/// couple), and the controller is still starting meanwhile (seconds under
/// load); the direct chain's plant waits for the controller instead. The
/// start is not the loop's latency, so both are counted from the first
/// answer. A sample whose answer was not accepted in time is marked on
/// the next one (StatusBits::DEADLINE_MISSED).
fn misses_once_answered(record: &Path) -> anyhow::Result<(u64, u64)> {
    let (states, commands) = distributed::read_record(record)?;
    let Some(first) = commands.iter().map(|c| c.answers_state_seq).min() else {
        anyhow::bail!("{}: no command answered any sample", record.display());
    };
    let after: Vec<_> = states.iter().filter(|s| s.seq > first).collect();
    let missed = after
        .iter()
        .filter(|s| s.status.contains(protocol::StatusBits::DEADLINE_MISSED))
        .count();
    Ok((missed as u64, after.len() as u64))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let seconds = env_or("RTG_RT_LOAD_SECONDS", 10) as f64;
    let pairs = env_or("RTG_RT_LOAD_PAIRS", 3).max(1);
    let chains: Vec<Chain> = std::env::var("RTG_RT_LOAD_CHAINS")
        .unwrap_or_else(|_| "direct,hil,deployed".into())
        .split(',')
        .map(|c| match c.trim() {
            "direct" => Ok(Chain::Direct),
            "hil" => Ok(Chain::Hil),
            "deployed" => Ok(Chain::Deployed),
            other => {
                anyhow::bail!("RTG_RT_LOAD_CHAINS: {other:?} is none of direct, hil, deployed")
            }
        })
        .collect::<anyhow::Result<_>>()?;
    let dir = std::env::temp_dir().join(format!("rtg-bench-rt-load-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let mut bench = Bench {
        demo: PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed")),
        dir: dir.clone(),
        seconds,
        n: 0,
    };
    println!("{seconds} s per run, {pairs} idle/loaded pairs per setting, one series");
    println!();
    println!(
        "| chain | rate | priority | load | p50 / us | p99 / us | p99.9 / us | max / us | missed |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut summary = Vec::new();
    for &chain in &chains {
        // A CAN bus at 1 Mbit/s cannot carry this crane's cycle at 1 kHz
        // (1.03 ms of frames with worst-case stuffing; the gateway refuses
        // the period): the HIL chains' fast rate is 500 Hz (51 % load).
        let fast = if chain == Chain::Direct {
            ("1 kHz", 0.001)
        } else {
            ("500 Hz", 0.002)
        };
        for (rate, period_s) in [("100 Hz", 0.01), fast] {
            for (priority, loop_cpus) in [
                (None, None),
                (Some(PRIORITY), None),
                (Some(PRIORITY), Some("1")),
            ] {
                let setting = format!(
                    "{}{}",
                    priority.map_or("normal".to_owned(), |p| format!("FIFO {p}")),
                    loop_cpus.map_or(String::new(), |c| format!(", loop on CPU {c}"))
                );
                let mut ratios = Vec::new();
                let (mut missed, mut periods) = (0, 0);
                for _ in 0..pairs {
                    let at = |loaded| Setting {
                        chain,
                        period_s,
                        priority,
                        loop_cpus,
                        loaded,
                    };
                    let idle = bench.run(&at(false))?;
                    let loaded = bench.run(&at(true))?;
                    for (load, r) in [("idle", idle), ("loaded", loaded)] {
                        println!(
                            "| {} | {rate} | {setting} | {load} | {:.0} | {:.0} | {:.0} | {:.0} | {} of {} |",
                            chain.name(),
                            r.p50,
                            r.p99,
                            r.p999,
                            r.max,
                            r.missed,
                            r.periods
                        );
                    }
                    ratios.push(loaded.p99 / idle.p99);
                    missed += loaded.missed;
                    periods += loaded.periods;
                }
                summary.push(format!(
                    "| {} | {rate} | {setting} | {:.2} | {missed} of {periods} ({:.3} %) |",
                    chain.name(),
                    median(ratios),
                    100.0 * missed as f64 / periods.max(1) as f64
                ));
            }
        }
    }
    println!();
    println!(
        "| chain | rate | priority | loaded p99 / idle p99, median of pairs | missed under load |"
    );
    println!("|---|---|---|---|---|");
    for s in &summary {
        println!("{s}");
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
