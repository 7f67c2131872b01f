//! The top-level sections of a scenario file, so that every binary rejects an
//! unknown one even though each binary parses only the sections it owns.
//!
//! | section          | owner      | what                                          |
//! |------------------|------------|-----------------------------------------------|
//! | `[plant]`        | plant-sim  | the true crane: model, parameters, actuator, encoder |
//! | `[profile]`      | plant-sim  | the rope-length profile l(t)                  |
//! | `[disturbance]`  | plant-sim  | wind torque: steady and gusts                 |
//! | `[simulation]`   | plant-sim  | physics step, sample period, duration, initial state, seed |
//! | `[controller]`   | controller | the law, its parameters and `[controller.model]` |
//! | `[evaluation]`   | tests      | how a run is judged (settling band)           |

use thiserror::Error;

/// Every top-level section a scenario file may have.
pub const SCENARIO_SECTIONS: &[&str] = &[
    "plant",
    "profile",
    "disturbance",
    "simulation",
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
        Some(name) => Err(UnknownSection { name: name.to_owned() }),
        None => Ok(()),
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
