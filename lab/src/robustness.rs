//! The robustness matrix (docs/robustness.md): every law on a scenario
//! against a bad network, an uncertain crane, wind and a noisy encoder,
//! one perturbation at a time, each cell a whole run in simulated time.
//!
//! Runs are the in-process experiment, which is the lockstep run: under
//! `[impairment]` both go through plant-sim's `ImpairedEdge`, and a test
//! (loop_lockstep.rs) shows the two agree bit for bit. So the matrix takes
//! seconds, not the hours a wall-clock run of each cell would.
//!
//! Chosen, per family (the levels are fixed here, before any result):
//! - delay: one-way d in each direction with a uniform jitter of d/2 on
//!   top (d = 0, 5, 10, 20, 50 ms);
//! - loss: Bernoulli 0-20 % per message and direction, and bursts
//!   (Gilbert-Elliott, mean burst 5 messages) at 5 and 10 % mean loss;
//! - the target cell of the issue: 10 % loss with 20 ms jitter (uniform
//!   0-20 ms one way, no fixed delay);
//! - parameter error: the plant's M, b (container width), k_c, k_l and
//!   rope length scaled by 0.5-1.5 while `[controller.model]` stays
//!   nominal (the rope is also measured: the controller sees the true
//!   length in each sample, its design uses the nominal one);
//! - wind: a 1-cos gust at 3 s lasting 1 s (after the nominal settling),
//!   peak torque a multiple of the largest torque the skew couple makes at
//!   the initial rope length, M g a u_max / (2 l_0);
//! - encoder noise: Gaussian on the measured angle, 0.01-0.5 degrees.
//!
//! The network rows run twice: with the scenario's acceptance rules (a
//! command may answer a sample at most `command_max_age_samples` old: 1 in
//! every scenario here), and with that age widened to cover the link
//! ([`WIDE_MAX_AGE`]), which is what a deployment on such a network would
//! configure. The difference is the plant's safety acting.

use controller::LawName;
use plant_edge::impairment::{Jitter, LinkImpairment};
use plant_sim::config::ProfileConfig;
use serde::Serialize;

use crate::experiment::{self, Run};
use crate::scenario::Scenario;

/// The laws of the matrix.
pub const LAWS: [LawName; 4] = [
    LawName::Lqr,
    LawName::Adaptive,
    LawName::Irl,
    LawName::IrlPi,
];

/// The acceptance age of the "widened" network rows: 10 samples (100 ms
/// at 100 Hz), above every round trip of the links up to the 20 ms row
/// (at most 2 x 30 ms) and most of the 50 ms row's (100-150 ms).
pub const WIDE_MAX_AGE: u64 = 10;

/// How a cell changes the scenario.
#[derive(Debug, Clone, PartialEq)]
pub enum Perturbation {
    /// Nothing: the nominal run.
    None,
    /// A network link in both directions; `wide_age` widens the
    /// acceptance age to [`WIDE_MAX_AGE`], `predict` sets the controller's
    /// delay compensation to the link's mean round trip
    /// ([`mean_round_trip_s`]).
    Network {
        /// The link.
        link: LinkImpairment,
        /// Widen the acceptance age.
        wide_age: bool,
        /// Compensate the link's mean round trip.
        predict: bool,
    },
    /// One plant parameter scaled (the controller's model unchanged).
    Parameter {
        /// Which: "M", "b", "k_c", "k_l", "l".
        name: &'static str,
        /// The factor.
        factor: f64,
    },
    /// A gust of this many times the control torque.
    Gust(f64),
    /// Encoder noise, degrees (standard deviation).
    Noise(f64),
}

/// One family of the matrix: a row label per level.
#[derive(Debug, Clone)]
pub struct Family {
    /// Its title.
    pub title: &'static str,
    /// (column label, perturbation).
    pub levels: Vec<(String, Perturbation)>,
}

/// A link's mean round trip, s: twice its mean one-way delay (the fixed
/// delay, the mean jitter, the reordering's mean hold), what a deployment
/// would measure and configure as `controller.prediction_delay_s`.
pub fn mean_round_trip_s(link: &LinkImpairment) -> f64 {
    let jitter_ms = match link.jitter {
        Jitter::Uniform => link.jitter_ms / 2.0,
        // The Lomax mean (finite for a shape above 1), ignoring the cap.
        Jitter::Pareto if link.pareto_shape > 1.0 => link.jitter_ms / (link.pareto_shape - 1.0),
        Jitter::Pareto => link.jitter_cap_ms,
    };
    2.0 * (link.delay_ms + jitter_ms + link.reorder * link.reorder_ms) * 1e-3
}

fn link(delay_ms: f64, jitter_ms: f64, loss: f64) -> LinkImpairment {
    LinkImpairment {
        seed: 1,
        delay_ms,
        jitter_ms,
        jitter: Jitter::Uniform,
        loss,
        ..LinkImpairment::default()
    }
}

/// Gilbert-Elliott with mean burst `burst` messages and mean loss `mean`.
fn bursts(mean: f64, burst: f64) -> LinkImpairment {
    let exit = 1.0 / burst;
    // Stationary P(bad) = enter / (enter + exit) = mean.
    let enter = mean * exit / (1.0 - mean);
    LinkImpairment {
        seed: 1,
        burst_enter: enter,
        burst_exit: exit,
        burst_loss: 1.0,
        ..LinkImpairment::default()
    }
}

/// The families, in the report's order.
pub fn families() -> Vec<Family> {
    let network = |title, levels: Vec<(String, LinkImpairment)>, wide_age, predict| Family {
        title,
        levels: levels
            .into_iter()
            .map(|(l, link)| {
                (
                    l,
                    Perturbation::Network {
                        link,
                        wide_age,
                        predict,
                    },
                )
            })
            .collect(),
    };
    let delays = || {
        [0.0, 5.0, 10.0, 20.0, 50.0]
            .iter()
            .map(|d| (format!("{d} ms"), link(*d, d / 2.0, 0.0)))
            .collect::<Vec<_>>()
    };
    let losses = || {
        let mut l: Vec<_> = [0.0, 0.01, 0.05, 0.10, 0.20]
            .iter()
            .map(|p| (format!("{:.0} %", p * 100.0), link(0.0, 0.0, *p)))
            .collect();
        l.push(("bursts 5 %".into(), bursts(0.05, 5.0)));
        l.push(("bursts 10 %".into(), bursts(0.10, 5.0)));
        l.push(("10 % + 20 ms jitter".into(), link(0.0, 20.0, 0.10)));
        l
    };
    let mut all = vec![
        network(
            "delay d each way, jitter d/2 (acceptance age as configured)",
            delays(),
            false,
            false,
        ),
        network(
            "delay d each way, jitter d/2 (acceptance age widened to 10 samples)",
            delays(),
            true,
            false,
        ),
        network(
            "delay d each way, jitter d/2 (widened, and the controller predicting the mean round trip 2.5 d)",
            delays(),
            true,
            true,
        ),
        network(
            "loss per message and direction (acceptance age as configured)",
            losses(),
            false,
            false,
        ),
        network(
            "loss per message and direction (acceptance age widened to 10 samples)",
            losses(),
            true,
            false,
        ),
        network(
            "loss per message and direction (widened, and the controller predicting the mean round trip)",
            losses(),
            true,
            true,
        ),
    ];
    for name in ["M", "b", "k_c", "k_l", "l"] {
        all.push(Family {
            title: match name {
                "M" => "plant mass M off the nominal model",
                "b" => "container width b off the nominal model",
                "k_c" => "air damping k_c off the nominal model",
                "k_l" => "twist stiffness k_l off the nominal model",
                _ => "rope length l off the nominal model",
            },
            levels: [0.5, 0.75, 1.0, 1.25, 1.5]
                .iter()
                .map(|f| {
                    (
                        format!("x{f}"),
                        Perturbation::Parameter { name, factor: *f },
                    )
                })
                .collect(),
        });
    }
    all.push(Family {
        title: "a gust at 3 s for 1 s, peak torque in units of the skew couple's largest",
        levels: [0.0, 0.25, 0.5, 1.0, 2.0]
            .iter()
            .map(|g| (format!("{g}"), Perturbation::Gust(*g)))
            .collect(),
    });
    all.push(Family {
        title: "encoder noise (standard deviation)",
        levels: [0.0, 0.01, 0.05, 0.1, 0.5]
            .iter()
            .map(|n| (format!("{n} deg"), Perturbation::Noise(*n)))
            .collect(),
    });
    all
}

/// Why a cell could not run.
#[derive(Debug, thiserror::Error)]
pub enum CellError {
    /// The perturbed scenario is invalid (e.g. a rope too short).
    #[error("invalid perturbed scenario: {0}")]
    Invalid(#[from] protocol::sections::ConfigError),
    /// A parameter row on an FMU plant: the row scales a `[plant]` number
    /// the FMU's physics does not read, so the cell would be the nominal
    /// run under another name.
    #[error("{parameter} scales plant.{key}, which an FMU plant does not read (its physics takes [plant.fmu.parameters]): no cell")]
    FmuParameter {
        /// The row's parameter.
        parameter: &'static str,
        /// The `[plant]` key it scales.
        key: &'static str,
    },
}

fn scaled(profile: &ProfileConfig, factor: f64) -> ProfileConfig {
    let points = match profile {
        ProfileConfig::Constant { rope_length_m } => {
            return ProfileConfig::Constant {
                rope_length_m: rope_length_m * factor,
            }
        }
        ProfileConfig::PaperHoistHoldLower => {
            vec![[0.0, 20.0], [15.0, 5.0], [30.0, 5.0], [45.0, 20.0]]
        }
        ProfileConfig::Piecewise { points } => points.clone(),
    };
    ProfileConfig::Piecewise {
        points: points.iter().map(|p| [p[0], p[1] * factor]).collect(),
    }
}

/// The largest torque of the skew couple at the initial rope length, N m:
/// M g a u_max / (2 l_0) (eq. 17's input term times the inertia).
pub fn control_torque_nm(scenario: &Scenario) -> f64 {
    let p = &scenario.plant.plant;
    let l0 = plant_sim::profile::RopeProfile::new(&scenario.plant.profile).rope_length_m(0.0);
    let u_max = p
        .actuator
        .travel_limit_m
        .min(scenario.controller.skew_limit_m);
    p.mass_kg * p.gravity_m_s2 * p.container_length_m * u_max / (2.0 * l0)
}

/// The scenario of a cell.
pub fn perturbed(base: &Scenario, perturbation: &Perturbation) -> Result<Scenario, CellError> {
    let mut s = base.clone();
    let plant = &mut s.plant;
    match perturbation {
        Perturbation::None => {}
        Perturbation::Network {
            link,
            wide_age,
            predict,
        } => {
            plant.impairment = Some(link.clone());
            if *wide_age {
                plant.simulation.command_max_age_samples = WIDE_MAX_AGE;
            }
            if *predict {
                s.controller.prediction_delay_s = mean_round_trip_s(link);
            }
        }
        Perturbation::Parameter { name, factor } => {
            let key = match *name {
                "M" => Some(("mass_kg", &mut plant.plant.mass_kg)),
                "b" => Some(("container_width_m", &mut plant.plant.container_width_m)),
                "k_c" => Some((
                    "air_damping_coefficient",
                    &mut plant.plant.air_damping_coefficient,
                )),
                "k_l" => Some((
                    "twist_stiffness_nm_rad",
                    &mut plant.plant.twist_stiffness_nm_rad,
                )),
                _ => None,
            };
            match key {
                Some((key, _)) if plant.plant.fmu.is_some() => {
                    return Err(CellError::FmuParameter {
                        parameter: name,
                        key,
                    })
                }
                Some((_, value)) => *value *= factor,
                // The rope length reaches an FMU as its input.
                None => plant.profile = scaled(&plant.profile, *factor),
            }
        }
        Perturbation::Gust(units) => {
            let peak_torque_nm = units * control_torque_nm(base);
            if peak_torque_nm != 0.0 {
                plant.disturbance.gusts.push(plant_sim::config::GustConfig {
                    start_s: 3.0,
                    duration_s: 1.0,
                    peak_torque_nm,
                });
            }
        }
        Perturbation::Noise(deg) => plant.plant.encoder.noise_std_deg = *deg,
    }
    s.plant.validate()?;
    Ok(s)
}

/// One cell's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cell {
    /// Settling time into the band, s (None: not settled at the end).
    pub settling_time_s: Option<f64>,
    /// Largest |u| the controller commanded, m.
    pub max_abs_command_m: f64,
    /// Largest |u| sent to the actuators, m, before they clamp it to
    /// their travel: in-process the plant edge's gate's output; in the
    /// HIL chain the largest target the gateway sent a drive (the
    /// trolleys' positions could not show one past the travel, clamped).
    pub max_abs_applied_m: f64,
    /// The plant's travel limit, m: |applied| never passes it.
    pub travel_limit_m: f64,
    /// Setpoints the actuators clamped to their travel (physics steps
    /// in-process, drive targets in the HIL chain): none, where the gate
    /// in front of them is right.
    pub setpoints_outside_travel: u64,
    /// The plant edge's watchdog trips.
    pub watchdog_trips: u64,
    /// Commands the plant's gate refused (stale, out of order, ...).
    pub commands_refused: u64,
    /// Commands the travel clamp changed.
    pub commands_clamped: u64,
    /// Faults the gateway latched (HIL cells only; the plant edge has none).
    pub faults_latched: u64,
    /// The run failed (e.g. the simulation diverged), with why.
    pub error: Option<String>,
}

impl Cell {
    /// Whether the plant's safety had to act.
    pub fn safety_acted(&self) -> bool {
        self.watchdog_trips > 0
            || self.commands_refused > 0
            || self.commands_clamped > 0
            || self.faults_latched > 0
    }

    /// A cell whose run could not be made.
    fn failed(travel_limit_m: f64, error: String) -> Cell {
        Cell {
            settling_time_s: None,
            max_abs_command_m: 0.0,
            max_abs_applied_m: 0.0,
            travel_limit_m,
            setpoints_outside_travel: 0,
            watchdog_trips: 0,
            commands_refused: 0,
            commands_clamped: 0,
            faults_latched: 0,
            error: Some(error),
        }
    }
}

/// Runs one cell.
pub fn run_cell(base: &Scenario, law: LawName, perturbation: &Perturbation) -> Cell {
    let travel_limit_m = base.plant.plant.actuator.travel_limit_m;
    let failed = |e: String| Cell::failed(travel_limit_m, e);
    let scenario = match perturbed(base, perturbation) {
        Ok(s) => s,
        Err(e) => return failed(e.to_string()),
    };
    match experiment::run::<std::io::Sink>(&scenario, law, || {}, None) {
        Ok(Run {
            aborted: Some(reason),
            ..
        }) => failed(reason),
        Ok(run) => {
            let report = run.impairment.clone().unwrap_or_default();
            Cell {
                settling_time_s: run.metrics.settling_time_s,
                max_abs_command_m: run.metrics.max_abs_u_m,
                max_abs_applied_m: run.points.iter().fold(0.0, |m, p| m.max(p.applied_m.abs())),
                travel_limit_m,
                setpoints_outside_travel: run.setpoints_outside_travel,
                watchdog_trips: run.watchdog_trips,
                commands_refused: report.rejected.values().sum(),
                commands_clamped: report.clamped,
                faults_latched: 0,
                error: None,
            }
        }
        Err(e) => failed(format!("{e:#}")),
    }
}

/// A whole scenario's matrix: per family, per law, per level.
#[derive(Debug, Clone, Serialize)]
pub struct Matrix {
    /// The scenario's name.
    pub scenario: String,
    /// Whose safety the marks are: "the plant's" (in-process) or "the
    /// gateway's" (the HIL chain).
    pub safety_of: String,
    /// The band, degrees.
    pub settle_band_deg: f64,
    /// Each law's nominal settling time, s.
    pub nominal_s: Vec<(String, Option<f64>)>,
    /// Per family, its cells.
    pub families: Vec<FamilyCells>,
}

/// One family's cells.
#[derive(Debug, Clone, Serialize)]
pub struct FamilyCells {
    /// The family's title.
    pub title: String,
    /// Its level labels.
    pub levels: Vec<String>,
    /// Per law (its key), a cell per level.
    pub laws: Vec<(String, Vec<Cell>)>,
}

/// Runs the matrix of `base` over `families`, on `threads` threads;
/// `progress` is called once per cell.
pub fn run_matrix(
    base: &Scenario,
    families: &[Family],
    threads: usize,
    progress: &(dyn Fn() + Sync),
) -> Matrix {
    // An FMU that allows one instance per process runs one cell at a time.
    let threads = match base
        .plant
        .plant
        .fmu
        .as_ref()
        .map(plant_sim::fmu_plant::allows_concurrent_instances)
    {
        Some(Ok(false)) => 1,
        _ => threads,
    };
    matrix_of(
        base,
        "the plant's",
        families,
        &LAWS,
        threads,
        progress,
        &|law, p| run_cell(base, law, p),
    )
}

/// Every law's cell of every family's level, and each law's nominal run,
/// by `run_cell` on `threads` threads.
fn matrix_of(
    base: &Scenario,
    safety_of: &str,
    families: &[Family],
    laws: &[LawName],
    threads: usize,
    progress: &(dyn Fn() + Sync),
    run_cell: &(dyn Fn(LawName, &Perturbation) -> Cell + Sync),
) -> Matrix {
    let mut jobs = Vec::new();
    for (f, family) in families.iter().enumerate() {
        for (l, law) in laws.iter().enumerate() {
            for (_, p) in &family.levels {
                jobs.push((f, l, *law, p.clone()));
            }
        }
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(vec![None; jobs.len()]);
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some((_, _, law, p)) = jobs.get(i) else {
                    break;
                };
                let cell = run_cell(*law, p);
                results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(cell);
                progress();
            });
        }
    });
    let results = results.into_inner().unwrap_or_else(|e| e.into_inner());
    let mut out: Vec<FamilyCells> = families
        .iter()
        .map(|f| FamilyCells {
            title: f.title.to_owned(),
            levels: f.levels.iter().map(|(l, _)| l.clone()).collect(),
            laws: laws
                .iter()
                .map(|l| (l.key().to_owned(), Vec::new()))
                .collect(),
        })
        .collect();
    for ((f, l, _, _), cell) in jobs.iter().zip(results) {
        out[*f].laws[*l].1.push(cell.expect("every job ran"));
    }
    let nominal_s = laws
        .iter()
        .map(|l| {
            (
                l.key().to_owned(),
                run_cell(*l, &Perturbation::None).settling_time_s,
            )
        })
        .collect();
    Matrix {
        scenario: base.name.clone(),
        safety_of: safety_of.to_owned(),
        settle_band_deg: base.evaluation.settle_band_deg,
        nominal_s,
        families: out,
    }
}

/// The network families only: what the HIL chain's matrix runs.
pub fn network_families() -> Vec<Family> {
    families()
        .into_iter()
        .filter(|f| {
            f.levels
                .iter()
                .all(|(_, p)| matches!(p, Perturbation::Network { .. }))
        })
        .collect()
}

/// A scenario and a crane's CAN file for the HIL chain's matrix: the
/// network rows through controller, gateway, virtual CAN bus and the
/// emulated drives and encoder (three processes, lockstep), the links at
/// the gateway's Zenoh edge (`[impairment]` of its crane file, the
/// acceptance age its `command_max_age_samples`). The marks are then the
/// gateway's safety: its watchdog (W), its gate (R), its clamp (C), a
/// latched fault (F).
#[derive(Debug, Clone)]
pub struct HilBase {
    /// The scenario, parsed (its name, band and length).
    pub scenario: Scenario,
    /// The scenario as the processes read it (overrides applied).
    pub scenario_toml: toml::Table,
    /// The crane's CAN file.
    pub can_toml: toml::Table,
}

impl HilBase {
    /// A scenario (a file or a preset) with its overrides, and a crane's
    /// CAN file (a file or a preset).
    pub fn load(
        scenario: &crate::presets::Source,
        overrides: &[String],
        can: &crate::presets::Source,
    ) -> anyhow::Result<Self> {
        use anyhow::Context;
        let read = |s: &crate::presets::Source| s.text().with_context(|| format!("reading {s}"));
        let mut parsed = Scenario::from_source(scenario, overrides)?;
        if !overrides.is_empty() {
            parsed.name = format!("{} with {}", parsed.name, overrides.join(", "));
        }
        let can_text = read(can)?;
        gateway::config::GatewayConfig::from_toml_str(&can_text)
            .with_context(|| format!("checking {can}"))?;
        Ok(HilBase {
            scenario_toml: crate::scenario::overridden(&read(scenario)?, overrides)?,
            can_toml: can_text.parse().context("parsing the CAN file")?,
            scenario: parsed,
        })
    }
}

/// Runs one cell through the HIL chain, in `work_dir` (made and removed
/// here).
pub fn run_hil_cell(
    launcher: &crate::hil::HilLauncher,
    base: &HilBase,
    law: LawName,
    perturbation: &Perturbation,
    work_dir: &std::path::Path,
) -> Cell {
    let mut can = base.can_toml.clone();
    let mut scenario = base.scenario_toml.clone();
    let travel_limit_m = can
        .get("can")
        .and_then(|c| c.get("drive_limit_m"))
        .and_then(toml::Value::as_float)
        .unwrap_or(f64::NAN);
    match perturbation {
        Perturbation::None => {}
        Perturbation::Network {
            link,
            wide_age,
            predict,
        } => {
            if *predict {
                let delay = toml::Value::Float(mean_round_trip_s(link));
                match scenario
                    .get_mut("controller")
                    .and_then(|c| c.as_table_mut())
                {
                    Some(c) => c.insert("prediction_delay_s".into(), delay),
                    None => return Cell::failed(travel_limit_m, "no [controller]".into()),
                };
            }
            match toml::Value::try_from(link) {
                Ok(v) => can.insert("impairment".into(), v),
                Err(e) => return Cell::failed(travel_limit_m, e.to_string()),
            };
            if let (true, Some(g)) = (*wide_age, can.get_mut("gateway")) {
                if let Some(g) = g.as_table_mut() {
                    g.insert(
                        "command_max_age_samples".into(),
                        toml::Value::Integer(WIDE_MAX_AGE as i64),
                    );
                }
            }
        }
        other => {
            return Cell::failed(
                travel_limit_m,
                format!("the HIL matrix runs network cells only, not {other:?}"),
            )
        }
    }
    let cell = hil_cell(launcher, base, law, &scenario, &can, work_dir)
        .unwrap_or_else(|e| Cell::failed(travel_limit_m, format!("{e:#}")));
    let _ = std::fs::remove_dir_all(work_dir);
    cell
}

fn hil_cell(
    launcher: &crate::hil::HilLauncher,
    base: &HilBase,
    law: LawName,
    scenario_toml: &toml::Table,
    can: &toml::Table,
    work_dir: &std::path::Path,
) -> anyhow::Result<Cell> {
    std::fs::create_dir_all(work_dir)?;
    let scenario = work_dir.join("scenario.toml");
    let can_config = work_dir.join("crane.toml");
    std::fs::write(&scenario, toml::to_string(scenario_toml)?)?;
    std::fs::write(&can_config, toml::to_string(can)?)?;
    let travel_limit_m = gateway::config::GatewayConfig::from_toml_str(&toml::to_string(can)?)?
        .can
        .drive_limit_m;
    let spec = crate::hil::HilSpec::lockstep(
        scenario,
        can_config,
        law,
        base.scenario.plant.sample_count(),
        work_dir.to_owned(),
    );
    let outcome = crate::hil::run_hil(launcher, &spec, std::time::Duration::from_secs(600))?;
    let g = outcome
        .gateway
        .ok_or_else(|| anyhow::anyhow!("the gateway gave no summary"))?;
    let run = crate::distributed::run_from_records(
        law,
        &spec.gateway_record(),
        &spec.controller_record(g.edge.crane_id),
        base.scenario.evaluation.settle_band_deg,
    )?;
    // What the controller commanded (the gateway's record keeps only what
    // its gate accepted), and what the gateway sent the drives: their
    // largest target before the drives' clamp, not the trolleys' measured
    // positions, which the clamp has already made safe.
    let (_, commanded) = crate::distributed::read_record(&spec.controller_record(g.edge.crane_id))?;
    let max_abs_command_m = commanded
        .iter()
        .fold(0.0f64, |m, c| m.max(c.skew_displacement_m.abs()));
    let drives = &outcome.emulated_crane;
    Ok(Cell {
        settling_time_s: run.metrics.settling_time_s,
        max_abs_command_m,
        max_abs_applied_m: drives.largest_target_m,
        travel_limit_m,
        setpoints_outside_travel: drives.targets_outside_limits,
        watchdog_trips: g.edge.watchdog_trips,
        commands_refused: g.edge.commands_rejected,
        commands_clamped: g.edge.commands_clamped,
        faults_latched: g.faults.len() as u64,
        error: None,
    })
}

/// The HIL chain's matrix of `base` over `families` (network ones) for
/// `laws`, one cell at a time (each is three processes).
pub fn run_hil_matrix(
    launcher: &crate::hil::HilLauncher,
    base: &HilBase,
    families: &[Family],
    laws: &[LawName],
    progress: &(dyn Fn() + Sync),
) -> Matrix {
    let n = std::sync::atomic::AtomicU64::new(0);
    let root = std::env::temp_dir().join(format!("rtg-robustness-hil-{}", std::process::id()));
    let mut m = matrix_of(
        &base.scenario,
        "the gateway's",
        families,
        laws,
        1,
        progress,
        &|law, p| {
            let i = n.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            run_hil_cell(launcher, base, law, p, &root.join(i.to_string()))
        },
    );
    m.scenario = format!("{}, HIL chain", m.scenario);
    let _ = std::fs::remove_dir_all(&root);
    m
}

/// One cell as the report shows it: settling time and max |u|, "did not
/// settle" as "—", marks for the safety acting (W: watchdog trips, R:
/// commands refused, C: clamped, F: a fault latched), "!" past 1.5x the
/// nominal time.
pub fn cell_text(cell: &Cell, nominal_s: Option<f64>) -> String {
    if let Some(e) = &cell.error {
        let short: String = e.chars().take(40).collect();
        return format!("error: {short}");
    }
    let mut marks = String::new();
    if cell.watchdog_trips > 0 {
        marks.push('W');
    }
    if cell.commands_refused > 0 {
        marks.push('R');
    }
    if cell.commands_clamped > 0 {
        marks.push('C');
    }
    if cell.faults_latched > 0 {
        marks.push('F');
    }
    let time = match (cell.settling_time_s, nominal_s) {
        (Some(t), Some(n)) if t > 1.5 * n => format!("{t:.2} s !"),
        (Some(t), _) => format!("{t:.2} s"),
        (None, _) => "—".to_owned(),
    };
    let marks = if marks.is_empty() {
        String::new()
    } else {
        format!(" {marks}")
    };
    format!("{time} / {:.3} m{marks}", cell.max_abs_command_m)
}

/// The target cell: IRL at 10 % loss with 20 ms jitter.
pub const TARGET_LEVEL: &str = "10 % + 20 ms jitter";

/// A scenario's findings in a few lines: the target cell against 1.5x
/// the nominal time, and where the safety acted.
pub fn summary(m: &Matrix) -> String {
    let mut lines = Vec::new();
    let irl_nominal = m
        .nominal_s
        .iter()
        .find(|(l, _)| l == LawName::Irl.key())
        .and_then(|(_, t)| *t);
    for family in &m.families {
        let title = &family.title;
        let Some(i) = family.levels.iter().position(|l| l == TARGET_LEVEL) else {
            continue;
        };
        let Some((_, cells)) = family.laws.iter().find(|(l, _)| l == LawName::Irl.key()) else {
            continue;
        };
        let cell = &cells[i];
        let verdict = match (cell.settling_time_s, irl_nominal) {
            (Some(t), Some(n)) => format!(
                "{t:.2} s = {:.2} x nominal: {}",
                t / n,
                if t <= 1.5 * n { "met" } else { "not met" }
            ),
            (None, _) => "does not settle: not met".to_owned(),
            (Some(t), None) => format!("{t:.2} s (no nominal settling to compare)"),
        };
        lines.push(format!(
            "- target, IRL at {TARGET_LEVEL}, {title}: {verdict}"
        ));
    }
    let cells: Vec<&Cell> = m
        .families
        .iter()
        .flat_map(|f| f.laws.iter().flat_map(|(_, c)| c))
        .collect();
    let acted = cells.iter().filter(|c| c.safety_acted()).count();
    let worst_applied = cells.iter().fold(0.0f64, |w, c| w.max(c.max_abs_applied_m));
    lines.push(format!(
        "- {} safety acted in {acted} of {} cells; the largest |u| applied in any cell is {worst_applied:.3} m, the travel limit {:.3} m",
        m.safety_of,
        cells.len(),
        cells.first().map_or(0.0, |c| c.travel_limit_m)
    ));
    lines.join("\n") + "\n\n"
}

/// The Markdown of one scenario's matrix.
pub fn report(m: &Matrix) -> String {
    let mut s = format!(
        "## {} (band ±{} deg)\n\nNominal settling: {}.\n\n",
        m.scenario,
        m.settle_band_deg,
        m.nominal_s
            .iter()
            .map(|(l, t)| match t {
                Some(t) => format!("{l} {t:.2} s"),
                None => format!("{l} does not settle"),
            })
            .collect::<Vec<_>>()
            .join(", ")
    );
    s += &summary(m);
    for FamilyCells {
        title,
        levels,
        laws,
    } in &m.families
    {
        s += &format!(
            "### {title}\n\n| law | {} |\n|---|{}\n",
            levels.join(" | "),
            "---|".repeat(levels.len())
        );
        for (law, cells) in laws {
            let nominal = m
                .nominal_s
                .iter()
                .find(|(l, _)| l == law)
                .and_then(|(_, t)| *t);
            let row: Vec<String> = cells.iter().map(|c| cell_text(c, nominal)).collect();
            s += &format!("| {law} | {} |\n", row.join(" | "));
        }
        s += "\n";
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn burst_parameters_give_the_asked_mean_loss() {
        let b = bursts(0.10, 5.0);
        let p_bad = b.burst_enter / (b.burst_enter + b.burst_exit);
        assert!((p_bad - 0.10).abs() < 1e-12);
        assert!((1.0 / b.burst_exit - 5.0).abs() < 1e-12);
    }

    #[test]
    fn every_family_has_its_nominal_level() {
        for f in families() {
            assert!(
                f.levels.iter().any(|(_, p)| match p {
                    Perturbation::Network { link, .. } => link.is_perfect(),
                    Perturbation::Parameter { factor, .. } => *factor == 1.0,
                    Perturbation::Gust(g) => *g == 0.0,
                    Perturbation::Noise(n) => *n == 0.0,
                    Perturbation::None => true,
                }),
                "{}",
                f.title
            );
        }
    }
}
