//! The four-rope suspension: the torque the ropes exert on the container
//! about the vertical axis, with the gravity restoring term the paper drops.
//!
//! # Geometry
//!
//! The container (length a along x, width b along y, mass M) hangs from four
//! ropes of length l, one per corner. In the container frame the corners are
//! c_i0 = (+-a/2, +-b/2); twisted by phi about z they are c_i = R(phi) c_i0,
//! on a circle of radius r = sqrt(a^2 + b^2) / 2 (the paper's "diagonal 2r").
//! At zero skew each rope's upper end (the sheave on the skew trolley) is
//! straight above its corner. Skew trolley 1 moves the two upper ends of the
//! +a end by x_s1 across the container (along y), trolley 2 those of the -a
//! end by x_s2, so the upper ends are A_i = c_i0 + (0, x_s(i)).
//!
//! # The paper's eq. 6 checked against eq. 4-5
//!
//! Eq. 4 gives h'^2 = l^2 - x_s1^2/4 and eq. 5 gives
//! h''^2 = (a sin(phi/2))^2 - x_s1^2/4. Their difference, which eq. 6 takes
//! as h_perp^2, is l^2 - (a sin(phi/2))^2: the x_s1 terms cancel and no factor 2 appears, so
//! eq. 6's (2a sin(phi/2))^2 does not follow from eq. 4-5. Geometrically a
//! point at radius rho moves on a chord 2 rho sin(phi/2) when twisted by phi:
//! eq. 5's a sin(phi/2) is the chord of a point at a/2 (the middle of an end
//! face), while the ropes hold the corners, at radius r. We use the corners.
//!
//! # Derivation of the torque
//!
//! With the ropes' upper ends fixed, the horizontal offset of rope i is
//! d_i = A_i - c_i and its corner hangs h_i = sqrt(l^2 - |d_i|^2) below its
//! upper end. Under the paper's assumption that the four ropes share the load
//! equally (eq. 1) the container stays level and its centre of mass sits at
//! the mean corner depth, so the potential (eq. 9) is
//!
//! ```text
//! V(phi) = -M g h_perp,   h_perp = (1/4) sum_i h_i.
//! ```
//!
//! The generalized torque is tau = -dV/dphi = (M g / 4) sum_i dh_i/dphi, and
//! since d(|d_i|^2)/dphi = -2 d_i . (z x c_i),
//!
//! ```text
//! tau = (M g / 4) sum_i (z x c_i) . d_i / h_i                          (S1)
//! ```
//!
//! which is also the statics: rope i carries M g / 4 vertically, so pulls its
//! corner horizontally with (M g / 4) d_i / h_i, at lever arm c_i.
//!
//! At zero skew every corner moves on the same chord, |d_i| = 2 r sin(phi/2),
//! so h_perp = sqrt(l^2 - 4 r^2 sin^2(phi/2)) (eq. 6 corrected, with the
//! corner radius r) and (S1) reduces to
//!
//! ```text
//! tau_g = -M g r^2 sin(phi) / h_perp  ~  -(M g (a^2 + b^2) / (4 l)) phi.   (S2)
//! ```
//!
//! This is linear in phi for small angles, so it is a stiffness, not a
//! higher-order term: eq. 14 keeps only -k_l phi. With the paper's numbers
//! (M = 40 t, a = 12 m, b = 2.438 m, l = 20 m) it is 7.4e5 N m/rad against
//! k_l = 0.01, and with J_z = M (a^2 + b^2) / 12 the twist oscillates at
//! omega^2 = 3 g / l (period 5.2 s at 20 m, 2.6 s at 5 m), independent of the
//! container. At phi = 0, (S1) gives the skew torque
//! tau_u = (M g a / (4 l)) (x_s1 - x_s2), which for the couple x_s2 = -x_s1
//! is eq. 17's right-hand side M g a x_s1 / (2 l).
//!
//! Dropped, as in the paper: the vertical kinetic energy M v_z^2 / 2 (eq. 8,
//! of order phi^2 phidot^2), the tilt of the container when unequal offsets
//! would load the ropes unequally (second order in x_s b), and the rope's
//! pendulum swing.
//!
//! The module's tests check (S1) against the finite-difference derivative of
//! the potential computed independently from the 3-D positions of the rope
//! ends, for a range of angles, rope lengths and skews.

/// The suspension's fixed geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Suspension {
    /// Container mass M, kg.
    pub mass_kg: f64,
    /// Gravity g, m/s^2.
    pub gravity_m_s2: f64,
    /// Container length a, m.
    pub length_m: f64,
    /// Container width b, m.
    pub width_m: f64,
}

/// The rope geometry cannot hang the container (a rope would be horizontal).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("rope offset {offset_m:.3} m reaches the rope length {rope_length_m:.3} m")]
pub struct RopeGeometryError {
    /// The largest horizontal rope offset.
    pub offset_m: f64,
    /// The rope length.
    pub rope_length_m: f64,
}

impl Suspension {
    /// Corner positions in the container frame, with the skew trolley (1 for
    /// the +a end, 2 for the -a end) that moves each corner's rope.
    fn corners(&self) -> [([f64; 2], usize); 4] {
        let (ha, hb) = (0.5 * self.length_m, 0.5 * self.width_m);
        [
            ([ha, hb], 0),
            ([ha, -hb], 0),
            ([-ha, hb], 1),
            ([-ha, -hb], 1),
        ]
    }

    /// Torque of the four ropes about the vertical axis, N m, eq. (S1) of the
    /// module docs: gravity restoring plus skew actuation, nonlinear.
    pub fn torque_nm(
        &self,
        twist_angle_rad: f64,
        skew_positions_m: [f64; 2],
        rope_length_m: f64,
    ) -> Result<f64, RopeGeometryError> {
        let (s, c) = twist_angle_rad.sin_cos();
        let mut sum = 0.0;
        for ([x0, y0], trolley) in self.corners() {
            let (cx, cy) = (c * x0 - s * y0, s * x0 + c * y0);
            let (dx, dy) = (x0 - cx, y0 + skew_positions_m[trolley] - cy);
            let offset_sq = dx * dx + dy * dy;
            let h_sq = rope_length_m * rope_length_m - offset_sq;
            if h_sq.is_nan() || h_sq <= 0.0 {
                return Err(RopeGeometryError {
                    offset_m: offset_sq.sqrt(),
                    rope_length_m,
                });
            }
            // (z x c) . d with z x c = (-cy, cx).
            sum += (-cy * dx + cx * dy) / h_sq.sqrt();
        }
        Ok(0.25 * self.mass_kg * self.gravity_m_s2 * sum)
    }

    /// Moment of inertia about the vertical axis, J_z = M (a^2 + b^2) / 12
    /// (the paper's, below eq. 10).
    pub fn inertia_kg_m2(&self) -> f64 {
        self.mass_kg * (self.length_m.powi(2) + self.width_m.powi(2)) / 12.0
    }

    /// Linearized gravity stiffness M g (a^2 + b^2) / (4 l), N m/rad (S2).
    pub fn gravity_stiffness_nm_rad(&self, rope_length_m: f64) -> f64 {
        self.mass_kg * self.gravity_m_s2 * (self.length_m.powi(2) + self.width_m.powi(2))
            / (4.0 * rope_length_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: Suspension = Suspension {
        mass_kg: 40_000.0,
        gravity_m_s2: 9.81,
        length_m: 12.0,
        width_m: 2.438,
    };

    /// The potential of the suspension from its 3-D geometry alone: place
    /// each rope's upper end at z = 0, find by bisection the depth at which
    /// its twisted corner is exactly one rope length away, and take
    /// V = M g z_cm with z_cm the mean corner height. Nothing here shares
    /// code with `torque_nm`.
    fn potential_from_geometry(s: &Suspension, phi: f64, skew: [f64; 2], l: f64) -> f64 {
        let rot = |p: [f64; 3]| {
            [
                phi.cos() * p[0] - phi.sin() * p[1],
                phi.sin() * p[0] + phi.cos() * p[1],
                p[2],
            ]
        };
        let (ha, hb) = (s.length_m / 2.0, s.width_m / 2.0);
        let ends = [
            ([ha, hb, 0.0], [ha, hb + skew[0], 0.0]),
            ([ha, -hb, 0.0], [ha, -hb + skew[0], 0.0]),
            ([-ha, hb, 0.0], [-ha, hb + skew[1], 0.0]),
            ([-ha, -hb, 0.0], [-ha, -hb + skew[1], 0.0]),
        ];
        let mut z_sum = 0.0;
        for (corner0, upper) in ends {
            let corner = rot(corner0);
            let dist = |z: f64| {
                let d = [upper[0] - corner[0], upper[1] - corner[1], upper[2] - z];
                (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
            };
            let (mut lo, mut hi) = (-l, 0.0); // dist(lo) >= l >= dist(hi)
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if dist(mid) > l {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            z_sum += 0.5 * (lo + hi);
        }
        s.mass_kg * s.gravity_m_s2 * z_sum / 4.0
    }

    #[test]
    fn torque_is_minus_the_derivative_of_the_geometric_potential() {
        let rig = Suspension {
            mass_kg: 5.0,
            gravity_m_s2: 9.81,
            length_m: 0.6,
            width_m: 0.122,
        };
        let mut checked = 0;
        for (s, ropes, skews) in [
            (PAPER, [5.0, 12.0, 20.0], [0.0, 0.2, -0.4]),
            (rig, [0.5, 1.0, 1.5], [0.0, 0.01, -0.02]),
        ] {
            for l in ropes {
                for skew in skews {
                    for phi_deg in [-20.0, -10.0, -2.5, 0.0, 0.5, 2.5, 6.0, 10.0, 20.0] {
                        let phi = f64::to_radians(phi_deg);
                        let h = 1e-5;
                        let couple = [skew, -skew];
                        let dv = (potential_from_geometry(&s, phi + h, couple, l)
                            - potential_from_geometry(&s, phi - h, couple, l))
                            / (2.0 * h);
                        let tau = s.torque_nm(phi, couple, l).unwrap();
                        let scale = s.gravity_stiffness_nm_rad(l) * 0.1;
                        assert!(
                            (tau + dv).abs() <= 1e-6 * scale,
                            "l={l} skew={skew} phi={phi_deg}: tau={tau} -dV/dphi={}",
                            -dv
                        );
                        checked += 1;
                    }
                }
            }
        }
        assert_eq!(checked, 2 * 3 * 3 * 9);
    }

    #[test]
    fn linearizations_match_the_paper_and_s2() {
        for l in [5.0, 20.0] {
            // Gravity stiffness (S2).
            let phi = 1e-4;
            let k = -PAPER.torque_nm(phi, [0.0, 0.0], l).unwrap() / phi;
            let rel = (k - PAPER.gravity_stiffness_nm_rad(l)).abs() / k;
            assert!(rel < 1e-6, "l={l}: {k}");
            // Skew torque = eq. 17's M g a x_s1 / (2 l) for the couple.
            let u = 1e-4;
            let tau = PAPER.torque_nm(0.0, [u, -u], l).unwrap();
            let eq17 = PAPER.mass_kg * PAPER.gravity_m_s2 * PAPER.length_m * u / (2.0 * l);
            assert!((tau - eq17).abs() / eq17 < 1e-6, "l={l}: {tau} vs {eq17}");
        }
        // The twist frequency is sqrt(3 g / l), whatever the container.
        let w2 = PAPER.gravity_stiffness_nm_rad(20.0) / PAPER.inertia_kg_m2();
        assert!((w2 - 3.0 * 9.81 / 20.0).abs() < 1e-12);
    }

    #[test]
    fn a_rope_too_short_is_an_error_not_a_panic() {
        let e = PAPER.torque_nm(1.0, [0.0, 0.0], 1.0).unwrap_err();
        assert!(e.offset_m > e.rope_length_m);
    }
}
