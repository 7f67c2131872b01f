//! One crane's PC as the site sees it, for the scale bench
//! (rtg_tests::stand_in): publishes the crane's messages for a while, then
//! prints what it put as JSON.

use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;

/// What a crane's gateway and controller publish, without their loop.
#[derive(Parser)]
struct Args {
    /// The crane.
    #[arg(long)]
    crane: protocol::CraneId,
    /// The gateway's client config.
    #[arg(long)]
    gateway_config: PathBuf,
    /// The controller's client config.
    #[arg(long)]
    controller_config: PathBuf,
    /// When to begin, ns since the Unix epoch (now if past).
    #[arg(long, default_value_t = 0)]
    start_unix_ns: u64,
    /// How long to publish, s.
    #[arg(long)]
    seconds: f64,
    /// What to publish: the loop's rates, or what the crane's router
    /// passes to the site link.
    #[arg(long, value_enum, default_value = "loop")]
    rates: rtg_tests::stand_in::Rates,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let seconds = Duration::try_from_secs_f64(args.seconds)
        .map_err(|e| anyhow::anyhow!("--seconds {}: {e}", args.seconds))?;
    let published = rtg_tests::stand_in::run(
        args.crane,
        (&args.gateway_config, &args.controller_config),
        (args.rates, args.start_unix_ns, seconds),
    )?;
    println!("{}", serde_json::to_string(&published)?);
    Ok(())
}
