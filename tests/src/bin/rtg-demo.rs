//! `rtg-demo`: the distributed loop in one command. For each controller it
//! starts plant-sim and the controller as separate processes (this
//! executable's own `plant-sim serve` and `controller` subcommands, the same
//! code as the `rtg-plant-sim` and `rtg-controller` binaries), runs the
//! scenario in lockstep over Zenoh, and prints the Table-1 comparison; with
//! `--plot` it draws the figure from the runs' records.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::{bail, Context};
use bench::distributed::{self, Launcher, LoopSpec, INTERRUPTED};
use bench::scenario::Scenario;
use clap::{Parser, Subcommand};
use controller::LawName;

#[derive(Parser)]
#[command(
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
    /// Scenario file (TOML).
    #[arg(long, default_value = "scenarios/paper-digital.toml")]
    scenario: PathBuf,
    /// Run only this controller: none, lqr, adaptive, irl, irl_pi.
    #[arg(long)]
    controller: Option<String>,
    /// Draw the figure here (.png or .svg).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Lockstep deadline, ms.
    #[arg(long, default_value_t = 1000)]
    deadline_ms: u64,
    /// Keep the sockets and run records in this directory (default: a
    /// temporary one, removed at the end).
    #[arg(long)]
    keep: Option<PathBuf>,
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
}

#[derive(Subcommand)]
enum PlantCommand {
    Serve(plant_sim::service::ServeArgs),
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.service {
        Some(Service::PlantSim {
            command: PlantCommand::Serve(args),
        }) => {
            let summary = plant_sim::service::serve(&args)?;
            println!("{}", serde_json::to_string(&summary)?);
            Ok(())
        }
        Some(Service::Controller(args)) => {
            for summary in controller::service::run(&args)? {
                println!("{}", serde_json::to_string(&summary)?);
            }
            Ok(())
        }
        Some(Service::Echo { id, zenoh }) => bench::floor::echo(id, &zenoh),
        None => demo(&cli.demo),
    }
}

fn demo(args: &DemoArgs) -> anyhow::Result<()> {
    ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    let scenario = Scenario::load(&args.scenario, &[])
        .with_context(|| format!("in scenario {}", args.scenario.display()))?;
    let laws: Vec<LawName> = match &args.controller {
        None => LawName::ALL.to_vec(),
        Some(key) => match LawName::from_key(key) {
            Some(l) => vec![l],
            None => bail!(
                "--controller {key}: unknown; choose one of {}",
                LawName::ALL.map(|l| l.key()).join(", ")
            ),
        },
    };
    let (work_dir, temporary) = match &args.keep {
        Some(dir) => (dir.clone(), false),
        None => (
            std::env::temp_dir().join(format!("rtg-demo-{}", std::process::id())),
            true,
        ),
    };
    let launcher = Launcher::this_executable()?;
    let scenario_path = std::fs::canonicalize(&args.scenario)?;
    let mut runs = Vec::new();
    let mut rows = Vec::new();
    println!(
        "{}: {} controllers, each as plant-sim + controller processes over Zenoh, in lockstep",
        scenario.name,
        laws.len()
    );
    for (i, law) in laws.iter().enumerate() {
        let spec = LoopSpec {
            scenario: scenario_path.clone(),
            law: *law,
            cranes: vec![1],
            deadline_ms: args.deadline_ms,
            work_dir: work_dir.join(law.key()),
        };
        let started = std::time::Instant::now();
        let outcome = distributed::run_lockstep(&launcher, &spec, Duration::from_secs(600))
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
        runs.push(run);
    }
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
    for (run, (plant, _)) in runs.iter().zip(&rows) {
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
    if let Some(path) = &args.plot {
        bench::plot::draw(
            path,
            &format!(
                "{} over Zenoh (initial twist {} deg)",
                scenario.name, scenario.plant.simulation.initial_twist_deg
            ),
            &runs,
        )?;
        println!("figure written to {}", path.display());
    }
    if temporary {
        let _ = std::fs::remove_dir_all(&work_dir);
    }
    Ok(())
}
