//! `rtg-plant-sim simulate`: the plant alone, uncontrolled or with a fixed
//! skew displacement, so that the model can be inspected before any
//! controller exists.

use std::io::Write;

use crate::config::PlantScenario;
use crate::edge::DirectEdge;
use crate::sim::SimError;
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

/// Runs the scenario with the skew setpoint held at `skew_displacement_m`
/// (through the same acceptance gate and rate limit as a controlled run) and
/// hands every sample to `sink`.
pub fn simulate(
    scenario: &PlantScenario,
    skew_displacement_m: f64,
    mut sink: impl FnMut(&TrajectoryRow),
) -> Result<(), SimError> {
    const CRANE: protocol::CraneId = 0;
    let mut edge = DirectEdge::new(scenario, CRANE);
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
            skew_displacement_m,
            mode: CommandMode::Track,
        };
        // The hold command always passes the gate: same crane, fresh
        // sequence, answers the latest sample, finite (checked by the CLI).
        let _ = edge.offer(&cmd);
        edge.advance()?;
    }
    Ok(())
}

/// Runs [`simulate`] and writes the trajectory as CSV with a header row.
pub fn simulate_to_csv<W: Write>(
    scenario: &PlantScenario,
    skew_displacement_m: f64,
    out: W,
) -> anyhow::Result<u64> {
    let mut writer = csv::Writer::from_writer(out);
    let mut rows = 0u64;
    let mut write_error = None;
    simulate(scenario, skew_displacement_m, |row| {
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
