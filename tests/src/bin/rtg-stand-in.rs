//! Cranes' PCs as the site sees them, for the scale bench
//! (rtg_tests::stand_in): publishes each crane's messages for a while,
//! then prints what they put as JSON.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use rtg_tests::stand_in::Via;

/// What cranes' gateways and controllers publish, without their loops.
#[derive(Parser)]
struct Args {
    /// A crane (repeatable: a thread each, in one process).
    #[arg(long, required = true)]
    crane: Vec<protocol::CraneId>,
    /// Each crane's gateway client config, in the order of --crane.
    #[arg(long)]
    gateway_config: Vec<PathBuf>,
    /// Each crane's controller client config, in the order of --crane.
    #[arg(long)]
    controller_config: Vec<PathBuf>,
    /// Instead of the clients' configs: each crane's router config, in the
    /// order of --crane; the stand-in is then the crane's router itself.
    #[arg(long, conflicts_with_all = ["gateway_config", "controller_config"])]
    crane_router_config: Vec<PathBuf>,
    /// When the first crane begins, ns since the Unix epoch (now if past).
    #[arg(long, default_value_t = 0)]
    start_unix_ns: u64,
    /// Each next crane begins this much later, ns.
    #[arg(long, default_value_t = 0)]
    phase_step_ns: u64,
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
    let n = args.crane.len();
    let via: Vec<Via> = if !args.crane_router_config.is_empty() {
        anyhow::ensure!(
            args.crane_router_config.len() == n,
            "{n} cranes but {} --crane-router-config",
            args.crane_router_config.len()
        );
        args.crane_router_config
            .into_iter()
            .map(Via::CraneRouter)
            .collect()
    } else {
        anyhow::ensure!(
            args.gateway_config.len() == n && args.controller_config.len() == n,
            "{n} cranes but {} --gateway-config and {} --controller-config",
            args.gateway_config.len(),
            args.controller_config.len()
        );
        args.gateway_config
            .into_iter()
            .zip(args.controller_config)
            .map(|(gateway, controller)| Via::Clients {
                gateway,
                controller,
            })
            .collect()
    };
    let cranes: Vec<_> = args.crane.into_iter().zip(via).collect();
    let published = rtg_tests::stand_in::run(
        &cranes,
        args.rates,
        (args.start_unix_ns, args.phase_step_ns, seconds),
    )
    .context("the stand-ins")?;
    println!("{}", serde_json::to_string(&published)?);
    Ok(())
}
