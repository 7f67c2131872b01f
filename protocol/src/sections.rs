//! The top-level sections of a scenario file, so that every binary rejects an
//! unknown one even though each binary parses only the sections it owns.
//!
//! | section          | owner      | what                                          |
//! |------------------|------------|-----------------------------------------------|
//! | `[plant]`        | plant-sim  | the true crane: model, parameters, actuator, encoder |
//! | `[profile]`      | plant-sim  | the rope-length profile l(t)                  |
//! | `[disturbance]`  | plant-sim  | wind torque: steady and gusts                 |
//! | `[simulation]`   | plant-sim  | physics step, sample period, duration, initial state, seed |
//! | `[impairment]`   | plant-sim  | the network at the plant's edge: delay, jitter, loss, bursts, duplicates, reordering (off if absent) |
//! | `[controller]`   | controller | the law, its parameters and `[controller.model]` |
//! | `[evaluation]`   | tests      | how a run is judged (settling band)           |

use serde::de::{Deserialize, Deserializer};
use thiserror::Error;

/// Every top-level section a scenario file may have.
pub const SCENARIO_SECTIONS: &[&str] = &[
    "plant",
    "profile",
    "disturbance",
    "simulation",
    "impairment",
    "controller",
    "evaluation",
];

/// A top-level name that is not a known section.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("unknown top-level section [{name}]; the known sections are: {}", SCENARIO_SECTIONS.join(", "))]
pub struct UnknownSection {
    /// The offending name.
    pub name: String,
}

/// Checks that every top-level name is a known section.
pub fn check_sections<'a>(names: impl IntoIterator<Item = &'a str>) -> Result<(), UnknownSection> {
    match names.into_iter().find(|n| !SCENARIO_SECTIONS.contains(n)) {
        Some(name) => Err(UnknownSection {
            name: name.to_owned(),
        }),
        None => Ok(()),
    }
}

/// A configuration value that is refused, with the full key that names it
/// (`plant.actuator.bandwidth_rad_s`) and the reason. Every crate's section
/// validation reports through this type, so every binary says the same kind
/// of thing about a bad file.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{key}: {reason}")]
pub struct ConfigError {
    /// Dotted path of the offending key, section first.
    pub key: String,
    /// What is wrong with it.
    pub reason: String,
}

impl ConfigError {
    /// An error about `key` (dotted path).
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        ConfigError {
            key: key.into(),
            reason: reason.into(),
        }
    }
}

impl ConfigError {
    /// A file that is not valid TOML, with the line and column of the
    /// error (toml's `message()` alone drops them): "(file): line 12,
    /// column 7: expected ...".
    pub fn toml_syntax(text: &str, e: &toml::de::Error) -> Self {
        let location = e.span().map(|span| {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
            format!("line {line}, column {column}: ")
        });
        ConfigError::new(
            "(file)",
            format!("{}{}", location.unwrap_or_default(), e.message()),
        )
    }
}

/// Deserializes one section, naming the failing key in the error: an unknown
/// key, a missing one or a value of the wrong type in `[plant.actuator]`
/// comes back as `plant.actuator.<key>: <what serde said>`.
pub fn parse_section<'de, D, T>(section: &str, deserializer: D) -> Result<T, ConfigError>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let path = e.path().to_string();
        let key = if path == "." || path.is_empty() {
            section.to_owned()
        } else {
            format!("{section}.{path}")
        };
        // Keep serde's first line: the TOML deserializer appends the key
        // path again ("in `actuator`"), which `key` already says.
        let reason = e.into_inner().to_string();
        ConfigError::new(key, reason.lines().next().unwrap_or_default())
    })
}

/// Checks that `value` is finite and strictly positive.
pub fn require_positive(key: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(
            key,
            format!("must be a positive number, got {value}"),
        ))
    }
}

/// Checks that `value` is finite and not negative.
pub fn require_non_negative(key: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(
            key,
            format!("must be zero or positive, got {value}"),
        ))
    }
}

#[cfg(test)]
mod toml_syntax_tests {
    #[test]
    fn a_syntax_error_names_its_line_and_column() {
        let text = "[can]\ndrive_node_ids = [2, 3]\nbitrate_bit_s = = 5\n";
        let e = toml::from_str::<toml::Table>(text).unwrap_err();
        let c = super::ConfigError::toml_syntax(text, &e);
        assert_eq!(c.key, "(file)");
        assert!(c.reason.starts_with("line 3, column "), "{}", c.reason);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_sections_pass_and_unknown_ones_are_named() {
        assert!(check_sections(["plant", "controller"]).is_ok());
        let err = check_sections(["plant", "plnat"]).unwrap_err();
        assert_eq!(err.name, "plnat");
        assert!(err.to_string().contains("[plnat]"));
    }
}
