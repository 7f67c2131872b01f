//! `rtg-gateway`: the crane's skew drives, twist encoder and hoist node on
//! CAN, bridged to Zenoh with the gateway's own safety.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    version,
    about = "The CAN gateway: the crane's drives and encoder on Zenoh, with its own safety"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Bring the drives up and run the loop.
    Run(Box<gateway::service::RunArgs>),
    /// Play a run's CAN log back through the cycle (no bus, no controller)
    /// and check that it reproduces the run's samples bit for bit.
    Replay(gateway::replay::ReplayArgs),
}

fn main() -> anyhow::Result<()> {
    net::init_logging();
    match Cli::parse().command {
        Command::Run(args) => {
            let summary = gateway::service::run(&args)?;
            println!("{}", serde_json::to_string(&summary)?);
        }
        Command::Replay(args) => {
            let summary = gateway::replay::replay_files(&args)?;
            println!("{}", serde_json::to_string(&summary)?);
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
