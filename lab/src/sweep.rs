//! The sweep over the paper's open choices: how often does the IRL-based
//! controller beat the classical one, and how do the results move with each
//! choice? Every grid point runs both laws on the same scenario with the same
//! overrides; "IRL wins" means it settles strictly earlier (never settling
//! counts as infinitely late), a tie means the same settling time.

use controller::LawName;

use crate::experiment::run;
use crate::scenario::{Scenario, ScenarioLoadError};

/// One open choice and the values it takes (as `--set` overrides).
#[derive(Debug, Clone)]
pub struct Factor {
    /// What is varied, for the report.
    pub name: &'static str,
    /// `(label, overrides)` per level.
    pub levels: Vec<(String, Vec<String>)>,
}

/// The result of one grid point.
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    /// The level index of each factor.
    pub levels: Vec<usize>,
    /// Classical adaptive settling time, s.
    pub adaptive_s: Option<f64>,
    /// IRL settling time, s.
    pub irl_s: Option<f64>,
    /// IRL updates accepted.
    pub irl_accepted: u32,
}

impl Point {
    /// -1 IRL loses, 0 tie, 1 IRL wins.
    pub fn outcome(&self) -> i32 {
        let t = |x: Option<f64>| x.unwrap_or(f64::INFINITY);
        match t(self.irl_s).partial_cmp(&t(self.adaptive_s)) {
            Some(std::cmp::Ordering::Less) => 1,
            Some(std::cmp::Ordering::Greater) => -1,
            _ => 0,
        }
    }
}

/// The factors of the full sweep. The rule's value of each choice is one of
/// the levels (marked "rule").
pub fn factors(short: bool) -> Vec<Factor> {
    let f = |name, levels: &[(&str, &[&str])]| Factor {
        name,
        levels: levels
            .iter()
            .map(|(l, o)| (l.to_string(), o.iter().map(|s| s.to_string()).collect()))
            .collect(),
    };
    // The levels are absolute values for the paper-digital design (phi_d =
    // 2.5 deg, u_max = 0.4 m, l_0 = 20 m), whose rule values they bracket.
    let mut all = vec![
        f(
            "reference bandwidth omega_m",
            &[
                (
                    "0.5 x rule",
                    &["controller.reference_bandwidth_rad_s=0.7371"],
                ),
                ("rule (1.469 rad/s)", &[]),
                ("2 x rule", &["controller.reference_bandwidth_rad_s=2.9388"]),
            ],
        ),
        f(
            "Q (Bryson = diag(525, 243))",
            &[
                ("Bryson / 10", &["controller.q_diag=[52.52, 24.33]"]),
                ("Bryson (rule)", &[]),
                ("Bryson x 10", &["controller.q_diag=[5252.5, 2432.7]"]),
            ],
        ),
        f(
            "IRL interval T",
            &[
                ("0.01 s (1 sample)", &["controller.irl.interval_s=0.01"]),
                ("0.05 s", &["controller.irl.interval_s=0.05"]),
                ("rule (0.21 s)", &[]),
                ("0.5 s", &["controller.irl.interval_s=0.5"]),
            ],
        ),
        f(
            "IRL intervals N",
            &[
                ("3 (minimum)", &["controller.irl.intervals=3"]),
                ("6 (rule)", &[]),
                ("12", &["controller.irl.intervals=12"]),
            ],
        ),
        f(
            "F(0)",
            &[
                ("F_m (rule)", &[]),
                ("0", &["controller.initial_gain=zero"]),
            ],
        ),
        f(
            "reference model start",
            &[
                ("at rest (rule, paper 3.3)", &[]),
                (
                    "at the plant's state",
                    &["controller.reference_start=plant"],
                ),
            ],
        ),
    ];
    if short {
        all.retain(|f| f.name.starts_with("IRL"));
        for f in &mut all {
            f.levels.truncate(2);
        }
    }
    all
}

/// Runs the grid on a scenario (a file or a preset) with base overrides.
pub fn sweep(
    source: &crate::presets::Source,
    base: &[String],
    factors: &[Factor],
    mut progress: impl FnMut(),
) -> anyhow::Result<Vec<Point>> {
    let sizes: Vec<usize> = factors.iter().map(|f| f.levels.len()).collect();
    let total: usize = sizes.iter().product();
    let mut points = Vec::with_capacity(total);
    for index in 0..total {
        let mut levels = Vec::with_capacity(factors.len());
        let mut rest = index;
        let mut overrides = base.to_vec();
        for (f, size) in factors.iter().zip(&sizes) {
            let level = rest % size;
            rest /= size;
            levels.push(level);
            overrides.extend(f.levels[level].1.iter().cloned());
        }
        let scenario = Scenario::from_source(source, &overrides)
            .map_err(|e: ScenarioLoadError| anyhow::anyhow!(e))?;
        let adaptive =
            run::<std::io::Sink>(&scenario, LawName::Adaptive, || {}, None)?.completed()?;
        let irl = run::<std::io::Sink>(&scenario, LawName::Irl, || {}, None)?.completed()?;
        progress();
        points.push(Point {
            levels,
            adaptive_s: adaptive.metrics.settling_time_s,
            irl_s: irl.metrics.settling_time_s,
            irl_accepted: irl.points.last().map_or(0, |p| p.law.irl_updates_accepted),
        });
    }
    Ok(points)
}

/// The report: overall shares, then per level of each factor.
pub fn report(title: &str, factors: &[Factor], points: &[Point]) -> String {
    let share = |pts: &[&Point]| {
        let n = pts.len().max(1) as f64;
        let wins = pts.iter().filter(|p| p.outcome() == 1).count() as f64;
        let ties = pts.iter().filter(|p| p.outcome() == 0).count() as f64;
        let losses = pts.iter().filter(|p| p.outcome() == -1).count() as f64;
        let mean = |f: &dyn Fn(&Point) -> Option<f64>| {
            let v: Vec<f64> = pts.iter().filter_map(|p| f(p)).collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        format!(
            "{:>5.1} % | {:>5.1} % | {:>5.1} % | {:>6.2} | {:>6.2}",
            100.0 * wins / n,
            100.0 * ties / n,
            100.0 * losses / n,
            mean(&|p| p.irl_s),
            mean(&|p| p.adaptive_s)
        )
    };
    let all: Vec<&Point> = points.iter().collect();
    let mut out = format!(
        "### {title}\n\n{} settings. IRL wins / ties / loses (settling time), mean settling time of IRL and of the classical controller (settled runs only):\n\n",
        points.len()
    );
    out += "| factor | level | IRL wins | ties | IRL loses | IRL mean/s | classical mean/s |\n|---|---|---|---|---|---|---|\n";
    out += &format!("| all | all | {} |\n", share(&all));
    for (fi, f) in factors.iter().enumerate() {
        for (li, (label, _)) in f.levels.iter().enumerate() {
            let pts: Vec<&Point> = points.iter().filter(|p| p.levels[fi] == li).collect();
            out += &format!("| {} | {} | {} |\n", f.name, label, share(&pts));
        }
    }
    out
}
