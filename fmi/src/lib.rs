//! FMI 2.0 co-simulation FMUs: read one, check it, step it; and package one.
//!
//! A crane maker's model arrives as an FMU (a zip with `modelDescription.xml`
//! and a shared library per platform). This crate opens it ([`Fmu::open`]),
//! checks the model description before any code of the FMU runs
//! ([`model_description`]), loads the library for this platform and steps an
//! instance ([`Instance`]) through the standard's C functions.
//!
//! The binding is written by hand over libloading, from the FMI 2.0.4
//! standard's `fmi2Functions.h`: the twelve functions this master calls and
//! the callbacks an instance is given. The `fmi` crate (rust-fmi) would
//! generate them with bindgen, which needs libclang at build time, and its
//! test data downloads the Reference FMUs; neither works on the machines this
//! project builds on, and the C API is small and frozen.
//!
//! FMI 3.0 and model exchange are refused by name: plant-sim steps a plant at
//! fixed communication points, which is what a co-simulation FMU does.
//!
//! Only the `linux64` binary of an FMU is loaded (the only platform this
//! project builds for); an FMU without one is refused, naming the platforms it
//! has.
//!
//! A crash inside the FMU's own code (a segfault in its library) takes the
//! process that loaded it down: nothing here can contain it.

pub mod binding;
pub mod instance;
pub mod model_description;
pub mod package;

pub use instance::{Fmu, Instance, StepTimes};
pub use model_description::{Causality, ModelDescription, ScalarVariable, VariableType};

use std::path::PathBuf;

/// The platform directory of the binaries this build loads.
pub const PLATFORM: &str = "linux64";

/// Why an FMU cannot be used, or a call into it failed.
#[derive(Debug, thiserror::Error)]
pub enum FmiError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The file is not a zip archive, or lacks a required entry.
    #[error("{path}: not an FMU: {reason}")]
    NotAnFmu {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// modelDescription.xml is not well-formed or misses a required part.
    #[error("modelDescription.xml: {0}")]
    ModelDescription(String),
    /// Not an FMI 2.0 FMU.
    #[error("modelDescription.xml: fmiVersion is \"{found}\": this build imports FMI 2.0 co-simulation FMUs only")]
    Version {
        /// The version the file declares.
        found: String,
    },
    /// A model-exchange FMU without a co-simulation interface.
    #[error("modelDescription.xml: the FMU \"{model}\" is model exchange only (no <CoSimulation>): plant-sim needs a co-simulation FMU, which integrates itself")]
    ModelExchangeOnly {
        /// The model's name.
        model: String,
    },
    /// No shared library for this platform.
    #[error("the FMU has no binary for {platform} (binaries/{platform}/{file}); it has: {found}")]
    NoBinary {
        /// The platform looked for.
        platform: &'static str,
        /// The library file looked for.
        file: String,
        /// The platforms the FMU does have.
        found: String,
    },
    /// The shared library could not be loaded (wrong architecture, missing
    /// dependency, not a shared library).
    #[error("loading {path}: {message}")]
    Load {
        /// The library.
        path: PathBuf,
        /// The loader's message.
        message: String,
    },
    /// The library lacks a function the standard requires.
    #[error("{path}: the FMU's library has no function {function}")]
    MissingFunction {
        /// The library.
        path: PathBuf,
        /// The missing function.
        function: &'static str,
    },
    /// A variable the caller needs is not in the model description.
    #[error("the FMU has no variable \"{name}\" ({role})")]
    MissingVariable {
        /// The variable's name.
        name: String,
        /// What the caller wanted it for.
        role: String,
    },
    /// A variable has the wrong causality for its role.
    #[error("variable \"{name}\" ({role}) has causality {found}, needs {expected}")]
    Causality {
        /// The variable's name.
        name: String,
        /// What the caller wanted it for.
        role: String,
        /// What the FMU declares.
        found: Causality,
        /// What the role needs.
        expected: &'static str,
    },
    /// A variable has the wrong type for its role.
    #[error("variable \"{name}\" ({role}) is of type {found}, needs {expected}")]
    Type {
        /// The variable's name.
        name: String,
        /// What the caller wanted it for.
        role: String,
        /// What the FMU declares.
        found: VariableType,
        /// What the role needs.
        expected: &'static str,
    },
    /// fmi2Instantiate returned no instance.
    #[error("fmi2Instantiate of \"{model}\" returned no instance (see the FMU's log above)")]
    Instantiate {
        /// The model's name.
        model: String,
    },
    /// The FMU may be instantiated only once per process and already is.
    #[error("the FMU \"{model}\" can be instantiated only once per process (canBeInstantiatedOnlyOncePerProcess) and already is: run one crane per process")]
    OncePerProcess {
        /// The model's name.
        model: String,
    },
    /// A call into the FMU did not return fmi2OK (or fmi2Warning).
    #[error("{function}{} returned {status}", at(*time_s))]
    Call {
        /// The function.
        function: &'static str,
        /// Communication point, s (for the calls that have one).
        time_s: Option<f64>,
        /// What it returned.
        status: binding::Status,
    },
    /// An output the FMU returned is not a finite number.
    #[error("variable \"{name}\" is {value} at t = {time_s} s: the FMU's output is not finite")]
    NotFinite {
        /// The variable's name.
        name: String,
        /// The value.
        value: f64,
        /// Communication point, s.
        time_s: f64,
    },
}

fn at(time_s: Option<f64>) -> String {
    time_s.map_or_else(String::new, |t| format!(" at t = {t} s"))
}

/// Shorthand for this crate's results.
pub type Result<T> = std::result::Result<T, FmiError>;
