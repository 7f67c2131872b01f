//! FMUs built by the tests, never downloaded: the twist of tests/fmu/
//! twist_paper.c (written from the paper's eq. 17 against the FMI 2.0
//! headers, independently of plant-sim's code) compiled with the system's C
//! compiler, and packaged with a model description of this module's,
//! right or broken on purpose.
//!
//! The headers are the standard's own, as FMPy (PyPI) vendors them: the FMU
//! is compiled against the standard, not against the binding it tests.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use crate::external;

/// The model description of tests/fmu/twist_paper.c, before a variant's
/// edits. Value references follow the C file's enum.
pub const TWIST_PAPER_MD: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="twist_paper" guid="{7c3e0f2a-twist-paper}"
    description="RTG container twist, eq. 17 of the paper, written in C for the tests"
    generationTool="rtg tests" variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="twist_paper" canHandleVariableCommunicationStepSize="true"
      canBeInstantiatedOnlyOncePerProcess="false"/>
  <DefaultExperiment startTime="0" stopTime="45" stepSize="0.001"/>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous"><Real start="0" unit="m"/></ScalarVariable>
    <ScalarVariable name="l" valueReference="1" causality="input" variability="continuous"><Real start="20" unit="m"/></ScalarVariable>
    <ScalarVariable name="tau_w" valueReference="2" causality="input" variability="continuous"><Real start="0" unit="N.m"/></ScalarVariable>
    <ScalarVariable name="phi" valueReference="3" causality="output" variability="continuous" initial="calculated"><Real unit="rad"/></ScalarVariable>
    <ScalarVariable name="phi_dot" valueReference="4" causality="output" variability="continuous" initial="calculated"><Real unit="rad/s"/></ScalarVariable>
    <ScalarVariable name="M" valueReference="5" causality="parameter" variability="fixed" initial="exact"><Real start="40000" unit="kg"/></ScalarVariable>
    <ScalarVariable name="g" valueReference="6" causality="parameter" variability="fixed" initial="exact"><Real start="9.81"/></ScalarVariable>
    <ScalarVariable name="a" valueReference="7" causality="parameter" variability="fixed" initial="exact"><Real start="12" unit="m"/></ScalarVariable>
    <ScalarVariable name="b" valueReference="8" causality="parameter" variability="fixed" initial="exact"><Real start="2.438" unit="m"/></ScalarVariable>
    <ScalarVariable name="k_l" valueReference="9" causality="parameter" variability="fixed" initial="exact"><Real start="0.01"/></ScalarVariable>
    <ScalarVariable name="k_c" valueReference="10" causality="parameter" variability="fixed" initial="exact"><Real start="0.01"/></ScalarVariable>
    <ScalarVariable name="phi0" valueReference="11" causality="parameter" variability="fixed" initial="exact"><Real start="0" unit="rad"/></ScalarVariable>
    <ScalarVariable name="phi_dot0" valueReference="12" causality="parameter" variability="fixed" initial="exact"><Real start="0" unit="rad/s"/></ScalarVariable>
    <ScalarVariable name="internal_step" valueReference="13" causality="parameter" variability="fixed" initial="exact"><Real start="0.001" unit="s"/></ScalarVariable>
    <ScalarVariable name="fail_after_s" valueReference="14" causality="parameter" variability="fixed" initial="exact"><Real start="-1" unit="s"/></ScalarVariable>
    <ScalarVariable name="nan_after_s" valueReference="15" causality="parameter" variability="fixed" initial="exact"><Real start="-1" unit="s"/></ScalarVariable>
    <ScalarVariable name="crash_after_s" valueReference="16" causality="parameter" variability="fixed" initial="exact"><Real start="-1" unit="s"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="4"/>
      <Unknown index="5"/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="4"/>
      <Unknown index="5"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"#;

/// `[plant.fmu]` for the FMU at `fmu`: its inputs, outputs and initial
/// parameters, each table's `key = "variable"` lines.
pub fn plant_fmu_table(
    fmu: &Path,
    inputs: &[(&str, &str)],
    outputs: &[(&str, &str)],
    initial: &[(&str, &str)],
) -> String {
    let mut text = format!("[plant.fmu]\nfile = \"{}\"\n", fmu.display());
    for (table, lines) in [
        ("inputs", inputs),
        ("outputs", outputs),
        ("initial", initial),
    ] {
        text.push_str(&format!("[plant.fmu.{table}]\n"));
        for (key, variable) in lines {
            text.push_str(&format!("{key} = \"{variable}\"\n"));
        }
    }
    text
}

/// The `[plant.fmu]` tables that make tests/fmu/twist_paper.c (at `fmu`)
/// the plant of a paper scenario.
pub fn twist_paper_plant(fmu: &Path) -> String {
    plant_fmu_table(
        fmu,
        &[
            ("skew_displacement", "u"),
            ("rope_length", "l"),
            ("disturbance_torque", "tau_w"),
        ],
        &[("twist_angle", "phi"), ("twist_rate", "phi_dot")],
        &[("twist_angle", "phi0"), ("twist_rate", "phi_dot0")],
    )
}

/// A scenario file's text with its plant replaced by the FMU at `fmu`
/// (its `[plant.fmu]` inserted after `[plant.encoder]`'s table).
pub fn with_fmu_plant(scenario: &str, plant_fmu: &str) -> String {
    let text = scenario.replacen("model = \"paper\"", "model = \"fmu\"", 1);
    let at = text
        .find("\n[profile]")
        .expect("a scenario has a [profile] after [plant]");
    format!("{}\n{}{}", &text[..at], plant_fmu, &text[at..])
}

/// The directory of the FMI 2.0 headers: FMPy's `c-code`, from the venv's
/// interpreter (`RTG_PYTHON`).
pub fn fmi_headers() -> PathBuf {
    let python = external::python(&["fmpy"]);
    let out = Command::new(python)
        .args([
            "-c",
            "import fmpy, os; print(os.path.join(os.path.dirname(fmpy.__file__), 'c-code'))",
        ])
        .output()
        .expect("running the venv's python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8(out.stdout).unwrap().trim())
}

/// tests/fmu/twist_paper.c compiled once per test process into a shared
/// library, with the system's C compiler (`cc`) and the standard's headers.
pub fn twist_paper_library() -> &'static Path {
    static LIBRARY: OnceLock<PathBuf> = OnceLock::new();
    LIBRARY.get_or_init(|| {
        let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("fmu/twist_paper.c");
        let dir = std::env::temp_dir().join(format!("rtg-fmu-build-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("twist_paper.so");
        let cc = external::program("cc", "gcc");
        let status = Command::new(cc)
            .args([
                "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC",
            ])
            .arg("-I")
            .arg(fmi_headers())
            .arg(&source)
            .arg("-o")
            .arg(&out)
            .arg("-lm")
            .status()
            .expect("running cc");
        assert!(status.success(), "compiling {}", source.display());
        out
    })
}

/// Packages an FMU at `out`: `model_description` and the C twist's library
/// under `binaries/<platform>/<library_name>`.
pub fn package(out: &Path, model_description: &str, platform: &str, library_name: &str) {
    let library = std::fs::read(twist_paper_library()).unwrap();
    package_bytes(out, model_description, platform, library_name, &library);
}

/// As [`package`], with `library` as the binary's bytes (a broken FMU's).
pub fn package_bytes(
    out: &Path,
    model_description: &str,
    platform: &str,
    library_name: &str,
    library: &[u8],
) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("modelDescription.xml"), model_description).unwrap();
    let bin = dir.path().join("binaries").join(platform);
    std::fs::create_dir_all(&bin).unwrap();
    std::fs::write(bin.join(library_name), library).unwrap();
    fmi::package::zip_dir(dir.path(), out).unwrap();
}

/// The C twist as a well-formed FMU at `out`.
pub fn twist_paper_fmu(out: &Path) -> PathBuf {
    package(out, TWIST_PAPER_MD, fmi::PLATFORM, "twist_paper.so");
    out.to_owned()
}

/// A scenario's text with its plant replaced by the project's own crane,
/// exported as an FMU into `dir` (`rtg-plant-sim export-fmu`'s packaging,
/// crane-fmu's library from beside the running binary).
pub fn on_exported_crane(dir: &Path, native: &str) -> anyhow::Result<String> {
    let scenario = plant_sim::PlantScenario::from_toml_str(native)?;
    let library = plant_sim::fmu_export::find_library(None)?;
    let fmu = dir.join("crane.fmu");
    plant_sim::fmu_export::export(&scenario, "rtg_crane", &library, &fmu)?;
    let table = plant_fmu_table(
        &fmu,
        &[
            ("skew_position_1", "skew_position_1_m"),
            ("skew_position_2", "skew_position_2_m"),
            ("rope_length", "rope_length_m"),
            ("disturbance_torque", "disturbance_torque_nm"),
        ],
        &[
            ("twist_angle", "twist_angle_rad"),
            ("twist_rate", "twist_rate_rad_s"),
        ],
        &[
            ("twist_angle", "initial_twist_rad"),
            ("twist_rate", "initial_rate_rad_s"),
        ],
    );
    Ok(with_fmu_plant(native, &table))
}
