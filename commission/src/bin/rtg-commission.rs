//! `rtg-commission`: commissioning a crane from measurement.
//!
//! ```text
//! rtg-commission identify --record test.rtgrun [--from SEQ] [--to SEQ] [--encoder-resolution-rad R] > at-20m.json
//! rtg-commission design --identified at-20m.json [--identified at-10m.json] --base crane.toml \
//!     [--preset conservative|standard|dynamic] --out controller.toml
//! rtg-commission plan --rope-range-m 5,20
//! rtg-commission check --record jog.rtgrun --can-config crane.toml --container-length-m 12.192 \
//!     --container-width-m 2.438 [--moved-mm 5.0] [--from-centre-mm 0,0] [--twist-at-rest-deg 0] [--write fixed.toml]
//! rtg-commission verify --record release.rtgrun --identified at-20m.json --config controller.toml --plot release.svg
//! ```
//!
//! `identify` prints the identified twist model of one test as JSON (the
//! [`commission::Identification`]), or exits non-zero naming why the test
//! gives none. `design` writes the crane's `[controller]` with the
//! identified model and the preset's margins, and prints each law's
//! predicted settling time, overshoot and |u| on the identified model and
//! its worst corner (JSON), before anything is enabled.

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
        /// The first sample of the test (seq). Without `--from` and `--to`,
        /// the record's last twist test (`rtg-ctl test`) if it holds one,
        /// else the whole record.
        #[arg(long)]
        from: Option<u64>,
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
    /// The crane's controller configuration from its identifications.
    Design {
        /// An identification (`identify`'s JSON), one per rope length
        /// tested (repeatable).
        #[arg(long = "identified", required = true)]
        identified: Vec<PathBuf>,
        /// The crane's configuration holding its [controller] (the period,
        /// travel and design twist no test measures).
        #[arg(long)]
        base: PathBuf,
        /// conservative, standard or dynamic: the margins of
        /// [controller.margins].
        #[arg(long, default_value = "standard")]
        preset: String,
        /// The settle band of the predictions, deg.
        #[arg(long, default_value_t = 0.5)]
        settle_band_deg: f64,
        /// Write the configuration here (a TOML file with [controller]).
        #[arg(long)]
        out: PathBuf,
        /// The trolleys' speed limit as the drives are set, m/s (no test
        /// identifies it): the predictions move the couple no faster.
        #[arg(long)]
        trolley_speed_limit_m_s: Option<f64>,
    },
    /// Where to test: the rope lengths over the crane's range (its ends
    /// and their geometric mean: b(l) and the twist's frequency change
    /// with l), each with its `rtg-ctl test` command (a PRBS held a sixth
    /// of the twist's period there, twenty periods long). Hoist to each,
    /// wait for rest, run it; then identify each record and design from
    /// them all.
    Plan {
        /// The shortest and the longest rope, m (`--rope-range-m 5,20`).
        #[arg(long, value_delimiter = ',', required = true)]
        rope_range_m: Vec<f64>,
        /// The tests' amplitude, mm (the gateway allows a quarter of the
        /// travel).
        #[arg(long, default_value_t = 10)]
        amplitude_mm: u16,
    },
    /// The CAN file's wiring, from a small couple test (`rtg-ctl test
    /// --amplitude-mm 5`) and what the operator measured: a table of what
    /// was measured against the file, the corrected lines proposed; a
    /// non-zero exit when something disagrees. Nothing is written without
    /// `--write`.
    Check {
        /// The gateway's run record holding the test.
        #[arg(long)]
        record: PathBuf,
        /// The crane's CAN file the gateway ran with.
        #[arg(long)]
        can_config: PathBuf,
        /// The container's length a, m.
        #[arg(long)]
        container_length_m: f64,
        /// The container's width b, m.
        #[arg(long)]
        container_width_m: f64,
        /// How far trolley 1 moved for the test's amplitude, mm (a tape).
        #[arg(long)]
        moved_mm: Option<f64>,
        /// Where trolleys 1 and 2 stand from the centre of their travel at
        /// rest, mm (a tape; `--from-centre-mm 0,0`).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        from_centre_mm: Option<Vec<f64>>,
        /// The container's twist at rest, deg (a laser, a plumb line).
        #[arg(long, allow_hyphen_values = true)]
        twist_at_rest_deg: Option<f64>,
        /// A run record taken while the operator hoisted (`--hoisted`):
        /// the hoist encoder's sense.
        #[arg(long, requires = "hoisted")]
        hoist_record: Option<PathBuf>,
        /// Which way the operator hoisted during `--hoist-record`: up or
        /// down.
        #[arg(long)]
        hoisted: Option<String>,
        /// Write the CAN file with the proposed lines here (a new file).
        #[arg(long)]
        write: Option<PathBuf>,
    },
    /// A closed-loop release on the crane (`rtg-ctl test --release`)
    /// against the design's prediction: both responses, their difference,
    /// the acceptance; a non-zero exit when refused.
    Verify {
        /// The gateway's run record holding the release.
        #[arg(long)]
        record: PathBuf,
        /// The identification at the release's rope length.
        #[arg(long)]
        identified: PathBuf,
        /// The configuration the controller ran (design's `--out`).
        #[arg(long)]
        config: PathBuf,
        /// The law the controller ran (default: the configuration's).
        #[arg(long)]
        law: Option<String>,
        /// The settle band, deg.
        #[arg(long, default_value_t = 0.5)]
        settle_band_deg: f64,
        /// The trolleys' speed limit, m/s (as for design).
        #[arg(long)]
        trolley_speed_limit_m_s: Option<f64>,
        /// The gateway's rate tracker's bandwidth, rad/s (its CAN file's
        /// `rate_bandwidth_rad_s`): the prediction feeds the law through
        /// it as the gateway did. Without it, the true rate.
        #[arg(long)]
        rate_bandwidth_rad_s: Option<f64>,
        /// Draw the measured and the predicted twist here (.svg or .png).
        #[arg(long)]
        plot: Option<PathBuf>,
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
            let test = match (from, to) {
                (None, None) => commission::record::trace_of_test(&record)?,
                _ => None,
            };
            let trace = match test {
                Some((trace, test)) => {
                    eprintln!("the record's twist test: {test:?}");
                    trace
                }
                None => commission::record::trace_from_record(&record, from.unwrap_or(0), to)?,
            };
            let options = commission::Options {
                encoder_resolution_rad,
                validation_fraction,
                ..commission::Options::default()
            };
            let found = commission::identify(&trace, &options)
                .with_context(|| format!("identifying {}", record.display()))?;
            println!("{}", serde_json::to_string_pretty(&found)?);
        }
        Command::Design {
            identified,
            base,
            preset,
            settle_band_deg,
            out,
            trolley_speed_limit_m_s,
        } => {
            let preset = commission::design::Preset::from_name(&preset)
                .with_context(|| format!("--preset {preset}: conservative, standard or dynamic"))?;
            let found = identified
                .iter()
                .map(|p| -> anyhow::Result<commission::Identification> {
                    let text = std::fs::read_to_string(p)
                        .with_context(|| format!("reading {}", p.display()))?;
                    serde_json::from_str(&text)
                        .with_context(|| format!("{}: not an identification", p.display()))
                })
                .collect::<anyhow::Result<Vec<_>>>()?;
            let text = std::fs::read_to_string(&base)
                .with_context(|| format!("reading {}", base.display()))?;
            let table: toml::Table =
                toml::from_str(&text).with_context(|| format!("parsing {}", base.display()))?;
            let designed = commission::design::design(
                &found,
                &table,
                preset,
                settle_band_deg,
                trolley_speed_limit_m_s,
            )?;
            let mut file = toml::Table::new();
            file.insert("controller".into(), designed.controller.clone().into());
            std::fs::write(&out, toml::to_string(&file)?)
                .with_context(|| format!("writing {}", out.display()))?;
            println!("{}", serde_json::to_string_pretty(&designed)?);
        }
        Command::Plan {
            rope_range_m,
            amplitude_mm,
        } => {
            anyhow::ensure!(
                rope_range_m.len() == 2,
                "--rope-range-m: the shortest and the longest rope, as 5,20"
            );
            let (lo, hi) = (rope_range_m[0], rope_range_m[1]);
            anyhow::ensure!(
                lo.is_finite() && hi.is_finite() && lo > 0.0 && hi >= lo,
                "--rope-range-m {lo},{hi}: two rope lengths, the shortest first"
            );
            for t in commission::check::plan([lo, hi], amplitude_mm) {
                println!(
                    "at {:.1} m (twist period about {:.2} s): {}",
                    t.rope_length_m, t.corner_period_s, t.command
                );
            }
        }
        Command::Check {
            record,
            can_config,
            container_length_m,
            container_width_m,
            moved_mm,
            from_centre_mm,
            twist_at_rest_deg,
            hoist_record,
            hoisted,
            write,
        } => {
            let recorded = commission::record::test_of_record(&record)?
                .with_context(|| format!("{}: no twist test in the record", record.display()))?;
            let text = std::fs::read_to_string(&can_config)
                .with_context(|| format!("reading {}", can_config.display()))?;
            let can = protocol::can::crane::CraneBus::from_crane_file(&text)
                .with_context(|| format!("in {}", can_config.display()))?;
            anyhow::ensure!(
                from_centre_mm.as_ref().is_none_or(|v| v.len() == 2),
                "--from-centre-mm: trolley 1's and trolley 2's, as 0,-2.5"
            );
            let measured = commission::check::Measured {
                container_length_m,
                container_width_m,
                moved_mm,
                from_centre_mm: from_centre_mm.map(|v| [v[0], v[1]]),
                twist_at_rest_deg,
            };
            let mut checked = commission::check::check(
                (
                    &recorded.trace,
                    recorded.test.amplitude_m(),
                    &recorded.at_rest,
                ),
                &can,
                &measured,
            )?;
            if let (Some(path), Some(way)) = (hoist_record, hoisted) {
                let way = match way.as_str() {
                    "up" => commission::check::Hoisted::Up,
                    "down" => commission::check::Hoisted::Down,
                    other => anyhow::bail!("--hoisted {other}: up or down"),
                };
                let trace = commission::record::trace_from_record(&path, 0, None)?;
                checked
                    .rows
                    .push(commission::check::hoist_sense(&trace.rope_length_m, way));
            }
            for r in &checked.rows {
                println!(
                    "{:<32} {:<4} measured: {}\n{:<37} file: {}{}",
                    r.what,
                    if r.ok { "ok" } else { "WRONG" },
                    r.measured,
                    "",
                    r.file,
                    r.proposed
                        .as_ref()
                        .map_or(String::new(), |p| format!("\n{:<37} proposed: {p}", ""))
                );
            }
            if let Some(out) = write {
                std::fs::write(&out, commission::check::corrected_file(&text, &checked))
                    .with_context(|| format!("writing {}", out.display()))?;
                println!("the corrected file: {}", out.display());
            }
            anyhow::ensure!(
                checked.ok(),
                "the wiring disagrees with {}",
                can_config.display()
            );
        }
        Command::Verify {
            record,
            identified,
            config,
            law,
            settle_band_deg,
            trolley_speed_limit_m_s,
            rate_bandwidth_rad_s,
            plot,
        } => {
            let (trace, test) = commission::record::trace_of_test(&record)?
                .with_context(|| format!("{}: no twist test in the record", record.display()))?;
            let text = std::fs::read_to_string(&identified)
                .with_context(|| format!("reading {}", identified.display()))?;
            let found: commission::Identification = serde_json::from_str(&text)
                .with_context(|| format!("{}: not an identification", identified.display()))?;
            let text = std::fs::read_to_string(&config)
                .with_context(|| format!("reading {}", config.display()))?;
            let table: toml::Table =
                toml::from_str(&text).with_context(|| format!("parsing {}", config.display()))?;
            let mut controller = controller::ControllerConfig::from_table(&table)
                .with_context(|| format!("in {}", config.display()))?;
            if let Some(law) = law {
                controller.law = controller::LawName::from_key(&law)
                    .with_context(|| format!("--law {law}: lqr, adaptive or irl"))?;
            }
            let verified = commission::verify::verify(
                &trace,
                &test,
                &found,
                &controller,
                settle_band_deg,
                (trolley_speed_limit_m_s, rate_bandwidth_rad_s),
            )?;
            if let Some(path) = plot {
                commission::figure::draw_verification(&path, &verified)?;
            }
            println!("{}", serde_json::to_string_pretty(&verified)?);
            anyhow::ensure!(verified.accepted, "{}", verified.verdict);
        }
    }
    Ok(())
}
