//! `rtg-commission`: commissioning a crane from measurement.
//!
//! ```text
//! rtg-commission identify --record test.rtgrun [--from SEQ] [--to SEQ] [--encoder-resolution-rad R]
//! ```
//!
//! prints the identified twist model of one test as JSON (the
//! [`commission::Identification`]), or exits non-zero naming why the test
//! gives none.

use std::path::PathBuf;

use anyhow::Context as _;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(about = "Commissioning a crane from measurement")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The twist model of one test at a steady rope length, with its 95 %
    /// intervals, its fit on data it was not fitted on, and its residual
    /// tests.
    Identify {
        /// The test's run record (a gateway's or plant-sim's).
        #[arg(long)]
        record: PathBuf,
        /// The first sample of the test (seq).
        #[arg(long, default_value_t = 0)]
        from: u64,
        /// The sample after the test's last (seq); default: the record's end.
        #[arg(long)]
        to: Option<u64>,
        /// The twist encoder's step, rad (default: the smallest in the data).
        #[arg(long)]
        encoder_resolution_rad: Option<f64>,
        /// The share of the test kept for validation.
        #[arg(long, default_value_t = 1.0 / 3.0)]
        validation_fraction: f64,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Identify {
            record,
            from,
            to,
            encoder_resolution_rad,
            validation_fraction,
        } => {
            anyhow::ensure!(
                validation_fraction > 0.0 && validation_fraction < 0.9,
                "--validation-fraction {validation_fraction}: between 0 and 0.9"
            );
            let trace = commission::record::trace_from_record(&record, from, to)?;
            let options = commission::Options {
                encoder_resolution_rad,
                validation_fraction,
                ..commission::Options::default()
            };
            let found = commission::identify(&trace, &options)
                .with_context(|| format!("identifying {}", record.display()))?;
            println!("{}", serde_json::to_string_pretty(&found)?);
        }
    }
    Ok(())
}
