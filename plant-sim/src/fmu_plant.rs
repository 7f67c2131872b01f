//! A user's co-simulation FMU as the crane's twist (`[plant] model =
//! "fmu"`): the FMU's variables found by the names `[plant.fmu]` maps,
//! checked before anything runs, and stepped at the communication points
//! [`crate::sim::Simulation`] reaches.
//!
//! What plant-sim still adds around the FMU: the trolleys' servo model
//! (`[plant.actuator]`: travel clamp, lag, speed limit) whose positions are
//! the FMU's skew inputs; the rope length l(t) of `[profile]` and the wind of
//! `[disturbance]` as its inputs; the encoder's quantization and noise and
//! the rate estimator (`[plant.encoder]`) on its twist output. The inputs
//! are held over each communication step (FMI 2.0's default: this master
//! gives no input derivatives).

use std::sync::Arc;

use fmi::{Causality, FmiError, Fmu, Instance, VariableType};

use crate::config::{FmuConfig, PlantScenario};

/// How the skew trolleys reach the FMU.
#[derive(Debug, Clone, Copy)]
enum Skew {
    /// One input, u = (x_s1 - x_s2) / 2.
    Couple(u32),
    /// Two inputs, x_s1 and x_s2.
    Positions(u32, u32),
}

/// What the FMU says after a communication step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistOutput {
    /// phi, rad.
    pub twist_angle_rad: f64,
    /// phi', rad/s, where the FMU has it.
    pub twist_rate_rad_s: Option<f64>,
    /// The FMU's rope length, m, where it computes one.
    pub rope_length_m: Option<f64>,
}

/// The inputs of one communication step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistInput {
    /// The trolleys' positions x_s1, x_s2 at the step's start, m.
    pub skew_positions_m: [f64; 2],
    /// l at the step's start, m.
    pub rope_length_m: f64,
    /// The wind torque at the step's start, N m.
    pub disturbance_torque_nm: f64,
}

/// The FMU instance and its mapped variables.
#[derive(Debug)]
pub struct FmuTwist {
    instance: Instance,
    map: Mapping,
    steps_per_communication: u32,
}

impl FmuTwist {
    /// Opens `[plant.fmu]`'s file, checks every mapped name against its
    /// model description, instantiates it, sets its parameters and initial
    /// state and initializes it with the inputs at t = 0.
    pub fn load(scenario: &PlantScenario, instance_name: &str) -> fmi::Result<(Self, TwistOutput)> {
        let config = scenario
            .plant
            .fmu
            .as_ref()
            .expect("a validated model = \"fmu\" scenario has [plant.fmu]");
        let fmu = Fmu::open(&config.file)?;
        let (mapping, parameters) = Self::map(&fmu, config, scenario)?;
        let mut instance = fmu.instantiate(instance_name)?;
        instance.enter_initialization(0.0)?;
        for (vr, value) in parameters {
            match value {
                Start::Real(v) => instance.set_real(vr, v)?,
                Start::Integer(v) => instance.set_integer(vr, v)?,
                Start::Boolean(v) => instance.set_boolean(vr, v)?,
            }
        }
        let mut twist = FmuTwist {
            instance,
            map: mapping,
            steps_per_communication: config
                .steps_per_communication(scenario.simulation.physics_step_s),
        };
        let start = TwistInput {
            skew_positions_m: [0.0; 2],
            rope_length_m: crate::profile::RopeProfile::new(&scenario.profile).rope_length_m(0.0),
            disturbance_torque_nm: crate::disturbance::Wind::new(&scenario.disturbance)
                .torque_nm(0.0),
        };
        twist.set_inputs(&start)?;
        twist.instance.exit_initialization(0.0)?;
        let first = twist.read(0.0)?;
        Ok((twist, first))
    }

    /// Every name of `[plant.fmu]` found with the right causality and type.
    fn map(
        fmu: &Arc<Fmu>,
        config: &FmuConfig,
        scenario: &PlantScenario,
    ) -> fmi::Result<(Mapping, Vec<(u32, Start)>)> {
        let md = fmu.description();
        let input = |name: &str, role: &str| {
            md.real(name, role, Causality::Input)
                .map(|v| v.value_reference)
        };
        let i = &config.inputs;
        let skew = match (&i.skew_displacement, &i.skew_position_1, &i.skew_position_2) {
            (Some(u), _, _) => Skew::Couple(input(u, "[plant.fmu.inputs] skew_displacement")?),
            (None, Some(a), Some(b)) => Skew::Positions(
                input(a, "[plant.fmu.inputs] skew_position_1")?,
                input(b, "[plant.fmu.inputs] skew_position_2")?,
            ),
            // The scenario's validation refuses this; a scenario built by
            // hand gets the same words.
            _ => {
                return Err(FmiError::MissingVariable {
                    name: String::new(),
                    role: "[plant.fmu.inputs]: map skew_displacement, or skew_position_1 and \
                           skew_position_2"
                        .into(),
                })
            }
        };
        let optional_input =
            |name: &Option<String>, role: &str| name.as_deref().map(|n| input(n, role)).transpose();
        let rope_length = optional_input(&i.rope_length, "[plant.fmu.inputs] rope_length")?;
        let disturbance = optional_input(
            &i.disturbance_torque,
            "[plant.fmu.inputs] disturbance_torque",
        )?;
        let o = &config.outputs;
        let mut output_refs = Vec::new();
        let mut output_names = Vec::new();
        let mut output = |name: &str, role: &str| -> fmi::Result<()> {
            output_refs.push(md.real(name, role, Causality::Output)?.value_reference);
            output_names.push(name.to_owned());
            Ok(())
        };
        output(&o.twist_angle, "[plant.fmu.outputs] twist_angle")?;
        if let Some(n) = &o.twist_rate {
            output(n, "[plant.fmu.outputs] twist_rate")?;
        }
        if let Some(n) = &o.rope_length {
            output(n, "[plant.fmu.outputs] rope_length")?;
        }

        let mut parameters = Vec::new();
        let sim = &scenario.simulation;
        let initial = [
            (
                &config.initial.twist_angle,
                "[plant.fmu.initial] twist_angle",
                sim.initial_twist_deg.to_radians(),
            ),
            (
                &config.initial.twist_rate,
                "[plant.fmu.initial] twist_rate",
                sim.initial_rate_deg_s.to_radians(),
            ),
        ];
        for (name, role, value) in initial {
            if let Some(name) = name {
                let v = md.real(name, role, Causality::Parameter)?;
                parameters.push((v.value_reference, Start::Real(value)));
            }
        }
        for (name, value) in &config.parameters {
            let role = format!("[plant.fmu.parameters] {name}");
            let v = md.variable(name).ok_or_else(|| FmiError::MissingVariable {
                name: name.clone(),
                role: role.clone(),
            })?;
            if v.causality != Causality::Parameter {
                return Err(FmiError::Causality {
                    name: name.clone(),
                    role,
                    found: v.causality,
                    expected: "parameter",
                });
            }
            let start = match (v.variable_type, value) {
                (VariableType::Real, toml::Value::Float(x)) => Start::Real(*x),
                (VariableType::Real, toml::Value::Integer(x)) => Start::Real(*x as f64),
                (VariableType::Integer | VariableType::Enumeration, toml::Value::Integer(x)) => {
                    Start::Integer(i32::try_from(*x).map_err(|_| FmiError::Type {
                        name: name.clone(),
                        role: role.clone(),
                        found: v.variable_type,
                        expected: "a value within the 32-bit range of an FMI Integer",
                    })?)
                }
                (VariableType::Boolean, toml::Value::Boolean(x)) => Start::Boolean(*x),
                (found, _) => {
                    return Err(FmiError::Type {
                        name: name.clone(),
                        role,
                        found,
                        expected: match value {
                            toml::Value::Boolean(_) => "Boolean (the scenario gives true/false)",
                            toml::Value::Integer(_) => {
                                "Integer or Real (the scenario gives an integer)"
                            }
                            _ => "Real (the scenario gives a float)",
                        },
                    })
                }
            };
            parameters.push((v.value_reference, start));
        }
        Ok((
            Mapping {
                skew,
                rope_length,
                disturbance,
                output_refs,
                output_names,
                has_rate: o.twist_rate.is_some(),
                has_rope: o.rope_length.is_some(),
            },
            parameters,
        ))
    }

    fn set_inputs(&mut self, input: &TwistInput) -> fmi::Result<()> {
        // On the stack: this runs at every communication step.
        let [x1, x2] = input.skew_positions_m;
        let (mut refs, mut values, mut n) = ([0u32; 4], [0.0f64; 4], 0);
        let mut push = |vr: u32, v: f64| {
            refs[n] = vr;
            values[n] = v;
            n += 1;
        };
        match self.map.skew {
            Skew::Couple(vr) => push(vr, 0.5 * (x1 - x2)),
            Skew::Positions(a, b) => {
                push(a, x1);
                push(b, x2);
            }
        }
        if let Some(vr) = self.map.rope_length {
            push(vr, input.rope_length_m);
        }
        if let Some(vr) = self.map.disturbance {
            push(vr, input.disturbance_torque_nm);
        }
        self.instance.set_reals(&refs[..n], &values[..n])
    }

    fn read(&mut self, time_s: f64) -> fmi::Result<TwistOutput> {
        let mut values = [0.0; 3];
        let values = &mut values[..self.map.output_refs.len()];
        self.instance.get_reals(&self.map.output_refs, values)?;
        for (name, &value) in self.map.output_names.iter().zip(values.iter()) {
            if !value.is_finite() {
                return Err(FmiError::NotFinite {
                    name: name.clone(),
                    value,
                    time_s,
                });
            }
        }
        let mut rest = values[1..].iter().copied();
        Ok(TwistOutput {
            twist_angle_rad: values[0],
            twist_rate_rad_s: if self.map.has_rate { rest.next() } else { None },
            rope_length_m: if self.map.has_rope { rest.next() } else { None },
        })
    }

    /// One communication step from `time_s` over `step_s` with `input`
    /// held; the outputs at its end, checked finite.
    pub fn communicate(
        &mut self,
        time_s: f64,
        step_s: f64,
        input: &TwistInput,
    ) -> fmi::Result<TwistOutput> {
        self.set_inputs(input)?;
        self.instance.do_step(time_s, step_s)?;
        self.read(time_s + step_s)
    }

    /// Physics steps per communication step.
    pub fn steps_per_communication(&self) -> u32 {
        self.steps_per_communication
    }

    /// The wall time of each fmi2DoStep so far, ns.
    pub fn step_times(&self) -> &hdrhistogram::Histogram<u64> {
        &self.instance.step_times().histogram
    }

    /// Whether the FMU may be instantiated more than once in a process.
    pub fn allows_a_fleet(&self) -> bool {
        !self
            .instance
            .fmu()
            .description()
            .co_simulation
            .can_be_instantiated_only_once_per_process
    }
}

/// Whether `[plant.fmu]`'s FMU may have several live instances in one
/// process (a fleet, the robustness matrix's parallel cells): its model
/// description's canBeInstantiatedOnlyOncePerProcess, read without
/// loading its library.
pub fn allows_concurrent_instances(config: &FmuConfig) -> fmi::Result<bool> {
    let md = fmi::ModelDescription::read_from_fmu(&config.file)?;
    Ok(!md.co_simulation.can_be_instantiated_only_once_per_process)
}

/// A parameter's start value, typed as the FMU declares it.
enum Start {
    Real(f64),
    Integer(i32),
    Boolean(bool),
}

/// The FMU's variables that `[plant.fmu]` names.
#[derive(Debug)]
struct Mapping {
    skew: Skew,
    rope_length: Option<u32>,
    disturbance: Option<u32>,
    /// The twist angle, then the rate and the rope length where mapped.
    output_refs: Vec<u32>,
    output_names: Vec<String>,
    has_rate: bool,
    has_rope: bool,
}
