//! `rtg-plant-sim`: the simulated crane.

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use plant_sim::simulate::SkewInput;
use plant_sim::PlantScenario;

#[derive(Parser)]
#[command(
    version,
    about = "The simulated RTG crane (twist dynamics, skew trolleys, encoder)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario as a Zenoh service in lockstep with a controller.
    Serve(plant_sim::service::ServeArgs),
    /// Serve the scenario's crane as CAN devices (two CiA 402 drives, the
    /// CiA 406 encoder, the hoist node) on a virtual bus, one period per SYNC.
    ServeCan(plant_sim::can_service::ServeCanArgs),
    /// Serve a virtual CAN bus (socketcand protocol) with a real bus's
    /// timing, for the emulated devices and for your own tools.
    Vbus {
        /// Address to listen on.
        #[arg(long, default_value = "127.0.0.1:29536")]
        listen: String,
        /// The bus's name in `< open NAME >`.
        #[arg(long, default_value = "can0")]
        bus: String,
        /// Bitrate, bit/s.
        #[arg(long, default_value_t = 500_000)]
        bitrate: u32,
        /// Attach an emulated CiA 402 drive at this node id (repeatable).
        /// It boots into pre-operational with its heartbeat off (0x1017 =
        /// 0, CiA 301's default): it sends no heartbeat until a master
        /// writes 0x1017, and no PDO until an NMT start.
        #[arg(long = "drive", value_name = "NODE")]
        drives: Vec<u8>,
        /// Record every frame on the bus to this candump -l log.
        #[arg(long)]
        candump: Option<PathBuf>,
    },
    /// Run a scenario on the plant alone and write its trajectory.
    Simulate {
        /// Scenario file (TOML).
        #[arg(long)]
        scenario: PathBuf,
        /// Write the trajectory as CSV here ("-" for stdout).
        #[arg(long)]
        csv: PathBuf,
        /// Hold this skew displacement u = x_s1 = -x_s2, metres (default 0:
        /// uncontrolled).
        #[arg(
            long,
            default_value_t = 0.0,
            allow_negative_numbers = true,
            conflicts_with = "input"
        )]
        skew_m: f64,
        /// Command u(t) from this CSV instead (columns time_s and
        /// skew_displacement_m or setpoint_m; each sample gets the last row
        /// at or before its time): a recorded input, open loop.
        #[arg(long)]
        input: Option<PathBuf>,
    },
}

fn main() -> anyhow::Result<()> {
    net::init_logging();
    match Cli::parse().command {
        Command::ServeCan(args) => {
            let summary = plant_sim::can_service::serve_can(&args)?;
            println!("{}", serde_json::to_string(&summary)?);
        }
        Command::Vbus {
            listen,
            bus,
            bitrate,
            drives,
            candump,
        } => {
            let vbus = plant_sim::vbus::VirtualBus::start(&listen, &bus, bitrate)
                .with_context(|| format!("listening on {listen}"))?;
            if let Some(path) = &candump {
                let file = File::create(path)
                    .with_context(|| format!("creating candump log {}", path.display()))?;
                // Line-buffered by the OS only: flushed as written, so a
                // killed bus leaves a complete log.
                vbus.record(Box::new(file));
            }
            for node in drives {
                let id = protocol::can::canopen::NodeId::new(node)
                    .with_context(|| format!("--drive {node}: a node id is 1..=127"))?;
                // +-0.4 m of travel at 100 000 counts/m, 1 m/s.
                vbus.attach(Box::new(
                    plant_sim::devices::cia402_drive::Cia402Drive::new(id, 40_000, 100_000.0),
                ));
            }
            tracing::info!(addr = %vbus.addr(), bus, bitrate, "virtual CAN bus up");
            eprintln!(
                "virtual CAN bus {bus} at {bitrate} bit/s on socketcand://{}",
                vbus.addr()
            );
            loop {
                std::thread::sleep(std::time::Duration::from_secs(1));
                let s = vbus.stats();
                tracing::info!(
                    frames = s.frames,
                    load = s.load,
                    clients = s.clients,
                    max_queued_ns = s.max_queued_ns,
                    "bus"
                );
            }
        }
        Command::Serve(args) => {
            // One line per crane, so one crane prints what it always did.
            for summary in plant_sim::service::serve(&args)? {
                println!("{}", serde_json::to_string(&summary)?);
            }
        }
        Command::Simulate {
            scenario,
            csv,
            skew_m,
            input,
        } => {
            if !skew_m.is_finite() {
                bail!("--skew-m must be a finite number of metres, got {skew_m}");
            }
            let input = match &input {
                None => SkewInput::Hold(skew_m),
                Some(path) => {
                    let file = File::open(path)
                        .with_context(|| format!("opening --input {}", path.display()))?;
                    SkewInput::from_csv(file)
                        .with_context(|| format!("--input {}", path.display()))?
                }
            };
            let text = std::fs::read_to_string(&scenario)
                .with_context(|| format!("reading scenario {}", scenario.display()))?;
            let scenario_cfg = PlantScenario::from_toml_str(&text)
                .with_context(|| format!("in scenario {}", scenario.display()))?;
            let rows = if csv.as_os_str() == "-" {
                plant_sim::simulate::simulate_to_csv(
                    &scenario_cfg,
                    &input,
                    std::io::stdout().lock(),
                )?
            } else {
                let file =
                    File::create(&csv).with_context(|| format!("creating {}", csv.display()))?;
                plant_sim::simulate::simulate_to_csv(&scenario_cfg, &input, BufWriter::new(file))
                    .with_context(|| format!("writing {}", csv.display()))?
            };
            tracing::info!(rows, "trajectory written");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn flags_are_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
