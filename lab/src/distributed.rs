//! The distributed loop as separate processes: plant-sim (`serve`) and the
//! controller, talking only through Zenoh over Unix sockets in a private
//! directory (loopback by construction, no ports to collide, no scouting),
//! orchestrated from here for `rtg-demo` and the loop tests.
//!
//! Topology: each plant listens on its own socket (the plant is the stable,
//! device-like side); the controller connects to every plant it serves, and
//! listens on a socket of its own so that a test can reach it too. A
//! controller can then be killed and restarted while the plants stay up.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use controller::service::CraneSummary;
use controller::LawName;
use plant_sim::service::ServeSummary;
use protocol::record::RecordReader;
use protocol::{ActuatorCommand, CraneId, Message, StateSample};

/// Set by a Ctrl-C handler: every wait below gives up, and the [`Children`]
/// guard kills the services.
pub static INTERRUPTED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Fails once Ctrl-C was pressed (the demo stops its children).
pub fn interrupted() -> anyhow::Result<()> {
    if INTERRUPTED.load(std::sync::atomic::Ordering::SeqCst) {
        bail!("interrupted");
    }
    Ok(())
}

/// How to start the two services.
#[derive(Debug, Clone)]
pub struct Launcher {
    /// Program and leading arguments that run `rtg-plant-sim serve`.
    pub plant: (PathBuf, Vec<String>),
    /// Program and leading arguments that run `rtg-controller`.
    pub controller: (PathBuf, Vec<String>),
}

impl Launcher {
    /// The services as subcommands of the running executable (`rtg-demo
    /// plant-sim serve ...`, `rtg-demo controller ...`), so that one `cargo
    /// run --bin rtg-demo` builds all that the demo needs.
    pub fn this_executable() -> anyhow::Result<Self> {
        let me = std::env::current_exe().context("locating the running executable")?;
        Ok(Launcher {
            plant: (me.clone(), vec!["plant-sim".into(), "serve".into()]),
            controller: (me, vec!["controller".into()]),
        })
    }

    /// The workspace's real binaries, `rtg-plant-sim` and `rtg-controller`,
    /// next to the given executable's directory (a test's `deps/` parent),
    /// if they are built and no older than `fresh` (the test's own
    /// `CARGO_BIN_EXE_rtg-testbed`, which cargo rebuilds whenever the service
    /// code changes): `cargo test -p rtg-tests` alone does not rebuild the
    /// other packages' binaries, and a stale one would test old code.
    pub fn workspace_binaries(test_exe: &Path, fresh: &Path) -> anyhow::Result<Self> {
        let dir = test_exe
            .parent()
            .and_then(Path::parent)
            .ok_or_else(|| anyhow!("no target directory above {}", test_exe.display()))?;
        let modified = |path: &Path| -> anyhow::Result<std::time::SystemTime> {
            Ok(std::fs::metadata(path)
                .with_context(|| format!("{} is not built", path.display()))?
                .modified()?)
        };
        let fresh_since = modified(fresh)?;
        let find = |name: &str| -> anyhow::Result<PathBuf> {
            let path = dir.join(name);
            if modified(&path)? < fresh_since {
                bail!(
                    "{} is older than {}: run `cargo build --workspace --bins`",
                    path.display(),
                    fresh.display()
                );
            }
            Ok(path)
        };
        Ok(Launcher {
            plant: (find("rtg-plant-sim")?, vec!["serve".into()]),
            controller: (find("rtg-controller")?, vec![]),
        })
    }
}

/// A child's output, drained by its own threads from the start: a child
/// that logs more than a pipe holds (64 KiB) would otherwise block in its
/// logger and hang the run it is part of.
#[derive(Debug, Default, Clone)]
struct Captured {
    stdout: std::sync::Arc<std::sync::Mutex<String>>,
    stderr: std::sync::Arc<std::sync::Mutex<String>>,
    threads: std::sync::Arc<std::sync::Mutex<Vec<std::thread::JoinHandle<()>>>>,
}

impl Captured {
    fn drain(child: &mut Child) -> Self {
        let captured = Captured::default();
        let mut threads = Vec::new();
        if let Some(out) = child.stdout.take() {
            threads.push(Self::spawn_reader(out, captured.stdout.clone()));
        }
        if let Some(err) = child.stderr.take() {
            threads.push(Self::spawn_reader(err, captured.stderr.clone()));
        }
        *captured.threads.lock().unwrap_or_else(|e| e.into_inner()) = threads;
        captured
    }

    fn spawn_reader(
        pipe: impl std::io::Read + Send + 'static,
        into: std::sync::Arc<std::sync::Mutex<String>>,
    ) -> std::thread::JoinHandle<()> {
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(pipe).lines().map_while(Result::ok) {
                let mut s = into.lock().unwrap_or_else(|e| e.into_inner());
                s.push_str(&line);
                s.push('\n');
            }
        })
    }

    /// Waits for the readers (the child has exited: its pipes are closed).
    fn finish(&self) -> (String, String) {
        let threads = std::mem::take(&mut *self.threads.lock().unwrap_or_else(|e| e.into_inner()));
        for t in threads {
            let _ = t.join();
        }
        (self.stdout_now(), self.stderr_now())
    }

    fn stdout_now(&self) -> String {
        self.stdout
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    fn stderr_now(&self) -> String {
        self.stderr
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

/// The last `n` lines of a log, for an error message.
fn tail(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// What a failed child said: its warnings and errors from the whole run
/// (the cause of an exit is often logged long before the last lines,
/// which a busy service fills with its routine), then the last `n` lines
/// before the error's stack backtrace (with RUST_BACKTRACE set, anyhow
/// prints one after the error, and its frames would fill the tail).
fn failure_report(text: &str, n: usize) -> String {
    const MOST_WARNINGS: usize = 60;
    let lines: Vec<&str> = text
        .lines()
        .take_while(|l| l.trim() != "Stack backtrace:")
        .collect();
    let last = lines.len().saturating_sub(n);
    let warnings: Vec<&str> = lines[..last]
        .iter()
        .filter(|l| l.contains(" WARN ") || l.contains(" ERROR "))
        .copied()
        .collect();
    let mut report = String::new();
    if !warnings.is_empty() {
        let skipped = warnings.len().saturating_sub(MOST_WARNINGS);
        report.push_str("warnings and errors before the last lines");
        if skipped > 0 {
            report.push_str(&format!(" (the first {skipped} left out)"));
        }
        report.push_str(":\n");
        report.push_str(&warnings[skipped..].join("\n"));
        report.push_str("\n--- the last lines:\n");
    }
    report.push_str(&lines[last..].join("\n"));
    report
}

/// Child processes that are killed when this guard goes (normal end, error,
/// or a panic in a test), so nothing outlives its run. Their stdout and
/// stderr are read as they come (see [`Captured`]); a failure or an overrun
/// reports the tail of every child's stderr, since the child that hung a
/// run is often not the one that was waited for.
#[derive(Debug, Default)]
pub struct Children {
    children: Vec<(String, Child, bool, Captured)>,
}

impl Children {
    /// Adds a started child.
    pub fn push(&mut self, name: &str, mut child: Child) -> usize {
        let captured = Captured::drain(&mut child);
        self.children
            .push((name.to_owned(), child, false, captured));
        self.children.len() - 1
    }

    /// Kills one child now (a test's "controller died"); its death is then
    /// expected, not a failure.
    pub fn kill(&mut self, index: usize) {
        let (_, child, killed, _) = &mut self.children[index];
        let _ = child.kill();
        let _ = child.wait();
        *killed = true;
    }

    /// Replaces a child (after a restart).
    pub fn replace(&mut self, index: usize, mut child: Child) {
        let captured = Captured::drain(&mut child);
        let slot = &mut self.children[index];
        slot.1 = child;
        slot.2 = false;
        slot.3 = captured;
    }

    /// A child's process id.
    pub fn pid(&self, index: usize) -> u32 {
        self.children[index].1.id()
    }

    /// What a child has written to stderr so far.
    pub fn stderr_of(&self, index: usize) -> String {
        self.children[index].3.stderr_now()
    }

    /// Whether a child has exited (without waiting, without killing it).
    pub fn has_exited(&mut self, index: usize) -> bool {
        matches!(self.children[index].1.try_wait(), Ok(Some(_)))
    }

    /// Waits until a line of a child's stderr starts with `prefix`, and
    /// returns the rest of that line (a service announcing its address).
    pub fn wait_for_stderr_line(
        &mut self,
        index: usize,
        prefix: &str,
        timeout: Duration,
    ) -> anyhow::Result<String> {
        let deadline = Instant::now() + timeout;
        loop {
            let err = self.children[index].3.stderr_now();
            if let Some(rest) = err.lines().find_map(|l| l.strip_prefix(prefix)) {
                return Ok(rest.trim().to_owned());
            }
            self.check_running()?;
            interrupted()?;
            if Instant::now() > deadline {
                bail!(
                    "{} printed no line starting {prefix:?} within {timeout:?}:\n{}",
                    self.children[index].0,
                    tail(&err, 20)
                );
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Waits for a child to exit, up to `timeout`, and returns its stdout;
    /// an error (with its stderr) if it failed or overran.
    pub fn wait_output(&mut self, index: usize, timeout: Duration) -> anyhow::Result<String> {
        let deadline = Instant::now() + timeout;
        loop {
            let (name, child, _, captured) = &mut self.children[index];
            if let Some(status) = child.try_wait()? {
                let (out, err) = captured.finish();
                if !status.success() {
                    bail!("{name} failed ({status}):\n{}", failure_report(&err, 40));
                }
                return Ok(out);
            }
            if Instant::now() > deadline {
                let name = name.clone();
                let _ = child.kill();
                bail!(
                    "{name} did not finish within {timeout:?}\n{}",
                    self.stderr_tails()
                );
            }
            interrupted()?;
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Every child's state and the tail of its stderr.
    fn stderr_tails(&mut self) -> String {
        let mut report = String::new();
        for (name, child, _, captured) in &mut self.children {
            let err = captured.stderr_now();
            let (state, said) = match child.try_wait() {
                Ok(Some(status)) if !status.success() => {
                    (format!("failed ({status})"), failure_report(&err, 40))
                }
                Ok(Some(status)) => (format!("exited ({status})"), tail(&err, 20)),
                Ok(None) => ("running".to_owned(), tail(&err, 20)),
                Err(e) => (format!("unknown ({e})"), tail(&err, 20)),
            };
            report.push_str(&format!("--- {name}: {state}; stderr:\n{said}\n"));
        }
        report
    }

    /// Whether every child is still running; the first one that failed is
    /// reported with its stderr.
    pub fn check_running(&mut self) -> anyhow::Result<()> {
        for (name, child, killed, captured) in &mut self.children {
            if *killed {
                continue;
            }
            if let Some(status) = child.try_wait()? {
                if !status.success() {
                    let (_, err) = captured.finish();
                    bail!("{name} failed ({status}):\n{}", failure_report(&err, 40));
                }
            }
        }
        Ok(())
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for (_, child, _, _) in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// One distributed lockstep run.
#[derive(Debug, Clone)]
pub struct LoopSpec {
    /// The scenario file (both services read it).
    pub scenario: PathBuf,
    /// The law the controller runs.
    pub law: LawName,
    /// The cranes; one plant process each, one controller for all.
    pub cranes: Vec<CraneId>,
    /// Lockstep deadline, ms.
    pub deadline_ms: u64,
    /// A private directory for sockets and records.
    pub work_dir: PathBuf,
    /// Real time instead of lockstep.
    pub realtime: bool,
    /// Busy-poll window of both services, µs (real time).
    pub spin_us: u64,
    /// Real time: both services' `--realtime-priority` (SCHED_FIFO for
    /// the loop's threads and Zenoh's receive and transmit threads, as the
    /// units run them).
    pub realtime_priority: Option<i32>,
    /// Real time: both services' `--loop-cpus` (the loop's threads on
    /// these CPUs, the others elsewhere).
    pub loop_cpus: Option<String>,
    /// More endpoints for the controller to connect to (a test's own
    /// session, so that it is linked to the controller before the run).
    pub controller_connect: Vec<String>,
    /// Through a router instead of direct sockets: the plants' and the
    /// controller's client configs (a site's gateway.json5 and
    /// controller.json5).
    pub via_router: Option<RouterClients>,
}

/// The client configs of a run through a router.
#[derive(Debug, Clone)]
pub struct RouterClients {
    /// The plants' (the gateway role's).
    pub plant: PathBuf,
    /// The controller's.
    pub controller: PathBuf,
    /// One plant-sim process simulates every crane (one session, a
    /// thread per crane) instead of one process per crane.
    pub plants_in_one_process: bool,
}

impl LoopSpec {
    /// A lockstep run over direct Unix sockets, as the tests and benches
    /// mostly make one: a 5 s deadline, no real-time flags, no router.
    pub fn lockstep(
        scenario: PathBuf,
        law: LawName,
        cranes: Vec<CraneId>,
        work_dir: PathBuf,
    ) -> Self {
        LoopSpec {
            scenario,
            law,
            cranes,
            deadline_ms: 5000,
            work_dir,
            realtime: false,
            spin_us: 0,
            realtime_priority: None,
            loop_cpus: None,
            controller_connect: vec![],
            via_router: None,
        }
    }

    /// A plant's Zenoh flags: its own socket, or the router's client config.
    fn plant_zenoh(&self, crane: CraneId) -> Vec<String> {
        match &self.via_router {
            Some(r) => vec!["--zenoh-config".into(), r.plant.display().to_string()],
            None => vec!["--listen".into(), self.plant_endpoint(crane)],
        }
    }

    /// The socket a crane's plant listens on.
    pub fn plant_endpoint(&self, crane: CraneId) -> String {
        format!(
            "unixsock-stream/{}",
            self.work_dir.join(format!("plant-{crane}.sock")).display()
        )
    }

    /// The socket the controller listens on.
    pub fn controller_endpoint(&self) -> String {
        format!(
            "unixsock-stream/{}",
            self.work_dir.join("controller.sock").display()
        )
    }

    /// The plant's run record of a crane (the `{crane}` of the path the
    /// plants are given).
    pub fn record(&self, crane: CraneId) -> PathBuf {
        self.work_dir.join(format!("plant-{crane}.rtgrun"))
    }

    /// The controller's record directory.
    pub fn controller_records(&self) -> PathBuf {
        self.work_dir.join("controller")
    }
}

/// A service's real-time flags, as every service of the loop takes them
/// (`--realtime-priority P`, `--loop-cpus CPUS`), for those given.
pub fn realtime_flags(priority: Option<i32>, loop_cpus: Option<&str>) -> Vec<String> {
    let mut flags = Vec::new();
    if let Some(p) = priority {
        flags.extend(["--realtime-priority".to_owned(), p.to_string()]);
    }
    if let Some(cpus) = loop_cpus {
        flags.extend(["--loop-cpus".to_owned(), cpus.to_owned()]);
    }
    flags
}

/// Starts one plant per crane and waits until each one's socket exists (the
/// listener is up: an explicit readiness signal).
pub fn start_plants(
    l: &Launcher,
    spec: &LoopSpec,
    children: &mut Children,
) -> anyhow::Result<Vec<usize>> {
    std::fs::create_dir_all(&spec.work_dir)?;
    let one_process = spec
        .via_router
        .as_ref()
        .is_some_and(|r| r.plants_in_one_process);
    let groups: Vec<&[CraneId]> = if one_process {
        vec![&spec.cranes[..]]
    } else {
        spec.cranes.chunks(1).collect()
    };
    let mut indices = Vec::new();
    for cranes in groups {
        let mut cmd = Command::new(&l.plant.0);
        cmd.args(&l.plant.1)
            .arg("--scenario")
            .arg(&spec.scenario)
            .args(["--deadline-ms", &spec.deadline_ms.to_string()])
            .arg("--record")
            .arg(spec.work_dir.join("plant-{crane}.rtgrun"))
            .args(spec.plant_zenoh(cranes[0]));
        for crane in cranes {
            cmd.args(["--crane", &crane.to_string()]);
        }
        if spec.realtime {
            cmd.args(["--realtime", "--spin-us", &spec.spin_us.to_string()]);
            cmd.args(realtime_flags(
                spec.realtime_priority,
                spec.loop_cpus.as_deref(),
            ));
        } else {
            // As the controller's law: no thread woken per step.
            cmd.arg("--period-on-receive");
        }
        let child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting {}", l.plant.0.display()))?;
        indices.push(children.push(&format!("plant-sim (cranes {cranes:?})"), child));
    }
    // Through a router there is no socket to wait for: a lockstep plant
    // waits for its controller by liveliness.
    let direct = if spec.via_router.is_some() {
        &[][..]
    } else {
        &spec.cranes[..]
    };
    for &crane in direct {
        let socket = spec.work_dir.join(format!("plant-{crane}.sock"));
        let deadline = Instant::now() + Duration::from_secs(20);
        while !socket.exists() {
            children.check_running()?;
            interrupted()?;
            if Instant::now() > deadline {
                bail!("plant of crane {crane} did not open {}", socket.display());
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    Ok(indices)
}

/// Starts the controller, connected to every plant.
pub fn start_controller(l: &Launcher, spec: &LoopSpec) -> anyhow::Result<Child> {
    let mut cmd = Command::new(&l.controller.0);
    cmd.args(&l.controller.1)
        .arg("--config")
        .arg(&spec.scenario)
        .args(["--law", spec.law.key()])
        .args(["--telemetry-every", "1", "--until-plants-leave"])
        .arg("--record-dir")
        .arg(spec.controller_records());
    if let Some(r) = &spec.via_router {
        cmd.arg("--zenoh-config").arg(&r.controller);
    } else {
        cmd.args(["--listen", &spec.controller_endpoint()]);
    }
    if spec.realtime {
        cmd.args(["--spin-us", &spec.spin_us.to_string()]);
        cmd.args(realtime_flags(
            spec.realtime_priority,
            spec.loop_cpus.as_deref(),
        ));
    } else {
        // Nothing else waits on the receive thread in lockstep.
        cmd.arg("--law-on-receive");
    }
    for &crane in &spec.cranes {
        cmd.args(["--crane", &crane.to_string()]);
        if spec.via_router.is_none() {
            cmd.args(["--connect", &spec.plant_endpoint(crane)]);
        }
    }
    for endpoint in &spec.controller_connect {
        cmd.args(["--connect", endpoint]);
    }
    cmd.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {}", l.controller.0.display()))
}

/// What a distributed run produced.
#[derive(Debug, Clone)]
pub struct LoopOutcome {
    /// Each plant's summary, in crane order.
    pub plants: Vec<ServeSummary>,
    /// The controller's summary per crane.
    pub controller: Vec<CraneSummary>,
}

/// Runs plants and controller to the end of the scenario.
pub fn run_lockstep(
    l: &Launcher,
    spec: &LoopSpec,
    timeout: Duration,
) -> anyhow::Result<LoopOutcome> {
    let mut children = Children::default();
    let plants = start_plants(l, spec, &mut children)?;
    let controller = children.push("controller", start_controller(l, spec)?);
    let mut summaries = Vec::new();
    for index in plants {
        // A line per crane the process simulated, in crane order.
        let out = children.wait_output(index, timeout)?;
        for line in out.lines() {
            summaries.push(serde_json::from_str(line).context("reading the plant's summary")?);
        }
    }
    let out = children.wait_output(controller, Duration::from_secs(20))?;
    let controller = out
        .lines()
        .map(serde_json::from_str)
        .collect::<Result<Vec<CraneSummary>, _>>()
        .context("reading the controller's summary")?;
    Ok(LoopOutcome {
        plants: summaries,
        controller,
    })
}

/// The loop's round trip per answered sample, ns: from the state's entry
/// in a plant's record (its publication) to the entry of the command that
/// answers it (its arrival), both on the plant's wall clock.
pub fn round_trips(plant_record: &Path) -> anyhow::Result<Vec<u64>> {
    let file = std::fs::File::open(plant_record)
        .with_context(|| format!("opening {}", plant_record.display()))?;
    let mut published = std::collections::HashMap::new();
    let mut out = Vec::new();
    for entry in RecordReader::new(std::io::BufReader::new(file))? {
        let entry = entry?;
        match entry.message()? {
            Message::State(s) => {
                published.insert(s.seq, entry.receive_time_ns);
            }
            Message::Command(c) => {
                if let Some(t) = published.get(&c.answers_state_seq) {
                    out.push(entry.receive_time_ns.saturating_sub(*t));
                }
            }
            _ => {}
        }
    }
    Ok(out)
}

/// The states and commands of a run record, in order.
pub fn read_record(path: &Path) -> anyhow::Result<(Vec<StateSample>, Vec<ActuatorCommand>)> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let reader = RecordReader::new(std::io::BufReader::new(file))?;
    let (mut states, mut commands) = (Vec::new(), Vec::new());
    for entry in reader {
        match entry?.message()? {
            Message::State(s) => states.push(s),
            Message::Command(c) => commands.push(c),
            _ => {}
        }
    }
    Ok((states, commands))
}

/// The controller telemetry of a crane's controller record.
pub fn read_telemetry(path: &Path) -> anyhow::Result<Vec<protocol::ControllerTelemetry>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let reader = RecordReader::new(std::io::BufReader::new(file))?;
    let mut out = Vec::new();
    for entry in reader {
        if let Message::ControllerTelemetry(t) = entry?.message()? {
            out.push(t);
        }
    }
    Ok(out)
}

/// A run rebuilt from a distributed run's records (the plant's states and
/// commands, the controller's telemetry), so that the same metrics and
/// figure code serve both. Angles are the published (measured) ones: equal
/// to the truth on scenarios with an exact encoder and the true rate.
pub fn run_from_records(
    law: LawName,
    plant_record: &Path,
    controller_record: &Path,
    settle_band_deg: f64,
) -> anyhow::Result<crate::experiment::Run> {
    let (states, commands) = read_record(plant_record)?;
    let telemetry = read_telemetry(controller_record)?;
    let mut command_of = std::collections::HashMap::new();
    for c in &commands {
        command_of.insert(c.answers_state_seq, c.skew_displacement_m);
    }
    let mut state_of = std::collections::HashMap::new();
    for t in &telemetry {
        state_of.insert(t.answers_state_seq, *t);
    }
    let mut last_law = controller::LawState {
        law: protocol::LawKind::None,
        feedback_gain_f: [0.0; 2],
        feedforward_gain_g: 0.0,
        lyapunov_p: [0.0; 3],
        irl_updates_accepted: 0,
        irl_updates_rejected: 0,
        irl_last_outcome: protocol::IrlOutcome::NoAttempt,
    };
    let points: Vec<crate::experiment::Point> = states
        .iter()
        .map(|s| {
            if let Some(t) = state_of.get(&s.seq) {
                last_law = controller::LawState {
                    law: t.law,
                    feedback_gain_f: t.feedback_gain_f,
                    feedforward_gain_g: t.feedforward_gain_g,
                    lyapunov_p: t.lyapunov_p,
                    irl_updates_accepted: t.irl_updates_accepted,
                    irl_updates_rejected: t.irl_updates_rejected,
                    irl_last_outcome: t.irl_last_outcome,
                };
            }
            crate::experiment::Point {
                time_s: s.sample_time_ns as f64 * 1e-9,
                twist_angle_deg: s.twist_angle_rad.to_degrees(),
                twist_rate_deg_s: s.twist_rate_rad_s.to_degrees(),
                rope_length_m: s.rope_length_m,
                command_m: command_of.get(&s.seq).copied().unwrap_or(0.0),
                applied_m: 0.5 * (s.skew_position_1_m - s.skew_position_2_m),
                law: last_law,
            }
        })
        .collect();
    let step_times_ns: Vec<u64> = telemetry
        .iter()
        .map(|t| u64::from(t.step_time_ns))
        .collect();
    Ok(crate::experiment::Run::new(
        law,
        points,
        step_times_ns,
        states,
        commands,
        settle_band_deg,
    ))
}

/// paper-digital at another sample period and duration (the real-time
/// benches' runs at 100 Hz and 1 kHz), written into `dir`.
pub fn scenario_at(dir: &Path, period_s: f64, duration_s: f64) -> anyhow::Result<PathBuf> {
    let base = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper-digital.toml"
    ))?;
    let text = base
        .replace(
            "sample_period_s = 0.01 ",
            &format!("sample_period_s = {period_s} "),
        )
        .replace(
            "nominal_period_s = 0.01",
            &format!("nominal_period_s = {period_s}"),
        )
        .replace("duration_s = 45.0", &format!("duration_s = {duration_s}"));
    let path = dir.join(format!(
        "paper-digital-{}hz-{}s.toml",
        (1.0 / period_s).round(),
        duration_s
    ));
    std::fs::write(&path, text)?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::failure_report;

    #[test]
    fn a_failure_report_keeps_the_early_warnings_and_the_last_lines() {
        let log: String = (0..200)
            .map(|i| match i {
                10 => "t  WARN gateway: node 3 rebooted\n".to_owned(),
                11 => "t ERROR gateway: acknowledge refused\n".to_owned(),
                _ => format!("t  INFO gateway: period {i}\n"),
            })
            .collect::<String>()
            + "Error: the loop stopped\n";
        let report = failure_report(&log, 5);
        assert!(report.contains("node 3 rebooted"), "{report}");
        assert!(report.contains("acknowledge refused"), "{report}");
        assert!(report.ends_with("Error: the loop stopped"), "{report}");
        assert!(!report.contains("period 100"), "{report}");
        // A short log is given whole, without a heading.
        assert_eq!(failure_report("a\nb", 40), "a\nb");
        // An error's stack backtrace (RUST_BACKTRACE) does not push the
        // error out of the tail.
        let frames: String = (0..60).map(|i| format!("  {i}: frame\n")).collect();
        let report = failure_report(
            &format!("Error: no accepted command\n\nStack backtrace:\n{frames}"),
            5,
        );
        assert!(report.contains("no accepted command"), "{report}");
        assert!(!report.contains("frame"), "{report}");
    }
}
