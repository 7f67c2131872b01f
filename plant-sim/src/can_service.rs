//! `rtg-plant-sim serve-can`: the scenario's crane as CAN devices on a
//! virtual bus (socketcand), or on a SocketCAN interface of the kernel
//! (`--can-interface vcan0`), driven by the physics one control period per
//! SYNC: the hardware a gateway (or your own CANopen master) talks to where
//! there is no crane.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context};
use protocol::can::CanFrame;
use serde::Serialize;

use crate::config::PlantScenario;
use crate::devices::crane::{CraneBusConfig, EmulatedCrane};
use crate::devices::fault::{Fault, Injection};
use crate::devices::BusDevice;
use crate::sim::Simulation;
use crate::vbus::VirtualBus;

/// `serve-can` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeCanArgs {
    /// Scenario file (TOML): the physics.
    #[arg(long)]
    pub scenario: PathBuf,
    /// The crane's CAN side (node ids, scaling, polarity), e.g.
    /// deploy/can/lab-rig.toml.
    #[arg(long)]
    pub can_config: PathBuf,
    /// Where the virtual bus listens (socketcand).
    #[arg(long, default_value = "127.0.0.1:29536")]
    pub listen: String,
    /// Attach the devices to this SocketCAN interface (vcan0, can0)
    /// instead of serving a virtual bus: the gateway and tools then meet
    /// them on the kernel's own CAN stack. The kernel's bus has no timing
    /// model of ours (vcan delivers at once; a real interface at its
    /// bitrate), so the summary's bus load is 0.
    #[arg(long, value_name = "IFACE")]
    pub can_interface: Option<String>,
    /// The bus's name.
    #[arg(long, default_value = "can0")]
    pub bus: String,
    /// Bitrate, bit/s (default: the CAN file's `can.bitrate_bit_s`, the
    /// bitrate the gateway checks its period against).
    #[arg(long)]
    pub bitrate: Option<u32>,
    /// A fault at a SYNC, `SYNC:FAULT` (repeatable), e.g. `300:silence
    /// drive2`, `500:fault drive1`, `200:freeze encoder`, `100:flood 400`,
    /// `50:malformed`, `60:bus-error`. Faults can also be typed on standard
    /// input, one per line, applied at the next SYNC.
    #[arg(long = "inject", value_name = "SYNC:FAULT")]
    pub inject: Vec<Injection>,
    /// Record every frame on the bus to this candump -l log.
    #[arg(long)]
    pub candump: Option<PathBuf>,
    /// End when the master that produced SYNCs disconnects, before the
    /// scenario's end (a killed gateway; the summary then shows what the
    /// drives did by themselves). Without it, masters and tools may come
    /// and go (scan, sdo, jog, then the gateway).
    #[arg(long)]
    pub until_master_leaves: bool,
}

/// What a run did, printed as JSON at the end.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct ServeCanSummary {
    /// SYNCs handled (periods simulated).
    pub syncs: u64,
    /// Frames carried by the bus.
    pub frames: u64,
    /// Bus load over the run.
    pub bus_load: f64,
    /// Final true twist angle, degrees.
    pub twist_angle_deg: f64,
    /// Faults applied: `SYNC:FAULT`.
    pub faults: Vec<String>,
    /// Lines written to the candump log.
    pub candump_lines: u64,
    /// Each drive's CiA 402 state at the end (a drive whose master died
    /// must be in Fault by then, by its own consumer heartbeat and RPDO
    /// timeout).
    pub drive_states: Vec<String>,
    /// Each drive's position at the end, counts.
    pub drive_positions_counts: Vec<i32>,
    /// Targets the drives took outside their software limits while
    /// enabled: each a jump to the limit on a real drive, which clamps
    /// them as the emulated ones do. A master must send none: every HIL
    /// run fails on one (a check on positions would read what the clamp
    /// has already made safe).
    #[serde(default)]
    pub targets_outside_limits: u64,
    /// The largest |target| the drives were sent while enabled, m, as the
    /// crane stands, before their limits clamp it: the commanded couple a
    /// test checks against the travel.
    #[serde(default)]
    pub largest_target_m: f64,
    /// Whether the run ended because the master left before the scenario's
    /// last period (a killed gateway), not at its end.
    pub master_left: bool,
}

impl ServeCanSummary {
    /// The summary of a run that carried `frames` at `bus_load`.
    fn of(
        c: &EmulatedCrane,
        frames: u64,
        bus_load: f64,
        candump_lines: u64,
        master_left: bool,
    ) -> Self {
        ServeCanSummary {
            syncs: c.syncs(),
            frames,
            bus_load,
            twist_angle_deg: c.simulation().sample().true_twist_angle_rad.to_degrees(),
            faults: c
                .applied()
                .iter()
                .map(|(sync, f)| format!("{sync}:{f}"))
                .collect(),
            candump_lines,
            drive_states: c
                .drives()
                .iter()
                .map(|d| format!("{:?}", d.state()))
                .collect(),
            drive_positions_counts: c.drives().iter().map(|d| d.position()).collect(),
            targets_outside_limits: c.targets_outside_limits(),
            largest_target_m: c.largest_target_m(),
            master_left,
        }
    }
}

/// Lets the bus own a device that the service still reads.
struct Shared(Arc<Mutex<EmulatedCrane>>);

impl BusDevice for Shared {
    fn on_frame(&mut self, frame: &CanFrame, now_ns: u64) -> Vec<CanFrame> {
        self.0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .on_frame(frame, now_ns)
    }
    fn poll(&mut self, now_ns: u64) -> Vec<CanFrame> {
        self.0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .poll(now_ns)
    }
    fn next_poll_ns(&self) -> Option<u64> {
        self.0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .next_poll_ns()
    }
}

/// Serves the crane until the scenario's last period has been simulated.
pub fn serve_can(args: &ServeCanArgs) -> anyhow::Result<ServeCanSummary> {
    let text = std::fs::read_to_string(&args.scenario)
        .with_context(|| format!("reading {}", args.scenario.display()))?;
    let scenario = PlantScenario::from_toml_str(&text)
        .with_context(|| format!("in scenario {}", args.scenario.display()))?;
    let can_text = std::fs::read_to_string(&args.can_config)
        .with_context(|| format!("reading {}", args.can_config.display()))?;
    let config = CraneBusConfig::from_crane_file(&can_text)
        .with_context(|| format!("in {}", args.can_config.display()))?;
    let bitrate = args.bitrate.unwrap_or(config.bitrate_bit_s);
    let sim = Simulation::new(&scenario)
        .with_context(|| format!("in scenario {}", args.scenario.display()))?;
    let mut emulated = EmulatedCrane::new(sim, config);
    emulated.schedule(&args.inject);
    let crane = Arc::new(Mutex::new(emulated));
    if let Some(iface) = &args.can_interface {
        return serve_on_interface(args, iface, crane, scenario.sample_count());
    }
    let bus = VirtualBus::start(&args.listen, &args.bus, bitrate)
        .with_context(|| format!("listening on {}", args.listen))?;
    if let Some(path) = &args.candump {
        let file = std::fs::File::create(path)
            .with_context(|| format!("creating candump log {}", path.display()))?;
        // Unbuffered: one write per frame, so a killed process leaves a
        // log complete up to its last frame.
        bus.record(Box::new(file));
    }
    bus.attach(Box::new(Shared(crane.clone())));
    spawn_stdin_faults(crane.clone());
    eprintln!("emulated crane on socketcand://{}/{}", bus.addr(), args.bus);
    let periods = scenario.sample_count();
    let mut master_seen = false;
    loop {
        std::thread::sleep(Duration::from_millis(5));
        let clients = bus.stats().raw_clients;
        master_seen |= clients > 0;
        // Never ask the bus for anything while holding the crane (see below).
        let c = crane.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(e) = c.error() {
            bail!("the simulation failed: {e}");
        }
        // Samples 0..=periods: one SYNC each; then the master may finish
        // its last period before the bus goes away (5 s at most). A master
        // that leaves before (killed) ends the run too: the drives have
        // faulted by themselves by then, which the summary shows.
        let master_left = args.until_master_leaves
            && master_seen
            && clients == 0
            && c.syncs() > 0
            && c.syncs() <= periods;
        if c.syncs() > periods || master_left {
            drop(c);
            if !master_left {
                let linger = std::time::Instant::now() + Duration::from_secs(5);
                while bus.stats().raw_clients > 0 && std::time::Instant::now() < linger {
                    std::thread::sleep(Duration::from_millis(5));
                }
            } else {
                // Time for the drives' own timeouts to act on the bus.
                std::thread::sleep(Duration::from_millis(500));
            }
            // The bus before the crane: the bus's threads take the bus's
            // lock, then the crane's (a frame delivered to the devices), so
            // holding the crane's while asking for the bus's deadlocks.
            let stats = bus.stats();
            let candump_lines = bus.finish_recording().context("writing the candump log")?;
            let c = crane.lock().unwrap_or_else(|e| e.into_inner());
            return Ok(ServeCanSummary::of(
                &c,
                stats.frames,
                stats.load,
                candump_lines,
                master_left,
            ));
        }
    }
}

/// How long the bus must be quiet before a master that produced SYNCs is
/// taken to have left (the gateway's heartbeat alone is every 100 ms).
const MASTER_GONE_AFTER: Duration = Duration::from_secs(1);

/// `serve-can --can-interface`: the devices on a kernel interface. One
/// thread: each frame read (with the kernel's receive time) goes to the
/// devices and their answers onto the interface; between frames the
/// devices' timers run (heartbeats, EMCY). The run ends as the virtual
/// bus's does: after the scenario's last SYNC once the master is done, or
/// when the master leaves (`--until-master-leaves`).
fn serve_on_interface(
    args: &ServeCanArgs,
    iface: &str,
    crane: Arc<Mutex<EmulatedCrane>>,
    periods: u64,
) -> anyhow::Result<ServeCanSummary> {
    let lock = || crane.lock().unwrap_or_else(|e| e.into_inner());
    let mut io = InterfaceIo {
        bus: canbus::socketcan::SocketCanBus::open(iface)
            .with_context(|| format!("attaching to CAN interface {iface}"))?,
        iface: iface.to_owned(),
        log: match &args.candump {
            Some(path) => Some(
                std::fs::File::create(path)
                    .with_context(|| format!("creating candump log {}", path.display()))?,
            ),
            None => None,
        },
        candump_lines: 0,
        frames: 0,
        dropped: 0,
    };
    spawn_stdin_faults(crane.clone());
    eprintln!("emulated crane on socketcan://{iface}");
    let epoch = Instant::now();
    let mut last_heard: Option<Instant> = None;
    let mut ending: Option<(Instant, bool)> = None;
    use canbus::CanBus;
    loop {
        let now_ns = epoch.elapsed().as_nanos() as u64;
        let (timed, next_poll) = {
            let mut c = lock();
            if let Some(e) = c.error() {
                bail!("the simulation failed: {e}");
            }
            let due = c.next_poll_ns().is_some_and(|t| t <= now_ns);
            let timed = if due { c.poll(now_ns) } else { Vec::new() };
            (timed, c.next_poll_ns())
        };
        io.send(timed)?;
        let left_ns = next_poll.map(|t| t.saturating_sub(epoch.elapsed().as_nanos() as u64));
        let wait = left_ns
            .map_or(POLL_AT_MOST, Duration::from_nanos)
            .min(POLL_AT_MOST);
        if let Some(r) = io.bus.recv(wait).context("reading the CAN interface")? {
            io.frames += 1;
            last_heard = Some(Instant::now());
            io.record(&r.frame, r.time)?;
            // The devices' clock at the kernel's receive time.
            let age = SystemTime::now().duration_since(r.time).unwrap_or_default();
            let at_ns = epoch.elapsed().saturating_sub(age).as_nanos() as u64;
            let answers = lock().on_frame(&r.frame, at_ns);
            io.send(answers)?;
        }
        let syncs = lock().syncs();
        let quiet = last_heard.is_some_and(|t| t.elapsed() > MASTER_GONE_AFTER);
        if ending.is_none() {
            if syncs > periods {
                ending = Some((Instant::now() + Duration::from_secs(5), false));
            } else if args.until_master_leaves && syncs > 0 && quiet {
                // Time for the drives' own timeouts to act on the bus.
                ending = Some((Instant::now() + Duration::from_millis(500), true));
            }
        }
        // After the last SYNC: until the master is quiet (it finishes its
        // last period), 5 s at most.
        let Some((until, master_left)) = ending else {
            continue;
        };
        if Instant::now() < until && (master_left || !quiet) {
            continue;
        }
        if io.dropped > 0 {
            tracing::warn!(
                dropped = io.dropped,
                "frames dropped: the interface's transmit queue was full"
            );
        }
        let c = lock();
        return Ok(ServeCanSummary::of(
            &c,
            io.frames,
            0.0,
            io.candump_lines,
            master_left,
        ));
    }
}

/// How long the interface loop waits for a frame before it runs the
/// devices' timers again.
const POLL_AT_MOST: Duration = Duration::from_millis(5);

/// The kernel interface with its candump log and counts.
struct InterfaceIo {
    bus: canbus::socketcan::SocketCanBus,
    iface: String,
    log: Option<std::fs::File>,
    candump_lines: u64,
    frames: u64,
    dropped: u64,
}

impl InterfaceIo {
    /// Sends the devices' frames; one the transmit queue refuses is
    /// dropped and counted, as a device's CAN controller drops it.
    fn send(&mut self, frames: Vec<CanFrame>) -> anyhow::Result<()> {
        use canbus::CanBus;
        for f in frames {
            match self.bus.send(&f) {
                Ok(()) => {
                    self.frames += 1;
                    self.record(&f, SystemTime::now())?;
                }
                Err(canbus::BusError::TransmitQueueFull(_)) => self.dropped += 1,
                Err(e) => return Err(e).context("sending on the CAN interface"),
            }
        }
        Ok(())
    }

    /// One candump -l line (unbuffered: a killed process leaves a complete
    /// log).
    fn record(&mut self, frame: &CanFrame, at: SystemTime) -> anyhow::Result<()> {
        use std::io::Write;
        let Some(out) = self.log.as_mut() else {
            return Ok(());
        };
        let since = at.duration_since(UNIX_EPOCH).unwrap_or_default();
        let line = protocol::can::candump::LogLine {
            secs: since.as_secs(),
            nanos: since.subsec_nanos(),
            interface: self.iface.clone(),
            frame: *frame,
        };
        writeln!(out, "{}", line.format()).context("writing the candump log")?;
        self.candump_lines += 1;
        Ok(())
    }
}

/// Faults typed on standard input, one per line, applied at the next
/// SYNC; a line that is not a fault is reported and ignored.
fn spawn_stdin_faults(crane: Arc<Mutex<EmulatedCrane>>) {
    let _ = std::thread::Builder::new()
        .name("stdin-faults".into())
        .spawn(move || {
            for line in std::io::stdin().lines() {
                let Ok(line) = line else { break };
                if line.trim().is_empty() {
                    continue;
                }
                match line.parse::<Fault>() {
                    Ok(f) => crane.lock().unwrap_or_else(|e| e.into_inner()).inject(f),
                    Err(e) => eprintln!("{e}"),
                }
            }
        });
}
