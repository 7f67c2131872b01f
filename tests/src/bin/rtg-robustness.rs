//! `rtg-robustness`: the robustness matrix (docs/robustness.md). Every law
//! on each scenario against delay, loss, parameter error, gusts and encoder
//! noise, in simulated time (the in-process run, which the lockstep run
//! reproduces bit for bit), as Markdown and JSON.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Parser;
use indicatif::ProgressBar;

#[derive(Parser)]
#[command(
    version,
    about = "The robustness matrix: each law against a bad network, an uncertain crane, wind and encoder noise"
)]
struct Args {
    /// Scenario files (each gets its own matrix); `PATH@section.key=value,...`
    /// applies overrides to that one (checked like the file).
    #[arg(long, required = true)]
    scenario: Vec<String>,
    /// Write the Markdown report here (default: stdout).
    #[arg(long)]
    markdown: Option<PathBuf>,
    /// Also write every cell as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
}

const HEADER: &str = "# Robustness matrix

Generated in simulated time (the in-process loop, which the lockstep loop
over Zenoh reproduces bit for bit, impairment included; see
tests/src/robustness.rs for the levels and why they were chosen) by

```sh
cargo run --release --bin rtg-robustness -- --scenario scenarios/paper-digital.toml \
  --scenario scenarios/lab-rig.toml --scenario scenarios/lab-rig.toml@controller.adaptation_gain_f=0.1 \
  --markdown docs/robustness.md
```

Each cell: settling time into the band / the largest |u| the controller
commanded. `—`: not in the band at the end of the run. `!`: settles, but
later than 1.5 x the law's nominal time. Marks where the plant's safety
acted: `W` its watchdog tripped (no valid command for k periods: ramp to
zero), `R` its gate refused commands (stale: older than the acceptance age;
out of order), `C` its travel clamp changed a command. In no cell did the
applied setpoint pass the travel limit (the command checks it, cell by
cell, and fails otherwise).

On the lab rig, the classical adaptive and IRL laws limit-cycle with the
paper's adaptation gain P_F = 10 (docs/reproduction.md: their settling
near the end of the 10 s run is the cycle's amplitude dipping into the
band), so the rig's matrix is repeated with P_F = 0.1, where they settle.
Where the watchdog stops the control for good (the delay rows with the
configured acceptance age), a settling time is the crane's own decay, not the law's.

";

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let families = bench::robustness::families();
    let per: usize =
        families.iter().map(|f| f.levels.len()).sum::<usize>() * bench::robustness::LAWS.len();
    let bar = ProgressBar::new((per * args.scenario.len()) as u64);
    let mut markdown = HEADER.to_owned();
    let mut matrices = Vec::new();
    for spec in &args.scenario {
        let (path, overrides) = match spec.split_once('@') {
            Some((p, o)) => (PathBuf::from(p), o.split(',').map(str::to_owned).collect()),
            None => (PathBuf::from(spec), Vec::new()),
        };
        let mut base = bench::scenario::Scenario::load(&path, &overrides)
            .with_context(|| format!("loading {}", path.display()))?;
        if !overrides.is_empty() {
            base.name = format!("{} with {}", base.name, overrides.join(", "));
        }
        let matrix = bench::robustness::run_matrix(&base, &families, args.threads, &|| bar.inc(1));
        for family in &matrix.families {
            let title = &family.title;
            for (law, cells) in &family.laws {
                for (level, cell) in family.levels.iter().zip(cells) {
                    if cell.max_abs_applied_m > cell.travel_limit_m + 1e-12 {
                        bail!(
                            "{}: {law}, {title}, {level}: applied {} m past the travel limit {} m",
                            matrix.scenario,
                            cell.max_abs_applied_m,
                            cell.travel_limit_m
                        );
                    }
                }
            }
        }
        markdown += &bench::robustness::report(&matrix);
        matrices.push(matrix);
    }
    bar.finish_and_clear();
    match &args.markdown {
        Some(p) => {
            std::fs::write(p, &markdown).with_context(|| format!("writing {}", p.display()))?
        }
        None => print!("{markdown}"),
    }
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_string_pretty(&matrices)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
