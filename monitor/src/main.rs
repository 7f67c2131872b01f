//! `rtg-monitor`: record cranes to MCAP and CSV, export run records.

use clap::Parser;

#[derive(Parser)]
#[command(
    version,
    about = "Watches RTG cranes without commanding them: recordings (MCAP for Foxglove, CSV) and exports"
)]
struct Cli {
    #[command(subcommand)]
    command: monitor::cli::Command,
}

fn main() -> anyhow::Result<()> {
    net::init_logging();
    monitor::cli::execute(Cli::parse().command)
}

#[cfg(test)]
mod tests {
    #[test]
    fn flags_are_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
