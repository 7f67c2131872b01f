//! The shared library of the project's crane FMU: FMI 2.0 co-simulation
//! over plant-sim's twist model (paper or physical), one library for every
//! scenario. `rtg-plant-sim export-fmu` packages it with the scenario's
//! modelDescription.xml and resources/crane.toml (plant_sim::fmu_export,
//! which also fixes the value references); the library reads crane.toml
//! when instantiated, so its defaults are the description's start values.
//!
//! Each communication step is integrated by plant_sim's RK4 at the
//! `physics_step_s` parameter with the inputs held: a step within 1e-9 of a
//! whole number of physics steps is that many physics steps (a master's
//! rounded step sizes, t(n+1) - t(n), do not change the integration), any
//! other step is split into equal steps no longer than the physics step.
//!
//! Every exported function catches a panic and returns fmi2Fatal: no
//! unwinding crosses into the importer's C.

#![allow(non_snake_case, clippy::missing_safety_doc)]

use std::ffi::{c_char, c_int, c_uint, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};

use plant_sim::fmu_export::{vr, CraneFmuDefaults, REAL_PARAMETERS};
use plant_sim::model::TwistDynamics;
use plant_sim::sim::rk4_step;

type Status = c_int;
const OK: Status = 0;
const ERROR: Status = 3;
const FATAL: Status = 4;

/// fmi2CallbackLogger: variadic, called here with "%s" and the message.
type Logger =
    unsafe extern "C" fn(*mut c_void, *const c_char, Status, *const c_char, *const c_char, ...);

/// fmi2CallbackFunctions.
#[repr(C)]
pub struct CallbackFunctions {
    logger: Option<Logger>,
    allocate_memory: Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>,
    free_memory: Option<unsafe extern "C" fn(*mut c_void)>,
    step_finished: Option<unsafe extern "C" fn(*mut c_void, Status)>,
    component_environment: *mut c_void,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Instantiated,
    Initialization,
    Stepping,
    Terminated,
}

/// One instance.
pub struct Crane {
    name: CString,
    logger: Option<Logger>,
    environment: *mut c_void,
    /// The packaged defaults, for fmi2Reset.
    packaged: CraneFmuDefaults,
    parameters: CraneFmuDefaults,
    /// x_s1, x_s2, l, tau_w.
    inputs: [f64; 4],
    /// phi, phi'.
    state: [f64; 2],
    dynamics: Option<TwistDynamics>,
    time_s: f64,
    mode: Mode,
}

impl Crane {
    fn log(&self, status: Status, category: &str, message: &str) {
        let Some(logger) = self.logger else { return };
        let category = CString::new(category).unwrap_or_default();
        let message = CString::new(message.replace('\0', " ")).unwrap_or_default();
        // SAFETY: the importer's logger, called with a "%s" format and one
        // NUL-terminated string, as the standard's variadic signature takes.
        unsafe {
            logger(
                self.environment,
                self.name.as_ptr(),
                status,
                category.as_ptr(),
                c"%s".as_ptr(),
                message.as_ptr(),
            )
        };
    }

    fn error(&self, message: &str) -> Status {
        self.log(ERROR, "logStatusError", message);
        ERROR
    }

    fn check_parameters(&self) -> Result<TwistDynamics, String> {
        let p = &self.parameters;
        let kind = p
            .kind()
            .ok_or_else(|| format!("model = {}: 0 (paper) or 1 (physical)", p.model))?;
        for ((name, _, _), value) in REAL_PARAMETERS.iter().zip(p.reals()) {
            if !value.is_finite() {
                return Err(format!("{name} = {value} is not finite"));
            }
        }
        let t = &p.twist;
        for (name, value) in [
            ("mass_kg", t.mass_kg),
            ("gravity_m_s2", t.gravity_m_s2),
            ("container_length_m", t.container_length_m),
            ("container_width_m", t.container_width_m),
            ("physics_step_s", p.physics_step_s),
        ] {
            if value <= 0.0 {
                return Err(format!("{name} = {value} must be positive"));
            }
        }
        for (name, value) in [
            ("twist_stiffness_nm_rad", t.twist_stiffness_nm_rad),
            ("air_damping_coefficient", t.air_damping_coefficient),
        ] {
            if value < 0.0 {
                return Err(format!("{name} = {value} must not be negative"));
            }
        }
        Ok(TwistDynamics::from_parameters((kind, *t)))
    }

    fn outputs(&self) -> [f64; 2] {
        match self.mode {
            Mode::Instantiated | Mode::Initialization => [
                self.parameters.initial_twist_rad,
                self.parameters.initial_rate_rad_s,
            ],
            Mode::Stepping | Mode::Terminated => self.state,
        }
    }

    fn do_step(&mut self, time_s: f64, step_s: f64) -> Status {
        if self.mode != Mode::Stepping {
            return self
                .error("fmi2DoStep outside step mode (call fmi2ExitInitializationMode first)");
        }
        if !(step_s > 0.0 && step_s.is_finite() && time_s.is_finite()) {
            return self.error(&format!("fmi2DoStep: step {step_s} s at t = {time_s} s"));
        }
        let dynamics = self.dynamics.expect("set on leaving initialization");
        let physics = self.parameters.physics_step_s;
        let whole = (step_s / physics).round();
        let (n, h) = if whole >= 1.0 && (whole * physics - step_s).abs() <= 1e-9 * step_s {
            (whole as u64, physics)
        } else {
            let n = (step_s / physics).ceil().max(1.0);
            (n as u64, step_s / n)
        };
        let [x1, x2, l, tau] = self.inputs;
        let mut y = self.state;
        for i in 0..n {
            let t = time_s + i as f64 * h;
            match rk4_step(t, h, y, |_, y| {
                dynamics
                    .acceleration(y[0], y[1], [x1, x2], l, tau)
                    .map(|acc| [y[1], acc])
            }) {
                Ok(next) => y = next,
                Err(e) => return self.error(&format!("at t = {t} s: {e}")),
            }
        }
        if !y.iter().all(|v| v.is_finite()) {
            return self.error(&format!(
                "at t = {} s: the twist is no longer finite",
                time_s + step_s
            ));
        }
        self.state = y;
        self.time_s = time_s + step_s;
        OK
    }
}

/// The file path of an FMI resource location (a file URI).
fn resource_path(uri: &str) -> Option<std::path::PathBuf> {
    let rest = uri
        .strip_prefix("file://")
        .or_else(|| uri.strip_prefix("file:"))?;
    let rest = rest.strip_prefix("localhost").unwrap_or(rest);
    let bytes = rest.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' && i + 2 < bytes.len() {
            let hex = std::str::from_utf8(&bytes[i + 1..i + 3]).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    Some(std::path::PathBuf::from(String::from_utf8(out).ok()?))
}

fn text(ptr: *const c_char) -> String {
    if ptr.is_null() {
        return String::new();
    }
    // SAFETY: the importer passes NUL-terminated strings.
    unsafe { CStr::from_ptr(ptr) }
        .to_string_lossy()
        .into_owned()
}

/// Runs `f` on the instance, a panic becoming fmi2Fatal.
unsafe fn with(c: *mut c_void, f: impl FnOnce(&mut Crane) -> Status) -> Status {
    if c.is_null() {
        return ERROR;
    }
    // SAFETY: `c` is an instance this library made (fmi2Instantiate) and
    // the importer calls it from one thread at a time.
    let crane = unsafe { &mut *(c as *mut Crane) };
    catch_unwind(AssertUnwindSafe(|| f(crane))).unwrap_or(FATAL)
}

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instance_name: *const c_char,
    fmu_type: c_int,
    _guid: *const c_char,
    resource_location: *const c_char,
    functions: *const CallbackFunctions,
    _visible: c_int,
    _logging_on: c_int,
) -> *mut c_void {
    catch_unwind(|| {
        // SAFETY: the importer's callback table, valid for the instance's life.
        let callbacks = unsafe { functions.as_ref() };
        let mut crane = Crane {
            name: CString::new(text(instance_name)).unwrap_or_default(),
            logger: callbacks.and_then(|c| c.logger),
            environment: callbacks.map_or(std::ptr::null_mut(), |c| c.component_environment),
            packaged: defaults_placeholder(),
            parameters: defaults_placeholder(),
            inputs: [0.0; 4],
            state: [0.0; 2],
            dynamics: None,
            time_s: 0.0,
            mode: Mode::Instantiated,
        };
        if fmu_type != 1 {
            crane.error("this FMU is co-simulation only (fmi2CoSimulation)");
            return std::ptr::null_mut();
        }
        let location = text(resource_location);
        let Some(file) = resource_path(&location).map(|d| d.join("crane.toml")) else {
            crane.error(&format!(
                "fmuResourceLocation \"{location}\" is not a file URI"
            ));
            return std::ptr::null_mut();
        };
        let defaults = std::fs::read_to_string(&file)
            .map_err(|e| e.to_string())
            .and_then(|t| toml::from_str::<CraneFmuDefaults>(&t).map_err(|e| e.to_string()));
        match defaults {
            Ok(d) => {
                crane.packaged = d;
                crane.parameters = d;
                crane.inputs = [0.0, 0.0, d.rope_length_m, 0.0];
                Box::into_raw(Box::new(crane)) as *mut c_void
            }
            Err(e) => {
                crane.error(&format!("{}: {e}", file.display()));
                std::ptr::null_mut()
            }
        }
    })
    .unwrap_or(std::ptr::null_mut())
}

fn defaults_placeholder() -> CraneFmuDefaults {
    CraneFmuDefaults {
        model: 0,
        twist: plant_sim::model::TwistParameters {
            mass_kg: f64::NAN,
            gravity_m_s2: f64::NAN,
            container_length_m: f64::NAN,
            container_width_m: f64::NAN,
            twist_stiffness_nm_rad: f64::NAN,
            air_damping_coefficient: f64::NAN,
        },
        physics_step_s: f64::NAN,
        initial_twist_rad: f64::NAN,
        initial_rate_rad_s: f64::NAN,
        rope_length_m: f64::NAN,
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeInstance(c: *mut c_void) {
    if !c.is_null() {
        // SAFETY: made by Box::into_raw in fmi2Instantiate, freed once.
        drop(unsafe { Box::from_raw(c as *mut Crane) });
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(
    c: *mut c_void,
    _on: c_int,
    _n: usize,
    _categories: *const *const c_char,
) -> Status {
    unsafe { with(c, |_| OK) }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetupExperiment(
    c: *mut c_void,
    _tolerance_defined: c_int,
    _tolerance: f64,
    start_time: f64,
    _stop_time_defined: c_int,
    _stop_time: f64,
) -> Status {
    unsafe {
        with(c, |crane| {
            crane.time_s = start_time;
            OK
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2EnterInitializationMode(c: *mut c_void) -> Status {
    unsafe {
        with(c, |crane| {
            crane.mode = Mode::Initialization;
            OK
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2ExitInitializationMode(c: *mut c_void) -> Status {
    unsafe {
        with(c, |crane| match crane.check_parameters() {
            Ok(dynamics) => {
                crane.dynamics = Some(dynamics);
                crane.state = [
                    crane.parameters.initial_twist_rad,
                    crane.parameters.initial_rate_rad_s,
                ];
                crane.mode = Mode::Stepping;
                OK
            }
            Err(e) => crane.error(&e),
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Terminate(c: *mut c_void) -> Status {
    unsafe {
        with(c, |crane| {
            crane.mode = Mode::Terminated;
            OK
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Reset(c: *mut c_void) -> Status {
    unsafe {
        with(c, |crane| {
            crane.parameters = crane.packaged;
            crane.inputs = [0.0, 0.0, crane.packaged.rope_length_m, 0.0];
            crane.dynamics = None;
            crane.mode = Mode::Instantiated;
            OK
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(
    c: *mut c_void,
    refs: *const c_uint,
    n: usize,
    values: *mut f64,
) -> Status {
    unsafe {
        with(c, |crane| {
            if n > 0 && (refs.is_null() || values.is_null()) {
                return crane.error("fmi2GetReal: null arrays");
            }
            for i in 0..n {
                // SAFETY: the importer's arrays of n elements.
                let (r, out) = (*refs.add(i), &mut *values.add(i));
                let first = vr::FIRST_REAL_PARAMETER;
                *out = match r {
                    vr::SKEW_POSITION_1..=vr::DISTURBANCE_TORQUE => crane.inputs[r as usize],
                    vr::TWIST_ANGLE => crane.outputs()[0],
                    vr::TWIST_RATE => crane.outputs()[1],
                    r if (first..first + REAL_PARAMETERS.len() as u32).contains(&r) => {
                        crane.parameters.reals()[(r - first) as usize]
                    }
                    r => return crane.error(&format!("fmi2GetReal: no Real variable {r}")),
                };
            }
            OK
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(
    c: *mut c_void,
    refs: *const c_uint,
    n: usize,
    values: *const f64,
) -> Status {
    unsafe {
        with(c, |crane| {
            if n > 0 && (refs.is_null() || values.is_null()) {
                return crane.error("fmi2SetReal: null arrays");
            }
            for i in 0..n {
                // SAFETY: the importer's arrays of n elements.
                let (r, v) = (*refs.add(i), *values.add(i));
                let first = vr::FIRST_REAL_PARAMETER;
                match r {
                    vr::SKEW_POSITION_1..=vr::DISTURBANCE_TORQUE => crane.inputs[r as usize] = v,
                    r if (first..first + REAL_PARAMETERS.len() as u32).contains(&r) => {
                        if crane.mode == Mode::Stepping {
                            return crane.error(&format!(
                                "fmi2SetReal: {} is a fixed parameter, set only before initialization ends",
                                REAL_PARAMETERS[(r - first) as usize].0
                            ));
                        }
                        crane.parameters.set_real((r - first) as usize, v);
                    }
                    r => return crane.error(&format!("fmi2SetReal: variable {r} cannot be set")),
                }
            }
            OK
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetInteger(
    c: *mut c_void,
    refs: *const c_uint,
    n: usize,
    values: *mut c_int,
) -> Status {
    unsafe {
        with(c, |crane| {
            for i in 0..n {
                // SAFETY: the importer's arrays of n elements.
                let (r, out) = (*refs.add(i), &mut *values.add(i));
                if r != vr::MODEL {
                    return crane.error(&format!("fmi2GetInteger: no Integer variable {r}"));
                }
                *out = crane.parameters.model;
            }
            OK
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetInteger(
    c: *mut c_void,
    refs: *const c_uint,
    n: usize,
    values: *const c_int,
) -> Status {
    unsafe {
        with(c, |crane| {
            for i in 0..n {
                // SAFETY: the importer's arrays of n elements.
                let (r, v) = (*refs.add(i), *values.add(i));
                if r != vr::MODEL || crane.mode == Mode::Stepping {
                    return crane.error(&format!("fmi2SetInteger: variable {r} cannot be set now"));
                }
                crane.parameters.model = v;
            }
            OK
        })
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2DoStep(
    c: *mut c_void,
    current_communication_point: f64,
    communication_step_size: f64,
    _no_set_fmu_state_prior: c_int,
) -> Status {
    unsafe {
        with(c, |crane| {
            crane.do_step(current_communication_point, communication_step_size)
        })
    }
}

/// The functions of the standard this FMU does not support: each logs and
/// returns fmi2Error (it has no Boolean or String variables, no FMU state,
/// no derivatives, no asynchronous steps).
macro_rules! unsupported {
    ($($name:ident($($arg:ident: $ty:ty),*);)*) => {$(
        #[no_mangle]
        pub unsafe extern "C" fn $name(c: *mut c_void, $($arg: $ty),*) -> Status {
            $(let _ = $arg;)*
            unsafe { with(c, |crane| crane.error(concat!(stringify!($name), " is not supported by this FMU"))) }
        }
    )*};
}

unsupported! {
    fmi2GetBoolean(refs: *const c_uint, n: usize, values: *mut c_int);
    fmi2SetBoolean(refs: *const c_uint, n: usize, values: *const c_int);
    fmi2GetString(refs: *const c_uint, n: usize, values: *mut *const c_char);
    fmi2SetString(refs: *const c_uint, n: usize, values: *const *const c_char);
    fmi2GetFMUstate(state: *mut *mut c_void);
    fmi2SetFMUstate(state: *mut c_void);
    fmi2FreeFMUstate(state: *mut *mut c_void);
    fmi2SerializedFMUstateSize(state: *mut c_void, size: *mut usize);
    fmi2SerializeFMUstate(state: *mut c_void, bytes: *mut c_char, size: usize);
    fmi2DeSerializeFMUstate(bytes: *const c_char, size: usize, state: *mut *mut c_void);
    fmi2GetDirectionalDerivative(u: *const c_uint, nu: usize, z: *const c_uint, nz: usize, dv: *const f64, dz: *mut f64);
    fmi2SetRealInputDerivatives(refs: *const c_uint, n: usize, order: *const c_int, values: *const f64);
    fmi2GetRealOutputDerivatives(refs: *const c_uint, n: usize, order: *const c_int, values: *mut f64);
    fmi2CancelStep();
    fmi2GetStatus(kind: c_int, value: *mut c_int);
    fmi2GetRealStatus(kind: c_int, value: *mut f64);
    fmi2GetIntegerStatus(kind: c_int, value: *mut c_int);
    fmi2GetBooleanStatus(kind: c_int, value: *mut c_int);
    fmi2GetStringStatus(kind: c_int, value: *mut *const c_char);
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant_sim::config::ModelKind;
    use plant_sim::model::TwistParameters;

    fn defaults() -> CraneFmuDefaults {
        CraneFmuDefaults {
            model: 0,
            twist: TwistParameters {
                mass_kg: 40000.0,
                gravity_m_s2: 9.81,
                container_length_m: 12.0,
                container_width_m: 2.438,
                twist_stiffness_nm_rad: 0.01,
                air_damping_coefficient: 0.01,
            },
            physics_step_s: 0.001,
            initial_twist_rad: 2.5f64.to_radians(),
            initial_rate_rad_s: 0.0,
            rope_length_m: 20.0,
        }
    }

    /// An instance whose resources/crane.toml holds `d`.
    fn instance(dir: &std::path::Path, d: &CraneFmuDefaults) -> *mut c_void {
        std::fs::write(dir.join("crane.toml"), toml::to_string(d).unwrap()).unwrap();
        let uri = CString::new(format!("file://{}", dir.display())).unwrap();
        // SAFETY: valid strings; no callbacks (the FMU logs nowhere).
        unsafe {
            fmi2Instantiate(
                c"test".as_ptr(),
                1,
                c"{test}".as_ptr(),
                uri.as_ptr(),
                std::ptr::null(),
                0,
                0,
            )
        }
    }

    fn outputs(c: *mut c_void) -> [f64; 2] {
        let refs = [vr::TWIST_ANGLE, vr::TWIST_RATE];
        let mut values = [0.0; 2];
        // SAFETY: a live instance, two-element arrays.
        assert_eq!(
            unsafe { fmi2GetReal(c, refs.as_ptr(), 2, values.as_mut_ptr()) },
            OK
        );
        values
    }

    #[test]
    fn a_step_is_the_native_models_rk4_to_the_bit_whatever_the_masters_rounding() {
        let dir = tempfile::tempdir().unwrap();
        let d = defaults();
        let c = instance(dir.path(), &d);
        assert!(!c.is_null());
        let refs = [vr::SKEW_POSITION_1, vr::SKEW_POSITION_2];
        let u = [0.3, -0.3];
        // SAFETY: a live instance; arrays of the lengths given.
        unsafe {
            assert_eq!(
                fmi2DoStep(c, 0.0, 0.01, 1),
                ERROR,
                "stepping before initialization"
            );
            assert_eq!(fmi2EnterInitializationMode(c), OK);
            assert_eq!(fmi2ExitInitializationMode(c), OK);
            assert_eq!(fmi2SetReal(c, refs.as_ptr(), 2, u.as_ptr()), OK);
            // FMPy's third step: 0.03 - 0.02, an ulp off 0.01 (whose tenth
            // is not 0.001): still ten physics steps of 0.001.
            assert_eq!(fmi2DoStep(c, 0.0, 0.03 - 0.02, 1), OK);
        }
        let dynamics = TwistDynamics::from_parameters((ModelKind::Paper, d.twist));
        let mut y = [d.initial_twist_rad, 0.0];
        for i in 0..10 {
            y = rk4_step(f64::from(i) * 0.001, 0.001, y, |_, y| {
                dynamics
                    .acceleration(y[0], y[1], [0.3, -0.3], 20.0, 0.0)
                    .map(|a| [y[1], a])
            })
            .unwrap();
        }
        assert_eq!(outputs(c).map(f64::to_bits), y.map(f64::to_bits));
        // SAFETY: made above, freed once.
        unsafe { fmi2FreeInstance(c) };
    }

    #[test]
    fn wrong_calls_and_parameters_are_refused_not_run() {
        let dir = tempfile::tempdir().unwrap();
        // No crane.toml: no instance.
        let uri = CString::new(format!("file://{}/none", dir.path().display())).unwrap();
        // SAFETY: valid strings, no callbacks.
        let none = unsafe {
            fmi2Instantiate(
                c"x".as_ptr(),
                1,
                c"".as_ptr(),
                uri.as_ptr(),
                std::ptr::null(),
                0,
                0,
            )
        };
        assert!(none.is_null());
        let mut bad = defaults();
        bad.twist.mass_kg = -1.0;
        let c = instance(dir.path(), &bad);
        // SAFETY: a live instance; arrays of the lengths given.
        unsafe {
            assert_eq!(fmi2EnterInitializationMode(c), OK);
            assert_eq!(fmi2ExitInitializationMode(c), ERROR, "a negative mass");
            fmi2FreeInstance(c);
        }
        let c = instance(dir.path(), &defaults());
        let (mass, unknown) = ([vr::FIRST_REAL_PARAMETER], [99u32]);
        // SAFETY: as above.
        unsafe {
            assert_eq!(fmi2EnterInitializationMode(c), OK);
            assert_eq!(fmi2ExitInitializationMode(c), OK);
            assert_eq!(
                fmi2SetReal(c, mass.as_ptr(), 1, [1.0].as_ptr()),
                ERROR,
                "a fixed parameter"
            );
            assert_eq!(fmi2SetReal(c, unknown.as_ptr(), 1, [1.0].as_ptr()), ERROR);
            assert_eq!(fmi2DoStep(c, 0.0, -0.01, 1), ERROR, "a negative step");
            assert_eq!(fmi2GetFMUstate(c, std::ptr::null_mut()), ERROR);
            fmi2FreeInstance(c);
        }
        // The rope geometry error of the physical model is a refused step.
        let mut physical = defaults();
        physical.model = 1;
        let c = instance(dir.path(), &physical);
        let rope = [vr::ROPE_LENGTH];
        // SAFETY: as above.
        unsafe {
            assert_eq!(fmi2EnterInitializationMode(c), OK);
            assert_eq!(fmi2ExitInitializationMode(c), OK);
            assert_eq!(fmi2SetReal(c, rope.as_ptr(), 1, [0.01].as_ptr()), OK);
            assert_eq!(
                fmi2DoStep(c, 0.0, 0.01, 1),
                ERROR,
                "a rope shorter than its offset"
            );
            fmi2FreeInstance(c);
        }
    }

    #[test]
    fn resource_locations_are_file_uris() {
        assert_eq!(
            resource_path("file:///tmp/a%20b/resources").unwrap(),
            std::path::PathBuf::from("/tmp/a b/resources")
        );
        assert_eq!(
            resource_path("file:/tmp/x").unwrap(),
            std::path::PathBuf::from("/tmp/x")
        );
        assert!(resource_path("http://example.com/x").is_none());
    }
}
