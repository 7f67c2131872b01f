//! The plant, stepped by an explicit clock: fixed-step RK4 over the twist and
//! the two trolleys, the physics step and the sample period set separately,
//! the setpoint held constant over each sample period (zero-order hold).
//!
//! Nothing here reads the wall clock or an unseeded random source, so the same
//! scenario and seed give the same trajectory bit for bit.

use plant_edge::rate_estimator::RateEstimator;

use crate::actuator::SkewServo;
use crate::config::{PlantScenario, RateSource};
use crate::disturbance::Wind;
use crate::encoder::Encoder;
use crate::model::TwistDynamics;
use crate::profile::RopeProfile;
use crate::suspension::RopeGeometryError;

#[cfg(feature = "fmu")]
use crate::fmu_plant::{FmuTwist, TwistInput};

/// A build without FMI support has no FMU plant: the type has no value, and
/// [`Simulation::new`] refuses an FMU scenario with [`LoadError::NoFmiSupport`].
#[cfg(not(feature = "fmu"))]
#[derive(Debug)]
enum FmuTwist {}

/// The integrated state: twist angle, twist rate, trolley 1 and 2 positions.
type State = [f64; 4];

/// What the plant's sensors report at one sample instant, with the truth
/// beside it for evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantSample {
    /// Sample number (0 at the initial state).
    pub seq: u64,
    /// Sample time on the plant's clock, ns.
    pub sample_time_ns: u64,
    /// Measured twist angle (encoder, or filtered by the rate estimator), rad.
    pub twist_angle_rad: f64,
    /// Published twist rate (true or estimated), rad/s.
    pub twist_rate_rad_s: f64,
    /// Rope length, m.
    pub rope_length_m: f64,
    /// Trolley positions x_s1, x_s2, m.
    pub skew_positions_m: [f64; 2],
    /// True twist angle, rad.
    pub true_twist_angle_rad: f64,
    /// True twist rate, rad/s.
    pub true_twist_rate_rad_s: f64,
    /// Whether the rate is the true one.
    pub true_rate: bool,
}

impl PlantSample {
    /// This sample as a plant edge publishes it (publish time 0), with
    /// `status` and the TRUE_RATE flag where the rate is the true one.
    pub fn state(
        &self,
        crane_id: protocol::CraneId,
        status: protocol::StatusBits,
    ) -> protocol::StateSample {
        let mut status = status;
        status.set(protocol::StatusBits::TRUE_RATE, self.true_rate);
        protocol::StateSample {
            crane_id,
            seq: self.seq,
            sample_time_ns: self.sample_time_ns,
            publish_unix_ns: 0,
            twist_angle_rad: self.twist_angle_rad,
            twist_rate_rad_s: self.twist_rate_rad_s,
            rope_length_m: self.rope_length_m,
            skew_position_1_m: self.skew_positions_m[0],
            skew_position_2_m: self.skew_positions_m[1],
            status,
        }
    }
}

/// The plant cannot be built from a (valid) scenario: its FMU.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// An FMU scenario, and this build has no FMI.
    #[error(
        "[plant.fmu]: this build of plant-sim has no FMI support (built without its `fmu` feature)"
    )]
    NoFmiSupport,
    /// The FMU is wrong for the scenario, or would not start.
    #[cfg(feature = "fmu")]
    #[error("[plant.fmu] {}: {source}", file.display())]
    Fmu {
        /// The FMU's file.
        file: std::path::PathBuf,
        /// What is wrong.
        source: fmi::FmiError,
    },
}

/// The simulation failed: the state left the model's domain.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A rope would be horizontal: the twist grew beyond the geometry.
    #[error("at t = {time_s:.3} s: {source}")]
    RopeGeometry {
        /// Plant time, s.
        time_s: f64,
        /// The geometry error.
        source: RopeGeometryError,
    },
    /// The state is no longer finite.
    #[error("at t = {time_s:.3} s: the state is no longer finite")]
    NotFinite {
        /// Plant time, s.
        time_s: f64,
    },
    /// The FMU plant refused a step or returned garbage.
    #[error("at t = {time_s:.3} s: the FMU plant: {message}")]
    Fmu {
        /// Plant time, s.
        time_s: f64,
        /// What the FMU did.
        message: String,
    },
}

/// One classical RK4 step of y' = f(t, y) from `t` over `h`. The one
/// integrator of the plant: the native model's twist and trolleys, the
/// trolleys beside an FMU's twist, and the exported FMU's twist all step
/// through it, so that the same model and step give the same bits.
pub fn rk4_step<const N: usize, E>(
    t: f64,
    h: f64,
    y: [f64; N],
    mut f: impl FnMut(f64, &[f64; N]) -> Result<[f64; N], E>,
) -> Result<[f64; N], E> {
    let add = |a: &[f64; N], k: &[f64; N], s: f64| -> [f64; N] {
        std::array::from_fn(|i| a[i] + s * k[i])
    };
    let k1 = f(t, &y)?;
    let k2 = f(t + 0.5 * h, &add(&y, &k1, 0.5 * h))?;
    let k3 = f(t + 0.5 * h, &add(&y, &k2, 0.5 * h))?;
    let k4 = f(t + h, &add(&y, &k3, h))?;
    let mut next = y;
    for i in 0..N {
        next[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    Ok(next)
}

/// The crane's twist, sampled and actuated once per sample period.
#[derive(Debug)]
pub struct Simulation {
    dynamics: TwistDynamics,
    servo: SkewServo,
    profile: RopeProfile,
    wind: Wind,
    encoder: Encoder,
    rate_estimator: Option<RateEstimator>,
    state: State,
    seq: u64,
    period_ns: u64,
    substeps: u32,
    /// A period being stepped ([`Simulation::step`]): the state after the
    /// steps run so far, their count, and the last step's setpoints.
    stepping: Option<(State, u32, [f64; 2])>,
    last_sample: PlantSample,
    /// Physics steps whose setpoint lay outside the travel: the servo
    /// clamps it, as a real drive does, so a check on positions could not
    /// see it; whatever drives the plant (the plant edge's gate, a
    /// gateway) must send none, and the tests count them here.
    setpoints_outside_travel: u64,
    /// The user's FMU in place of the twist model (`model = "fmu"`).
    fmu: Option<FmuTwist>,
    /// The FMU's rope length, where it computes one.
    fmu_rope_length_m: Option<f64>,
}

impl Simulation {
    /// A plant at the scenario's initial state (validated scenario); an FMU
    /// plant's FMU is opened, checked and initialized here.
    pub fn new(scenario: &PlantScenario) -> Result<Self, LoadError> {
        let sim = &scenario.simulation;
        let enc = &scenario.plant.encoder;
        let period_ns = (sim.sample_period_s * 1e9).round() as u64;
        let substeps = (sim.sample_period_s / sim.physics_step_s).round() as u32;
        let rate_estimator = match enc.rate {
            RateSource::True => None,
            RateSource::Estimated => Some(RateEstimator::new(
                enc.rate_bandwidth_rad_s,
                sim.sample_period_s,
            )),
        };
        #[cfg_attr(not(feature = "fmu"), allow(unused_mut))]
        let mut state = [
            sim.initial_twist_deg.to_radians(),
            sim.initial_rate_deg_s.to_radians(),
            0.0,
            0.0,
        ];
        let (fmu, fmu_rope_length_m) = match &scenario.plant.fmu {
            None => (None, None),
            #[cfg(feature = "fmu")]
            Some(config) => {
                let (fmu, first) =
                    FmuTwist::load(scenario, "rtg-plant").map_err(|source| LoadError::Fmu {
                        file: config.file.clone(),
                        source,
                    })?;
                state[0] = first.twist_angle_rad;
                state[1] = first.twist_rate_rad_s.unwrap_or(state[1]);
                (Some(fmu), first.rope_length_m)
            }
            #[cfg(not(feature = "fmu"))]
            Some(_) => return Err(LoadError::NoFmiSupport),
        };
        let mut s = Simulation {
            dynamics: TwistDynamics::new(&scenario.plant),
            servo: SkewServo::new(&scenario.plant.actuator),
            profile: RopeProfile::new(&scenario.profile),
            wind: Wind::new(&scenario.disturbance),
            encoder: Encoder::new(enc, sim.seed),
            rate_estimator,
            state,
            seq: 0,
            period_ns,
            substeps,
            stepping: None,
            setpoints_outside_travel: 0,
            fmu,
            fmu_rope_length_m,
            last_sample: PlantSample {
                seq: 0,
                sample_time_ns: 0,
                twist_angle_rad: 0.0,
                twist_rate_rad_s: 0.0,
                rope_length_m: 0.0,
                skew_positions_m: [0.0; 2],
                true_twist_angle_rad: 0.0,
                true_twist_rate_rad_s: 0.0,
                true_rate: true,
            },
        };
        // The estimator primes itself on the first reading (angle from the
        // encoder, rate zero), as a gateway's does at bring-up.
        s.last_sample = s.measure();
        Ok(s)
    }

    /// The sample at the current instant (taken once per period, so that the
    /// encoder's noise sequence does not depend on how often it is read).
    pub fn sample(&self) -> &PlantSample {
        &self.last_sample
    }

    /// The sample period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The sample period, s.
    pub fn period_s(&self) -> f64 {
        self.period_ns as f64 * 1e-9
    }

    /// Plant time, s.
    pub fn time_s(&self) -> f64 {
        self.time_of(self.seq)
    }

    fn time_of(&self, seq: u64) -> f64 {
        (seq * self.period_ns) as f64 * 1e-9
    }

    /// The model being integrated.
    pub fn dynamics(&self) -> &TwistDynamics {
        &self.dynamics
    }

    /// Advances one sample period with the couple x_s1 = u, x_s2 = -u as the
    /// trolleys' setpoints.
    pub fn advance(&mut self, skew_displacement_m: f64) -> Result<&PlantSample, SimError> {
        self.advance_trolleys([skew_displacement_m, -skew_displacement_m])
    }

    /// Advances one sample period with separate setpoints for the two
    /// trolleys (a drive that does not follow the couple).
    pub fn advance_trolleys(&mut self, setpoints_m: [f64; 2]) -> Result<&PlantSample, SimError> {
        self.advance_with(|_| setpoints_m)
    }

    /// Physics steps per sample period.
    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    /// Advances one sample period, asking `setpoints_at(i)` for the
    /// trolleys' setpoints before physics step i: the real-time plant applies
    /// each command at the first step after it arrives.
    pub fn advance_with(
        &mut self,
        mut setpoints_at: impl FnMut(u32) -> [f64; 2],
    ) -> Result<&PlantSample, SimError> {
        while let Some(i) = self.next_step() {
            self.step(setpoints_at(i))?;
        }
        self.finish_period()
    }

    /// The index of the period's next physics step, `None` once all of
    /// them ran (then [`Simulation::finish_period`] takes the sample).
    pub fn next_step(&self) -> Option<u32> {
        let done = self.stepping.map_or(0, |(_, i, _)| i);
        (done < self.substeps).then_some(done)
    }

    /// Physics steps run toward a setpoint outside the travel, which the
    /// servo clamped (none, where the plant's driver is right).
    pub fn setpoints_outside_travel(&self) -> u64 {
        self.setpoints_outside_travel
    }

    /// Runs the period's next physics step toward `setpoints_m`: a period
    /// stepped one physics step at a time, so that whatever drives the
    /// plant (a command arriving in real time, an impaired link's
    /// delivery) acts between two steps. [`Simulation::advance_with`] is
    /// the same steps in one call.
    pub fn step(&mut self, setpoints_m: [f64; 2]) -> Result<(), SimError> {
        let (mut y, i, _) = self.stepping.unwrap_or((self.state, 0, setpoints_m));
        if i >= self.substeps {
            return Ok(());
        }
        let h = self.period_s() / f64::from(self.substeps);
        let setpoints = setpoints_m.map(|x| self.servo.limit_travel(x));
        if setpoints != setpoints_m {
            self.setpoints_outside_travel += 1;
        }
        if self.servo.is_ideal() {
            y[2] = setpoints[0];
            y[3] = setpoints[1];
        }
        let t = self.time_s() + f64::from(i) * h;
        y = if self.fmu.is_some() {
            self.fmu_step(i, t, h, y, setpoints)?
        } else {
            self.rk4_step(t, h, y, setpoints)?
        };
        self.stepping = Some((y, i + 1, setpoints_m));
        Ok(())
    }

    /// Ends the period: sample k + 1 is taken. Steps not yet run hold the
    /// last step's setpoints (the trolleys' positions if none ran).
    pub fn finish_period(&mut self) -> Result<&PlantSample, SimError> {
        while self.next_step().is_some() {
            let held = self
                .stepping
                .map_or([self.state[2], self.state[3]], |(_, _, u)| u);
            self.step(held)?;
        }
        let (y, _, _) = self.stepping.take().unwrap_or((self.state, 0, [0.0; 2]));
        self.seq += 1;
        let time_s = self.time_s();
        if !y.iter().all(|v| v.is_finite()) {
            return Err(SimError::NotFinite { time_s });
        }
        self.state = y;
        self.last_sample = self.measure();
        Ok(&self.last_sample)
    }

    fn derivative(&self, t: f64, y: &State, setpoints: [f64; 2]) -> Result<State, SimError> {
        let l = self.profile.rope_length_m(t);
        let acc = self
            .dynamics
            .acceleration(y[0], y[1], [y[2], y[3]], l, self.wind.torque_nm(t))
            .map_err(|source| SimError::RopeGeometry { time_s: t, source })?;
        Ok([
            y[1],
            acc,
            self.servo.speed_m_s(y[2], setpoints[0]),
            self.servo.speed_m_s(y[3], setpoints[1]),
        ])
    }

    fn rk4_step(&self, t: f64, h: f64, y: State, u: [f64; 2]) -> Result<State, SimError> {
        rk4_step(t, h, y, |t, y| self.derivative(t, y, u))
    }

    /// Physics step `i` of the period on an FMU plant: the trolleys by RK4
    /// as on the native plant; at each communication point the FMU steps
    /// over the communication step with the inputs of that instant held.
    #[cfg(feature = "fmu")]
    fn fmu_step(
        &mut self,
        i: u32,
        t: f64,
        h: f64,
        y: State,
        u: [f64; 2],
    ) -> Result<State, SimError> {
        let servo = self.servo;
        let mut next = rk4_step(t, h, y, |_, y| {
            Ok::<_, SimError>([
                0.0,
                0.0,
                servo.speed_m_s(y[2], u[0]),
                servo.speed_m_s(y[3], u[1]),
            ])
        })?;
        let fmu = self.fmu.as_mut().expect("called on an FMU plant");
        let k = fmu.steps_per_communication();
        if i.is_multiple_of(k) {
            let input = TwistInput {
                skew_positions_m: [y[2], y[3]],
                rope_length_m: self.profile.rope_length_m(t),
                disturbance_torque_nm: self.wind.torque_nm(t),
            };
            let step_s = h * f64::from(k);
            let out = fmu
                .communicate(t, step_s, &input)
                .map_err(|e| SimError::Fmu {
                    time_s: t,
                    message: e.to_string(),
                })?;
            next[0] = out.twist_angle_rad;
            // Without the FMU's rate, the record's truth is the angle's
            // difference quotient (the published rate is estimated).
            next[1] = out
                .twist_rate_rad_s
                .unwrap_or((out.twist_angle_rad - y[0]) / step_s);
            self.fmu_rope_length_m = out.rope_length_m;
        }
        Ok(next)
    }

    #[cfg(not(feature = "fmu"))]
    fn fmu_step(
        &mut self,
        _: u32,
        _: f64,
        _: f64,
        _: State,
        _: [f64; 2],
    ) -> Result<State, SimError> {
        match &self.fmu {
            Some(never) => match *never {},
            None => unreachable!("called on an FMU plant"),
        }
    }

    /// The wall time of each of the FMU's steps so far, ns (an FMU plant).
    pub fn fmu_step_times(&self) -> Option<&hdrhistogram::Histogram<u64>> {
        #[cfg(feature = "fmu")]
        return self.fmu.as_ref().map(FmuTwist::step_times);
        #[cfg(not(feature = "fmu"))]
        match &self.fmu {
            Some(never) => match *never {},
            None => None,
        }
    }

    fn measure(&mut self) -> PlantSample {
        let [phi, rate, x1, x2] = self.state;
        let reading = self.encoder.read(phi);
        let (angle, published_rate) = match self.rate_estimator.as_mut() {
            Some(est) => est.update(reading),
            None => (reading, rate),
        };
        PlantSample {
            seq: self.seq,
            sample_time_ns: self.seq * self.period_ns,
            twist_angle_rad: angle,
            twist_rate_rad_s: published_rate,
            rope_length_m: self
                .fmu_rope_length_m
                .unwrap_or_else(|| self.profile.rope_length_m(self.time_s())),
            skew_positions_m: [x1, x2],
            true_twist_angle_rad: phi,
            true_twist_rate_rad_s: rate,
            true_rate: self.rate_estimator.is_none(),
        }
    }
}
