//! The twist dynamics about the vertical axis, in the two variants plant-sim
//! integrates:
//!
//! ```text
//! paper (eq. 17):    J_z phi'' + (k_c a / 2) phi' + k_l phi = M g a (x_s1 - x_s2) / (4 l) + tau_w
//! physical:          J_z phi'' + (k_c a / 2) phi' + k_l phi = tau_ropes(phi, x_s1, x_s2, l) + tau_w
//! ```
//!
//! For the couple x_s2 = -x_s1 the paper variant's input term is eq. 17's
//! M g a x_s1 / (2 l). `tau_ropes` is the four-rope torque of
//! [`crate::suspension`] (gravity restoring and skew actuation, nonlinear);
//! `tau_w` the wind of [`crate::disturbance`]. J_z = M (a^2 + b^2) / 12.
//!
//! The air damping: eq. 3 writes the moment as k_c a phi' / 3, eq. 16-17 and
//! the state-space model eq. 21 use k_c a / 2. We use a / 2, as in the model
//! the controllers are designed on; with k_c = 0.01 either is negligible
//! beside J_z (a damping time constant J_z / (k_c a / 2) of 8e6 s on the
//! paper's crane).

use crate::config::{ModelKind, PlantConfig};
use crate::suspension::{RopeGeometryError, Suspension};

/// The numbers of `[plant]` the twist model uses, by their keys' names.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwistParameters {
    /// M, kg.
    pub mass_kg: f64,
    /// g, m/s^2.
    pub gravity_m_s2: f64,
    /// a, m.
    pub container_length_m: f64,
    /// b, m.
    pub container_width_m: f64,
    /// k_l, N m/rad.
    pub twist_stiffness_nm_rad: f64,
    /// k_c, N m s/(rad m).
    pub air_damping_coefficient: f64,
}

/// `[plant]`'s model kind and twist parameters.
pub fn kind_and_parameters(plant: &PlantConfig) -> (ModelKind, TwistParameters) {
    (
        plant.model,
        TwistParameters {
            mass_kg: plant.mass_kg,
            gravity_m_s2: plant.gravity_m_s2,
            container_length_m: plant.container_length_m,
            container_width_m: plant.container_width_m,
            twist_stiffness_nm_rad: plant.twist_stiffness_nm_rad,
            air_damping_coefficient: plant.air_damping_coefficient,
        },
    )
}

/// The twist model with its parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistDynamics {
    kind: ModelKind,
    suspension: Suspension,
    inertia_kg_m2: f64,
    twist_stiffness_nm_rad: f64,
    damping_nm_s_rad: f64,
}

impl TwistDynamics {
    /// The model of `[plant]`.
    pub fn new(plant: &PlantConfig) -> Self {
        Self::from_parameters(kind_and_parameters(plant))
    }

    /// The model of `kind` with these parameters (what the exported FMU's
    /// parameters set).
    pub fn from_parameters((kind, p): (ModelKind, TwistParameters)) -> Self {
        let suspension = Suspension {
            mass_kg: p.mass_kg,
            gravity_m_s2: p.gravity_m_s2,
            length_m: p.container_length_m,
            width_m: p.container_width_m,
        };
        TwistDynamics {
            kind,
            suspension,
            inertia_kg_m2: suspension.inertia_kg_m2(),
            twist_stiffness_nm_rad: p.twist_stiffness_nm_rad,
            damping_nm_s_rad: p.air_damping_coefficient * p.container_length_m / 2.0,
        }
    }

    /// Angular acceleration phi'', rad/s^2.
    pub fn acceleration(
        &self,
        twist_angle_rad: f64,
        twist_rate_rad_s: f64,
        skew_positions_m: [f64; 2],
        rope_length_m: f64,
        wind_torque_nm: f64,
    ) -> Result<f64, RopeGeometryError> {
        let s = &self.suspension;
        let rope_torque = match self.kind {
            // An FMU plant integrates its own physics (crate::fmu_plant);
            // its nominal model here is the paper's, for what asks for one.
            ModelKind::Paper | ModelKind::Fmu => {
                s.mass_kg
                    * s.gravity_m_s2
                    * s.length_m
                    * (skew_positions_m[0] - skew_positions_m[1])
                    / (4.0 * rope_length_m)
            }
            ModelKind::Physical => s.torque_nm(twist_angle_rad, skew_positions_m, rope_length_m)?,
        };
        let torque = rope_torque + wind_torque_nm
            - self.damping_nm_s_rad * twist_rate_rad_s
            - self.twist_stiffness_nm_rad * twist_angle_rad;
        Ok(torque / self.inertia_kg_m2)
    }

    /// J_z, kg m^2.
    pub fn inertia_kg_m2(&self) -> f64 {
        self.inertia_kg_m2
    }

    /// The suspension geometry.
    pub fn suspension(&self) -> &Suspension {
        &self.suspension
    }
}
