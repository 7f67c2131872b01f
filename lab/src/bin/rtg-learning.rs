//! `rtg-learning`: where learning pays, measured (issue 21). Two tables
//! for docs/reproduction.md, each run in-process and deterministic:
//!
//! 1. On plants that the controller's model (eq. 21, nominal parameters)
//!    does not describe, at a constant rope length: the cost
//!    J = integral of x'Qx + u'Ru (the nominal design's Bryson weights, the
//!    true state, the commanded u) for LQR designed on the nominal model,
//!    the classical adaptive law, IRL and IRL policy iteration, against
//!    the optimum: the LQR of the true linearised plant (its CARE's
//!    x0'P x0 is the unconstrained optimum's cost, and the same gain run on
//!    the plant gives the realised one), and how close IRL policy
//!    iteration's gain comes to that LQR's.
//! 2. IRL's data window: separate batches against a sliding window, on the
//!    shipped scenarios.
//! 3. The certified gain sets of the shipped scenarios
//!    (controller/src/certified.rs).

use anyhow::Context;
use clap::Parser;
use controller::design::Design;
use controller::LawName;
use lab::experiment::{run, Run};
use lab::scenario::Scenario;

#[derive(Parser)]
#[command(about = "Where learning pays: cost on mismatched plants, and IRL's data window")]
struct Args {
    /// Write the tables here (markdown) as well as to stdout.
    #[arg(long)]
    markdown: Option<std::path::PathBuf>,
}

/// One plant the model does not describe, as overrides of a preset.
struct Plant {
    name: &'static str,
    base: &'static str,
    overrides: Vec<String>,
    /// The true linearised plant, as `[controller.model]` overrides.
    truth: Vec<String>,
}

fn s(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

fn plants() -> Vec<Plant> {
    // The physical model's linearised gravity stiffness, M g (a^2 + b^2) / (4 l)
    // (plant-sim's suspension, S2).
    let gravity_stiffness = |m: f64, a: f64, b: f64, l: f64| m * 9.81 * (a * a + b * b) / (4.0 * l);
    let constant = |l: f64| {
        vec![
            "profile.kind=constant".to_owned(),
            format!("profile.rope_length_m={l}"),
        ]
    };
    let with = |mut a: Vec<String>, b: &[&str]| {
        a.extend(s(b));
        a
    };
    vec![
        Plant {
            name: "nominal (the model is the plant)",
            base: "paper-digital",
            overrides: constant(20.0),
            truth: vec![],
        },
        Plant {
            name: "physical model (gravity stiffness)",
            base: "paper-physical",
            overrides: constant(20.0),
            truth: vec![format!(
                "controller.model.twist_stiffness_nm_rad={}",
                0.01 + gravity_stiffness(40000.0, 12.0, 2.438, 20.0)
            )],
        },
        Plant {
            name: "lab rig (physical, servo lag, estimated rate)",
            base: "lab-rig",
            overrides: vec![],
            truth: vec![format!(
                "controller.model.twist_stiffness_nm_rad={}",
                0.01 + gravity_stiffness(5.0, 0.6, 0.122, 1.5)
            )],
        },
        Plant {
            name: "rope 50 % shorter than the model's (10 m)",
            base: "paper-digital",
            overrides: with(
                constant(10.0),
                &["controller.model.rope_length_range_m=[5.0, 30.0]"],
            ),
            truth: s(&["controller.model.rope_length_m=10.0"]),
        },
        Plant {
            name: "rope 50 % longer than the model's (30 m)",
            base: "paper-digital",
            overrides: with(
                constant(30.0),
                &["controller.model.rope_length_range_m=[5.0, 30.0]"],
            ),
            truth: s(&["controller.model.rope_length_m=30.0"]),
        },
        Plant {
            name: "air damping x1000",
            base: "paper-digital",
            overrides: with(constant(20.0), &["plant.air_damping_coefficient=10.0"]),
            truth: s(&["controller.model.air_damping_coefficient=10.0"]),
        },
    ]
}

fn scenario(base: &str, overrides: &[String]) -> anyhow::Result<Scenario> {
    Scenario::resolve(base, overrides)
        .map(|(s, _)| s)
        .with_context(|| format!("{base} with {overrides:?}"))
}

/// J = integral of x'Qx + R u^2 dt (trapezoidal; x the true state in rad
/// and rad/s, u the commanded skew).
fn cost(run: &Run, q: [f64; 2], r: f64) -> f64 {
    let integrand = |p: &lab::experiment::Point| {
        let (phi, rate) = (
            p.twist_angle_deg.to_radians(),
            p.twist_rate_deg_s.to_radians(),
        );
        q[0] * phi * phi + q[1] * rate * rate + r * p.command_m * p.command_m
    };
    run.points
        .windows(2)
        .map(|w| 0.5 * (w[1].time_s - w[0].time_s) * (integrand(&w[0]) + integrand(&w[1])))
        .sum()
}

fn settling(run: &Run) -> String {
    run.metrics
        .settling_time_s
        .map_or("never".to_owned(), |t| format!("{t:.2}"))
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let mut out = String::new();
    out.push_str(
        "| plant | LQR (nominal) J | classical J | IRL J | IRL-PI J | optimum: true LQR J (x0'P x0) | IRL-PI gain vs the true LQR's |\n|---|---:|---:|---:|---:|---:|---|\n",
    );
    for plant in plants() {
        let nominal = scenario(plant.base, &plant.overrides)?;
        let design = Design::new(&nominal.controller)?;
        let (q, r) = ([design.q[(0, 0)], design.q[(1, 1)]], design.r);
        let mut row = format!("| {} |", plant.name);
        let mut pi_gain = [0.0; 2];
        let mut pi_updates = 0;
        for law in [
            LawName::Lqr,
            LawName::Adaptive,
            LawName::Irl,
            LawName::IrlPi,
        ] {
            let r_run = run::<std::io::Sink>(&nominal, law, || {}, None)?.completed()?;
            row.push_str(&format!(
                " {:.4} ({} s) |",
                cost(&r_run, q, r),
                settling(&r_run)
            ));
            if law == LawName::IrlPi {
                let last = r_run.points.last().expect("points").law;
                pi_gain = last.feedback_gain_f;
                pi_updates = last.irl_updates_accepted;
            }
        }
        // The optimum: the same weights, the true linearised plant.
        let mut truth = plant.overrides.clone();
        truth.extend(plant.truth.iter().cloned());
        truth.push(format!("controller.q_diag=[{}, {}]", q[0], q[1]));
        truth.push(format!("controller.r={r}"));
        truth.push("controller.law=lqr".to_owned());
        let optimal = scenario(plant.base, &truth)?;
        let best = run::<std::io::Sink>(&optimal, LawName::Lqr, || {}, None)?.completed()?;
        let first = best.points[0];
        let phi0 = first.twist_angle_deg.to_radians();
        let p = first.law.lyapunov_p;
        let predicted = p[0] * phi0 * phi0;
        let k_star = first.law.feedback_gain_f;
        let error = ((pi_gain[0] - k_star[0]).powi(2) + (pi_gain[1] - k_star[1]).powi(2)).sqrt()
            / (k_star[0].powi(2) + k_star[1].powi(2)).sqrt();
        row.push_str(&format!(
            " {:.4} ({:.4}) ({} s) | K = [{:.3}, {:.3}] vs K* = [{:.3}, {:.3}]: {:.0} % off after {} updates |\n",
            cost(&best, q, r),
            predicted,
            settling(&best),
            pi_gain[0],
            pi_gain[1],
            k_star[0],
            k_star[1],
            100.0 * error,
            pi_updates
        ));
        out.push_str(&row);
    }
    out.push_str("\n| scenario | law | window | settling / s | IAE / deg s | J | P_i accepted / refused |\n|---|---|---|---:|---:|---:|---:|\n");
    for base in [
        "paper-digital",
        "paper-digital-10deg",
        "paper-physical",
        "lab-rig",
    ] {
        for law in [LawName::Irl, LawName::IrlPi] {
            for window in ["batches", "sliding"] {
                let sc = scenario(base, &[format!("controller.irl.window={window}")])?;
                let design = Design::new(&sc.controller)?;
                let (q, r) = ([design.q[(0, 0)], design.q[(1, 1)]], design.r);
                let run = run::<std::io::Sink>(&sc, law, || {}, None)?.completed()?;
                let last = run.points.last().expect("points").law;
                out.push_str(&format!(
                    "| {base} | {} | {window} | {} | {:.2} | {:.4} | {} / {} |\n",
                    law.key(),
                    settling(&run),
                    run.metrics.iae_deg_s,
                    cost(&run, q, r),
                    last.irl_updates_accepted,
                    last.irl_updates_rejected
                ));
            }
        }
    }
    out.push_str("\n| scenario | loop delay / ms | rope lengths / m | F_m | certified box (ratio each way) |\n|---|---:|---|---|---|\n");
    for base in ["paper-digital", "paper-physical", "lab-rig"] {
        let sc = scenario(base, &[])?;
        let design = Design::new(&sc.controller)?;
        let cert = &design.certification;
        let b = design.gain_box()?;
        let lengths = cert.rope_lengths_m();
        out.push_str(&format!(
            "| {base} | {:.1} | {:.1}-{:.1} | [{:.4}, {:.4}] | [{:.4}, {:.4}] to [{:.4}, {:.4}] ({:.2}) |\n",
            cert.delay_s * 1e3,
            lengths[0],
            lengths[lengths.len() - 1],
            design.f_m[0],
            design.f_m[1],
            b.lo[0],
            b.lo[1],
            b.hi[0],
            b.hi[1],
            b.ratio
        ));
    }
    print!("{out}");
    if let Some(path) = &args.markdown {
        std::fs::write(path, &out).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
