//! `rtg-sweep`: the sweep over the paper's open choices (reference model, Q,
//! T, N, F(0), the reference model's start), IRL against the classical
//! adaptive controller, as a Markdown report.

use std::path::PathBuf;

use anyhow::Context;
use clap::{CommandFactory, FromArgMatches, Parser};
use indicatif::ProgressBar;

#[derive(Parser)]
#[command(
    version,
    about = "Sweep the paper's open choices: IRL vs classical adaptive control"
)]
struct Args {
    /// Scenario files or presets by name (each gets its own report).
    #[arg(long, required = true)]
    scenario: Vec<String>,
    /// Base overrides for every run: section.key=value.
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    overrides: Vec<String>,
    /// A few grid points only (for CI).
    #[arg(long)]
    short: bool,
    /// Also write the report here.
    #[arg(long)]
    markdown: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    let args = Args::from_arg_matches(&lab::presets::describe_in(Args::command()).get_matches())?;
    let factors = lab::sweep::factors(args.short);
    let per_scenario: usize = factors.iter().map(|f| f.levels.len()).product();
    let bar = ProgressBar::new((per_scenario * args.scenario.len()) as u64);
    let mut report = String::new();
    for value in &args.scenario {
        let source = lab::presets::Source::resolve(lab::presets::Kind::Scenario, value)?;
        let points = lab::sweep::sweep(&source, &args.overrides, &factors, || bar.inc(1))
            .with_context(|| format!("sweeping {source}"))?;
        report += &lab::sweep::report(value, &factors, &points);
        report += "\n";
    }
    bar.finish_and_clear();
    print!("{report}");
    if let Some(out) = &args.markdown {
        std::fs::write(out, &report).with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}
