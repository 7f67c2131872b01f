//! `rtg-controller`: the anti-twist controller as a Zenoh service.

use clap::Parser;

#[derive(Parser)]
#[command(
    version,
    about = "The RTG anti-twist controller: state in, skew commands out, over Zenoh"
)]
struct Cli {
    #[command(flatten)]
    args: controller::service::ControllerArgs,
}

fn main() -> anyhow::Result<()> {
    net::init_logging();
    for summary in controller::service::run(&Cli::parse().args)? {
        println!("{}", serde_json::to_string(&summary)?);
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
