//! `rtg-robustness`: the robustness matrix (docs/robustness.md). Every law
//! on each scenario against delay, loss, parameter error, gusts and encoder
//! noise, in simulated time (the in-process run, which the lockstep run
//! reproduces bit for bit), as Markdown and JSON.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::{CommandFactory, FromArgMatches, Parser};
use indicatif::ProgressBar;
use lab::presets::{Kind, Source};

#[derive(Parser)]
#[command(
    version,
    about = "The robustness matrix: each law against a bad network, an uncertain crane, wind and encoder noise"
)]
struct Args {
    /// Scenario files or presets by name (each gets its own matrix);
    /// `SCENARIO@section.key=value,...` applies overrides to that one
    /// (checked like the file).
    #[arg(long, required_unless_present = "hil")]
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
    /// Also run the network rows through the HIL chain (controller,
    /// gateway, virtual CAN bus, emulated drives and encoder: three
    /// processes in lockstep), the links at the gateway's edge:
    /// `CAN_FILE:SCENARIO[@section.key=value,...]`.
    #[arg(long, value_name = "CAN_FILE:SCENARIO")]
    hil: Vec<String>,
    /// The laws of the HIL rows (their keys: lqr, adaptive, irl, irl_pi).
    #[arg(long = "hil-law", default_value = "irl", value_parser = law)]
    hil_laws: Vec<controller::LawName>,
    /// The `rtg-demo` executable that runs the chain's services (default:
    /// the one beside this executable: `cargo build --release --bin
    /// rtg-demo` first).
    #[arg(long)]
    demo: Option<PathBuf>,
}

fn law(key: &str) -> Result<controller::LawName, String> {
    controller::LawName::from_key(key).ok_or_else(|| format!("no law {key:?}"))
}

/// `SCENARIO@key=value,...` (a file or a preset) as its source and its
/// overrides.
fn scenario_spec(spec: &str) -> anyhow::Result<(Source, Vec<String>)> {
    let (value, overrides) = match spec.split_once('@') {
        Some((p, o)) => (p, o.split(',').map(str::to_owned).collect()),
        None => (spec, Vec::new()),
    };
    Ok((Source::resolve(Kind::Scenario, value)?, overrides))
}

/// Fails if any cell applied a setpoint past the travel limit.
fn check_limits(matrix: &lab::robustness::Matrix) -> anyhow::Result<()> {
    for family in &matrix.families {
        let title = &family.title;
        for (law, cells) in &family.laws {
            for (level, cell) in family.levels.iter().zip(cells) {
                if cell.max_abs_applied_m > cell.travel_limit_m + 1e-6 {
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
    Ok(())
}

const HEADER: &str = "# Robustness matrix

Generated in simulated time (the in-process loop, which the lockstep loop
over Zenoh reproduces bit for bit, impairment included; see
lab/src/robustness.rs for the levels and why they were chosen), and the
network rows once more through the HIL chain (last section), by

```sh
cargo build --release --bin rtg-demo --bin rtg-robustness
target/release/rtg-robustness --scenario scenarios/paper-digital.toml \\
  --scenario scenarios/paper-physical.toml --scenario scenarios/lab-rig.toml \\
  --scenario scenarios/lab-rig.toml@controller.adaptation_gain_f=0.1 \\
  --hil deploy/can/full-size.toml:scenarios/paper-digital.toml@simulation.duration_s=10 \\
  --hil deploy/can/lab-rig.toml:scenarios/lab-rig.toml@controller.adaptation_gain_f=0.1 \\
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

On the lab rig, the classical adaptive and IRL laws limit-cycled with the
paper's adaptation gain P_F = 10 before the certified gain set
(docs/reproduction.md: 9.92 s then, the cycle's amplitude dipping into the
band at the end of the run); they settle with it now, and the rig's matrix
is repeated with P_F = 0.1, the gain the rig used while they did not.
Where the watchdog stops the control for good (the delay rows with the
configured acceptance age), a settling time is the crane's own decay, not the law's.

The network rows come three times: with the acceptance age as the
scenario configures it (1 sample), widened to 10 samples, and widened with
the controller's delay compensation (`controller.prediction_delay_s`, a
Smith-type predictor on the nominal model: controller/src/predictor.rs)
set to the link's mean round trip, 2.5 d in the delay rows, 20 ms in the
target cell. Off by default, as in the paper; the rows show what a
deployment gains by measuring its round trip and configuring it.

A scenario whose plant is an FMU (`[plant] model = \"fmu\"`, docs/fmu.md)
runs the same matrix on it, but for the rows it cannot take: the plant
parameter rows (M, b, k_c, k_l) scale `[plant]` numbers the FMU's physics
does not read, and each of their cells says so instead of repeating the
nominal run; the gust rows need the FMU to have a torque input
(`[plant.fmu.inputs] disturbance_torque`), else their cells name it; the
rope-length and noise rows reach it as its input and its encoder.

";

const HIL_HEADER: &str = "# The network rows through the HIL chain

The same links, now at the gateway's Zenoh edge (`[impairment]` in its
crane file, the acceptance age its `command_max_age_samples`: 2 samples in
deploy/can/, widened to 10), through the three processes in lockstep:
controller, gateway (CANopen master and safety), and plant-sim's emulated
drives and encoder on the virtual CAN bus, whose SYNC steps the physics.
Here the marks are the gateway's safety: `W` its watchdog, `R` its gate,
`C` its clamp, `F` a fault it latched (a drive or the encoder). The max
|u| is what the controller commanded (its own record); the applied couple
is the largest target the gateway sent a drive, before the drive clamps
it to its software limits (the drives' measured positions could not pass
the travel, so a check on them could not fail), and any target outside
those limits fails the cell. The
CiA 402 latch makes every command act one SYNC later than in-process, so
nominal times differ from the sections above. The paper's crane runs 10 s
of its 45 here (it settles in under 2 s), to keep the HIL rows to minutes.

";

fn main() -> anyhow::Result<()> {
    // The presets' names in --help, from the lists themselves.
    let command = Args::command()
        .mut_arg("scenario", |a| {
            a.help(format!(
                "Scenario files or presets ({}), each its own matrix; SCENARIO@section.key=value,... applies overrides to that one",
                Kind::Scenario.names()
            ))
        })
        .mut_arg("hil", |a| {
            a.help(format!(
                "Also the network rows through the HIL chain: CAN_FILE:SCENARIO[@section.key=value,...], each a file or a preset (CAN files: {})",
                Kind::CanFile.names()
            ))
        });
    let args = Args::from_arg_matches(&command.get_matches())?;
    let families = lab::robustness::families();
    let network = lab::robustness::network_families();
    let cells = |f: &[lab::robustness::Family], laws: usize| {
        f.iter().map(|f| f.levels.len()).sum::<usize>() * laws
    };
    let total = cells(&families, lab::robustness::LAWS.len()) * args.scenario.len()
        + cells(&network, args.hil_laws.len()) * args.hil.len();
    let bar = ProgressBar::new(total as u64);
    let mut markdown = HEADER.to_owned();
    let mut matrices = Vec::new();
    for spec in &args.scenario {
        let (source, overrides) = scenario_spec(spec)?;
        let mut base = lab::scenario::Scenario::from_source(&source, &overrides)
            .with_context(|| format!("loading {source}"))?;
        if !overrides.is_empty() {
            base.name = format!("{} with {}", base.name, overrides.join(", "));
        }
        let matrix = lab::robustness::run_matrix(&base, &families, args.threads, &|| bar.inc(1));
        check_limits(&matrix)?;
        markdown += &lab::robustness::report(&matrix);
        matrices.push(matrix);
    }
    if !args.hil.is_empty() {
        let demo = match &args.demo {
            Some(p) => p.clone(),
            None => std::env::current_exe()
                .context("locating this executable")?
                .with_file_name("rtg-demo"),
        };
        if !demo.exists() {
            bail!(
                "{} does not exist: build it (cargo build --release --bin rtg-demo) or name it with --demo",
                demo.display()
            );
        }
        let launcher = lab::hil::HilLauncher::demo(&demo);
        markdown += HIL_HEADER;
        for spec in &args.hil {
            let (can, scenario) = spec
                .split_once(':')
                .with_context(|| format!("--hil {spec:?} is not CAN_FILE:SCENARIO"))?;
            let (source, overrides) = scenario_spec(scenario)?;
            let can_source = Source::resolve(Kind::CanFile, can)?;
            let base = lab::robustness::HilBase::load(&source, &overrides, &can_source)
                .with_context(|| format!("loading --hil {spec}"))?;
            let matrix = lab::robustness::run_hil_matrix(
                &launcher,
                &base,
                &network,
                &args.hil_laws,
                &|| bar.inc(1),
            );
            check_limits(&matrix)?;
            markdown += &format!("Crane file: {can}.\n\n");
            markdown += &lab::robustness::report(&matrix);
            matrices.push(matrix);
        }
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
