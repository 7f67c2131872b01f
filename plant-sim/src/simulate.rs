//! `rtg-plant-sim simulate`: the plant alone, uncontrolled, with a fixed
//! skew displacement or with a recorded u(t), so that the model can be
//! inspected before any controller exists, and compared open loop with
//! another tool's run of the same u(t) (FMPy's of the exported FMU).

use std::io::{Read, Write};

use crate::config::PlantScenario;
use crate::edge::DirectEdge;
use crate::sim::{LoadError, SimError};
use protocol::{ActuatorCommand, CommandMode};

/// One row of the trajectory, in the units of the CSV header.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TrajectoryRow {
    /// Plant time, s.
    pub time_s: f64,
    /// True twist angle, degrees.
    pub twist_angle_deg: f64,
    /// True twist rate, degrees/s.
    pub twist_rate_deg_s: f64,
    /// Measured (published) twist angle, degrees.
    pub measured_angle_deg: f64,
    /// Published twist rate, degrees/s.
    pub measured_rate_deg_s: f64,
    /// Rope length, m.
    pub rope_length_m: f64,
    /// Applied skew setpoint, m.
    pub setpoint_m: f64,
    /// Trolley 1 position, m.
    pub skew_position_1_m: f64,
    /// Trolley 2 position, m.
    pub skew_position_2_m: f64,
}

/// The skew displacement the open-loop plant is commanded.
#[derive(Debug, Clone, PartialEq)]
pub enum SkewInput {
    /// u held at this value, m.
    Hold(f64),
    /// u(t) as (time_s, u_m) rows, times increasing: sample k is commanded
    /// the last row at or before its time (zero before the first row).
    Series(Vec<(f64, f64)>),
}

impl SkewInput {
    /// u at `time_s`.
    pub fn at(&self, time_s: f64) -> f64 {
        match self {
            SkewInput::Hold(u) => *u,
            SkewInput::Series(rows) => {
                // A sample's time is a whole number of nanoseconds; a row
                // written at that time in decimal may sit a rounding below.
                let n = rows.partition_point(|(t, _)| *t <= time_s + 1e-9);
                n.checked_sub(1).map_or(0.0, |i| rows[i].1)
            }
        }
    }

    /// u(t) from a CSV file with a header naming `time_s` and
    /// `skew_displacement_m` (or `setpoint_m`, as `simulate` writes it);
    /// other columns are ignored.
    pub fn from_csv(reader: impl Read) -> Result<Self, InputError> {
        let mut csv = csv::Reader::from_reader(reader);
        let headers = csv
            .headers()
            .map_err(|e| InputError::Csv(e.to_string()))?
            .clone();
        let column = |name: &'static str| {
            headers
                .iter()
                .position(|h| h == name)
                .ok_or(InputError::MissingColumn(name))
        };
        let t_col = column("time_s")?;
        let u_col = column("skew_displacement_m").or_else(|_| column("setpoint_m"))?;
        let mut rows: Vec<(f64, f64)> = Vec::new();
        for (i, record) in csv.records().enumerate() {
            let line = i + 2;
            let record = record.map_err(|e| InputError::Csv(e.to_string()))?;
            let number = |col: usize, name: &'static str| -> Result<f64, InputError> {
                record
                    .get(col)
                    .and_then(|v| v.trim().parse::<f64>().ok())
                    .filter(|v| v.is_finite())
                    .ok_or(InputError::NotANumber { line, column: name })
            };
            let (t, u) = (
                number(t_col, "time_s")?,
                number(u_col, "skew_displacement_m")?,
            );
            if rows.last().is_some_and(|(last, _)| t <= *last) {
                return Err(InputError::TimeNotIncreasing { line });
            }
            rows.push((t, u));
        }
        if rows.is_empty() {
            return Err(InputError::Empty);
        }
        Ok(SkewInput::Series(rows))
    }
}

/// A u(t) file that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    /// Not readable as CSV.
    #[error("not a CSV file: {0}")]
    Csv(String),
    /// A required column is absent from the header.
    #[error("no column {0} in the header")]
    MissingColumn(&'static str),
    /// A cell is not a finite number.
    #[error("line {line}: {column} is not a finite number")]
    NotANumber {
        /// 1-based line in the file.
        line: usize,
        /// The column.
        column: &'static str,
    },
    /// Times must increase.
    #[error("line {line}: time_s does not increase")]
    TimeNotIncreasing {
        /// 1-based line in the file.
        line: usize,
    },
    /// No rows.
    #[error("no rows")]
    Empty,
}

/// Why an open-loop run stopped.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// The plant could not be built (its FMU).
    #[error(transparent)]
    Load(#[from] LoadError),
    /// The plant left its domain, or its FMU failed.
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// Runs the scenario with the skew setpoint `input` (through the same
/// acceptance gate and rate limit as a controlled run) and hands every
/// sample to `sink`.
pub fn simulate(
    scenario: &PlantScenario,
    input: &SkewInput,
    mut sink: impl FnMut(&TrajectoryRow),
) -> Result<(), SimulateError> {
    const CRANE: protocol::CraneId = 0;
    let mut edge = DirectEdge::new(scenario, CRANE)?;
    for seq in 0..=scenario.sample_count() {
        let s = *edge.plant_sample();
        sink(&TrajectoryRow {
            time_s: s.sample_time_ns as f64 * 1e-9,
            twist_angle_deg: s.true_twist_angle_rad.to_degrees(),
            twist_rate_deg_s: s.true_twist_rate_rad_s.to_degrees(),
            measured_angle_deg: s.twist_angle_rad.to_degrees(),
            measured_rate_deg_s: s.twist_rate_rad_s.to_degrees(),
            rope_length_m: s.rope_length_m,
            setpoint_m: edge.gate().applied_m(),
            skew_position_1_m: s.skew_positions_m[0],
            skew_position_2_m: s.skew_positions_m[1],
        });
        if seq == scenario.sample_count() {
            break;
        }
        let cmd = ActuatorCommand {
            crane_id: CRANE,
            seq,
            answers_state_seq: seq,
            state_receive_unix_ns: 0,
            publish_unix_ns: 0,
            skew_displacement_m: input.at(s.sample_time_ns as f64 * 1e-9),
            mode: CommandMode::Track,
        };
        // The command always passes the gate: same crane, fresh sequence,
        // answers the latest sample, finite (checked by the CLI and the
        // file's reader).
        let _ = edge.offer(&cmd);
        edge.advance()?;
    }
    Ok(())
}

/// Runs [`simulate`] and writes the trajectory as CSV with a header row.
pub fn simulate_to_csv<W: Write>(
    scenario: &PlantScenario,
    input: &SkewInput,
    out: W,
) -> anyhow::Result<u64> {
    let mut writer = csv::Writer::from_writer(out);
    let mut rows = 0u64;
    let mut write_error = None;
    simulate(scenario, input, |row| {
        if write_error.is_none() {
            match writer.serialize(row) {
                Ok(()) => rows += 1,
                Err(e) => write_error = Some(e),
            }
        }
    })?;
    if let Some(e) = write_error {
        return Err(e.into());
    }
    writer.flush()?;
    Ok(rows)
}

/// `simulate`'s flags.
#[derive(Debug, Clone, clap::Args)]
pub struct SimulateArgs {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: std::path::PathBuf,
    /// Write the trajectory as CSV here ("-" for stdout).
    #[arg(long)]
    pub csv: std::path::PathBuf,
    /// Hold this skew displacement u = x_s1 = -x_s2, metres (default 0:
    /// uncontrolled).
    #[arg(
        long,
        default_value_t = 0.0,
        allow_negative_numbers = true,
        conflicts_with = "input"
    )]
    pub skew_m: f64,
    /// Command u(t) from this CSV instead (columns time_s and
    /// skew_displacement_m or setpoint_m; each sample gets the last row at
    /// or before its time): a recorded input, open loop.
    #[arg(long)]
    pub input: Option<std::path::PathBuf>,
}

/// `rtg-plant-sim simulate`.
pub fn run(args: &SimulateArgs) -> anyhow::Result<()> {
    use anyhow::Context;
    if !args.skew_m.is_finite() {
        anyhow::bail!(
            "--skew-m must be a finite number of metres, got {}",
            args.skew_m
        );
    }
    let input = match &args.input {
        None => SkewInput::Hold(args.skew_m),
        Some(path) => {
            let file = std::fs::File::open(path)
                .with_context(|| format!("opening --input {}", path.display()))?;
            SkewInput::from_csv(file).with_context(|| format!("--input {}", path.display()))?
        }
    };
    let text = std::fs::read_to_string(&args.scenario)
        .with_context(|| format!("reading scenario {}", args.scenario.display()))?;
    let scenario = PlantScenario::from_toml_str(&text)
        .with_context(|| format!("in scenario {}", args.scenario.display()))?;
    let rows = if args.csv.as_os_str() == "-" {
        simulate_to_csv(&scenario, &input, std::io::stdout().lock())?
    } else {
        let file = std::fs::File::create(&args.csv)
            .with_context(|| format!("creating {}", args.csv.display()))?;
        simulate_to_csv(&scenario, &input, std::io::BufWriter::new(file))
            .with_context(|| format!("writing {}", args.csv.display()))?
    };
    tracing::info!(rows, "trajectory written");
    Ok(())
}
