//! Rope length profiles l(t): constant, the paper's hoist-hold-lower cycle
//! (Figure 5), or any piecewise-linear profile.

use crate::config::ProfileConfig;

/// A piecewise-linear rope length over time, held after its last point.
#[derive(Debug, Clone, PartialEq)]
pub struct RopeProfile {
    points: Vec<(f64, f64)>,
}

impl RopeProfile {
    /// The paper's Figure 5: hoist 20 -> 5 m at 1 m/s over 15 s, hold for
    /// 15 s (transport), lower 5 -> 20 m over 15 s.
    pub fn paper_hoist_hold_lower() -> Self {
        RopeProfile {
            points: vec![(0.0, 20.0), (15.0, 5.0), (30.0, 5.0), (45.0, 20.0)],
        }
    }

    /// The profile of `[profile]` (validated by the scenario).
    pub fn new(config: &ProfileConfig) -> Self {
        match config {
            ProfileConfig::Constant { rope_length_m } => RopeProfile {
                points: vec![(0.0, *rope_length_m)],
            },
            ProfileConfig::PaperHoistHoldLower => Self::paper_hoist_hold_lower(),
            ProfileConfig::Piecewise { points } => RopeProfile {
                points: points.iter().map(|p| (p[0], p[1])).collect(),
            },
        }
    }

    /// l(t), metres.
    pub fn rope_length_m(&self, time_s: f64) -> f64 {
        let first = self.points[0];
        if time_s <= first.0 {
            return first.1;
        }
        for w in self.points.windows(2) {
            let ((t0, l0), (t1, l1)) = (w[0], w[1]);
            if time_s <= t1 {
                return l0 + (l1 - l0) * (time_s - t0) / (t1 - t0);
            }
        }
        self.points[self.points.len() - 1].1
    }

    /// The shortest length the profile reaches, metres.
    pub fn shortest_m(&self) -> f64 {
        self.points
            .iter()
            .map(|p| p.1)
            .fold(f64::INFINITY, f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_profile_has_the_documented_shape() {
        let p = RopeProfile::paper_hoist_hold_lower();
        for (t, l) in [
            (0.0, 20.0),
            (7.5, 12.5),
            (15.0, 5.0),
            (22.0, 5.0),
            (37.5, 12.5),
            (45.0, 20.0),
            (60.0, 20.0),
        ] {
            assert!((p.rope_length_m(t) - l).abs() < 1e-12, "t={t}");
        }
        assert_eq!(p.shortest_m(), 5.0);
    }
}
