//! `rtg-ctl`: status, ack, enable, disable on a running gateway (Zenoh);
//! scan, sdo, jog on the bus for commissioning. See `gateway::ctl`.

use clap::Parser;

#[derive(Parser)]
#[command(
    version,
    about = "Operator and commissioning tool: a crane's gateway over Zenoh, its CAN bus directly"
)]
struct Cli {
    #[command(subcommand)]
    verb: gateway::ctl::Verb,
}

fn main() -> anyhow::Result<()> {
    net::init_logging();
    print!("{}", gateway::ctl::run(&Cli::parse().verb)?);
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
