//! `rtg-demo`: the distributed loop in one command. For each controller it
//! starts plant-sim and the controller as separate processes (this
//! executable's own `plant-sim serve` and `controller` subcommands, the same
//! code as the `rtg-plant-sim` and `rtg-controller` binaries), runs the
//! scenario in lockstep over Zenoh, and prints the Table-1 comparison; with
//! `--plot` it draws the figure from the runs' records.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

use crate::distributed::{self, Launcher, LoopSpec, INTERRUPTED};
use crate::presets::{describe_in, Kind, Source};
use crate::scenario::Scenario;
use anyhow::{bail, Context};
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use controller::LawName;

#[derive(Parser)]
#[command(
    name = "rtg-demo",
    version,
    about = "Run the distributed loop (plant-sim + controller over Zenoh) on a scenario",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    service: Option<Service>,
    #[command(flatten)]
    demo: DemoArgs,
}

#[derive(clap::Args)]
struct DemoArgs {
    /// A scenario file (TOML), or a built-in preset by name (the list is
    /// filled in from the presets at start).
    #[arg(long, default_value = "paper-digital")]
    scenario: String,
    /// Run only this controller: none, lqr, adaptive, irl, irl_pi.
    #[arg(long)]
    controller: Option<String>,
    /// Draw the figure here (.png or .svg).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Write a report here (.png or .svg): the figure's panels and the
    /// histogram of each run's loop round trip.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Lockstep deadline, ms.
    #[arg(long, default_value_t = 1000)]
    deadline_ms: u64,
    /// Keep the sockets and run records in this directory (default: a
    /// temporary one, removed at the end).
    #[arg(long)]
    keep: Option<PathBuf>,
    /// Run one controller (default irl) live on the wall clock, with a
    /// progress bar and a live line of angle, command and latency.
    #[arg(long)]
    realtime: bool,
    /// Real time: the services' busy-poll window around each expected
    /// message, µs (0, the default, blocks; see BENCHMARKS.md for why).
    #[arg(long, default_value_t = 0)]
    spin_us: u64,
    /// Hardware in the loop: each controller through the gateway and the
    /// emulated CAN bus (three processes: plant-sim serve-can, the gateway,
    /// the controller), in lockstep, with this crane CAN file.
    #[arg(long, value_name = "CAN_FILE", num_args = 0..=1, default_missing_value = "full-size")]
    hil: Option<String>,
    /// With --hil: the emulated crane and the gateway meet on this
    /// SocketCAN interface (vcan0, can0: the kernel's own CAN stack)
    /// instead of the emulated crane's socketcand bus.
    #[arg(long, value_name = "IFACE", requires = "hil")]
    can_interface: Option<String>,
}

#[derive(Subcommand)]
enum Service {
    /// The plant-sim service (as `rtg-plant-sim`).
    #[command(name = "plant-sim", hide = true)]
    PlantSim {
        #[command(subcommand)]
        command: PlantCommand,
    },
    /// The controller service (as `rtg-controller`).
    #[command(hide = true)]
    Controller(controller::service::ControllerArgs),
    /// The gateway (as `rtg-gateway`).
    #[command(hide = true)]
    Gateway {
        #[command(subcommand)]
        command: GatewayCommand,
    },
    /// Echo every payload on rtg/bench/<id>/ping back on .../pong from
    /// Zenoh's receive thread: the transport's floor, for the benchmarks.
    #[command(hide = true)]
    Echo {
        /// The benchmark's id (its key prefix).
        #[arg(long)]
        id: u32,
        #[command(flatten)]
        zenoh: net::ZenohArgs,
    },
    /// A UDP echo on loopback for the benchmarks' OS floor; prints its port.
    #[command(hide = true)]
    UdpEcho,
    /// The operator and commissioning tool (as `rtg-ctl`).
    #[command(hide = true)]
    Ctl {
        #[command(subcommand)]
        verb: gateway::ctl::Verb,
    },
    /// The site's router and make-site (as `rtg-router`).
    #[command(hide = true)]
    Router {
        #[command(subcommand)]
        command: router::Command,
    },
    /// The monitor's recorder and export (as `rtg-monitor`).
    #[command(hide = true)]
    Monitor {
        #[command(subcommand)]
        command: monitor::cli::Command,
    },
    /// A run's metrics (settling time, largest |u|, overshoot, IAE) from
    /// its records, as JSON: for runs made by hand (tests/vm/netem.sh).
    #[command(hide = true)]
    Evaluate {
        /// The scenario the run used (its settling band).
        #[arg(long)]
        scenario: String,
        /// The law the controller ran: lqr, adaptive, irl, irl_pi.
        #[arg(long, default_value = "irl")]
        law: String,
        /// The plant's (or gateway's) run record.
        #[arg(long)]
        plant_record: PathBuf,
        /// The controller's run record of the crane.
        #[arg(long)]
        controller_record: PathBuf,
    },
}

#[derive(Subcommand)]
enum PlantCommand {
    Serve(plant_sim::service::ServeArgs),
    ServeCan(plant_sim::can_service::ServeCanArgs),
    Simulate(plant_sim::simulate::SimulateArgs),
    ExportFmu(plant_sim::fmu_export::ExportFmuArgs),
}

#[derive(Subcommand)]
enum GatewayCommand {
    Run(Box<gateway::service::RunArgs>),
    Replay(gateway::replay::ReplayArgs),
}

/// The `rtg-demo` command line: the demo by default, or one service as a
/// subcommand (the test bench starts the services this way).
pub fn main() -> anyhow::Result<()> {
    let cli = Cli::from_arg_matches(&describe_in(Cli::command()).get_matches())?;
    // The router's audit trail, as rtg-router's.
    if matches!(
        cli.service,
        Some(Service::Router {
            command: router::Command::Run { .. }
        })
    ) {
        router::audit::init_logging();
    } else {
        net::init_logging();
    }
    match cli.service {
        Some(Service::PlantSim {
            command: PlantCommand::Serve(args),
        }) => {
            // One line per crane, so one crane prints what it always did.
            for summary in plant_sim::service::serve(&args)? {
                println!("{}", serde_json::to_string(&summary)?);
            }
            Ok(())
        }
        Some(Service::PlantSim {
            command: PlantCommand::ServeCan(args),
        }) => {
            let summary = plant_sim::can_service::serve_can(&args)?;
            println!("{}", serde_json::to_string(&summary)?);
            Ok(())
        }
        Some(Service::PlantSim {
            command: PlantCommand::Simulate(args),
        }) => plant_sim::simulate::run(&args),
        Some(Service::PlantSim {
            command: PlantCommand::ExportFmu(args),
        }) => plant_sim::fmu_export::run(&args),
        Some(Service::Gateway {
            command: GatewayCommand::Run(args),
        }) => {
            let summary = gateway::service::run(&args)?;
            println!("{}", serde_json::to_string(&summary)?);
            Ok(())
        }
        Some(Service::Gateway {
            command: GatewayCommand::Replay(args),
        }) => {
            let summary = gateway::replay::replay_files(&args)?;
            println!("{}", serde_json::to_string(&summary)?);
            Ok(())
        }
        Some(Service::Ctl { verb }) => {
            print!("{}", gateway::ctl::run(&verb)?);
            Ok(())
        }
        Some(Service::Controller(args)) => {
            for summary in controller::service::run(&args)? {
                println!("{}", serde_json::to_string(&summary)?);
            }
            Ok(())
        }
        Some(Service::Router { command }) => router::execute(command),
        Some(Service::Monitor { command }) => monitor::cli::execute(command),
        Some(Service::Echo { id, zenoh }) => crate::floor::echo(id, &zenoh),
        Some(Service::UdpEcho) => crate::floor::udp_echo(),
        Some(Service::Evaluate {
            scenario,
            law,
            plant_record,
            controller_record,
        }) => {
            let (scenario, _) = Scenario::resolve(&scenario, &[])?;
            let law = LawName::from_key(&law)
                .ok_or_else(|| anyhow::anyhow!("--law {law}: not lqr, adaptive, irl or irl_pi"))?;
            let run = distributed::run_from_records(
                law,
                &plant_record,
                &controller_record,
                scenario.evaluation.settle_band_deg,
            )?;
            println!("{}", serde_json::to_string(&run.metrics)?);
            Ok(())
        }
        None => demo(&cli.demo),
    }
}

fn demo(args: &DemoArgs) -> anyhow::Result<()> {
    ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    let (scenario, source) = Scenario::resolve(&args.scenario, &[])
        .with_context(|| format!("in scenario {}", args.scenario))?;
    let laws = LawName::selection(args.controller.as_deref()).map_err(anyhow::Error::msg)?;
    let (work_dir, temporary) = match &args.keep {
        Some(dir) => (dir.clone(), false),
        None => (
            std::env::temp_dir().join(format!("rtg-demo-{}", std::process::id())),
            true,
        ),
    };
    let launcher = Launcher::this_executable()?;
    // The services take files: a preset is written into the run's directory.
    let presets_dir = work_dir.join("presets");
    let scenario_path = source
        .to_file(&presets_dir)
        .with_context(|| format!("writing {source} into {}", presets_dir.display()))?;
    if args.realtime {
        let law = match args.controller {
            Some(_) => laws[0],
            None => LawName::Irl,
        };
        let spec = LoopSpec {
            scenario: scenario_path,
            law,
            cranes: vec![1],
            deadline_ms: args.deadline_ms,
            work_dir: work_dir.join("realtime"),
            realtime: true,
            spin_us: args.spin_us,
            realtime_priority: None,
            loop_cpus: None,
            controller_connect: vec![],
            via_router: None,
        };
        let result = realtime(&launcher, &spec, &scenario);
        if temporary {
            let _ = std::fs::remove_dir_all(&work_dir);
        }
        return result;
    }
    if let Some(can_file) = &args.hil {
        let result = Source::resolve(Kind::CanFile, can_file)
            .map_err(anyhow::Error::from)
            .and_then(|can| {
                let path = can
                    .to_file(&presets_dir)
                    .with_context(|| format!("writing {can} into {}", presets_dir.display()))?;
                hil(
                    &scenario,
                    &scenario_path,
                    &path,
                    &laws,
                    &work_dir,
                    args.can_interface.as_deref(),
                    args.deadline_ms,
                )
            });
        if temporary {
            let _ = std::fs::remove_dir_all(&work_dir);
        }
        return result;
    }
    let result = lockstep_comparison(
        args,
        &launcher,
        (&scenario, &scenario_path),
        &laws,
        &work_dir,
    );
    if temporary {
        let _ = std::fs::remove_dir_all(&work_dir);
    }
    result
}

/// Every law in lockstep, each as plant-sim + controller processes over
/// Zenoh: the table of the paper's metrics, and the figure and report if
/// asked for.
fn lockstep_comparison(
    args: &DemoArgs,
    launcher: &Launcher,
    (scenario, scenario_path): (&Scenario, &std::path::Path),
    laws: &[LawName],
    work_dir: &std::path::Path,
) -> anyhow::Result<()> {
    let mut runs = Vec::new();
    let mut rows = Vec::new();
    let mut round_trips = Vec::new();
    println!(
        "{}: {} controllers, each as plant-sim + controller processes over Zenoh, in lockstep",
        scenario.name,
        laws.len()
    );
    for (i, law) in laws.iter().enumerate() {
        let spec = LoopSpec {
            scenario: scenario_path.to_path_buf(),
            law: *law,
            cranes: vec![1],
            deadline_ms: args.deadline_ms,
            work_dir: work_dir.join(law.key()),
            realtime: false,
            spin_us: 0,
            realtime_priority: None,
            loop_cpus: None,
            controller_connect: vec![],
            via_router: None,
        };
        let started = std::time::Instant::now();
        let outcome = distributed::run_lockstep(launcher, &spec, Duration::from_secs(600))
            .with_context(|| format!("the {} loop", law.key()))?;
        let wall = started.elapsed().as_secs_f64();
        let run = distributed::run_from_records(
            *law,
            &spec.record(1),
            &spec.controller_records().join("crane-1.rtgrun"),
            scenario.evaluation.settle_band_deg,
        )?;
        eprintln!(
            "[{}/{}] {} done in {wall:.2} s",
            i + 1,
            laws.len(),
            law.key()
        );
        rows.push((outcome.plants[0].clone(), wall));
        round_trips.push(distributed::round_trips(&spec.record(1))?);
        runs.push(run);
    }
    print_table(&runs, &rows);
    if let Some(path) = &args.plot {
        crate::plot::draw(
            path,
            &format!(
                "{} over Zenoh (initial twist {} deg)",
                scenario.name, scenario.plant.simulation.initial_twist_deg
            ),
            &runs,
        )?;
        println!("figure written to {}", path.display());
    }
    if let Some(path) = &args.report {
        crate::plot::draw_report(
            path,
            &format!(
                "{}: plant-sim + controller over Zenoh, lockstep",
                scenario.name
            ),
            &runs,
            crate::plot::Latency {
                caption: "loop round trip: state published -> its command received (share of samples, 20 bins to p99.9)",
                per_run_ns: &round_trips,
            },
        )?;
        println!("report written to {}", path.display());
    }
    Ok(())
}

/// The lockstep runs' table: the paper's metrics, misses, determinism and
/// the loop's round trip.
fn print_table(runs: &[crate::experiment::Run], rows: &[(plant_sim::service::ServeSummary, f64)]) {
    println!(
        "{:<10} {:>12} {:>11} {:>10} {:>14} {:>10} {:>8} {:>13} {:>9}",
        "controller",
        "max|phi|/deg",
        "settling/s",
        "max|u|/m",
        "overshoot/deg",
        "IAE/deg s",
        "misses",
        "deterministic",
        "rtt p50/us"
    );
    for (run, (plant, _)) in runs.iter().zip(rows) {
        let m = &run.metrics;
        println!(
            "{:<10} {:>12.3} {:>11} {:>10.3} {:>14.3} {:>10.3} {:>8} {:>13} {:>9.1}",
            run.law.key(),
            m.max_abs_phi_deg,
            m.settling_time_s
                .map_or("never".to_owned(), |t| format!("{t:.2}")),
            m.max_abs_u_m,
            m.overshoot_deg,
            m.iae_deg_s,
            plant.missed_deadlines,
            if plant.deterministic { "yes" } else { "NO" },
            plant.round_trip.p50_ns as f64 / 1000.0,
        );
    }
}

/// One controller live: the services on the wall clock, watched through a
/// Zenoh session of our own on the plant's socket.
fn realtime(launcher: &Launcher, spec: &LoopSpec, scenario: &Scenario) -> anyhow::Result<()> {
    use indicatif::{ProgressBar, ProgressStyle};
    use net::zenoh::Wait;
    use std::sync::{Arc, Mutex};

    let mut children = distributed::Children::default();
    let plants = distributed::start_plants(launcher, spec, &mut children)?;
    let controller = children.push("controller", distributed::start_controller(launcher, spec)?);
    let session = net::open(&net::ZenohArgs::connecting(&spec.plant_endpoint(1)))?;
    #[derive(Default)]
    struct Live {
        seq: u64,
        angle_deg: f64,
        command_m: f64,
        rtt_p50_us: f64,
        rtt_p99_us: f64,
        missed: u64,
    }
    let live = Arc::new(Mutex::new(Live::default()));
    let (l1, l2, l3) = (live.clone(), live.clone(), live.clone());
    let _s = session
        .declare_subscriber(protocol::keys::state(1))
        .callback(move |s| {
            if let Ok(x) = protocol::decode::<protocol::StateSample>(&s.payload().to_bytes()) {
                let mut l = l1.lock().unwrap_or_else(|e| e.into_inner());
                l.seq = x.seq;
                l.angle_deg = x.twist_angle_rad.to_degrees();
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let _c = session
        .declare_subscriber(protocol::keys::command(1))
        .callback(move |s| {
            if let Ok(x) = protocol::decode::<protocol::ActuatorCommand>(&s.payload().to_bytes()) {
                l2.lock().unwrap_or_else(|e| e.into_inner()).command_m = x.skew_displacement_m;
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let _t = session
        .declare_subscriber(protocol::keys::loop_telemetry(1))
        .callback(move |s| {
            if let Ok(x) = protocol::decode::<protocol::LoopTelemetry>(&s.payload().to_bytes()) {
                let mut l = l3.lock().unwrap_or_else(|e| e.into_inner());
                l.rtt_p50_us = x.round_trip.p50_ns as f64 / 1e3;
                l.rtt_p99_us = x.round_trip.p99_ns as f64 / 1e3;
                l.missed += u64::from(x.missed_deadlines);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let samples = scenario.plant.sample_count();
    let period = scenario.plant.simulation.sample_period_s;
    println!(
        "{}: {} live on the wall clock at {:.0} Hz for {} s",
        scenario.name,
        spec.law.key(),
        1.0 / period,
        scenario.plant.simulation.duration_s
    );
    let bar = ProgressBar::new(samples);
    bar.set_style(
        ProgressStyle::with_template("[{bar:30}] {elapsed} {msg}").expect("static template"),
    );
    let finished = loop {
        children.check_running()?;
        if INTERRUPTED.load(Ordering::SeqCst) {
            bail!("interrupted");
        }
        {
            let l = live.lock().unwrap_or_else(|e| e.into_inner());
            bar.set_position(l.seq);
            bar.set_message(format!(
                "t {:5.1} s  phi {:+7.3} deg  u {:+6.3} m  rtt p50 {:6.1} us p99 {:6.1} us  misses {}",
                l.seq as f64 * period,
                l.angle_deg,
                l.command_m,
                l.rtt_p50_us,
                l.rtt_p99_us,
                l.missed
            ));
            if l.seq >= samples {
                break true;
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    bar.finish();
    drop((_s, _c, _t));
    let out = children.wait_output(plants[0], Duration::from_secs(30))?;
    let plant: plant_sim::service::ServeSummary = serde_json::from_str(out.trim())?;
    let _ = children.wait_output(controller, Duration::from_secs(20));
    let run = distributed::run_from_records(
        spec.law,
        &spec.record(1),
        &spec.controller_records().join("crane-1.rtgrun"),
        scenario.evaluation.settle_band_deg,
    )?;
    let m = run.metrics;
    println!(
        "{}: settling {} s, max |u| {:.3} m, overshoot {:.3} deg; {} of {} deadlines missed, {} overruns",
        spec.law.key(),
        m.settling_time_s.map_or("never".to_owned(), |t| format!("{t:.2}")),
        m.max_abs_u_m,
        m.overshoot_deg,
        plant.missed_deadlines,
        plant.samples.saturating_sub(1),
        plant.overruns
    );
    let p = |x: &protocol::Percentiles| {
        format!(
            "min {:.1} p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1} us",
            x.min_ns as f64 / 1e3,
            x.p50_ns as f64 / 1e3,
            x.p99_ns as f64 / 1e3,
            x.p999_ns as f64 / 1e3,
            x.max_ns as f64 / 1e3
        )
    };
    println!("loop round trip:      {}", p(&plant.round_trip));
    println!("controller residence: {}", p(&plant.controller_residence));
    if let Some(step) = &plant.fmu_step {
        // An FMU plant keeps up while its step stays well inside the physics step.
        println!("FMU step (fmi2DoStep): {}", p(step));
    }
    let _ = finished;
    Ok(())
}

/// `--hil`: each law through controller, gateway and the emulated CAN bus.
fn hil(
    scenario: &Scenario,
    scenario_path: &std::path::Path,
    can_file: &std::path::Path,
    laws: &[LawName],
    work_dir: &std::path::Path,
    can_interface: Option<&str>,
    deadline_ms: u64,
) -> anyhow::Result<()> {
    let launcher = crate::hil::HilLauncher::this_executable()?;
    println!(
        "{}: {} controllers, each through the gateway and the emulated CAN bus ({}{}), in lockstep",
        scenario.name,
        laws.len(),
        can_file.file_stem().unwrap_or_default().to_string_lossy(),
        can_interface.map_or(String::new(), |i| format!(", on {i}"))
    );
    println!(
        "{:<10} {:>12} {:>11} {:>10} {:>8} {:>10} {:>11} {:>13}",
        "controller",
        "max|phi|/deg",
        "settling/s",
        "max|u|/m",
        "misses",
        "CAN frames",
        "bring-up/ms",
        "rtt p50/us"
    );
    for law in laws {
        let spec = crate::hil::HilSpec {
            deadline_ms,
            can_interface: can_interface.map(str::to_owned),
            ..crate::hil::HilSpec::lockstep(
                scenario_path.to_owned(),
                can_file.to_owned(),
                *law,
                scenario.plant.sample_count(),
                work_dir.join(format!("hil-{}", law.key())),
            )
        };
        let outcome = crate::hil::run_hil(&launcher, &spec, Duration::from_secs(600))
            .with_context(|| format!("the {} HIL loop", law.key()))?;
        let run = distributed::run_from_records(
            *law,
            &spec.gateway_record(),
            &spec.controller_record(1),
            scenario.evaluation.settle_band_deg,
        )?;
        let g = outcome
            .gateway
            .as_ref()
            .context("the gateway left no summary")?;
        let m = &run.metrics;
        println!(
            "{:<10} {:>12.3} {:>11} {:>10.4} {:>8} {:>10} {:>11.1} {:>13.0}",
            law.key(),
            m.max_abs_phi_deg,
            m.settling_time_s.map_or("-".into(), |t| format!("{t:.2}")),
            m.max_abs_u_m,
            g.edge.missed_deadlines,
            g.bus_sent + g.bus_received,
            g.bring_up_ms[0].max(g.bring_up_ms[1]),
            g.edge.round_trip.p50_ns as f64 * 1e-3,
        );
    }
    Ok(())
}
