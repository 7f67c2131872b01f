//! The in-process experiment: the plant (behind its acceptance gate) and one
//! crane controller in one deterministic loop, exactly the steps the
//! distributed loop takes, without the network.

use std::time::Instant;

use anyhow::{anyhow, Context};
use controller::{CraneController, LawName, LawState};
use plant_sim::config::ModelKind;
use plant_sim::{DirectEdge, PlantSample};
use protocol::record::RecordWriter;
use protocol::{encode, ActuatorCommand, CraneId, StateSample};

use crate::metrics::{self, Metrics};
use crate::scenario::Scenario;

/// The crane id of in-process runs.
pub const CRANE: CraneId = 1;

/// One sample of a run, with the truth and the law's internals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// Plant time, s.
    pub time_s: f64,
    /// True twist angle, degrees.
    pub twist_angle_deg: f64,
    /// True twist rate, degrees/s.
    pub twist_rate_deg_s: f64,
    /// Rope length, m.
    pub rope_length_m: f64,
    /// Commanded u, m.
    pub command_m: f64,
    /// Applied setpoint after the plant's gate, m.
    pub applied_m: f64,
    /// The law's state after this sample.
    pub law: LawState,
}

/// A whole run.
#[derive(Debug, Clone)]
pub struct Run {
    /// Which law.
    pub law: LawName,
    /// One point per sample.
    pub points: Vec<Point>,
    /// Time of each controller step, ns.
    pub step_times_ns: Vec<u64>,
    /// Every state sample as the plant published it (wall times zero).
    pub samples: Vec<protocol::StateSample>,
    /// Every command as the controller sent it.
    pub commands: Vec<protocol::ActuatorCommand>,
    /// The metrics.
    pub metrics: Metrics,
    /// The plant edge's watchdog trips (its safety acting).
    pub watchdog_trips: u64,
    /// Physics steps run toward a setpoint outside the travel: the plant's
    /// servo clamps it, so the points' positions cannot show one; the
    /// gate in front of it must pass none.
    pub setpoints_outside_travel: u64,
    /// Under `[impairment]`: what became of every state and command.
    pub impairment: Option<plant_sim::ImpairmentReport>,
    /// Why the run stopped before the scenario's end, if it did: its
    /// points and metrics cover the part that ran.
    pub aborted: Option<String>,
}

/// Runs `law` as [`run`] does and writes its run record to
/// `dir/<scenario>-<law>.rtgrun` (what `rtg-experiment --record` writes),
/// stamped as written by `writer`.
pub fn run_recorded(
    scenario: &Scenario,
    law: LawName,
    progress: impl FnMut(),
    dir: &std::path::Path,
    writer: &str,
) -> anyhow::Result<Run> {
    use protocol::record::{RecordClock, RunHeader};
    let path = dir.join(format!("{}-{}.rtgrun", scenario.name, law.key()));
    let file =
        std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    let header = RunHeader {
        writer: writer.to_owned(),
        scenario: scenario.name.clone(),
        started_unix_ns: 0,
        clock: RecordClock::Simulated,
        note: format!("in-process, law {}", law.key()),
    };
    let mut record = RecordWriter::new(std::io::BufWriter::new(file), &header)?;
    let run = run(scenario, law, progress, Some(&mut record))?;
    record.finish()?;
    Ok(run)
}

/// Runs `law` on the scenario. `progress` is called once per sample;
/// `record`, if given, receives every state, command and telemetry message.
pub fn run<W: std::io::Write>(
    scenario: &Scenario,
    law: LawName,
    mut progress: impl FnMut(),
    record: Option<&mut RecordWriter<W>>,
) -> anyhow::Result<Run> {
    let mut config = scenario.controller.clone();
    config.law = law;
    let mut controller = CraneController::new(CRANE, &config)
        .with_context(|| format!("designing the {} law", law.key()))?;
    if let Some(link) = scenario
        .plant
        .impairment
        .as_ref()
        .filter(|l| !l.is_perfect())
    {
        return run_impaired(scenario, law, controller, link, progress, record);
    }
    let mut edge = DirectEdge::new(&scenario.plant, CRANE).context("building the plant")?;
    let samples = scenario.plant.sample_count();
    let mut trace = Trace::new(samples, record);
    let outcome = (|| -> anyhow::Result<()> {
        for k in 0..=samples {
            progress();
            let sample = edge.state_sample(0);
            let truth = *edge.plant_sample();
            trace.published(truth.sample_time_ns, sample)?;
            let mut point = Point::of(&truth, 0.0, edge.gate().applied_m(), &controller);
            if k == samples {
                trace.points.push(point);
                break;
            }
            let command = trace.answer(&mut controller, &sample, truth.sample_time_ns)?;
            point.command_m = command.skew_displacement_m;
            point.law = controller.law_state();
            trace.points.push(point);
            edge.offer(&command)
                .map_err(|e| anyhow!("command {k} refused by the plant: {e}"))?;
            edge.advance()
                .with_context(|| format!("{} run", law.key()))?;
        }
        Ok(())
    })();
    let mut run = trace.finish(law, scenario.evaluation.settle_band_deg, outcome)?;
    run.watchdog_trips = edge.watchdog_trips();
    run.setpoints_outside_travel = edge.simulation().setpoints_outside_travel();
    Ok(run)
}

/// [`run`] behind `[impairment]`: states and commands cross seeded
/// impaired links in simulated time ([`plant_sim::ImpairedEdge`]); the
/// controller answers each state when it is delivered. A point's command
/// is the newest the controller has sent by the period's end.
fn run_impaired<W: std::io::Write>(
    scenario: &Scenario,
    law: LawName,
    mut controller: CraneController,
    link: &plant_edge::impairment::LinkImpairment,
    mut progress: impl FnMut(),
    record: Option<&mut RecordWriter<W>>,
) -> anyhow::Result<Run> {
    let plant = DirectEdge::new(&scenario.plant, CRANE).context("building the plant")?;
    let mut edge = plant_sim::ImpairedEdge::new(plant, link);
    let samples = scenario.plant.sample_count();
    let mut trace = Trace::new(samples, record);
    let mut command_m = 0.0;
    let outcome = (|| -> anyhow::Result<()> {
        for k in 0..=samples {
            progress();
            let sample = edge.edge().state_sample(0);
            let truth = *edge.edge().plant_sample();
            trace.published(truth.sample_time_ns, sample)?;
            let mut point = Point::of(
                &truth,
                command_m,
                edge.edge().gate().applied_m(),
                &controller,
            );
            if k == samples {
                trace.points.push(point);
                break;
            }
            edge.period(|state| -> anyhow::Result<_> {
                let command = trace.answer(&mut controller, state, truth.sample_time_ns)?;
                command_m = command.skew_displacement_m;
                Ok(Some(command))
            })
            .with_context(|| format!("{} run, period {k}", law.key()))?;
            point.command_m = command_m;
            point.law = controller.law_state();
            trace.points.push(point);
        }
        Ok(())
    })();
    let mut run = trace.finish(law, scenario.evaluation.settle_band_deg, outcome)?;
    run.watchdog_trips = edge.edge().watchdog_trips();
    run.setpoints_outside_travel = edge.edge().simulation().setpoints_outside_travel();
    run.impairment = Some(edge.report());
    Ok(run)
}

impl Point {
    /// The point of the plant's truth at a sample, before the controller
    /// answers it.
    fn of(
        truth: &PlantSample,
        command_m: f64,
        applied_m: f64,
        controller: &CraneController,
    ) -> Self {
        Point {
            time_s: truth.sample_time_ns as f64 * 1e-9,
            twist_angle_deg: truth.true_twist_angle_rad.to_degrees(),
            twist_rate_deg_s: truth.true_twist_rate_rad_s.to_degrees(),
            rope_length_m: truth.rope_length_m,
            command_m,
            applied_m,
            law: controller.law_state(),
        }
    }
}

/// What a run collects sample by sample, on either edge, and the record
/// it writes as it goes.
struct Trace<'r, W: std::io::Write> {
    points: Vec<Point>,
    step_times_ns: Vec<u64>,
    states: Vec<StateSample>,
    commands: Vec<ActuatorCommand>,
    record: Option<&'r mut RecordWriter<W>>,
}

impl<'r, W: std::io::Write> Trace<'r, W> {
    fn new(samples: u64, record: Option<&'r mut RecordWriter<W>>) -> Self {
        Trace {
            points: Vec::with_capacity(samples as usize + 1),
            step_times_ns: Vec::with_capacity(samples as usize),
            states: Vec::with_capacity(samples as usize + 1),
            commands: Vec::with_capacity(samples as usize),
            record,
        }
    }

    /// A state as the plant published it at `time_ns`.
    fn published(&mut self, time_ns: u64, sample: StateSample) -> anyhow::Result<()> {
        self.states.push(sample);
        if let Some(r) = self.record.as_deref_mut() {
            r.append(time_ns, &encode(&sample))?;
        }
        Ok(())
    }

    /// The controller's answer to `sample`, its step timed, the command and
    /// the telemetry after it recorded at `time_ns`.
    fn answer(
        &mut self,
        controller: &mut CraneController,
        sample: &StateSample,
        time_ns: u64,
    ) -> anyhow::Result<ActuatorCommand> {
        let started = Instant::now();
        let step = controller
            .on_sample(sample, 0)
            .map_err(|e| anyhow!("sample {} refused by the controller: {e}", sample.seq))?;
        self.step_times_ns.push(started.elapsed().as_nanos() as u64);
        self.commands.push(step.command);
        if let Some(r) = self.record.as_deref_mut() {
            r.append(time_ns, &encode(&step.command))?;
            r.append(time_ns, &encode(&controller.telemetry(0, 0, 0)))?;
        }
        Ok(step.command)
    }

    /// The run, from what was traced until the loop ended. A loop that
    /// stopped early (a sample or a command refused, the physics failing:
    /// an uncontrolled crane twisted past a quarter turn) is still a run,
    /// marked [`Run::aborted`] with the reason, so a comparison keeps every
    /// law's row; only a record that cannot be written is an error.
    fn finish(
        self,
        law: LawName,
        settle_band_deg: f64,
        outcome: anyhow::Result<()>,
    ) -> anyhow::Result<Run> {
        let aborted = match outcome {
            Ok(()) => None,
            Err(e) if e.is::<std::io::Error>() => return Err(e),
            Err(e) => Some(format!("{e:#}")),
        };
        let mut run = Run::new(
            law,
            self.points,
            self.step_times_ns,
            self.states,
            self.commands,
            settle_band_deg,
        );
        run.aborted = aborted;
        Ok(run)
    }
}

impl Run {
    /// The run if it reached the scenario's end, else the reason it
    /// stopped as an error: for callers that only use whole runs.
    pub fn completed(self) -> anyhow::Result<Self> {
        match self.aborted {
            Some(reason) => Err(anyhow!("the {} run aborted: {reason}", self.law.key())),
            None => Ok(self),
        }
    }

    /// A run from its points, with its metrics computed.
    pub fn new(
        law: LawName,
        points: Vec<Point>,
        step_times_ns: Vec<u64>,
        samples: Vec<protocol::StateSample>,
        commands: Vec<protocol::ActuatorCommand>,
        settle_band_deg: f64,
    ) -> Self {
        let time: Vec<f64> = points.iter().map(|p| p.time_s).collect();
        let phi: Vec<f64> = points.iter().map(|p| p.twist_angle_deg).collect();
        let u: Vec<f64> = points.iter().map(|p| p.command_m).collect();
        let metrics = metrics::compute(&time, &phi, &u, &step_times_ns, settle_band_deg);
        Run {
            law,
            points,
            step_times_ns,
            samples,
            commands,
            metrics,
            watchdog_trips: 0,
            setpoints_outside_travel: 0,
            impairment: None,
            aborted: None,
        }
    }
}

/// The time-optimal bound of the scenario (module [`metrics`]), for the
/// paper's model; `None` for the physical model, which is not a double
/// integrator.
pub fn time_optimal_bound_s(scenario: &Scenario) -> Option<f64> {
    let p = &scenario.plant.plant;
    if p.model != ModelKind::Paper {
        return None;
    }
    let j = p.mass_kg * (p.container_length_m.powi(2) + p.container_width_m.powi(2)) / 12.0;
    let l0 = plant_sim::profile::RopeProfile::new(&scenario.plant.profile).rope_length_m(0.0);
    let b = p.mass_kg * p.gravity_m_s2 * p.container_length_m / (2.0 * l0 * j);
    let u_max = p
        .actuator
        .travel_limit_m
        .min(scenario.controller.skew_limit_m);
    Some(metrics::time_optimal_bound_s(
        scenario.plant.simulation.initial_twist_deg.to_radians(),
        b,
        u_max,
    ))
}
