//! Check the wiring (issue 31, item 2) from a small couple test the
//! gateway ran (`rtg-ctl test --amplitude-mm 5`, a PRBS at the jog's
//! rate), judged against references that do not come from the CAN file: a
//! drive's 0x6064 read back through the same file always agrees with it,
//! so the file cannot check itself.
//!
//! - The twist encoder's answer to the couple: the couple's authority
//!   b(l) l identified from the test, against the container's own,
//!   6 g a / (a^2 + b^2) with the ropes at its corners (the operator types
//!   the container's length a and width b in). Near +1 the couple turns
//!   the container as the file says; near -1 it turns it the other way (a
//!   couple wired the wrong way round, or the encoder's sense: never to be
//!   closed into a loop); near 0 the trolleys moved together, a
//!   translation (one drive's polarity flipped); another size, the file's
//!   counts per metre (or the ropes are not at the corners).
//! - What the operator measured with a tape: how far a trolley moved for
//!   the test's amplitude (the counts per metre), where each trolley
//!   stands from the centre of its travel at rest (the offsets), the
//!   container's twist at rest (the encoder's zero).
//!
//! Each finding is a row of what was measured against the file, with the
//! corrected line proposed; nothing is written here (`rtg-commission
//! check --write` writes the proposals into a copy of the file).

use serde::Serialize;

use protocol::can::crane::CraneBus;
use protocol::StateSample;

use crate::identify::{identify, IdentifyError, Options, Trace};

/// How far from +1 the authority's ratio to the container's may be before
/// the counts per metre are doubted (the ropes' geometry is not exactly
/// the corners').
pub const AUTHORITY_TOLERANCE: f64 = 0.15;

/// Below this |ratio| the couple made a translation, not a twist.
pub const TRANSLATION_RATIO: f64 = 0.3;

/// A distance the operator measures is trusted to this, mm (a tape).
pub const TAPE_TOLERANCE_MM: f64 = 1.0;

/// What the operator measured and types in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Measured {
    /// The container's length a, m.
    pub container_length_m: f64,
    /// Its width b, m.
    pub container_width_m: f64,
    /// How far trolley 1 moved for the test's amplitude (from where it
    /// stood to the step's level, or half a PRBS's swing), mm.
    pub moved_mm: Option<f64>,
    /// Where each trolley stands from the centre of its travel at rest,
    /// mm, toward the +a end positive.
    pub from_centre_mm: Option<[f64; 2]>,
    /// The container's twist at rest, deg (a laser, a plumb line).
    pub twist_at_rest_deg: Option<f64>,
}

/// One row of the table: what was measured against the file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// What is checked.
    pub what: &'static str,
    /// What the test or the operator measured.
    pub measured: String,
    /// What the file says.
    pub file: String,
    /// Whether they agree.
    pub ok: bool,
    /// The file's corrected line(s), when they do not, or what to do.
    pub proposed: Option<String>,
    /// The proposal as one `[can]` key and its value, when it is one
    /// (what `--write` writes).
    pub assignment: Option<(String, String)>,
}

/// The check's table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Checked {
    /// The couple's identified authority b(l) l over the container's
    /// (None: the twist did not answer the couple at all).
    pub authority_ratio: Option<f64>,
    /// Every row.
    pub rows: Vec<Row>,
}

impl Checked {
    /// Whether every row agrees.
    pub fn ok(&self) -> bool {
        self.rows.iter().all(|r| r.ok)
    }
}

/// Why the test cannot check anything.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckError {
    /// The trace itself is unusable (too short, the rope moved, NaN).
    #[error("{0}")]
    Trace(IdentifyError),
    /// A container dimension that is not a length.
    #[error("the container's {0} must be a positive length")]
    Dimension(&'static str),
}

/// Checks the file `can` against `trace`, a couple test of `amplitude_m`
/// whose sample before it, `at_rest`, read the crane at rest through the
/// file, and what the operator `measured`.
pub fn check(
    (trace, amplitude_m, at_rest): (&Trace, f64, &StateSample),
    can: &CraneBus,
    measured: &Measured,
) -> Result<Checked, CheckError> {
    let (a, b) = (measured.container_length_m, measured.container_width_m);
    if !(a.is_finite() && a > 0.0) {
        return Err(CheckError::Dimension("length"));
    }
    if !(b.is_finite() && b > 0.0) {
        return Err(CheckError::Dimension("width"));
    }
    let mut rows = Vec::new();
    let expected_bl = 6.0 * 9.81 * a / (a * a + b * b);
    // A small test: its interval may be wider than a design's, and a
    // couple that made no twist is a finding, not a refusal.
    let options = Options {
        max_relative_half_width: 0.5,
        min_twist_steps: 5.0,
        ..Options::default()
    };
    // The response to the couple, about where the twist stood at rest: a
    // reading off by the encoder's zero is the zero's row, not a twist
    // the couple made.
    let about_rest = Trace {
        twist_angle_rad: trace
            .twist_angle_rad
            .iter()
            .map(|phi| phi - at_rest.twist_angle_rad)
            .collect(),
        ..trace.clone()
    };
    let ratio = match identify(&about_rest, &options) {
        Ok(found) => Some(found.authority.value * found.rope_length_m / expected_bl),
        Err(IdentifyError::NotExcited(_)) => None,
        Err(e) => return Err(CheckError::Trace(e)),
    };
    let polarity = format!("drive_polarity = {:?}", can.drive_polarity);
    let flipped_both = format!(
        "drive_polarity = [{}, {}]",
        -can.drive_polarity[0], -can.drive_polarity[1]
    );
    rows.push(match ratio {
        None => Row {
            what: "the couple turns the container",
            measured: "no twist answered the couple: the trolleys moved together (a translation)".into(),
            file: polarity,
            ok: false,
            proposed: Some("one drive's polarity is flipped: jog, see which trolley moves toward the -a end for a + couple, and flip its drive_polarity".into()),
            assignment: None,
        },
        Some(r) if r.abs() < TRANSLATION_RATIO => Row {
            what: "the couple turns the container",
            measured: format!("b(l) l is {r:+.2} times the container's: mostly a translation"),
            file: polarity,
            ok: false,
            proposed: Some("one drive's polarity is flipped: jog, see which trolley moves toward the -a end for a + couple, and flip its drive_polarity".into()),
            assignment: None,
        },
        Some(r) if r < 0.0 => Row {
            what: "the couple turns the container",
            measured: format!("b(l) l is {r:+.2} times the container's: the couple turns it the wrong way"),
            file: format!("{polarity}, encoder_inverted = {}", can.encoder_inverted),
            ok: false,
            proposed: Some(format!(
                "{flipped_both} (both drives wired the other way), or encoder_inverted = {} if the encoder is: never close the loop before",
                !can.encoder_inverted
            )),
            assignment: Some((
                "drive_polarity".into(),
                format!("[{}, {}]", -can.drive_polarity[0], -can.drive_polarity[1]),
            )),
        },
        Some(r) => Row {
            what: "the couple turns the container",
            measured: format!("b(l) l is {r:+.3} times the container's (6 g a / (a² + b²) = {expected_bl:.3})"),
            file: polarity,
            ok: true,
            proposed: None,
            assignment: None,
        },
    });
    // The counts per metre: the operator's tape, else the twist's size.
    let scale = match measured.moved_mm {
        Some(mm) => Some((mm / (amplitude_m * 1e3), "the operator's tape")),
        None => ratio
            .filter(|r| *r >= TRANSLATION_RATIO)
            .map(|r| (r, "the twist's size")),
    };
    if let Some((scale, by)) = scale {
        // The trolley moved `scale` times what the file commanded: the
        // file's counts per metre are `scale` times too few.
        let off = match by {
            "the operator's tape" => (scale - 1.0).abs() * amplitude_m * 1e3 > TAPE_TOLERANCE_MM,
            _ => (scale - 1.0).abs() > AUTHORITY_TOLERANCE,
        };
        let corrected = format!("{:.1}", can.drive_counts_per_m / scale);
        rows.push(Row {
            what: "counts per metre",
            measured: format!("the trolleys moved {scale:.3} times what the file commanded ({by})"),
            file: format!("drive_counts_per_m = {}", can.drive_counts_per_m),
            ok: !off,
            assignment: off.then(|| ("drive_counts_per_m".into(), corrected.clone())),
            proposed: off.then(|| {
                format!(
                    "drive_counts_per_m = {corrected}{}",
                    if by == "the twist's size" {
                        " (by the twist: measure a jog with a tape to be sure; the ropes may not hang at the corners)"
                    } else {
                        ""
                    }
                )
            }),
        });
    }
    if let Some(centre) = measured.from_centre_mm {
        let read_mm = [
            at_rest.skew_position_1_m * 1e3,
            at_rest.skew_position_2_m * 1e3,
        ];
        for i in 0..2 {
            let off_mm = read_mm[i] - centre[i];
            let ok = off_mm.abs() <= TAPE_TOLERANCE_MM;
            let counts = f64::from(can.drive_offset_counts[i])
                + f64::from(can.drive_polarity[i]) * off_mm * 1e-3 * can.drive_counts_per_m;
            rows.push(Row {
                what: if i == 0 {
                    "drive 1's centre"
                } else {
                    "drive 2's centre"
                },
                measured: format!("{:+.1} mm from the centre (the operator's tape)", centre[i]),
                file: format!(
                    "reads {:+.1} mm (drive_offset_counts[{i}] = {})",
                    read_mm[i], can.drive_offset_counts[i]
                ),
                ok,
                proposed: (!ok).then(|| {
                    let mut offsets = can.drive_offset_counts.map(i64::from);
                    offsets[i] = counts.round() as i64;
                    format!("drive_offset_counts = {offsets:?}")
                }),
                assignment: (!ok).then(|| {
                    let mut offsets = can.drive_offset_counts.map(i64::from);
                    offsets[i] = counts.round() as i64;
                    ("drive_offset_counts".into(), format!("{offsets:?}"))
                }),
            });
        }
    }
    if let Some(truth_deg) = measured.twist_at_rest_deg {
        let read_deg = at_rest.twist_angle_rad.to_degrees();
        let off_deg = read_deg - truth_deg;
        let step_deg = 360.0 / f64::from(can.encoder_counts_per_revolution);
        let ok = off_deg.abs() <= 2.0 * step_deg;
        let sense = if can.encoder_inverted { -1.0 } else { 1.0 };
        let counts = f64::from(can.encoder_zero_count) + sense * off_deg / step_deg;
        let revolution = f64::from(can.encoder_counts_per_revolution);
        rows.push(Row {
            what: "the twist encoder's zero",
            measured: format!("the container twisted {truth_deg:+.2} deg at rest (the operator)"),
            file: format!(
                "reads {read_deg:+.2} deg (encoder_zero_count = {})",
                can.encoder_zero_count
            ),
            ok,
            proposed: (!ok).then(|| {
                format!(
                    "encoder_zero_count = {}",
                    counts.round().rem_euclid(revolution) as u64
                )
            }),
            assignment: (!ok).then(|| {
                (
                    "encoder_zero_count".into(),
                    (counts.round().rem_euclid(revolution) as u64).to_string(),
                )
            }),
        });
    }
    Ok(Checked {
        authority_ratio: ratio,
        rows,
    })
}

/// The CAN file's text with `checked`'s assignments written into its
/// `[can]` section, each replacing its key's line (its comment kept); a
/// proposal that is advice (which drive is flipped) is not written. Two
/// offset rows merge: each starts from the file's offsets, so the later
/// one keeps the earlier's change.
pub fn corrected_file(text: &str, checked: &Checked) -> String {
    let mut assignments: Vec<(String, String)> = Vec::new();
    for (key, value) in checked.rows.iter().filter_map(|r| r.assignment.clone()) {
        match assignments.iter_mut().find(|(k, _)| *k == key) {
            Some((_, v)) if key == "drive_offset_counts" => *v = merge_offsets(v, &value),
            Some((_, v)) => *v = value,
            None => assignments.push((key, value)),
        }
    }
    let mut in_can = false;
    text.lines()
        .map(|line| {
            let trimmed = line.trim_start();
            if trimmed.starts_with('[') {
                in_can = trimmed.starts_with("[can]");
            }
            let key = trimmed.split(['=', ' ']).next().unwrap_or("");
            match assignments.iter().find(|(k, _)| in_can && k == key) {
                Some((k, v)) => {
                    let comment = line.find('#').map_or("", |i| &line[i..]);
                    let assignment = format!("{k} = {v}");
                    if comment.is_empty() {
                        assignment
                    } else {
                        format!("{assignment:<32} {comment} (corrected by rtg-commission check)")
                    }
                }
                None => line.to_owned(),
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

/// Two proposals for the offsets, each changing one drive's: the one that
/// differs from `a` at each index wins.
fn merge_offsets(a: &str, b: &str) -> String {
    let parse = |s: &str| -> Vec<i64> {
        s.trim_matches(['[', ']'])
            .split(',')
            .filter_map(|x| x.trim().parse().ok())
            .collect()
    };
    let (a, b) = (parse(a), parse(b));
    let merged: Vec<i64> = a
        .iter()
        .zip(&b)
        .enumerate()
        .map(|(i, (x, y))| if i == 1 { *y } else { *x })
        .collect();
    format!("{merged:?}")
}

/// One rope length's test in a commissioning plan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlannedTest {
    /// The rope length to hoist to, m.
    pub rope_length_m: f64,
    /// The twist's period there with the ropes at the corners,
    /// 2 pi sqrt(l / 3 g), s: what the test's lengths are chosen from.
    pub corner_period_s: f64,
    /// The `rtg-ctl test` arguments for it.
    pub command: String,
}

/// The rope lengths to test over `range_m` (b(l) goes as 1 / l and the
/// twist's frequency as 1 / sqrt(l), so a crane is tested where it works:
/// the shortest, the longest and their geometric mean), each test's PRBS
/// held a sixth of the twist's period (its spectrum covers the resonance),
/// excited for twenty periods and observed for five, at `amplitude_mm`.
pub fn plan(range_m: [f64; 2], amplitude_mm: u16) -> Vec<PlannedTest> {
    let [lo, hi] = range_m;
    let mut lengths = vec![lo, (lo * hi).sqrt(), hi];
    lengths.dedup_by(|a, b| (*a - *b).abs() < 0.5);
    lengths
        .into_iter()
        .map(|l| {
            let period = std::f64::consts::TAU * (l / (3.0 * 9.81)).sqrt();
            let hold_ms = ((period / 6.0 * 1e3 / 50.0).round() * 50.0).max(100.0);
            let excite_s = (20.0 * period).ceil();
            let observe_s = (5.0 * period).ceil();
            PlannedTest {
                rope_length_m: l,
                corner_period_s: period,
                command: format!(
                    "rtg-ctl test --signal prbs --amplitude-mm {amplitude_mm} --hold-ms {hold_ms:.0} --excite-s {excite_s:.0} --observe-s {observe_s:.0} --wait"
                ),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_tests_the_ends_and_the_middle_of_the_ropes_range() {
        let plan = plan([5.0, 20.0], 10);
        let lengths: Vec<f64> = plan.iter().map(|p| p.rope_length_m).collect();
        assert_eq!(lengths, [5.0, 10.0, 20.0]);
        // 2 pi sqrt(20 / 3g) = 5.18 s: held 850 ms, 104 s of PRBS.
        assert!((plan[2].corner_period_s - 5.180).abs() < 1e-3);
        assert!(
            plan[2]
                .command
                .contains("--hold-ms 850 --excite-s 104 --observe-s 26"),
            "{}",
            plan[2].command
        );
        assert_eq!(super::plan([10.0, 10.0], 5).len(), 1);
    }
}

/// Which way the operator hoisted while a record was taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Hoisted {
    /// Up: the rope shortens.
    Up,
    /// Down: the rope pays out.
    Down,
}

/// The hoist encoder's sense from a record taken while the operator
/// hoisted `hoisted`: the rope length the file reads must shorten going up
/// and lengthen going down. The file has no key for the drum encoder's
/// sense (the rope is its counts over `hoist_counts_per_m`), so a reversed
/// one is set at the encoder (CiA 406's operating parameters, 0x6000
/// bit 0), which the row says.
pub fn hoist_sense(rope_length_m: &[f64], hoisted: Hoisted) -> Row {
    let change = match (rope_length_m.first(), rope_length_m.last()) {
        (Some(first), Some(last)) => last - first,
        _ => 0.0,
    };
    let (expected, read) = match hoisted {
        Hoisted::Up => ("shorten", change < 0.0),
        Hoisted::Down => ("lengthen", change > 0.0),
    };
    // Less than the hoist's count resolution cannot tell.
    let moved = change.abs() >= 0.05;
    let ok = moved && read;
    Row {
        what: "the hoist encoder's sense",
        measured: format!(
            "the operator hoisted {}; the rope read {change:+.3} m",
            if hoisted == Hoisted::Up { "up" } else { "down" }
        ),
        file: format!("the rope must {expected}"),
        ok,
        proposed: (!ok).then(|| {
            if moved {
                "the drum encoder counts the other way: set its counting direction (CiA 406 0x6000 bit 0); the file has no key for it".into()
            } else {
                "the rope moved less than 5 cm: hoist further while recording".into()
            }
        }),
        assignment: None,
    }
}

#[cfg(test)]
mod hoist_tests {
    use super::*;

    #[test]
    fn a_rope_that_lengthens_while_the_operator_hoists_up_is_a_reversed_encoder() {
        let up: Vec<f64> = (0..100).map(|k| 20.0 - 0.1 * f64::from(k)).collect();
        assert!(hoist_sense(&up, Hoisted::Up).ok);
        let row = hoist_sense(&up, Hoisted::Down);
        assert!(!row.ok && row.proposed.unwrap().contains("0x6000"));
        assert!(!hoist_sense(&[10.0, 10.01], Hoisted::Up).ok);
    }
}
