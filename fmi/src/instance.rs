//! An FMU opened from its file, and its instances stepped through the C API.

use std::collections::HashSet;
use std::ffi::{c_int, CString};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::binding::{self, Component, Functions, Status};
use crate::model_description::ModelDescription;
use crate::{FmiError, PLATFORM};

/// An FMU unpacked into a temporary directory, its description checked and
/// its library for this platform loaded.
pub struct Fmu {
    path: PathBuf,
    description: ModelDescription,
    functions: Functions,
    /// Kept for the life of the library: fmuResourceLocation points in it.
    unpacked: tempfile::TempDir,
}

impl std::fmt::Debug for Fmu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Fmu")
            .field("path", &self.path)
            .field("model", &self.description.model_name)
            .finish_non_exhaustive()
    }
}

/// The GUIDs of the once-per-process FMUs with a live instance.
static LIVE_SINGLETONS: Mutex<Option<HashSet<String>>> = Mutex::new(None);

impl Fmu {
    /// Opens the FMU at `path`: unzips it, reads and checks its
    /// modelDescription.xml (FMI 2.0, co-simulation, no external tool), and
    /// loads `binaries/linux64/<modelIdentifier>.so`.
    pub fn open(path: &Path) -> crate::Result<Arc<Fmu>> {
        let not_an_fmu = |reason: String| crate::package::not_an_fmu(path, reason);
        let mut archive = crate::package::open_archive(path)?;
        let unpacked = tempfile::Builder::new()
            .prefix("rtg-fmu-")
            .tempdir()
            .map_err(|source| FmiError::Io {
                path: std::env::temp_dir(),
                source,
            })?;
        archive
            .extract(unpacked.path())
            .map_err(|e| not_an_fmu(format!("cannot unpack it ({e})")))?;
        let md_path = unpacked.path().join("modelDescription.xml");
        let xml = std::fs::read_to_string(&md_path)
            .map_err(|_| not_an_fmu("it has no modelDescription.xml".into()))?;
        let description = ModelDescription::parse(&xml)?;
        if description.co_simulation.needs_execution_tool {
            return Err(FmiError::ModelDescription(format!(
                "the FMU \"{}\" needs an external tool to run (needsExecutionTool): only a \
                 self-contained FMU can be the plant",
                description.model_name
            )));
        }
        let file = format!("{}.so", description.co_simulation.model_identifier);
        let library = unpacked.path().join("binaries").join(PLATFORM).join(&file);
        if !library.is_file() {
            let found = std::fs::read_dir(unpacked.path().join("binaries"))
                .map(|dirs| {
                    let mut names: Vec<String> = dirs
                        .filter_map(|d| d.ok())
                        .map(|d| d.file_name().to_string_lossy().into_owned())
                        .collect();
                    names.sort();
                    names.join(", ")
                })
                .unwrap_or_default();
            return Err(FmiError::NoBinary {
                platform: PLATFORM,
                file,
                found: if found.is_empty() {
                    "no binaries at all".into()
                } else {
                    found
                },
            });
        }
        let functions = Functions::load(&library)?;
        Ok(Arc::new(Fmu {
            path: path.to_owned(),
            description,
            functions,
            unpacked,
        }))
    }

    /// What the FMU declares.
    pub fn description(&self) -> &ModelDescription {
        &self.description
    }

    /// The file it was opened from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// fmi2GetVersion of its library.
    pub fn library_version(&self) -> String {
        // SAFETY: fmi2GetVersion takes nothing and returns a static string.
        let ptr = unsafe { (self.functions.get_version)() };
        if ptr.is_null() {
            return String::new();
        }
        // SAFETY: a NUL-terminated static string, per the standard.
        unsafe { std::ffi::CStr::from_ptr(ptr) }
            .to_string_lossy()
            .into_owned()
    }

    /// A new co-simulation instance called `name`, not yet initialized.
    pub fn instantiate(self: &Arc<Self>, name: &str) -> crate::Result<Instance> {
        let md = &self.description;
        let singleton = md.co_simulation.can_be_instantiated_only_once_per_process;
        if singleton {
            let mut live = LIVE_SINGLETONS.lock().unwrap_or_else(|e| e.into_inner());
            if !live
                .get_or_insert_with(HashSet::new)
                .insert(md.guid.clone())
            {
                return Err(FmiError::OncePerProcess {
                    model: md.model_name.clone(),
                });
            }
        }
        let c = |s: &str| CString::new(s).unwrap_or_default();
        let instance_name = c(name);
        let guid = c(&md.guid);
        let resources = c(&format!(
            "file://{}",
            self.unpacked.path().join("resources").display()
        ));
        let callbacks = Box::new(binding::callbacks());
        // SAFETY: the arguments are valid NUL-terminated strings and a
        // callback table that outlives the instance (it is kept in it).
        let component = unsafe {
            (self.functions.instantiate)(
                instance_name.as_ptr(),
                binding::CO_SIMULATION,
                guid.as_ptr(),
                resources.as_ptr(),
                &*callbacks,
                0,
                0,
            )
        };
        if component.is_null() {
            if singleton {
                release_singleton(&md.guid);
            }
            return Err(FmiError::Instantiate {
                model: md.model_name.clone(),
            });
        }
        Ok(Instance {
            fmu: Arc::clone(self),
            component,
            _callbacks: callbacks,
            initialized: false,
            step_times: StepTimes::new(),
        })
    }
}

fn release_singleton(guid: &str) {
    let mut live = LIVE_SINGLETONS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(set) = live.as_mut() {
        set.remove(guid);
    }
}

/// The wall-clock time of each fmi2DoStep, for the real-time report.
#[derive(Debug, Clone)]
pub struct StepTimes {
    /// Each step's duration, ns.
    pub histogram: hdrhistogram::Histogram<u64>,
}

impl StepTimes {
    fn new() -> Self {
        StepTimes {
            histogram: hdrhistogram::Histogram::new_with_bounds(1, 60_000_000_000, 3)
                .expect("static histogram bounds"),
        }
    }
}

/// One instance of an FMU. FMI 2.0 lets an instance be called from any
/// thread, one call at a time: it is `Send`, not `Sync`.
pub struct Instance {
    fmu: Arc<Fmu>,
    component: Component,
    _callbacks: Box<binding::CallbackFunctions>,
    initialized: bool,
    step_times: StepTimes,
}

// SAFETY: FMI 2.0 (2.1.2) allows an instance's functions to be called from
// any thread as long as the calls are not concurrent; `&mut self` on every
// call ensures that.
unsafe impl Send for Instance {}

impl std::fmt::Debug for Instance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Instance")
            .field("fmu", &self.fmu)
            .field("initialized", &self.initialized)
            .finish_non_exhaustive()
    }
}

impl Instance {
    fn check(&self, function: &'static str, time_s: Option<f64>, raw: c_int) -> crate::Result<()> {
        let status = Status::from_raw(raw);
        if status.is_ok() {
            Ok(())
        } else {
            Err(FmiError::Call {
                function,
                time_s,
                status,
            })
        }
    }

    /// The FMU this is an instance of.
    pub fn fmu(&self) -> &Arc<Fmu> {
        &self.fmu
    }

    /// fmi2SetReal of one variable.
    pub fn set_real(&mut self, value_reference: u32, value: f64) -> crate::Result<()> {
        // SAFETY: one value reference, one value, a live instance.
        let raw =
            unsafe { (self.fmu.functions.set_real)(self.component, &value_reference, 1, &value) };
        self.check("fmi2SetReal", None, raw)
    }

    /// fmi2SetInteger of one variable.
    pub fn set_integer(&mut self, value_reference: u32, value: i32) -> crate::Result<()> {
        // SAFETY: as set_real.
        let raw = unsafe {
            (self.fmu.functions.set_integer)(self.component, &value_reference, 1, &value)
        };
        self.check("fmi2SetInteger", None, raw)
    }

    /// fmi2SetBoolean of one variable.
    pub fn set_boolean(&mut self, value_reference: u32, value: bool) -> crate::Result<()> {
        let value = c_int::from(value);
        // SAFETY: as set_real.
        let raw = unsafe {
            (self.fmu.functions.set_boolean)(self.component, &value_reference, 1, &value)
        };
        self.check("fmi2SetBoolean", None, raw)
    }

    /// fmi2SetReal of several variables at once.
    pub fn set_reals(&mut self, value_references: &[u32], values: &[f64]) -> crate::Result<()> {
        assert_eq!(
            value_references.len(),
            values.len(),
            "one value per reference"
        );
        // SAFETY: two arrays of the same length, a live instance.
        let raw = unsafe {
            (self.fmu.functions.set_real)(
                self.component,
                value_references.as_ptr(),
                values.len(),
                values.as_ptr(),
            )
        };
        self.check("fmi2SetReal", None, raw)
    }

    /// fmi2GetReal of several variables into `values`.
    pub fn get_reals(&mut self, value_references: &[u32], values: &mut [f64]) -> crate::Result<()> {
        assert_eq!(
            value_references.len(),
            values.len(),
            "one value per reference"
        );
        // SAFETY: two arrays of the same length, a live instance.
        let raw = unsafe {
            (self.fmu.functions.get_real)(
                self.component,
                value_references.as_ptr(),
                values.len(),
                values.as_mut_ptr(),
            )
        };
        self.check("fmi2GetReal", None, raw)
    }

    /// fmi2SetupExperiment (no tolerance, from `start_s`, no stop time) and
    /// fmi2EnterInitializationMode: the parameters and the inputs' start
    /// values are set after this and before [`Instance::exit_initialization`].
    pub fn enter_initialization(&mut self, start_s: f64) -> crate::Result<()> {
        let f = &self.fmu.functions;
        // SAFETY: a live instance, scalar arguments.
        let raw = unsafe { (f.setup_experiment)(self.component, 0, 0.0, start_s, 0, 0.0) };
        self.check("fmi2SetupExperiment", Some(start_s), raw)?;
        // SAFETY: as above.
        let raw = unsafe { (f.enter_initialization_mode)(self.component) };
        self.check("fmi2EnterInitializationMode", Some(start_s), raw)
    }

    /// fmi2ExitInitializationMode: the instance is ready to step.
    pub fn exit_initialization(&mut self, start_s: f64) -> crate::Result<()> {
        // SAFETY: a live instance.
        let raw = unsafe { (self.fmu.functions.exit_initialization_mode)(self.component) };
        self.check("fmi2ExitInitializationMode", Some(start_s), raw)?;
        self.initialized = true;
        Ok(())
    }

    /// fmi2DoStep from `time_s` over `step_s`; its wall time is recorded.
    pub fn do_step(&mut self, time_s: f64, step_s: f64) -> crate::Result<()> {
        let start = Instant::now();
        // SAFETY: a live, initialized instance, scalar arguments.
        let raw = unsafe { (self.fmu.functions.do_step)(self.component, time_s, step_s, 1) };
        let ns = start.elapsed().as_nanos().min(u128::from(u64::MAX)) as u64;
        let _ = self.step_times.histogram.record(ns.max(1));
        self.check("fmi2DoStep", Some(time_s), raw)
    }

    /// The wall times of the steps so far.
    pub fn step_times(&self) -> &StepTimes {
        &self.step_times
    }
}

impl Drop for Instance {
    fn drop(&mut self) {
        let f = &self.fmu.functions;
        // SAFETY: a live instance, terminated at most once and freed once.
        unsafe {
            if self.initialized {
                let _ = (f.terminate)(self.component);
            }
            (f.free_instance)(self.component);
        }
        let md = &self.fmu.description;
        if md.co_simulation.can_be_instantiated_only_once_per_process {
            release_singleton(&md.guid);
        }
    }
}
