//! A whole scenario file, as the test bench reads it: plant-sim's sections,
//! the controller's, and `[evaluation]` (owned here), with `--set`
//! overrides applied before validation, so an override is checked exactly
//! like the file.

use std::path::Path;

use controller::ControllerConfig;
use plant_sim::PlantScenario;
use protocol::sections::{parse_section, require_positive, ConfigError};
use serde::Deserialize;
use thiserror::Error;

/// `[evaluation]`: how a run is judged.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationConfig {
    /// The settling band +-settle_band_deg around zero twist, degrees.
    pub settle_band_deg: f64,
}

/// A validated scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The file's stem (e.g. "paper-digital").
    pub name: String,
    /// plant-sim's sections.
    pub plant: PlantScenario,
    /// `[controller]`.
    pub controller: ControllerConfig,
    /// `[evaluation]`.
    pub evaluation: EvaluationConfig,
}

/// Why a scenario cannot be used.
#[derive(Debug, Error)]
pub enum ScenarioLoadError {
    /// The file cannot be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A `--set` argument is not `section.key=value`.
    #[error("override {0:?} is not of the form section.key=value")]
    BadOverride(String),
    /// An override names a table that does not exist, or a value as a table.
    #[error("override {0:?}: {1}")]
    OverridePath(String, String),
    /// `--scenario` names neither a file nor a preset.
    #[error(transparent)]
    Unknown(#[from] crate::presets::UnknownSource),
    /// plant-sim refused its sections.
    #[error(transparent)]
    Plant(#[from] plant_sim::ScenarioError),
    /// The controller or the evaluation section is invalid.
    #[error(transparent)]
    Invalid(#[from] ConfigError),
}

impl Scenario {
    /// Loads a file and applies `section.key=value` overrides.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ScenarioLoadError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioLoadError::Read {
            path: path.display().to_string(),
            source,
        })?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        Self::from_str(&name, &text, overrides)
    }

    /// Loads a preset or a file ([`crate::presets::Source`]) and applies
    /// overrides.
    pub fn from_source(
        source: &crate::presets::Source,
        overrides: &[String],
    ) -> Result<Self, ScenarioLoadError> {
        let text = source
            .text()
            .map_err(|source_error| ScenarioLoadError::Read {
                path: source.to_string(),
                source: source_error,
            })?;
        Self::from_str(&source.name(), &text, overrides)
    }

    /// Resolves a command-line value (a file, else a preset's name) and
    /// loads it: the scenario and where it came from.
    pub fn resolve(
        value: &str,
        overrides: &[String],
    ) -> Result<(Self, crate::presets::Source), ScenarioLoadError> {
        let source = crate::presets::Source::resolve(crate::presets::Kind::Scenario, value)?;
        Ok((Self::from_source(&source, overrides)?, source))
    }

    /// Parses a scenario from text.
    pub fn from_str(
        name: &str,
        text: &str,
        overrides: &[String],
    ) -> Result<Self, ScenarioLoadError> {
        let table = overridden(text, overrides)?;
        let plant = PlantScenario::from_table(&table)?;
        let controller = ControllerConfig::from_table(&table)?;
        let evaluation: EvaluationConfig = parse_section(
            "evaluation",
            table
                .get("evaluation")
                .cloned()
                .ok_or_else(|| ConfigError::new("evaluation", "missing section [evaluation]"))?,
        )?;
        require_positive("evaluation.settle_band_deg", evaluation.settle_band_deg)?;
        Ok(Scenario {
            name: name.to_owned(),
            plant,
            controller,
            evaluation,
        })
    }
}

/// A TOML document (a scenario, a crane's CAN file) with `section.key=value`
/// overrides applied: what a run of separate processes is given as a file
/// (write it with `toml::to_string`).
pub fn overridden(text: &str, overrides: &[String]) -> Result<toml::Table, ScenarioLoadError> {
    let mut table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| plant_sim::ScenarioError::Toml(e.to_string()))?;
    for o in overrides {
        apply_override(&mut table, o)?;
    }
    Ok(table)
}

/// Sets `a.b.c = value` in the document; the value is read as TOML (a
/// number, a boolean, a quoted string, an array) or else taken as a bare
/// string, so `--set controller.law=lqr` works without quotes.
fn apply_override(table: &mut toml::Table, spec: &str) -> Result<(), ScenarioLoadError> {
    let (path, raw) = spec
        .split_once('=')
        .ok_or_else(|| ScenarioLoadError::BadOverride(spec.to_owned()))?;
    let keys: Vec<&str> = path.trim().split('.').collect();
    if keys.len() < 2 || keys.iter().any(|k| k.is_empty()) {
        return Err(ScenarioLoadError::BadOverride(spec.to_owned()));
    }
    let value = format!("v = {}", raw.trim())
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.trim().to_owned()));
    let (last, parents) = keys.split_last().expect("at least two keys");
    let mut current = table;
    for k in parents {
        current = current
            .entry(k.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| {
                ScenarioLoadError::OverridePath(spec.to_owned(), format!("{k} is not a table"))
            })?;
    }
    current.insert(last.to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn preset(name: &str) -> String {
        std::fs::read_to_string(format!(
            "{}/../scenarios/{name}.toml",
            env!("CARGO_MANIFEST_DIR")
        ))
        .unwrap()
    }

    #[test]
    fn every_preset_loads_in_every_crate() {
        for name in [
            "paper-digital",
            "paper-digital-10deg",
            "paper-physical",
            "ci-short",
            "lab-rig",
        ] {
            Scenario::from_str(name, &preset(name), &[]).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }

    #[test]
    fn overrides_are_validated_like_the_file() {
        let text = preset("paper-digital");
        let s = Scenario::from_str(
            "p",
            &text,
            &[
                "controller.law=lqr".into(),
                "simulation.initial_twist_deg=10".into(),
            ],
        )
        .unwrap();
        assert_eq!(s.controller.law, controller::LawName::Lqr);
        assert_eq!(s.plant.simulation.initial_twist_deg, 10.0);
        let e = Scenario::from_str("p", &text, &["controller.law=pid".into()]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("controller.law: unknown variant `pid`"),
            "{e}"
        );
        let e = Scenario::from_str("p", &text, &["plant.mass_kg=0".into()]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("plant.mass_kg: must be a positive number"),
            "{e}"
        );
        let e = Scenario::from_str("p", &text, &["controller.irl.intervals=2".into()]).unwrap_err();
        assert!(e.to_string().contains("N = 2 is below"), "{e}");
        let e = Scenario::from_str("p", &text, &["nonsense".into()]).unwrap_err();
        assert!(matches!(e, ScenarioLoadError::BadOverride(_)));
        let e = Scenario::from_str("p", &text, &["controller.gain=1".into()]).unwrap_err();
        assert!(
            e.to_string().starts_with("controller.gain: unknown field"),
            "{e}"
        );
        let e =
            Scenario::from_str("p", &text, &["evaluation.settle_band_deg=-1".into()]).unwrap_err();
        assert!(
            e.to_string().starts_with("evaluation.settle_band_deg"),
            "{e}"
        );
    }
}
