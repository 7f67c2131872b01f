//! `rtg-router`: the site's Zenoh router (`run`), and `make-site`, which
//! makes a site's certificates, credentials and configs.

use clap::Parser;

#[derive(Parser)]
#[command(
    version,
    about = "The site's Zenoh router, and the command that makes a site"
)]
struct Cli {
    #[command(subcommand)]
    command: router::Command,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if matches!(cli.command, router::Command::Run { .. }) {
        router::audit::init_logging();
    } else {
        net::init_logging();
    }
    router::execute(cli.command)
}

#[cfg(test)]
mod tests {
    #[test]
    fn flags_are_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
