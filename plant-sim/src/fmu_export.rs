//! The project's crane model as a co-simulation FMU (FMI 2.0), for a crane
//! maker's own tools (OpenModelica, FMPy, Simulink): the twist dynamics of
//! [`crate::model`] (the paper's eq. 17 or the physical four-rope model),
//! integrated by [`crate::sim::rk4_step`] at the scenario's physics step, the
//! scenario's parameters as the FMU's parameters.
//!
//! The FMU is the twist only: its inputs are the two trolleys' positions
//! (after their servos), the rope length and the wind torque; its outputs
//! the twist angle and rate. The servos, the encoder and the rope profile
//! are plant-sim's edges around the model, and the importer's here.
//!
//! Its shared library is the `rtg-crane-fmu` crate (crane-fmu/, a cdylib
//! cargo builds; a binary cannot build one), the same for every scenario:
//! this module writes what is per scenario (modelDescription.xml and
//! resources/crane.toml, whose values are the parameters' start values and
//! the library's defaults) and `export` packages them with it. Only an
//! x86_64 Linux binary is built here (binaries/linux64).

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::config::{ModelKind, PlantScenario};
use crate::model::{kind_and_parameters, TwistParameters};
use crate::profile::RopeProfile;

/// The FMU's modelIdentifier: its library is binaries/linux64/rtg_crane.so.
pub const MODEL_IDENTIFIER: &str = "rtg_crane";

/// The library cargo builds from crane-fmu/.
pub const LIBRARY_FILE: &str = "librtg_crane_fmu.so";

/// The value references of the exported FMU's variables.
pub mod vr {
    /// Input: x_s1, m.
    pub const SKEW_POSITION_1: u32 = 0;
    /// Input: x_s2, m.
    pub const SKEW_POSITION_2: u32 = 1;
    /// Input: l, m.
    pub const ROPE_LENGTH: u32 = 2;
    /// Input: tau_w, N m.
    pub const DISTURBANCE_TORQUE: u32 = 3;
    /// Output: phi, rad.
    pub const TWIST_ANGLE: u32 = 4;
    /// Output: phi', rad/s.
    pub const TWIST_RATE: u32 = 5;
    /// Integer parameter: 0 the paper's model, 1 the physical one.
    pub const MODEL: u32 = 6;
    /// Real parameters from here, in [`super::REAL_PARAMETERS`]' order.
    pub const FIRST_REAL_PARAMETER: u32 = 7;
}

/// The Real parameters, in value-reference order from
/// [`vr::FIRST_REAL_PARAMETER`]: name, unit, description.
pub const REAL_PARAMETERS: [(&str, &str, &str); 9] = [
    ("mass_kg", "kg", "container mass M"),
    ("gravity_m_s2", "m/s2", "gravity g"),
    ("container_length_m", "m", "container length a"),
    ("container_width_m", "m", "container width b"),
    (
        "twist_stiffness_nm_rad",
        "N.m/rad",
        "twist stiffness of the ropes k_l (eq. 11)",
    ),
    (
        "air_damping_coefficient",
        "N.m.s/(rad.m)",
        "air damping k_c: the torque is k_c a / 2 phi' (eq. 17)",
    ),
    (
        "physics_step_s",
        "s",
        "the RK4 step; a communication step is split into whole steps of it",
    ),
    ("initial_twist_rad", "rad", "phi at the start"),
    ("initial_rate_rad_s", "rad/s", "phi' at the start"),
];

/// What an exported FMU starts from: the scenario's numbers, written to
/// resources/crane.toml, read by the library when it is instantiated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CraneFmuDefaults {
    /// 0: the paper's eq. 17; 1: the physical model.
    pub model: i32,
    /// The twist parameters.
    #[serde(flatten)]
    pub twist: TwistParameters,
    /// The RK4 step, s.
    pub physics_step_s: f64,
    /// phi(0), rad.
    pub initial_twist_rad: f64,
    /// phi'(0), rad/s.
    pub initial_rate_rad_s: f64,
    /// l(0), m: the rope length input's start value.
    pub rope_length_m: f64,
}

impl CraneFmuDefaults {
    /// The model kind of [`Self::model`].
    pub fn kind(&self) -> Option<ModelKind> {
        match self.model {
            0 => Some(ModelKind::Paper),
            1 => Some(ModelKind::Physical),
            _ => None,
        }
    }

    /// The Real parameters' values, in [`REAL_PARAMETERS`]' order.
    pub fn reals(&self) -> [f64; 9] {
        let t = &self.twist;
        [
            t.mass_kg,
            t.gravity_m_s2,
            t.container_length_m,
            t.container_width_m,
            t.twist_stiffness_nm_rad,
            t.air_damping_coefficient,
            self.physics_step_s,
            self.initial_twist_rad,
            self.initial_rate_rad_s,
        ]
    }

    /// Sets the Real parameter `index` of [`REAL_PARAMETERS`].
    pub fn set_real(&mut self, index: usize, value: f64) {
        let t = &mut self.twist;
        let slot = match index {
            0 => &mut t.mass_kg,
            1 => &mut t.gravity_m_s2,
            2 => &mut t.container_length_m,
            3 => &mut t.container_width_m,
            4 => &mut t.twist_stiffness_nm_rad,
            5 => &mut t.air_damping_coefficient,
            6 => &mut self.physics_step_s,
            7 => &mut self.initial_twist_rad,
            _ => &mut self.initial_rate_rad_s,
        };
        *slot = value;
    }
}

/// Why a scenario cannot be exported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The scenario's plant is an FMU already.
    #[error("the scenario's plant is itself an FMU ([plant] model = \"fmu\"): export a paper or physical plant")]
    AlreadyAnFmu,
    /// Writing or packaging failed.
    #[error("{0}")]
    Io(String),
}

/// The defaults of `scenario`'s FMU.
pub fn defaults(scenario: &PlantScenario) -> Result<CraneFmuDefaults, ExportError> {
    let (kind, twist) = kind_and_parameters(&scenario.plant);
    let model = match kind {
        ModelKind::Paper => 0,
        ModelKind::Physical => 1,
        ModelKind::Fmu => return Err(ExportError::AlreadyAnFmu),
    };
    let s = &scenario.simulation;
    Ok(CraneFmuDefaults {
        model,
        twist,
        physics_step_s: s.physics_step_s,
        initial_twist_rad: s.initial_twist_deg.to_radians(),
        initial_rate_rad_s: s.initial_rate_deg_s.to_radians(),
        rope_length_m: RopeProfile::new(&scenario.profile).rope_length_m(0.0),
    })
}

/// A number as XML writes it: Rust's shortest round-trip form, so that a
/// start value read back is the scenario's number, bit for bit.
fn number(x: f64) -> String {
    format!("{x:?}")
}

/// FNV-1a, 64 bits: the GUID is a hash of what the FMU says it is.
fn fnv1a(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// modelDescription.xml of `scenario`'s FMU, named `model_name`.
pub fn model_description(
    scenario: &PlantScenario,
    model_name: &str,
) -> Result<String, ExportError> {
    let d = defaults(scenario)?;
    let s = &scenario.simulation;
    let mut vars = String::new();
    let mut var = |name: &str, vr: u32, attributes: &str, element: String, description: &str| {
        let _ = writeln!(
            vars,
            "    <ScalarVariable name=\"{name}\" valueReference=\"{vr}\" description=\"{description}\" {attributes}>{element}</ScalarVariable>"
        );
    };
    let input = r#"causality="input" variability="continuous""#;
    let output = r#"causality="output" variability="continuous" initial="calculated""#;
    let parameter = r#"causality="parameter" variability="fixed" initial="exact""#;
    let real = |unit: &str, start: Option<f64>| match start {
        Some(v) => format!("<Real unit=\"{unit}\" start=\"{}\"/>", number(v)),
        None => format!("<Real unit=\"{unit}\"/>"),
    };
    var(
        "skew_position_1_m",
        vr::SKEW_POSITION_1,
        input,
        real("m", Some(0.0)),
        "trolley 1's position x_s1",
    );
    var(
        "skew_position_2_m",
        vr::SKEW_POSITION_2,
        input,
        real("m", Some(0.0)),
        "trolley 2's position x_s2 (the couple: -x_s1)",
    );
    var(
        "rope_length_m",
        vr::ROPE_LENGTH,
        input,
        real("m", Some(d.rope_length_m)),
        "rope length l",
    );
    var(
        "disturbance_torque_nm",
        vr::DISTURBANCE_TORQUE,
        input,
        real("N.m", Some(0.0)),
        "wind torque about the vertical axis",
    );
    var(
        "twist_angle_rad",
        vr::TWIST_ANGLE,
        output,
        real("rad", None),
        "twist angle phi",
    );
    var(
        "twist_rate_rad_s",
        vr::TWIST_RATE,
        output,
        real("rad/s", None),
        "twist rate phi'",
    );
    var(
        "model",
        vr::MODEL,
        parameter,
        format!("<Integer start=\"{}\"/>", d.model),
        "0: the paper's linear model (eq. 17/21); 1: the physical four-rope model",
    );
    for (i, ((name, unit, description), value)) in REAL_PARAMETERS.iter().zip(d.reals()).enumerate()
    {
        var(
            name,
            vr::FIRST_REAL_PARAMETER + i as u32,
            parameter,
            real(unit, Some(value)),
            description,
        );
    }
    // 1-based indices of the outputs in ModelVariables.
    let (angle, rate) = (vr::TWIST_ANGLE + 1, vr::TWIST_RATE + 1);
    let units = [
        ("m", "m=\"1\""),
        ("rad", "rad=\"1\""),
        ("rad/s", "rad=\"1\" s=\"-1\""),
        ("N.m", "kg=\"1\" m=\"2\" s=\"-2\""),
        ("kg", "kg=\"1\""),
        ("m/s2", "m=\"1\" s=\"-2\""),
        ("s", "s=\"1\""),
        ("N.m/rad", "kg=\"1\" m=\"2\" s=\"-2\" rad=\"-1\""),
        ("N.m.s/(rad.m)", "kg=\"1\" m=\"1\" s=\"-1\" rad=\"-1\""),
    ]
    .iter()
    .map(|(name, base)| format!("    <Unit name=\"{name}\"><BaseUnit {base}/></Unit>\n"))
    .collect::<String>();
    let body = |guid: &str| {
        format!(
            r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{model_name}" guid="{guid}"
    description="RTG container twist about the vertical axis (rtg-anti-twist plant-sim)"
    generationTool="rtg-plant-sim {version}" variableNamingConvention="flat"
    numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" canHandleVariableCommunicationStepSize="true"
      canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="true"/>
  <UnitDefinitions>
{units}  </UnitDefinitions>
  <DefaultExperiment startTime="0.0" stopTime="{stop}" stepSize="{step}"/>
  <ModelVariables>
{vars}  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="{angle}" dependencies=""/>
      <Unknown index="{rate}" dependencies=""/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="{angle}" dependencies=""/>
      <Unknown index="{rate}" dependencies=""/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"#,
            version = env!("CARGO_PKG_VERSION"),
            stop = number(s.duration_s),
            step = number(s.sample_period_s),
        )
    };
    let guid = format!("{{rtg-crane-{:016x}}}", fnv1a(&body("")));
    Ok(body(&guid))
}

/// resources/crane.toml of `scenario`'s FMU.
pub fn resources_toml(scenario: &PlantScenario) -> Result<String, ExportError> {
    toml::to_string(&defaults(scenario)?).map_err(|e| ExportError::Io(e.to_string()))
}

/// Packages `scenario`'s FMU at `out` around `library` (the cdylib of
/// crane-fmu/).
#[cfg(feature = "fmu")]
pub fn export(
    scenario: &PlantScenario,
    model_name: &str,
    library: &std::path::Path,
    out: &std::path::Path,
) -> Result<(), ExportError> {
    let io = |what: &str, e: &dyn std::fmt::Display| ExportError::Io(format!("{what}: {e}"));
    let dir = tempfile::tempdir().map_err(|e| io("a temporary directory", &e))?;
    let root = dir.path();
    std::fs::write(
        root.join("modelDescription.xml"),
        model_description(scenario, model_name)?,
    )
    .map_err(|e| io("modelDescription.xml", &e))?;
    std::fs::create_dir_all(root.join("resources")).map_err(|e| io("resources/", &e))?;
    std::fs::write(root.join("resources/crane.toml"), resources_toml(scenario)?)
        .map_err(|e| io("resources/crane.toml", &e))?;
    let binaries = root.join("binaries").join(fmi::PLATFORM);
    std::fs::create_dir_all(&binaries).map_err(|e| io("binaries/", &e))?;
    std::fs::copy(library, binaries.join(format!("{MODEL_IDENTIFIER}.so")))
        .map_err(|e| io(&library.display().to_string(), &e))?;
    fmi::package::zip_dir(root, out).map_err(|e| io(&out.display().to_string(), &e))
}

/// `export-fmu`'s flags.
#[cfg(feature = "fmu")]
#[derive(Debug, Clone, clap::Args)]
pub struct ExportFmuArgs {
    /// Scenario file (TOML): its [plant] and [simulation] become the FMU's
    /// parameters' start values.
    #[arg(long)]
    pub scenario: std::path::PathBuf,
    /// The .fmu file to write.
    #[arg(long)]
    pub out: std::path::PathBuf,
    /// The FMU's shared library (crane-fmu's cdylib); default: the
    /// librtg_crane_fmu.so beside this binary (or in its deps/, where
    /// cargo leaves a dependency's).
    #[arg(long)]
    pub library: Option<std::path::PathBuf>,
}

/// The crane FMU's library: `--library`, else beside the running binary.
#[cfg(feature = "fmu")]
pub fn find_library(given: Option<&std::path::Path>) -> anyhow::Result<std::path::PathBuf> {
    if let Some(path) = given {
        anyhow::ensure!(path.is_file(), "--library {}: no such file", path.display());
        return Ok(path.to_owned());
    }
    let exe = std::env::current_exe()?;
    let dir = exe.parent().unwrap_or(std::path::Path::new("."));
    let candidates = [dir.join(LIBRARY_FILE), dir.join("deps").join(LIBRARY_FILE)];
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .ok_or_else(|| {
            anyhow::anyhow!(
                "the crane FMU's library {LIBRARY_FILE} is not beside {} (looked for {} and {}): \
             build it with `cargo build -p rtg-crane-fmu` (or --release) or give --library",
                exe.display(),
                candidates[0].display(),
                candidates[1].display()
            )
        })
}

/// `rtg-plant-sim export-fmu`.
#[cfg(feature = "fmu")]
pub fn run(args: &ExportFmuArgs) -> anyhow::Result<()> {
    use anyhow::Context;
    let text = std::fs::read_to_string(&args.scenario)
        .with_context(|| format!("reading scenario {}", args.scenario.display()))?;
    let scenario = PlantScenario::from_toml_str(&text)
        .with_context(|| format!("in scenario {}", args.scenario.display()))?;
    let library = find_library(args.library.as_deref())?;
    let name = args
        .scenario
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "crane".into());
    export(&scenario, &format!("rtg_crane_{name}"), &library, &args.out)
        .with_context(|| format!("exporting {}", args.out.display()))?;
    eprintln!(
        "{}: the crane of {} as an FMI 2.0 co-simulation FMU (binaries/linux64, library {})",
        args.out.display(),
        args.scenario.display(),
        library.display()
    );
    Ok(())
}
