//! `rtg-plant-sim`: the simulated crane.

use std::fs::File;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};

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
    Simulate(plant_sim::simulate::SimulateArgs),
    /// Package the scenario's crane model as an FMI 2.0 co-simulation FMU
    /// (its shared library, librtg_crane_fmu.so, is found beside this
    /// binary: `cargo build -p rtg-crane-fmu` builds it).
    ExportFmu(plant_sim::fmu_export::ExportFmuArgs),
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
        Command::Simulate(args) => plant_sim::simulate::run(&args)?,
        Command::ExportFmu(args) => plant_sim::fmu_export::run(&args)?,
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
