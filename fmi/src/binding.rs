//! The FMI 2.0 C API a co-simulation master calls, written from the
//! standard's `fmi2FunctionTypes.h` (FMI 2.0.4, section 2.1 and 4.2), and the
//! table of those functions resolved from an FMU's library.

use std::ffi::{c_char, c_int, c_uint, c_void, CStr};
use std::path::Path;

use crate::FmiError;

/// `fmi2Component`: an instance, opaque to the master.
pub type Component = *mut c_void;
/// `fmi2ValueReference`.
pub type ValueReference = c_uint;
/// `fmi2Boolean` (an int: fmi2True = 1, fmi2False = 0).
pub type Boolean = c_int;

/// `fmi2Status`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// fmi2OK.
    Ok,
    /// fmi2Warning: the call did its work; the FMU logged why it warns.
    Warning,
    /// fmi2Discard: the step was not completed (the FMU cannot go on from
    /// here without help this master does not give).
    Discard,
    /// fmi2Error: the call failed; the instance may be reset.
    Error,
    /// fmi2Fatal: the FMU's state is corrupted for every instance.
    Fatal,
    /// fmi2Pending: an asynchronous step is running (never asked for here).
    Pending,
    /// A value outside the enumeration.
    Unknown(c_int),
}

impl Status {
    /// The status an FMU function returned.
    pub fn from_raw(raw: c_int) -> Self {
        match raw {
            0 => Status::Ok,
            1 => Status::Warning,
            2 => Status::Discard,
            3 => Status::Error,
            4 => Status::Fatal,
            5 => Status::Pending,
            other => Status::Unknown(other),
        }
    }

    /// Whether the call did its work (OK, or OK with a warning logged).
    pub fn is_ok(self) -> bool {
        matches!(self, Status::Ok | Status::Warning)
    }
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Status::Ok => f.write_str("fmi2OK"),
            Status::Warning => f.write_str("fmi2Warning"),
            Status::Discard => f.write_str("fmi2Discard"),
            Status::Error => f.write_str("fmi2Error"),
            Status::Fatal => f.write_str("fmi2Fatal"),
            Status::Pending => f.write_str("fmi2Pending"),
            Status::Unknown(v) => write!(f, "the unknown status {v}"),
        }
    }
}

/// `fmi2Type`: fmi2CoSimulation.
pub const CO_SIMULATION: c_int = 1;

/// `fmi2CallbackLogger`. The standard's logger is variadic (the message is a
/// printf format and its arguments); stable Rust cannot define a variadic
/// function, so this one takes the fixed arguments only, which the x86_64
/// and aarch64 System V conventions pass in the same registers whether the
/// call is variadic or not. The message is logged as the FMU formatted it,
/// its `%` directives unexpanded.
pub type Logger = unsafe extern "C" fn(
    env: *mut c_void,
    instance_name: *const c_char,
    status: c_int,
    category: *const c_char,
    message: *const c_char,
);

/// `fmi2CallbackFunctions`.
#[repr(C)]
pub struct CallbackFunctions {
    /// Where the FMU logs.
    pub logger: Logger,
    /// calloc's signature.
    pub allocate_memory: unsafe extern "C" fn(usize, usize) -> *mut c_void,
    /// free's signature.
    pub free_memory: unsafe extern "C" fn(*mut c_void),
    /// For asynchronous steps: none here.
    pub step_finished: Option<unsafe extern "C" fn(*mut c_void, c_int)>,
    /// Handed back to the logger.
    pub component_environment: *mut c_void,
}

unsafe extern "C" fn allocate(n: usize, size: usize) -> *mut c_void {
    // SAFETY: calloc with the FMU's own arguments, as the standard's
    // default allocator.
    unsafe { libc::calloc(n, size) }
}

unsafe extern "C" fn free(ptr: *mut c_void) {
    // SAFETY: ptr came from `allocate` (the FMU frees what it allocated).
    unsafe { libc::free(ptr) }
}

fn c_text(ptr: *const c_char) -> String {
    if ptr.is_null() {
        return String::new();
    }
    // SAFETY: the FMU passes NUL-terminated strings, valid for the call.
    unsafe { CStr::from_ptr(ptr) }
        .to_string_lossy()
        .into_owned()
}

unsafe extern "C" fn log(
    _env: *mut c_void,
    instance_name: *const c_char,
    status: c_int,
    category: *const c_char,
    message: *const c_char,
) {
    let instance = c_text(instance_name);
    let category = c_text(category);
    let message = c_text(message);
    match Status::from_raw(status) {
        Status::Ok | Status::Pending => {
            tracing::info!(target: "fmu", instance, category, "{message}")
        }
        Status::Warning => tracing::warn!(target: "fmu", instance, category, "{message}"),
        _ => tracing::error!(target: "fmu", instance, category, "{message}"),
    }
}

/// The callbacks every instance gets: tracing for the log, the C heap.
pub fn callbacks() -> CallbackFunctions {
    CallbackFunctions {
        logger: log,
        allocate_memory: allocate,
        free_memory: free,
        step_finished: None,
        component_environment: std::ptr::null_mut(),
    }
}

/// The co-simulation functions of one FMU's library, resolved once; the
/// library stays loaded as long as this table lives.
pub struct Functions {
    /// fmi2Instantiate.
    pub instantiate: unsafe extern "C" fn(
        *const c_char,
        c_int,
        *const c_char,
        *const c_char,
        *const CallbackFunctions,
        Boolean,
        Boolean,
    ) -> Component,
    /// fmi2FreeInstance.
    pub free_instance: unsafe extern "C" fn(Component),
    /// fmi2SetupExperiment.
    pub setup_experiment: unsafe extern "C" fn(Component, Boolean, f64, f64, Boolean, f64) -> c_int,
    /// fmi2EnterInitializationMode.
    pub enter_initialization_mode: unsafe extern "C" fn(Component) -> c_int,
    /// fmi2ExitInitializationMode.
    pub exit_initialization_mode: unsafe extern "C" fn(Component) -> c_int,
    /// fmi2Terminate.
    pub terminate: unsafe extern "C" fn(Component) -> c_int,
    /// fmi2GetReal.
    pub get_real: unsafe extern "C" fn(Component, *const ValueReference, usize, *mut f64) -> c_int,
    /// fmi2SetReal.
    pub set_real:
        unsafe extern "C" fn(Component, *const ValueReference, usize, *const f64) -> c_int,
    /// fmi2SetInteger.
    pub set_integer:
        unsafe extern "C" fn(Component, *const ValueReference, usize, *const c_int) -> c_int,
    /// fmi2SetBoolean.
    pub set_boolean:
        unsafe extern "C" fn(Component, *const ValueReference, usize, *const Boolean) -> c_int,
    /// fmi2DoStep.
    pub do_step: unsafe extern "C" fn(Component, f64, f64, Boolean) -> c_int,
    /// fmi2GetVersion.
    pub get_version: unsafe extern "C" fn() -> *const c_char,
    _library: libloading::Library,
}

impl Functions {
    /// Loads `path` and resolves the functions; a function the library
    /// lacks is an error naming it.
    pub fn load(path: &Path) -> crate::Result<Self> {
        // SAFETY: loading runs the library's initialisers: the FMU's own
        // code, which the caller chose to trust by opening the FMU.
        let library = unsafe { libloading::Library::new(path) }.map_err(|e| FmiError::Load {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        macro_rules! resolve {
            ($name:literal) => {{
                // SAFETY: the symbol's type is the standard's for that
                // name; the pointer is copied out while the library lives
                // in the same table.
                let symbol =
                    unsafe { library.get(concat!($name, "\0").as_bytes()) }.map_err(|_| {
                        FmiError::MissingFunction {
                            path: path.to_owned(),
                            function: $name,
                        }
                    })?;
                *symbol
            }};
        }
        Ok(Functions {
            instantiate: resolve!("fmi2Instantiate"),
            free_instance: resolve!("fmi2FreeInstance"),
            setup_experiment: resolve!("fmi2SetupExperiment"),
            enter_initialization_mode: resolve!("fmi2EnterInitializationMode"),
            exit_initialization_mode: resolve!("fmi2ExitInitializationMode"),
            terminate: resolve!("fmi2Terminate"),
            get_real: resolve!("fmi2GetReal"),
            set_real: resolve!("fmi2SetReal"),
            set_integer: resolve!("fmi2SetInteger"),
            set_boolean: resolve!("fmi2SetBoolean"),
            do_step: resolve!("fmi2DoStep"),
            get_version: resolve!("fmi2GetVersion"),
            _library: library,
        })
    }
}
