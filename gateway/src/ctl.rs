//! `rtg-ctl`: the operator's and the commissioning engineer's tool, one
//! verb per command.
//!
//! Operator verbs go through Zenoh to a running gateway (the deployment's
//! access control gives them to the operator role only): `status` (a query
//! of `rtg/<crane>/status`, and who is alive), `ack`, `enable`, `disable`
//! (operator commands on `rtg/<crane>/operator`, each confirmed by the
//! status that follows).
//!
//! Commissioning verbs talk to the bus directly, with the gateway stopped:
//! `scan` (which nodes answer an SDO), `sdo read` / `sdo write`, and `jog`
//! (the full bring-up, then the couple moved to a target at reduced speed
//! within reduced travel, through the same cycle and acceptance gate as the
//! gateway's loop; then the drives are left switched off and unwatched, for
//! the gateway's next bring-up to take over).

use std::os::unix::fs::PermissionsExt as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use net::zenoh::Wait;
use net::{Flow, ZenohArgs};
use protocol::can::canopen::{self, NmtCommand, NodeId};
use protocol::can::sdo::{Request, Response};
use protocol::can::CanFrame;
use protocol::operator_auth::OperatorKey;
use protocol::twist_test::{AfterExcitation, TestSignal, TestState, TwistTest};
use protocol::{
    decode, encode, keys, ActuatorCommand, CommandMode, CraneId, GatewayStatus, OperatorAction,
    OperatorCommand,
};

use crate::config::GatewayConfig;
use crate::cycle::Cycle;
use crate::link::{log_time_ns, Link};
use crate::master::Master;
use crate::service::open_bus;

/// `rtg-ctl` verbs.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum Verb {
    /// A crane's gateway now: nodes, drive states, latched faults, version;
    /// and which services are alive.
    Status(ZenohVerb),
    /// Acknowledge the latched faults: the drives' faults are reset and
    /// they are enabled again, from where they stand.
    Ack(ZenohVerb),
    /// Confirm that a node's position sensor was checked (a drive's lost
    /// position, the twist encoder's or the hoist's jump): its reading
    /// becomes the reference, and the faults are acknowledged. Signed, as
    /// every operator command: a plain acknowledge never clears these.
    Confirm(NodeVerb),
    /// Bring a drive standing outside the travel inside it: the gateway
    /// enables it where it stands and moves it alone, at the jog's speed,
    /// to the travel, then enables the couple (acknowledging the faults).
    BringInside(NodeVerb),
    /// Enable the drives after a disable.
    Enable(ZenohVerb),
    /// Ramp the couple to zero and switch the drives off (commands refused
    /// until enabled).
    Disable(ZenohVerb),
    /// Commissioning: a twist test (signed). With the crane at rest and
    /// its drives enabled, the gateway excites the couple itself (the
    /// controller's commands refused meanwhile), then observes the free
    /// decay, or hands the couple to the controller (`--release`); it
    /// aborts to a safe stop past `--bound-deg` or if the twist grows.
    /// Every sample of it is in the gateway's run record, flagged, for
    /// `rtg-commission identify`.
    Test(TestVerb),
    /// Commissioning: which nodes answer on the bus (SDO 0x1000, device
    /// type). The gateway must not be running.
    Scan(BusVerb),
    /// Commissioning: one SDO transfer.
    #[command(subcommand)]
    Sdo(SdoVerb),
    /// Commissioning: bring the drives up and move the couple to a target
    /// at reduced speed within reduced travel. The gateway must not be
    /// running.
    Jog(JogVerb),
}

/// Flags of the verbs that reach a gateway through Zenoh.
#[derive(Debug, Clone, clap::Args)]
pub struct ZenohVerb {
    /// The crane.
    #[arg(long)]
    pub crane: CraneId,
    /// Who is asking, for the gateway's record, when the command is not
    /// signed (a gateway without the site's roster of operators only);
    /// a signed command carries its key's name instead.
    #[arg(long, default_value = "rtg-ctl")]
    pub operator: String,
    /// The operator's signing key (`operator-NAME.key`, made by
    /// `rtg-router make-site --operator NAME`): operator commands are
    /// signed with it, which a gateway with the site's roster requires.
    /// Without it, the key beside `--zenoh-config` (the same name ending
    /// in .key) if there is one.
    #[arg(long, value_name = "FILE")]
    pub operator_key: Option<PathBuf>,
    /// How long to wait for the gateway, s.
    #[arg(long, default_value_t = 5.0)]
    pub timeout_s: f64,
    /// Print the status as JSON.
    #[arg(long)]
    pub json: bool,
    /// Zenoh flags.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// Flags of the operator verbs about one node.
#[derive(Debug, Clone, clap::Args)]
pub struct NodeVerb {
    /// The node's CANopen id (as the gateway's status names it).
    #[arg(long)]
    pub node: u8,
    /// The gateway and who asks.
    #[command(flatten)]
    pub zenoh: ZenohVerb,
}

/// The signals of `rtg-ctl test`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SignalName {
    /// To +amplitude, held.
    Step,
    /// +amplitude, then -amplitude.
    Doublet,
    /// A sine sweep from `--from-hz` to `--to-hz`.
    Chirp,
    /// A pseudo-random binary sequence, a level every `--hold-ms`.
    Prbs,
}

/// `rtg-ctl test` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct TestVerb {
    /// The excitation.
    #[arg(long, value_enum, default_value = "prbs")]
    pub signal: SignalName,
    /// Its amplitude on the couple, mm (at most a quarter of the travel).
    #[arg(long, default_value_t = 10)]
    pub amplitude_mm: u16,
    /// The slope of each change of level, mm/s (at most the jog's rate).
    #[arg(long, default_value_t = 50)]
    pub rate_mm_s: u16,
    /// The excitation's length, s.
    #[arg(long, default_value_t = 30.0)]
    pub excite_s: f64,
    /// The observation after it, s.
    #[arg(long, default_value_t = 15.0)]
    pub observe_s: f64,
    /// The twist the test aborts at, deg.
    #[arg(long, default_value_t = 2.0)]
    pub bound_deg: f64,
    /// The PRBS's hold, ms.
    #[arg(long, default_value_t = 600)]
    pub hold_ms: u32,
    /// The PRBS's seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u16,
    /// The chirp's first frequency, Hz.
    #[arg(long, default_value_t = 0.05)]
    pub from_hz: f64,
    /// The chirp's last frequency, Hz.
    #[arg(long, default_value_t = 1.0)]
    pub to_hz: f64,
    /// After the excitation, the controller's closed loop (a verification
    /// of a design) instead of the free decay.
    #[arg(long)]
    pub release: bool,
    /// Wait for the test's end (else return once it started).
    #[arg(long)]
    pub wait: bool,
    /// The gateway and who asks.
    #[command(flatten)]
    pub zenoh: ZenohVerb,
}

impl TestVerb {
    /// The test these flags ask for.
    pub fn test(&self) -> anyhow::Result<TwistTest> {
        let ms = |what: &str, s: f64| -> anyhow::Result<u32> {
            anyhow::ensure!(
                s.is_finite()
                    && (0.0..=f64::from(protocol::twist_test::MAX_TEST_MS) * 1e-3).contains(&s),
                "--{what} {s}: not a length of 0 to {} s",
                protocol::twist_test::MAX_TEST_MS / 1000
            );
            Ok((s * 1e3).round() as u32)
        };
        let mhz = |what: &str, hz: f64| -> anyhow::Result<u32> {
            anyhow::ensure!(
                hz.is_finite() && (0.0..=100.0).contains(&hz),
                "--{what} {hz}: not a frequency of 0 to 100 Hz"
            );
            Ok((hz * 1e3).round() as u32)
        };
        anyhow::ensure!(
            self.bound_deg.is_finite() && self.bound_deg > 0.0 && self.bound_deg <= 90.0,
            "--bound-deg {}: not an angle of 0 to 90 deg",
            self.bound_deg
        );
        let signal = match self.signal {
            SignalName::Step => TestSignal::Step,
            SignalName::Doublet => TestSignal::Doublet,
            SignalName::Chirp => TestSignal::Chirp {
                from_mhz: mhz("from-hz", self.from_hz)?,
                to_mhz: mhz("to-hz", self.to_hz)?,
            },
            SignalName::Prbs => TestSignal::Prbs {
                hold_ms: self.hold_ms,
                seed: self.seed,
            },
        };
        let test = TwistTest {
            signal,
            amplitude_mm: self.amplitude_mm,
            rate_mm_s: self.rate_mm_s,
            excite_ms: ms("excite-s", self.excite_s)?,
            observe_ms: ms("observe-s", self.observe_s)?,
            twist_bound_mdeg: (self.bound_deg * 1e3).round() as u32,
            after: if self.release {
                AfterExcitation::ClosedLoop
            } else {
                AfterExcitation::FreeDecay
            },
        };
        test.check()?;
        Ok(test)
    }
}

/// Flags of the verbs that talk to the bus.
#[derive(Debug, Clone, clap::Args)]
pub struct BusVerb {
    /// The bus: `socketcan://can0` or `socketcand://HOST:PORT/can0`.
    #[arg(long)]
    pub bus: String,
    /// How long to collect answers, ms.
    #[arg(long, default_value_t = 300)]
    pub timeout_ms: u64,
}

/// `rtg-ctl sdo` verbs.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum SdoVerb {
    /// Read an object.
    Read(SdoTarget),
    /// Write an object.
    Write {
        /// The object.
        #[command(flatten)]
        target: SdoTarget,
        /// The value, as hexadecimal bytes in wire (little-endian) order,
        /// e.g. `0f00` for the controlword 0x000F.
        #[arg(long)]
        data: String,
    },
}

/// One object on one node, with the crane's CAN file (its SDO timeout
/// and the heartbeat the drives expect).
#[derive(Debug, Clone, clap::Args)]
pub struct SdoTarget {
    /// The crane's CAN file (deploy/can/*.toml).
    #[arg(long)]
    pub config: std::path::PathBuf,
    /// The bus.
    #[arg(long)]
    pub bus: String,
    /// The node id (1-127).
    #[arg(long)]
    pub node: u8,
    /// The object index, hexadecimal (e.g. 6041).
    #[arg(long, value_parser = parse_hex_u16)]
    pub index: u16,
    /// The sub-index.
    #[arg(long, default_value_t = 0)]
    pub sub: u8,
}

/// `rtg-ctl jog` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct JogVerb {
    /// The crane's CAN file.
    #[arg(long)]
    pub config: std::path::PathBuf,
    /// The bus.
    #[arg(long)]
    pub bus: String,
    /// The couple's target x_s1 = -x_s2, metres (clamped to the jog's
    /// travel).
    #[arg(long, allow_hyphen_values = true)]
    pub to: f64,
    /// Speed, m/s; at most a quarter of the configured rate limit.
    #[arg(long, default_value_t = 0.01)]
    pub speed_m_s: f64,
    /// How long to hold at the target before switching off, s.
    #[arg(long, default_value_t = 0.5)]
    pub hold_s: f64,
}

/// The jog's share of the configured travel and rate limits.
pub const JOG_TRAVEL_SHARE: f64 = 0.5;
/// The jog's largest share of the configured rate limit.
pub use crate::config::JOG_RATE_SHARE;

fn parse_hex_u16(s: &str) -> Result<u16, String> {
    let digits = s.trim_start_matches("0x").trim_start_matches("0X");
    u16::from_str_radix(digits, 16).map_err(|e| format!("{s:?} is not a hexadecimal index: {e}"))
}

fn parse_hex_bytes(s: &str) -> anyhow::Result<Vec<u8>> {
    let digits = s.trim_start_matches("0x");
    if digits.is_empty() || !digits.len().is_multiple_of(2) {
        bail!("--data {s:?}: expected an even number of hexadecimal digits");
    }
    (0..digits.len())
        .step_by(2)
        .map(|i| {
            u8::from_str_radix(&digits[i..i + 2], 16)
                .with_context(|| format!("--data {s:?}: not hexadecimal"))
        })
        .collect()
}

fn load(path: &std::path::Path) -> anyhow::Result<GatewayConfig> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    GatewayConfig::from_toml_str(&text).with_context(|| format!("in {}", path.display()))
}

/// Runs one verb; returns what it prints.
pub fn run(verb: &Verb) -> anyhow::Result<String> {
    match verb {
        Verb::Status(v) => status(v),
        Verb::Ack(v) => operator(v, OperatorAction::AcknowledgeFault),
        Verb::Confirm(v) => operator(&v.zenoh, OperatorAction::ConfirmSensor { node_id: v.node }),
        Verb::BringInside(v) => operator(
            &v.zenoh,
            OperatorAction::BringInsideTravel { node_id: v.node },
        ),
        Verb::Enable(v) => operator(v, OperatorAction::Enable),
        Verb::Disable(v) => operator(v, OperatorAction::Disable),
        Verb::Test(v) => twist_test(v),
        Verb::Scan(v) => scan(v),
        Verb::Sdo(v) => sdo(v),
        Verb::Jog(v) => jog(v),
    }
}

/// Asks a crane's gateway for its status.
pub fn query_status(
    session: &net::zenoh::Session,
    crane: CraneId,
    timeout: Duration,
) -> anyhow::Result<GatewayStatus> {
    // A peer that has just opened may not know the gateway's queryable yet
    // (its declaration comes over the new link after the session opens):
    // Zenoh then ends the query at once with no reply. Asked again until
    // the timeout, not given up on the first empty answer (a VM test under
    // emulation failed on exactly that: one status query of a series
    // answered by nobody). Through a router the query always reaches it.
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let replies = session
            .get(keys::status(crane))
            .timeout(left)
            .wait()
            .map_err(|e| anyhow::anyhow!("querying {}: {e}", keys::status(crane)))?;
        while let Ok(Some(reply)) =
            replies.recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            if let Ok(sample) = reply.result() {
                return decode::<GatewayStatus>(&sample.payload().to_bytes())
                    .context("the gateway's status does not decode");
            }
        }
        if Instant::now() + Duration::from_millis(100) >= deadline {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    bail!(
        "no gateway of crane {crane} answered on {} within {timeout:?} (through a router: only the operator and monitor roles may ask)",
        keys::status(crane)
    )
}

fn describe(s: &GatewayStatus, alive: &[String]) -> String {
    let mut out = format!(
        "crane {}: gateway {} ({:?}{}), {} SYNCs, couple at {:+.4} m, config {:016x}\n",
        s.crane_id,
        s.version,
        s.state,
        if s.disabled {
            ", disabled"
        } else if s.enabling {
            ", enabling the drives"
        } else {
            ""
        },
        s.syncs,
        s.applied_skew_m,
        s.config_hash
    );
    for n in &s.nodes {
        let id = n.node.canopen_node_id.unwrap_or(0);
        let state = n
            .statusword
            .map(|sw| {
                protocol::can::cia402::State::from_statusword(sw)
                    .map_or(format!("statusword {sw:04X}"), |st| format!("{st:?}"))
            })
            .unwrap_or_default();
        out += &format!(
            "  node {id:>3} {:<8} {:<5} {state}\n",
            format!("{:?}", n.node.role),
            if n.lost { "LOST" } else { "ok" }
        );
    }
    if s.latched.is_empty() {
        out += "  no fault latched\n";
    }
    for (node, code) in &s.latched {
        let id = node.canopen_node_id.unwrap_or(0);
        let needs = match code {
            c if c.needs_confirmation() => format!("`rtg-ctl confirm --node {id}` once checked"),
            protocol::FaultCode::OutsideTravel { .. } => {
                format!("`rtg-ctl bring-inside --node {id}`")
            }
            _ => "`rtg-ctl ack`".to_owned(),
        };
        out += &format!(
            "  FAULT {:?} node {id}: {code:?} (needs {needs})\n",
            node.role
        );
    }
    for w in &s.warnings {
        out += &format!("  WARNING {w}\n");
    }
    if let Some(p) = &s.twist_test {
        out += &format!(
            "  twist test {:?}: {:?}, {} samples from seq {}\n",
            p.test.signal, p.state, p.samples, p.first_seq
        );
    }
    if let Some(o) = &s.last_operator_outcome {
        out += &format!(
            "  last operator command: {:?} {}: {}\n",
            o.action,
            if o.taken { "taken" } else { "REFUSED" },
            o.detail
        );
    }
    if !alive.is_empty() {
        out += &format!("  alive: {}\n", alive.join(", "));
    }
    out
}

fn status(v: &ZenohVerb) -> anyhow::Result<String> {
    let session = net::open(&v.zenoh).context("opening the Zenoh session")?;
    let timeout = Duration::from_secs_f64(v.timeout_s);
    let s = query_status(&session, v.crane, timeout)?;
    let alive_key = format!("{}/{}/{}/*", keys::ROOT, v.crane, keys::ALIVE);
    let tokens = session
        .liveliness()
        .get(&alive_key)
        .timeout(Duration::from_millis(500))
        .wait()
        .map_err(|e| anyhow::anyhow!("querying {alive_key}: {e}"))?;
    let mut alive = Vec::new();
    while let Ok(Some(reply)) = tokens.recv_timeout(Duration::from_millis(600)) {
        if let Ok(sample) = reply.result() {
            let key = sample.key_expr().as_str();
            alive.push(key.rsplit('/').next().unwrap_or(key).to_owned());
        }
    }
    alive.sort();
    alive.dedup();
    if v.json {
        return Ok(serde_json::to_string(&serde_json::json!({
            "status": s,
            "alive": alive,
        }))?);
    }
    Ok(describe(&s, &alive))
}

/// Sends an operator command and waits until the gateway's status shows it
/// took effect.
fn operator(v: &ZenohVerb, action: OperatorAction) -> anyhow::Result<String> {
    let mut cmd = OperatorCommand {
        crane_id: v.crane,
        seq: 0,
        time_unix_ns: protocol::unix_now_ns(),
        operator: v.operator.clone(),
        action,
        signature: None,
    };
    anyhow::ensure!(
        cmd.operator_name_is_valid(),
        "--operator: not a name (1-{} letters, digits, ._@-): the gateway would ignore the command",
        protocol::MAX_OPERATOR_NAME
    );
    if let Some(key) = operator_key(v)? {
        key.sign(&mut cmd);
    }
    let session = net::open(&v.zenoh).context("opening the Zenoh session")?;
    let timeout = Duration::from_secs_f64(v.timeout_s);
    let before = query_status(&session, v.crane, timeout)?;
    let publisher = net::publisher(&session, keys::operator(v.crane), Flow::Operator)?;
    net::wait_for_subscriber(&publisher, timeout).context(
        "no gateway subscribes to operator commands (through a router: is this session's \
             user the operator? the access control lets no other role send them)",
    )?;
    publisher
        .put(encode(&cmd))
        .wait()
        .map_err(|e| anyhow::anyhow!("publishing the operator command: {e}"))?;
    // Delivered: the gateway's count of operator commands moves. Then
    // done: the outcome it reports, and for an acknowledge or an enable,
    // the drives back in Operation enabled.
    let deadline = Instant::now() + timeout;
    let mut taken: Option<GatewayStatus> = None;
    loop {
        std::thread::sleep(Duration::from_millis(20));
        let left = deadline.saturating_duration_since(Instant::now());
        let now = match query_status(&session, v.crane, left.max(Duration::from_millis(200))) {
            Ok(now) => now,
            Err(e) if Instant::now() > deadline => {
                bail!(
                    "{action:?} published to a gateway that subscribes, but {}: it may have been \
                     taken; run `rtg-ctl status` to see ({e})",
                    if taken.is_some() {
                        "its outcome is unknown"
                    } else {
                        "no status answered since"
                    }
                )
            }
            Err(_) => continue,
        };
        if now.operator_commands > before.operator_commands {
            let outcome = now.last_operator_outcome.clone();
            let detail = outcome.as_ref().map_or(String::new(), |o| o.detail.clone());
            if outcome.as_ref().is_some_and(|o| !o.taken) {
                bail!(
                    "{action:?} delivered and refused by the gateway: {detail}\n{}",
                    describe(&now, &[])
                );
            }
            // A fault latched after the command was taken (a sensor's
            // reading found in doubt once its node is back, a drive found
            // outside the travel at its enable): said now, not after the
            // timeout.
            if now.latched.iter().any(|l| !before.latched.contains(l)) {
                bail!(
                    "{action:?} delivered: {detail}; then the gateway latched a fault:\n{}",
                    describe(&now, &[])
                );
            }
            let done = match action {
                OperatorAction::AcknowledgeFault
                | OperatorAction::ConfirmSensor { .. }
                | OperatorAction::BringInsideTravel { .. } => {
                    now.latched.is_empty() && drives_enabled(&now) && !now.disabled && !now.enabling
                }
                OperatorAction::Enable => !now.disabled && drives_enabled(&now) && !now.enabling,
                OperatorAction::Disable => now.disabled,
                OperatorAction::StartTest { test } => {
                    now.twist_test.as_ref().is_some_and(|p| p.test == test)
                }
            };
            if done {
                return Ok(format!(
                    "{action:?} delivered: {detail}\n{}",
                    describe(&now, &[])
                ));
            }
            taken = Some(now);
        }
        if Instant::now() > deadline {
            match taken {
                Some(now) => {
                    bail!(
                    "{action:?} delivered ({}), but after {timeout:?} the drives are not all in \
                     Operation enabled:\n{}",
                    now.last_operator_outcome.as_ref().map_or("", |o| o.detail.as_str()),
                    describe(&now, &[])
                )
                }
                None => bail!(
                    "{action:?} published, but the gateway has not counted it after {timeout:?} \
                     (delivered, no status yet, or lost on the way):\n{}",
                    describe(&before, &[])
                ),
            }
        }
    }
}

/// `rtg-ctl test`: the signed command, then (with `--wait`) the test to
/// its end, its outcome said.
fn twist_test(v: &TestVerb) -> anyhow::Result<String> {
    let test = v.test()?;
    let started = operator(&v.zenoh, OperatorAction::StartTest { test })?;
    if !v.wait {
        return Ok(started);
    }
    let session = net::open(&v.zenoh.zenoh).context("opening the Zenoh session")?;
    // The test's own length in the crane's time, and the operator's
    // timeout besides (a lockstep crane runs faster, a slow one slower).
    let deadline =
        Instant::now() + Duration::from_secs_f64(test.duration_s() * 2.0 + v.zenoh.timeout_s);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let now = query_status(
            &session,
            v.zenoh.crane,
            left.max(Duration::from_millis(500)),
        )?;
        match now.twist_test.as_ref().map(|p| (&p.state, p)) {
            Some((TestState::Done, p)) => {
                return Ok(format!(
                    "{started}twist test done: {} samples from seq {} (rtg-commission identify --record <the gateway's record>)\n",
                    p.samples, p.first_seq
                ))
            }
            Some((TestState::Aborted { reason }, _)) => {
                bail!("twist test aborted: {reason}\n{}", describe(&now, &[]))
            }
            _ => {}
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "the twist test has not ended after {:.0} s:\n{}",
            test.duration_s() * 2.0 + v.zenoh.timeout_s,
            describe(&now, &[])
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The operator's key: `--operator-key`, else the one beside the Zenoh
/// config (`operator-alice.json5` -> `operator-alice.key`), else none.
fn operator_key(v: &ZenohVerb) -> anyhow::Result<Option<OperatorKey>> {
    let beside = v
        .zenoh
        .config
        .as_ref()
        .map(|c| c.with_extension("key"))
        .filter(|k| k.exists());
    let Some(path) = v.operator_key.clone().or(beside) else {
        return Ok(None);
    };
    let mode = std::fs::metadata(&path)
        .with_context(|| format!("reading the operator key {}", path.display()))?
        .permissions()
        .mode();
    // As ssh does with its keys: a key others can read is no one's own.
    anyhow::ensure!(
        mode & 0o077 == 0,
        "the operator key {} is readable by others (mode {:o}): chmod 600 it",
        path.display(),
        mode & 0o777
    );
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("reading the operator key {}", path.display()))?;
    let key = OperatorKey::from_toml(&text)
        .with_context(|| format!("the operator key {}", path.display()))?;
    Ok(Some(key))
}

/// Whether every drive's last statusword says Operation enabled.
fn drives_enabled(s: &GatewayStatus) -> bool {
    s.nodes
        .iter()
        .filter(|n| n.node.role == protocol::Role::Drive)
        .all(|n| {
            n.statusword
                .and_then(protocol::can::cia402::State::from_statusword)
                == Some(protocol::can::cia402::State::OperationEnabled)
        })
}

fn sdo_frame(node: u8, request: &Request) -> anyhow::Result<CanFrame> {
    let bytes = request.encode().context("encoding the SDO request")?;
    Ok(CanFrame::new(
        canopen::SDO_RX_BASE + u32::from(node),
        &bytes,
    )?)
}

/// Asks every node id for its device type (0x1000) at once and lists who
/// answers (an abort is an answer too: the node is there).
/// A node's answer to the scan's upload of 0x1000, if `frame` is one.
fn note_scan_answer(frame: &CanFrame, found: &mut std::collections::BTreeMap<u8, String>) {
    let id = frame.id();
    if frame.is_extended() || !(canopen::SDO_TX_BASE + 1..canopen::SDO_TX_BASE + 128).contains(&id)
    {
        return;
    }
    let node = (id - canopen::SDO_TX_BASE) as u8;
    let what = match Response::decode(frame.data()) {
        Ok(Response::InitiateUpload {
            expedited: Some(d), ..
        }) if d.len() >= 4 => {
            let t = u32::from_le_bytes([d[0], d[1], d[2], d[3]]);
            format!("device type {t:08X} (CiA {}, {:04X})", t & 0xFFFF, t >> 16)
        }
        Ok(Response::Abort { code, .. }) => {
            format!("answers (0x1000: {})", protocol::can::sdo::abort_text(code))
        }
        Ok(other) => format!("answers ({other:?})"),
        Err(e) => format!("answers with a bad SDO frame ({e})"),
    };
    found.insert(node, what);
}

fn scan(v: &BusVerb) -> anyhow::Result<String> {
    let mut link = Link::new(open_bus(&v.bus)?);
    let mut found = std::collections::BTreeMap::new();
    // 127 requests back to back overrun a real interface's transmit queue
    // (often 10 frames): a refused request is sent again once the queue
    // drains, answers read meanwhile, for up to the timeout per request.
    for node in 1..=127u8 {
        let request = sdo_frame(
            node,
            &Request::InitiateUpload {
                index: 0x1000,
                sub_index: 0,
            },
        )?;
        let give_up = Instant::now() + Duration::from_millis(v.timeout_ms);
        loop {
            match link.send(&request) {
                Ok(()) => break,
                Err(crate::bus::BusError::TransmitQueueFull(_)) if Instant::now() < give_up => {
                    if let Some(r) = link.recv(Duration::from_millis(1))? {
                        note_scan_answer(&r.frame, &mut found);
                    }
                }
                Err(e) => return Err(e).with_context(|| format!("asking node {node}")),
            }
        }
    }
    let deadline = Instant::now() + Duration::from_millis(v.timeout_ms);
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        let Some(r) = link.recv(left)? else { break };
        note_scan_answer(&r.frame, &mut found);
    }
    if found.is_empty() {
        bail!("no node answered on {} within {} ms", v.bus, v.timeout_ms);
    }
    Ok(found
        .iter()
        .map(|(n, w)| format!("node {n:>3}: {w}\n"))
        .collect())
}

fn sdo(v: &SdoVerb) -> anyhow::Result<String> {
    let (target, data) = match v {
        SdoVerb::Read(t) => (t, None),
        SdoVerb::Write { target, data } => (target, Some(parse_hex_bytes(data)?)),
    };
    let config = load(&target.config)?;
    let node = NodeId::new(target.node)
        .with_context(|| format!("--node {}: a node id is 1-127", target.node))?;
    let mut link = Link::new(open_bus(&target.bus)?);
    let mut master = Master::new(&mut link, &config);
    let (i, s) = (target.index, target.sub);
    match data {
        None => {
            let value = master.sdo_read(node, i, s)?;
            let hex: String = value.iter().map(|b| format!("{b:02x}")).collect();
            let number = (value.len() <= 8).then(|| {
                let mut b = [0u8; 8];
                b[..value.len()].copy_from_slice(&value);
                u64::from_le_bytes(b)
            });
            Ok(format!(
                "node {} {i:04X}:{s:02X} = {hex}{}\n",
                node.get(),
                number.map_or(String::new(), |n| format!(" ({n}, 0x{n:X})"))
            ))
        }
        Some(bytes) => {
            master.sdo_write(node, i, s, &bytes)?;
            Ok(format!("node {} {i:04X}:{s:02X} written\n", node.get()))
        }
    }
}

/// The jog: a full bring-up with the travel limit cut to
/// [`JOG_TRAVEL_SHARE`] (so the drives' own 0x607D enforce it too), then
/// the gateway's cycle run at the crane's period with one command, the
/// target, offered every period; the gate's rate limit is the jog's speed.
fn jog(v: &JogVerb) -> anyhow::Result<String> {
    let mut config = load(&v.config)?;
    let rate_limit = config.gateway.skew_rate_limit_m_s;
    if !(v.speed_m_s > 0.0 && v.speed_m_s <= rate_limit * JOG_RATE_SHARE) {
        bail!(
            "--speed-m-s {}: a jog moves at most {} m/s (a quarter of the rate limit {rate_limit} m/s)",
            v.speed_m_s,
            rate_limit * JOG_RATE_SHARE
        );
    }
    if !v.to.is_finite() || !v.hold_s.is_finite() || v.hold_s < 0.0 {
        bail!("--to and --hold-s must be finite numbers, --hold-s not negative");
    }
    config.can.drive_limit_m *= JOG_TRAVEL_SHARE;
    config.gateway.skew_rate_limit_m_s = v.speed_m_s;
    let travel = config.can.drive_limit_m;
    let mut link = Link::new(open_bus(&v.bus)?);
    let report = Master::new(&mut link, &config)
        .bring_up()
        .context("bringing the drives up for the jog")?;
    let mut cycle = Cycle::new(config.clone(), report.drive_positions);
    // A drive outside the jog's travel was not enabled: a jog would step
    // it. Said, and nothing moves.
    if let Some(e) = cycle.latched().first() {
        bail!(
            "jog refused: {} (the jog's travel is ±{travel:.3} m, half the crane's; `rtg-ctl bring-inside` on the running gateway brings a drive in)",
            cycle.fault_detail(e.node, e.code).unwrap_or("a drive is not enabled")
        );
    }
    let period = Duration::from_nanos(config.period_ns());
    let window = period.as_nanos() as u64;
    let target = v.to.clamp(-travel, travel);
    let travel_time =
        (target - config.can.drive_metres(0, report.drive_positions[0])).abs() / v.speed_m_s;
    let until = Instant::now() + Duration::from_secs_f64(travel_time + v.hold_s + 1.0);
    let own = NodeId::new(config.gateway.node_id).expect("validated");
    let heartbeat = canopen::heartbeat(own, canopen::NmtState::Operational);
    let mut last = None;
    let started = Instant::now();
    let mut k: u64 = 0;
    while Instant::now() < until {
        let now = std::time::SystemTime::now();
        let (frames, _) = cycle.next_sync(log_time_ns(now));
        for f in &frames {
            link.send_at(f, now)?;
        }
        link.send(&heartbeat)?;
        let due = started + period * (k as u32 + 1);
        while let Some(left) = due.checked_duration_since(Instant::now()) {
            match link.recv(left)? {
                Some(r) => {
                    cycle.on_frame(&r.frame, log_time_ns(r.time));
                }
                None => break,
            }
        }
        let (sample, events) = cycle.sample(cycle.collection_end_ns(window));
        if let Some(e) = events.iter().find(|e| e.active) {
            bail!("jog stopped: {:?} on {:?}", e.code, e.node);
        }
        if let Some(s) = sample {
            let cmd = ActuatorCommand {
                crane_id: config.gateway.crane,
                seq: k + 1,
                answers_state_seq: s.seq,
                state_receive_unix_ns: 0,
                publish_unix_ns: 0,
                skew_displacement_m: target,
                mode: CommandMode::Track,
            };
            cycle
                .offer(&cmd, s.seq)
                .map_err(|e| anyhow::anyhow!("the jog's command was refused: {e}"))?;
            last = Some(s);
        }
        k += 1;
    }
    // Switched off where it stands, and unwatched: the gateway's bring-up
    // (NMT reset communication) takes the drives over from here.
    let mut master = Master::new(&mut link, &config);
    for i in 0..2 {
        let node = config.can.drive_node(i);
        master.sdo_write(node, 0x6040, 0, &0x0006u16.to_le_bytes())?;
        master.sdo_write(node, 0x1016, 1, &0u32.to_le_bytes())?;
        master.sdo_write(node, 0x1400, 5, &0u16.to_le_bytes())?;
    }
    link.send(&canopen::nmt(NmtCommand::PreOperational, None))?;
    let s = last.context("the jog saw no complete SYNC: no state from the drives")?;
    Ok(format!(
        "jogged to {target:+.4} m (travel limited to ±{travel:.3} m, {} m/s): drive 1 at {:+.4} m, drive 2 at {:+.4} m; drives switched off\n",
        v.speed_m_s, s.skew_position_1_m, s.skew_position_2_m
    ))
}
