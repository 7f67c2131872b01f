//! `rtg-experiment`: the paper's comparison, in-process and deterministic:
//! the scenario with no control and with each controller, Table 1 printed,
//! optionally the JSON, the figure and run records.

use std::path::PathBuf;

use anyhow::Context;
use clap::{CommandFactory, FromArgMatches, Parser};
use controller::LawName;
use indicatif::{ProgressBar, ProgressStyle};
use lab::experiment::{self, Run};
use lab::scenario::Scenario;

#[derive(Parser)]
#[command(
    version,
    about = "Reproduce the paper's Table 1 and Figures 6-7 on a scenario"
)]
struct Args {
    /// A scenario file (TOML), or a built-in preset by name (the list is
    /// filled in from the presets at start).
    #[arg(long)]
    scenario: String,
    /// Run only this controller: none, lqr, adaptive, irl, irl_pi.
    #[arg(long)]
    controller: Option<String>,
    /// Override a scenario value, validated like the file: section.key=value.
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    overrides: Vec<String>,
    /// Write the metrics as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Draw Figures 6-7 with the gains and P here (.png or .svg).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Write one run record per controller into this directory.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Write a report here (.png or .svg): the figure's panels and the
    /// histogram of each law's step time.
    #[arg(long)]
    report: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    net::init_logging();
    let args = Args::from_arg_matches(&lab::presets::describe_in(Args::command()).get_matches())?;
    let (scenario, _) = Scenario::resolve(&args.scenario, &args.overrides)
        .with_context(|| format!("in scenario {}", args.scenario))?;
    let laws = LawName::selection(args.controller.as_deref()).map_err(anyhow::Error::msg)?;
    if let Some(dir) = &args.record {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let samples = scenario.plant.sample_count() + 1;
    let bar = ProgressBar::new(samples * laws.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} {msg:10} [{bar:40}] {pos}/{len} samples ({elapsed})",
        )
        .expect("static template"),
    );
    // Only runs that take over a second draw the bar.
    bar.enable_steady_tick(std::time::Duration::from_millis(1000));
    let mut runs: Vec<Run> = Vec::new();
    for law in &laws {
        bar.set_message(law.key());
        let run = match &args.record {
            Some(dir) => experiment::run_recorded(
                &scenario,
                *law,
                || bar.inc(1),
                dir,
                &format!("rtg-experiment {}", env!("CARGO_PKG_VERSION")),
            )?,
            None => experiment::run::<std::io::Sink>(&scenario, *law, || bar.inc(1), None)?,
        };
        runs.push(run);
    }
    bar.finish_and_clear();
    for run in &runs {
        if let Some(reason) = &run.aborted {
            eprintln!(
                "warning: the {} run stopped at t = {:.2} s: {reason}",
                run.law.key(),
                run.points.last().map_or(0.0, |p| p.time_s)
            );
        }
    }

    let bound = experiment::time_optimal_bound_s(&scenario);
    print_table(&scenario, bound, &runs);
    if let Some(path) = &args.json {
        let controllers: serde_json::Map<String, serde_json::Value> = runs
            .iter()
            .map(|r| {
                let mut value = serde_json::to_value(r.metrics)?;
                if let (Some(obj), Some(last)) = (value.as_object_mut(), r.points.last()) {
                    let s = last.law;
                    obj.insert(
                        "final_law_state".into(),
                        serde_json::json!({
                            "feedback_gain_f": s.feedback_gain_f,
                            "lyapunov_p": s.lyapunov_p,
                            "irl_updates_accepted": s.irl_updates_accepted,
                            "irl_updates_rejected": s.irl_updates_rejected,
                        }),
                    );
                }
                if let Some(obj) = value.as_object_mut() {
                    obj.insert("aborted".into(), serde_json::json!(r.aborted));
                }
                Ok((r.law.key().to_owned(), value))
            })
            .collect::<Result<_, serde_json::Error>>()?;
        let doc = serde_json::json!({
            "scenario": scenario.name,
            "initial_twist_deg": scenario.plant.simulation.initial_twist_deg,
            "time_optimal_bound_s": bound,
            "controllers": controllers,
        });
        std::fs::write(path, serde_json::to_string_pretty(&doc)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &args.plot {
        lab::plot::draw(
            path,
            &format!(
                "{} (initial twist {} deg)",
                scenario.name, scenario.plant.simulation.initial_twist_deg
            ),
            &runs,
        )?;
    }
    if let Some(path) = &args.report {
        let step_times: Vec<Vec<u64>> = runs.iter().map(|r| r.step_times_ns.clone()).collect();
        lab::plot::draw_report(
            path,
            &format!("{}: in-process, deterministic", scenario.name),
            &runs,
            lab::plot::Latency {
                caption: "the control law's step time, sample in -> command out (in-process: no network; 20 bins to p99.9)",
                per_run_ns: &step_times,
            },
        )?;
    }
    Ok(())
}

fn print_table(scenario: &Scenario, bound: Option<f64>, runs: &[Run]) {
    let band = scenario.evaluation.settle_band_deg;
    println!(
        "{}: initial twist {} deg, settling band +-{band} deg{}",
        scenario.name,
        scenario.plant.simulation.initial_twist_deg,
        bound.map_or(String::new(), |b| format!(", time-optimal bound {b:.2} s")),
    );
    println!(
        "{:<10} {:>12} {:>14} {:>12} {:>12} {:>14} {:>12}",
        "controller",
        "max |phi|/deg",
        "settling/s",
        "step/ns",
        "max |u|/m",
        "overshoot/deg",
        "IAE/deg s"
    );
    for r in runs {
        let m = &r.metrics;
        // An aborted run's figures cover only the part that ran: its
        // settling time is meaningless, the rest is marked as a bound.
        let settling = match (&r.aborted, m.settling_time_s) {
            (Some(_), _) => "aborted".to_owned(),
            (None, Some(t)) => format!("{t:.2}"),
            (None, None) => "never".to_owned(),
        };
        println!(
            "{:<10} {:>12.3} {:>14} {:>12} {:>12.3} {:>14.3} {:>12.3}{}",
            r.law.key(),
            m.max_abs_phi_deg,
            settling,
            m.step_time_ns_median,
            m.max_abs_u_m,
            m.overshoot_deg,
            m.iae_deg_s,
            r.aborted.as_ref().map_or(String::new(), |reason| format!(
                "  (stopped at {:.2} s: {reason})",
                r.points.last().map_or(0.0, |p| p.time_s)
            )),
        );
    }
}
