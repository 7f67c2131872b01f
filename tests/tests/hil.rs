//! The hardware-in-the-loop chain, three processes: controller <-> Zenoh <->
//! gateway <-> virtual CAN bus <-> plant-sim's emulated drives and encoder,
//! in lockstep (the gateway's SYNC steps the physics).

use std::path::PathBuf;
use std::time::Duration;

use controller::LawName;
use gateway::replay::Replayed;
use lab::distributed::run_from_records;
use lab::experiment;
use lab::hil::{run_hil, run_hil_with, HilLauncher, HilService, HilSpec};
use lab::scenario::Scenario;
use protocol::{FaultCode, Role};

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn spec(name: &str, scenario: &str, can: &str, law: LawName, inject: &[&str]) -> HilSpec {
    let scenario = root().join(format!("scenarios/{scenario}.toml"));
    let periods = Scenario::load(&scenario, &[]).unwrap().plant.sample_count();
    HilSpec {
        inject: inject.iter().map(|s| (*s).to_owned()).collect(),
        ..HilSpec::lockstep(
            scenario,
            root().join(format!("deploy/can/{can}.toml")),
            law,
            periods,
            std::env::temp_dir().join(format!("rtg-hil-{}-{name}", std::process::id())),
        )
    }
}

fn config_of(spec: &HilSpec) -> gateway::config::GatewayConfig {
    gateway::config::GatewayConfig::from_toml_str(
        &std::fs::read_to_string(&spec.can_config).unwrap(),
    )
    .unwrap()
}

fn launcher() -> HilLauncher {
    // rtg-demo runs all three services as subcommands, and cargo builds it
    // for this package's tests (a binary of another package it may not).
    HilLauncher::demo(std::path::Path::new(env!("CARGO_BIN_EXE_rtg-testbed")))
}

/// The HIL chain against the direct (in-process) chain: the same control
/// quality (settling within 10 percent) with no limit passed, every sample
/// answered, and every CAN frame in the log.
fn matches_the_direct_chain(name: &str, scenario: &str, can: &str, law: LawName, tolerance: f64) {
    let spec = spec(name, scenario, can, law, &[]);
    let outcome = run_hil(&launcher(), &spec, Duration::from_secs(300)).unwrap();
    let g = outcome.gateway.as_ref().unwrap();
    assert_eq!(g.edge.samples, spec.periods + 1, "{g:?}");
    assert_eq!(g.edge.commands_accepted, spec.periods + 1, "{g:?}");
    assert!(g.edge.deterministic && g.faults.is_empty(), "{g:?}");
    assert_eq!(g.frames.incomplete_syncs + g.frames.invalid, 0, "{g:?}");
    let log = std::fs::read_to_string(spec.candump()).unwrap();
    assert_eq!(
        log.lines().count() as u64,
        g.bus_sent + g.bus_received,
        "every frame sent and received is in the CAN log"
    );
    assert_eq!(g.candump_lines, g.bus_sent + g.bus_received);
    let hil = run_from_records(
        law,
        &spec.gateway_record(),
        &spec.controller_record(1),
        Scenario::load(&spec.scenario, &[])
            .unwrap()
            .evaluation
            .settle_band_deg,
    )
    .unwrap();
    // The direct chain twice: ideal (the command answering sample k acts
    // from k on) and with CiA 402 CSP's latch (from k + 1 on), which the
    // HIL chain has by construction: the like-for-like comparison.
    let direct = |delay: &str| {
        let scenario = Scenario::load(
            &spec.scenario,
            &[format!("simulation.actuation_delay_periods={delay}")],
        )
        .unwrap();
        experiment::run(
            &scenario,
            law,
            || {},
            None::<&mut protocol::record::RecordWriter<Vec<u8>>>,
        )
        .and_then(experiment::Run::completed)
        .unwrap()
        .metrics
        .settling_time_s
        .expect("the direct run settles")
    };
    let (ideal, d) = (direct("0"), direct("1"));
    let h = hil.metrics.settling_time_s.expect("the HIL run settles");
    eprintln!(
        "{name}: HIL settles in {h:.3} s; direct {d:.3} s with the CSP latch, {ideal:.3} s ideal; max |u| {:.4} m",
        hil.metrics.max_abs_u_m
    );
    assert!(
        (h - d).abs() <= tolerance * d,
        "{name}: HIL {h} s vs direct with the latch {d} s"
    );
    // The travel is checked where it can fail: lab::hil's run fails on
    // any target the emulated drives took outside their software limits
    // (the trolleys' positions, clamped by the drives and the servo, could
    // not show one).
    assert_replay_exact(&spec, g);
    let _ = std::fs::remove_dir_all(&spec.work_dir);
}

/// The run's CAN log played back through the cycle, with the run record's
/// commands: every line consumed and counted, every RPDO as sent, every
/// published sample reproduced bit for bit.
fn assert_replay_exact(spec: &HilSpec, g: &gateway::service::GatewaySummary) -> Replayed {
    let replayed = replay_of(spec);
    let r = &replayed.summary;
    assert!(r.exact(), "{r:?}");
    // Under `[impairment]` the record keeps every sample taken, the
    // summary counts the copies published.
    let taken = g
        .edge
        .impairment
        .as_ref()
        .map_or(g.edge.samples, |i| i.states.sent);
    assert_eq!(r.identical, taken, "{r:?}");
    assert_eq!(r.lines, g.candump_lines, "{r:?}");
    assert_eq!(
        r.bring_up_frames
            + r.received_frames
            + r.period_frames
            + r.repeated_rpdos
            + r.own_heartbeats
            + r.reconfiguration_sent
            + r.other_sent,
        r.lines,
        "every line of the log is accounted for: {r:?}"
    );
    assert_eq!(r.other_sent, 0, "{r:?}");
    // The replay offers only the commands the run accepted, so it counts
    // no refusals.
    let live = gateway::cycle::FrameCounts {
        refused_while_faulted: 0,
        ..g.frames
    };
    assert_eq!(
        r.cycle, live,
        "the replayed cycle saw what the live one did"
    );
    assert_unmarked_log_replays_alike(spec, &replayed);
    replayed
}

/// A log without direction marks (as can-utils' `candump -l` writes it)
/// replays as the gateway's own does: the direction inferred from CiA
/// 301's pre-defined connection set is the mark the gateway wrote, on
/// every line.
fn assert_unmarked_log_replays_alike(spec: &HilSpec, replayed: &Replayed) {
    use protocol::can::candump::{Direction, LogLine};
    let text = std::fs::read_to_string(spec.candump()).unwrap();
    let mut unmarked = String::new();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let (parsed, direction) = LogLine::parse_with_direction(line).unwrap();
        assert_eq!(
            gateway::replay::sent_by_the_master(&parsed.frame),
            direction == Some(Direction::Transmitted),
            "{line}"
        );
        unmarked.push_str(&parsed.format());
        unmarked.push('\n');
    }
    let open = |p: PathBuf| std::io::BufReader::new(std::fs::File::open(p).unwrap());
    let again = gateway::replay::replay(
        &config_of(spec),
        std::io::Cursor::new(unmarked),
        open(spec.gateway_record()),
    )
    .unwrap();
    assert_eq!(again.summary, replayed.summary);
}

fn replay_of(spec: &HilSpec) -> Replayed {
    let open = |p: PathBuf| std::io::BufReader::new(std::fs::File::open(p).unwrap());
    gateway::replay::replay(
        &config_of(spec),
        open(spec.candump()),
        open(spec.gateway_record()),
    )
    .unwrap()
}

#[test]
fn hil_paper_digital_matches_the_direct_chain() {
    matches_the_direct_chain("paper", "paper-digital", "full-size", LawName::Irl, 0.1);
}

/// The lab rig's aggressive LQR is sensitive to the one period of CiA 402
/// CSP's latch, which the ideal direct chain does not have; against the
/// direct chain with the latch the HIL chain is held to 10 percent.
#[test]
fn hil_lab_rig_matches_the_direct_chain() {
    matches_the_direct_chain("rig", "lab-rig", "lab-rig", LawName::Lqr, 0.1);
}

/// The last RPDO targets the gateway wrote to drive 1, from the CAN log.
fn last_drive1_target(spec: &HilSpec) -> i32 {
    let config = config_of(spec);
    let cob = config.can.drive_rpdo_cob(0);
    let mapping = config.can.rpdo_mapping().unwrap();
    let log = std::fs::read_to_string(spec.candump()).unwrap();
    let line = log
        .lines()
        .rev()
        .filter(|l| l.ends_with(" T"))
        .map(|l| protocol::can::candump::LogLine::parse(l).unwrap())
        .find(|l| l.frame.id() == cob)
        .expect("RPDOs in the log");
    let values = mapping.unpack(line.frame.data()).unwrap();
    let at = mapping
        .objects()
        .iter()
        .position(|o| *o == protocol::can::crane::TARGET_POSITION)
        .unwrap();
    values[at] as i32
}

/// The first latched fault of `code` about a node of `role`, by period.
fn first_fault(r: &Replayed, role: Role, code: fn(&FaultCode) -> bool) -> u64 {
    r.events
        .iter()
        .find(|(_, e)| e.active && e.latched && e.node.role == role && code(&e.code))
        .map(|(p, _)| *p)
        .unwrap_or_else(|| panic!("no {role:?} fault in {:?}", r.events))
}

/// From period `from` on, the couple's setpoint ramps to zero no faster
/// than the rate limit allows and no slower: at rest within |u| / rate
/// limit (plus the period the ramp starts in), and there it stays.
fn assert_ramps_to_rest(spec: &HilSpec, r: &Replayed, from: u64) -> u64 {
    let c = config_of(spec);
    let period_s = c.period_ns() as f64 * 1e-9;
    let step = c.gateway.skew_rate_limit_m_s * period_s;
    let sp = &r.setpoints_m[from as usize..];
    for w in sp.windows(2) {
        assert!(
            (w[1] - w[0]).abs() <= step + 1e-9,
            "ramp faster than the rate limit: {w:?}"
        );
        assert!(
            w[1].abs() <= w[0].abs() + 1e-12,
            "moving away from zero: {w:?}"
        );
    }
    let ramp_periods = (sp[0].abs() / step).ceil() as usize + 1;
    let at_rest = sp
        .iter()
        .position(|u| *u == 0.0)
        .unwrap_or_else(|| panic!("never at rest after period {from}: ends at {:?}", sp.last()));
    assert!(
        at_rest <= ramp_periods,
        "at rest {at_rest} periods after {from}, the ramp takes {ramp_periods}"
    );
    assert!(sp[at_rest..].iter().all(|u| *u == 0.0), "left rest again");
    from + at_rest as u64
}

/// Prints a fault's measured times (docs/safety.md collects them): from
/// the SYNC it began at, to the latch, and to rest at zero skew.
fn report_reaction(what: &str, spec: &HilSpec, began: u64, latched: u64, at_rest: u64) {
    let ms = config_of(spec).period_ns() as f64 * 1e-6;
    eprintln!(
        "reaction | {what} | began at SYNC {began} | latched {:.0} ms later | at rest {:.0} ms after it began |",
        latched.saturating_sub(began) as f64 * ms,
        at_rest.saturating_sub(began) as f64 * ms
    );
}

/// The first period without a sample: where a node's silence began.
fn first_gap(r: &Replayed) -> u64 {
    r.samples
        .iter()
        .enumerate()
        .find(|(i, s)| s.seq != *i as u64)
        .map_or(r.samples.len() as u64, |(i, _)| i as u64)
}

/// The periods in which the loss of a node's TPDOs is detectable.
fn loss_periods(spec: &HilSpec) -> u64 {
    let c = config_of(spec);
    (u64::from(c.gateway.node_loss_ms) * 1_000_000).div_ceil(c.period_ns())
}

/// A short run with `inject` on the emulated crane; returns the gateway's
/// summary and the replay of its log (which must be exact).
fn faulted(name: &str, inject: &[&str]) -> (HilSpec, gateway::service::GatewaySummary, Replayed) {
    let spec = spec(name, "ci-short", "full-size", LawName::Lqr, inject);
    let outcome = run_hil(&launcher(), &spec, Duration::from_secs(300)).unwrap();
    let g = outcome.gateway.clone().unwrap();
    let replayed = assert_replay_exact(&spec, &g);
    // The travel is checked where it can fail: lab::hil's run fails on
    // any target the emulated drives took outside their software limits
    // (the trolleys' positions, clamped by the drives and the servo, could
    // not show one).
    (spec, g, replayed)
}

/// The encoder goes silent mid-run: the gateway latches a fault naming it
/// within the loss time, publishes no state without it, refuses commands
/// and ramps the couple to zero skew.
#[test]
fn hil_encoder_silence_latches_a_fault_and_ramps_to_zero() {
    let (spec, g, r) = faulted("silence", &["100:silence encoder"]);
    assert!(
        g.faults
            .iter()
            .any(|f| f.contains("Encoder") && f.contains("EncoderSilent")),
        "{:?}",
        g.faults
    );
    assert!(
        g.edge.samples <= 100,
        "no sample without the encoder: {g:?}"
    );
    assert!(g.frames.incomplete_syncs >= spec.periods - 100, "{g:?}");
    let latched = first_fault(&r, Role::Encoder, |c| *c == FaultCode::EncoderSilent);
    assert!(
        latched <= 100 + loss_periods(&spec) + 1,
        "latched at period {latched}"
    );
    let rest = assert_ramps_to_rest(&spec, &r, latched + 1);
    report_reaction("encoder silent", &spec, first_gap(&r), latched, rest);
    assert_eq!(
        last_drive1_target(&spec),
        config_of(&spec).can.drive_counts(0, 0.0)
    );
}

/// A drive stops talking (heartbeat and TPDOs, as a cut cable): node lost,
/// named, within the loss time; safe stop.
#[test]
fn hil_drive_heartbeat_loss_latches_node_lost() {
    let (spec, g, r) = faulted("drive-lost", &["100:silence drive1"]);
    let latched = first_fault(&r, Role::Drive, |c| *c == FaultCode::NodeLost);
    assert!(
        latched <= 100 + loss_periods(&spec) + 1,
        "latched at period {latched}"
    );
    let node = config_of(&spec).can.drive_node_ids[0];
    assert!(
        r.events
            .iter()
            .any(|(_, e)| e.node.canopen_node_id == Some(node)),
        "the fault names drive node {node}: {:?}",
        r.events
    );
    let rest = assert_ramps_to_rest(&spec, &r, latched + 1);
    report_reaction(
        "drive heartbeat and TPDOs lost",
        &spec,
        first_gap(&r),
        latched,
        rest,
    );
    assert!(g.edge.samples <= 101, "{g:?}");
}

/// A drive trips (EMCY 0x5000, CiA 402 Fault): latched at once, commands
/// refused, the other drive ramped to zero. The faulted drive stays where
/// it tripped although every RPDO after carries "enable operation": it
/// needs the fault reset the gateway does not send without an operator
/// (the emulated drives are strict), and the run ends with it in Fault.
#[test]
fn hil_drive_fault_latches_and_the_tripped_drive_stays_still() {
    let spec = spec(
        "drive-fault",
        "ci-short",
        "full-size",
        LawName::Lqr,
        &["100:fault drive2"],
    );
    let outcome = run_hil(&launcher(), &spec, Duration::from_secs(300)).unwrap();
    let g = outcome.gateway.clone().unwrap();
    let r = assert_replay_exact(&spec, &g);
    let latched = first_fault(&r, Role::Drive, |c| {
        matches!(
            c,
            FaultCode::Emergency {
                error_code: 0x5000,
                ..
            }
        )
    });
    assert!(latched <= 101, "EMCY latched at period {latched}");
    first_fault(&r, Role::Drive, |c| *c == FaultCode::DriveFault);
    assert!(
        g.edge.commands_rejected > 0,
        "commands refused while latched: {g:?}"
    );
    let rest = assert_ramps_to_rest(&spec, &r, latched + 1);
    report_reaction("drive fault (EMCY)", &spec, 100, latched, rest);
    let after: Vec<f64> = r
        .samples
        .iter()
        .filter(|s| s.seq > latched + 1)
        .map(|s| s.skew_position_2_m)
        .collect();
    assert!(after.len() > 100, "samples go on with the drive in Fault");
    assert!(
        after.iter().all(|x| *x == after[0]),
        "the tripped drive moved: {:?}",
        (after.first(), after.last())
    );
    assert_eq!(outcome.emulated_crane.drive_states[1], "Fault");
    assert_eq!(outcome.emulated_crane.drive_states[0], "OperationEnabled");
}

/// Malformed frames (wrong lengths on the TPDOs, an empty heartbeat, a
/// remote frame, a 29-bit id) and a bus error: each counted, none taken
/// for data, no fault latched for a glitch shorter than the loss time.
#[test]
fn hil_malformed_frames_and_bus_errors_are_counted_not_used() {
    let (_, g, r) = faulted("malformed", &["100:malformed", "150:bus-error"]);
    assert!(g.frames.invalid >= 3, "{:?}", g.frames);
    assert!(g.frames.unknown >= 1, "{:?}", g.frames);
    assert!(g.frames.bus_errors >= 1, "{:?}", g.frames);
    assert!(g.faults.is_empty(), "{:?}", g.faults);
    assert!(r.events.iter().all(|(_, e)| !e.latched), "{:?}", r.events);
}

/// A flood of highest-priority frames holds the bus: every one of them
/// counted, none taken for data. A short one (100 frames, about 25 ms of
/// bus) is ridden through: TPDOs late, no node lost. A long one (1000
/// frames, about 250 ms, past the drives' 100 ms RPDO timeout) starves the
/// SYNC-driven traffic: the drives trip, safe stop, never a made-up sample.
#[test]
fn hil_a_flood_of_high_priority_frames_is_met_safely() {
    let (_, g, _) = faulted("flood-short", &["100:flood 100"]);
    assert!(
        g.frames.unknown >= 100,
        "every flood frame counted: {:?}",
        g.frames
    );
    assert!(g.faults.is_empty(), "{:?}", g.faults);
    let (spec, g, r) = faulted("flood-long", &["100:flood 1000"]);
    assert!(
        g.frames.unknown >= 1000,
        "every flood frame counted: {:?}",
        g.frames
    );
    // In lockstep the flood spans few SYNCs (each waits out its collection
    // window), so it is the drives' own RPDO timeout that trips first; in
    // real time the nodes' loss would. Either is a latched drive fault.
    let latched = first_fault(&r, Role::Drive, |_| true);
    assert!(
        latched <= 100 + loss_periods(&spec) + 1,
        "latched at {latched}"
    );
    let rest = assert_ramps_to_rest(&spec, &r, latched + 1);
    report_reaction(
        "flood of 1000 frames (250 ms of bus)",
        &spec,
        100,
        latched,
        rest,
    );
}

fn realtime_spec(name: &str) -> HilSpec {
    HilSpec {
        realtime: true,
        can_interface: None,
        ..spec(name, "ci-short", "full-size", LawName::Lqr, &[])
    }
}

/// Real time: the controller is killed mid-run. The gateway's watchdog
/// trips within k periods of the last accepted command and ramps the
/// couple to zero; the gateway runs on and ends cleanly, its log and
/// record complete (the replay is exact).
#[test]
fn hil_controller_killed_trips_the_watchdog() {
    let spec = realtime_spec("controller-killed");
    let outcome = run_hil_with(&launcher(), &spec, Duration::from_secs(300), |running| {
        std::thread::sleep(Duration::from_secs(3));
        running.check_running()?;
        running.kill(HilService::Controller);
        Ok(())
    })
    .unwrap();
    let g = outcome.gateway.clone().unwrap();
    let r = assert_replay_exact(&spec, &g);
    let k = u64::from(config_of(&spec).gateway.watchdog_periods);
    // The last accepted command, from the record, and the trip after it.
    let (_, commands) = lab::distributed::read_record(&spec.gateway_record()).unwrap();
    let last = commands
        .last()
        .expect("commands before the kill")
        .answers_state_seq;
    let trip = r
        .events
        .iter()
        .filter(|(p, e)| *p > last && e.code == FaultCode::CommandTimeout)
        .map(|(p, _)| *p)
        .next()
        .expect("the watchdog trips after the kill");
    assert!(
        trip <= last + k + 1,
        "last command answers {last}, trip at {trip}"
    );
    let rest = assert_ramps_to_rest(&spec, &r, trip);
    report_reaction("controller killed (watchdog)", &spec, last, trip, rest);
    assert!(
        g.faults.iter().all(|f| f.contains("CommandTimeout")),
        "{:?}",
        g.faults
    );
}

/// Real time: the gateway is killed mid-run. The drives fault by
/// themselves (their consumer heartbeat of the gateway, and their RPDO
/// timeout) within their configured time; the gateway's CAN log holds
/// whole lines up to its death and its run record every period but the
/// last, and both replay exactly.
#[test]
fn hil_gateway_killed_the_drives_fault_by_themselves() {
    let spec = realtime_spec("gateway-killed");
    let outcome = run_hil_with(&launcher(), &spec, Duration::from_secs(300), |running| {
        std::thread::sleep(Duration::from_secs(3));
        running.check_running()?;
        running.kill(HilService::Gateway);
        Ok(())
    })
    .unwrap();
    let crane = &outcome.emulated_crane;
    assert!(crane.master_left, "{crane:?}");
    assert_eq!(crane.drive_states, ["Fault", "Fault"], "{crane:?}");
    let config = config_of(&spec);
    // On the bus's own log: the gateway's last frame, then each drive's
    // EMCY within its consumer heartbeat time (plus one poll).
    let lines: Vec<protocol::can::candump::LogLine> = std::fs::read_to_string(spec.bus_log())
        .unwrap()
        .lines()
        .map(|l| protocol::can::candump::LogLine::parse(l).unwrap())
        .collect();
    let own = [
        protocol::can::canopen::SYNC_COB,
        0x700 + u32::from(config.gateway.node_id),
        config.can.drive_rpdo_cob(0),
        config.can.drive_rpdo_cob(1),
    ];
    let last = lines
        .iter()
        .filter(|l| own.contains(&l.frame.id()))
        .map(|l| l.time_ns())
        .max()
        .unwrap();
    let allowed = u64::from(
        config
            .gateway
            .drive_consumer_heartbeat_ms
            .max(config.gateway.drive_rpdo_timeout_ms),
    ) * 1_000_000
        + 20_000_000;
    for node in config.can.drive_node_ids {
        let emcy = lines
            .iter()
            .find(|l| l.frame.id() == 0x80 + u32::from(node) && l.time_ns() > last)
            .unwrap_or_else(|| panic!("no EMCY from drive {node} after the gateway died"));
        let after = emcy.time_ns() - last;
        assert!(
            after <= allowed,
            "drive {node} faulted {} ms after the gateway's last frame",
            after / 1_000_000
        );
    }
    // Whole lines only, and a replay of what the gateway kept.
    let log = std::fs::read_to_string(spec.candump()).unwrap();
    assert!(
        log.ends_with('\n'),
        "the killed gateway's log ends in a whole line"
    );
    let r = replay_of(&spec);
    assert!(r.summary.samples > 100, "{:?}", r.summary);
    assert_eq!(
        r.summary.differing + r.summary.rpdo_mismatches + r.summary.commands_refused,
        0,
        "{:?}",
        r.summary
    );
    assert!(r.summary.missing <= 1, "{:?}", r.summary);
    // Killed between a period's RPDOs and its SYNC, the gateway leaves the
    // next period's first RPDO as the log's last line (a clean-clone CI run
    // once counted it a mismatch): it belongs to no period.
    let last_time = log
        .lines()
        .last()
        .and_then(|l| l.split(')').next())
        .unwrap()
        .to_owned();
    let cob = config_of(&spec).can.drive_rpdo_cob(0);
    let cut = format!("{log}{last_time}) can0 {cob:03X}#0F00FFFF0000 T\n");
    let again = gateway::replay::replay(
        &config_of(&spec),
        std::io::Cursor::new(cut),
        std::io::BufReader::new(std::fs::File::open(spec.gateway_record()).unwrap()),
    )
    .unwrap();
    assert_eq!(
        (
            again.summary.unsynced_tail_rpdos,
            again.summary.rpdo_mismatches
        ),
        (r.summary.unsynced_tail_rpdos + 1, r.summary.rpdo_mismatches),
        "{:?}",
        again.summary
    );
}

/// `rtg-ctl` (as `rtg-demo ctl`) against the running chain.
fn ctl(args: &[&str]) -> Result<String, String> {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rtg-testbed"))
        .arg("ctl")
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .map_err(|e| e.to_string())?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).into_owned())
    }
}

/// `rtg-ctl status` once it shows `text` (within 30 s).
fn status_showing(
    running: &mut lab::hil::HilRunning<'_>,
    zenoh: &[&str],
    text: &str,
) -> anyhow::Result<String> {
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        running.check_running()?;
        let status = ctl(&[&["status"][..], zenoh].concat()).map_err(anyhow::Error::msg)?;
        if status.contains(text) {
            return Ok(status);
        }
        anyhow::ensure!(
            std::time::Instant::now() < deadline,
            "status never showed {text:?}: {status}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A drive trips; nothing re-enables by itself; `rtg-ctl status` names the
/// fault, `rtg-ctl ack` clears it and the drive is brought back (fault
/// reset, shutdown, switch on, enable) and the loop resumes; `rtg-ctl
/// disable` ramps to zero and switches the drives off, `rtg-ctl enable`
/// brings them back. The replay, operator commands included, is exact.
#[test]
fn hil_operator_acknowledge_disable_and_enable_through_rtg_ctl() {
    let spec = spec(
        "operator",
        "paper-digital",
        "full-size",
        LawName::Lqr,
        &["100:fault drive2"],
    );
    let mut seen = Vec::new();
    let outcome = run_hil_with(&launcher(), &spec, Duration::from_secs(300), |running| {
        let crane = running.crane.to_string();
        let endpoint = running.endpoint.clone();
        let zenoh = ["--crane", &crane, "--connect", &endpoint];
        seen.push(status_showing(running, &zenoh, "FAULT Drive node 3")?);
        for verb in ["ack", "disable", "enable"] {
            let out = ctl(&[&[verb][..], &zenoh].concat()).map_err(anyhow::Error::msg)?;
            seen.push(out);
        }
        Ok(())
    })
    .unwrap();
    let g = outcome.gateway.clone().unwrap();
    assert_eq!(g.acknowledges, 1, "{g:?}");
    assert!(
        seen[1].contains("no fault latched"),
        "after ack: {}",
        seen[1]
    );
    assert!(seen[2].contains("disabled"), "after disable: {}", seen[2]);
    assert!(!seen[3].contains("disabled"), "after enable: {}", seen[3]);
    let r = assert_replay_exact(&spec, &g);
    assert_eq!(r.summary.operator_commands, 3, "{:?}", r.summary);
    // The fault was cleared, and the loop ran again after the enable: the
    // run ends with both drives enabled and commands accepted at the end.
    let cleared = r
        .events
        .iter()
        .find(|(_, e)| !e.active && e.node.canopen_node_id == Some(3))
        .map(|(p, _)| *p)
        .expect("the fault is cleared");
    let last = r.samples.last().unwrap();
    assert!(
        !last.status.contains(protocol::StatusBits::FAULT_LATCHED),
        "{last:?}; events {:?}; ctl said {seen:?}",
        r.events
    );
    assert!(last.seq > cleared + 100, "{last:?}");
    assert_eq!(
        outcome.emulated_crane.drive_states,
        ["OperationEnabled", "OperationEnabled"]
    );
    let (_, commands) = lab::distributed::read_record(&spec.gateway_record()).unwrap();
    assert_eq!(
        commands.last().unwrap().answers_state_seq,
        spec.periods,
        "the last sample's command was accepted"
    );
}

/// A drive reboots mid-run (a power glitch: boot-up, pre-operational, its
/// defaults): the gateway latches it as a reboot naming the node; `rtg-ctl
/// ack` has the gateway configure and start that drive again (its SDO
/// configuration, NMT start) and re-enable it toward where it stands, and
/// the loop resumes without restarting the gateway. The replay of the CAN
/// log, the reconfiguration in the middle of it, is exact.
#[test]
fn hil_a_rebooted_drive_is_latched_and_recovered_by_an_acknowledge() {
    let spec = spec(
        "reboot",
        "paper-digital",
        "full-size",
        LawName::Lqr,
        &["100:reboot drive2"],
    );
    let mut seen = Vec::new();
    let outcome = run_hil_with(&launcher(), &spec, Duration::from_secs(300), |running| {
        let crane = running.crane.to_string();
        let endpoint = running.endpoint.clone();
        let zenoh = ["--crane", &crane, "--connect", &endpoint];
        seen.push(status_showing(running, &zenoh, "NodeRebooted")?);
        let out = ctl(&[&["ack"][..], &zenoh].concat()).map_err(anyhow::Error::msg)?;
        seen.push(out);
        Ok(())
    })
    .unwrap();
    assert!(
        seen[0].contains("FAULT Drive node 3: NodeRebooted"),
        "{}",
        seen[0]
    );
    assert!(
        seen[1].contains("AcknowledgeFault delivered")
            && seen[1].contains("node   3 Drive    ok    OperationEnabled"),
        "after ack: {}",
        seen[1]
    );
    let g = outcome.gateway.clone().unwrap();
    let r = assert_replay_exact(&spec, &g);
    let latched = r
        .events
        .iter()
        .find(|(_, e)| e.active && e.code == protocol::FaultCode::NodeRebooted)
        .map(|(p, _)| *p)
        .expect("the reboot is latched");
    assert_eq!(
        latched, 99,
        "latched in the period of the boot-up (SYNC 100)"
    );
    assert_eq!(
        outcome.emulated_crane.drive_states,
        ["OperationEnabled", "OperationEnabled"]
    );
    let (_, commands) = lab::distributed::read_record(&spec.gateway_record()).unwrap();
    assert_eq!(
        commands.last().unwrap().answers_state_seq,
        spec.periods,
        "the loop resumed: the last sample's command was accepted"
    );
}

/// A gateway dies and the drives fault by themselves; a new gateway finds
/// a drive in Fault at its bring-up and does not reset it on its own: it
/// waits, says so in its status, and after `rtg-ctl ack` resets the drives
/// on their way to Operation enabled and runs.
#[test]
fn hil_a_restarted_gateway_waits_for_an_acknowledge_before_resetting_a_faulted_drive() {
    use lab::distributed::Children;
    use std::process::{Command, Stdio};
    let spec = realtime_spec("restart");
    std::fs::create_dir_all(&spec.work_dir).unwrap();
    let demo = env!("CARGO_BIN_EXE_rtg-testbed");
    let mut children = Children::default();
    let crane = Command::new(demo)
        .args([
            "plant-sim",
            "serve-can",
            "--listen",
            "127.0.0.1:0",
            "--scenario",
        ])
        .arg(&spec.scenario)
        .arg("--can-config")
        .arg(&spec.can_config)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let crane = children.push("serve-can", crane);
    let url = children
        .wait_for_stderr_line(crane, "emulated crane on ", Duration::from_secs(20))
        .unwrap();
    let gateway = |name: &str, periods: &str| {
        let endpoint = format!("unixsock-stream/{}", spec.work_dir.join(name).display());
        let child = Command::new(demo)
            .args(["gateway", "run", "--bus", &url, "--periods", periods])
            .arg("--config")
            .arg(&spec.can_config)
            .args(["--listen", &endpoint])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        (child, endpoint)
    };
    let (first, endpoint) = gateway("first.sock", "100000");
    let first = children.push("first gateway", first);
    let crane_id = config_of(&spec).gateway.crane.to_string();
    let zenoh = |endpoint: &str| -> Vec<String> {
        ["--crane", &crane_id, "--connect", endpoint]
            .map(str::to_owned)
            .to_vec()
    };
    let ask = |verb: &str, endpoint: &str| {
        let mut args = vec![verb.to_owned()];
        args.extend(zenoh(endpoint));
        ctl(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    // Running: the drives enabled.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while !ask("status", &endpoint).is_ok_and(|s| s.contains("Running")) {
        children.check_running().unwrap();
        assert!(
            std::time::Instant::now() < deadline,
            "the first gateway never ran"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    children.kill(first);
    // The drives' consumer heartbeat (100 ms) faults them.
    std::thread::sleep(Duration::from_millis(500));
    let (second, endpoint) = gateway("second.sock", "200");
    let second = children.push("second gateway", second);
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let waiting = loop {
        children.check_running().unwrap();
        if let Ok(s) = ask("status", &endpoint) {
            if s.contains("FAULT Drive") {
                break s;
            }
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the second gateway shows no fault"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(waiting.contains("SafeStop"), "{waiting}");
    // Waiting means waiting: it does not go on by itself.
    std::thread::sleep(Duration::from_millis(500));
    assert!(ask("status", &endpoint).unwrap().contains("FAULT Drive"));
    ask("ack", &endpoint).unwrap();
    let out = children
        .wait_output(second, Duration::from_secs(60))
        .unwrap();
    let summary: gateway::service::GatewaySummary = serde_json::from_str(out.trim()).unwrap();
    // Real time on a shared machine: a late TPDO may cost a sample.
    assert!(summary.edge.samples >= 150, "{summary:?}");
    assert!(
        summary.faults.iter().all(|f| f.contains("CommandTimeout")),
        "{summary:?}"
    );
    let _ = std::fs::remove_dir_all(&spec.work_dir);
}

/// The network at the gateway's Zenoh edge for the impaired HIL runs: a
/// few ms of delay and jitter at a 10 ms period (so answers arrive one or
/// two SYNCs late), random and burst loss, duplicates and reordering (the
/// gate refuses the commands overtaken).
const GATEWAY_IMPAIRMENT: &str = "
[impairment]
seed = 11
delay_ms = 2.0
jitter_ms = 6.0
loss = 0.03
burst_enter = 0.01
burst_exit = 0.3
burst_loss = 0.7
duplicate = 0.03
reorder = 0.03
reorder_ms = 8.0
";

/// `spec` with `impairment` appended to a copy of its crane file.
fn impaired(mut spec: HilSpec, impairment: &str) -> HilSpec {
    std::fs::create_dir_all(&spec.work_dir).unwrap();
    let file = spec.work_dir.join("crane-impaired.toml");
    let text = std::fs::read_to_string(&spec.can_config).unwrap() + impairment;
    std::fs::write(&file, text).unwrap();
    spec.can_config = file;
    spec
}

/// `[impairment]` in the gateway's own crane file, in lockstep: the run
/// repeats exactly (the links run on the SYNC count), the replay
/// reproduces it from the record (which keeps every sample the cycle took
/// and every command its gate judged, when it judged it), every state and
/// command is accounted for by the links' report, the gateway's counts
/// agree with it, and no trolley passes its limit.
#[test]
fn hil_an_impaired_network_at_the_gateway_repeats_exactly_and_accounts_for_every_message() {
    let run = |name: &str| {
        let spec = impaired(
            spec(name, "lab-rig", "lab-rig", LawName::Irl, &[]),
            GATEWAY_IMPAIRMENT,
        );
        let outcome = run_hil(&launcher(), &spec, Duration::from_secs(300)).unwrap();
        let g = outcome.gateway.clone().unwrap();
        (spec, g)
    };
    let (spec, g) = run("impaired-a");
    let (spec_b, g_b) = run("impaired-b");
    let r = g
        .edge
        .impairment
        .clone()
        .expect("the gateway reports its links");
    eprintln!("gateway's links: {r:?}; edge: {:?}", g.edge);

    // Every sample the cycle took went into the state link; each copy is
    // lost, delivered or still in flight; each delivered one was answered
    // or not (stale, or its answer missed the deadline).
    let taken = spec.periods + 1;
    let s = r.states;
    assert_eq!(s.sent, taken, "{r:?}");
    let in_flight_states = s.sent + s.duplicated - s.lost_random - s.lost_burst - s.delivered;
    assert!(in_flight_states <= 2, "{r:?}");
    assert_eq!(r.answered + r.unanswered, s.delivered, "{r:?}");
    assert_eq!(
        g.edge.samples, s.delivered,
        "a copy is published per delivery"
    );
    // Every command that crossed Zenoh entered the command link; each
    // delivered one was judged by the gate, counted by reason.
    let c = r.commands;
    assert_eq!(c.sent, r.answered, "no stray commands in this run: {r:?}");
    let in_flight_commands = c.sent + c.duplicated - c.lost_random - c.lost_burst - c.delivered;
    assert!(in_flight_commands <= 2, "{r:?}");
    let rejected: u64 = r.rejected.values().sum();
    assert_eq!(c.delivered, r.accepted + rejected, "{r:?}");
    assert_eq!(g.edge.commands_accepted, r.accepted);
    assert_eq!(g.edge.commands_rejected, rejected);
    assert_eq!(g.edge.commands_rejected_by_reason, r.rejected);
    // The impairment acted, in every way configured.
    assert!(s.lost_random > 0 && s.lost_burst > 0 && c.lost_random + c.lost_burst > 0);
    assert!(
        s.duplicated > 0 && s.reordered > 0 && r.unanswered > 0,
        "{r:?}"
    );
    assert!(
        r.rejected.get("out_of_order").copied().unwrap_or(0) > 0,
        "{r:?}"
    );
    // The bursts are longer than the watchdog's k periods: the gateway's
    // own safety stopped the trolleys (and the next command resumed).
    assert!(g.edge.watchdog_trips > 0, "{g:?}");
    assert!(g.edge.deterministic, "no deadline missed: {g:?}");

    // The same links, the same run.
    assert_eq!(g_b.edge.impairment.as_ref(), Some(&r));
    let samples = |spec: &HilSpec| {
        let (states, commands) = lab::distributed::read_record(&spec.gateway_record()).unwrap();
        let states: Vec<_> = states
            .into_iter()
            .map(|s| protocol::StateSample {
                publish_unix_ns: 0,
                ..s
            })
            .collect();
        let commands: Vec<_> = commands
            .into_iter()
            .map(|c| (c.answers_state_seq, c.skew_displacement_m))
            .collect();
        (states, commands)
    };
    assert_eq!(samples(&spec), samples(&spec_b), "the run repeats exactly");
    assert_eq!(
        samples(&spec).0.len() as u64,
        taken,
        "every sample taken is recorded"
    );

    assert_replay_exact(&spec, &g);
    // The travel is checked where it can fail: lab::hil's run fails on
    // any target the emulated drives took outside their software limits
    // (the trolleys' positions, clamped by the drives and the servo, could
    // not show one).
    for spec in [spec, spec_b] {
        let _ = std::fs::remove_dir_all(&spec.work_dir);
    }
}

/// `[impairment]` at the gateway in real time: the links run on the wall
/// clock, states and commands delivered at their due instants. What the
/// network does is not repeatable here, but the accounting is: every
/// sample taken is recorded and reproduced by the replay, every command
/// that crossed Zenoh is lost, judged by the gate (by reason) or in flight.
#[test]
fn hil_an_impaired_network_at_the_gateway_in_real_time_accounts_for_every_message() {
    let spec = impaired(
        realtime_spec("impaired-realtime"),
        "\n[impairment]\nseed = 4\ndelay_ms = 1.0\njitter_ms = 3.0\nloss = 0.05\nduplicate = 0.02\n",
    );
    let outcome = run_hil(&launcher(), &spec, Duration::from_secs(300)).unwrap();
    let g = outcome.gateway.clone().unwrap();
    let r = g
        .edge
        .impairment
        .clone()
        .expect("the gateway reports its links");
    eprintln!("gateway's links in real time: {r:?}");
    let (states, _) = lab::distributed::read_record(&spec.gateway_record()).unwrap();
    assert_eq!(r.states.sent, states.len() as u64, "{r:?}");
    assert!(r.states.sent >= spec.periods - 1, "{r:?}");
    assert_eq!(g.edge.samples, r.states.delivered);
    let c = r.commands;
    let in_flight = c.sent + c.duplicated - c.lost_random - c.lost_burst - c.delivered;
    assert!(in_flight <= 2, "{r:?}");
    let rejected: u64 = r.rejected.values().sum();
    assert_eq!(c.delivered, r.accepted + rejected, "{r:?}");
    assert_eq!(g.edge.commands_accepted, r.accepted);
    assert!(r.states.lost_random > 0 && c.lost_random > 0, "{r:?}");
    assert!(r.accepted > spec.periods / 2, "the loop ran: {r:?}");
    assert_replay_exact(&spec, &g);
    // The travel is checked where it can fail: lab::hil's run fails on
    // any target the emulated drives took outside their software limits
    // (the trolleys' positions, clamped by the drives and the servo, could
    // not show one).
    let _ = std::fs::remove_dir_all(&spec.work_dir);
}

/// `rtg-ctl test ARGS`, again while the gateway refuses it as not at rest
/// (for a minute at most): its output.
fn test_when_at_rest(
    running: &mut lab::hil::HilRunning<'_>,
    args: &[&str],
    zenoh: &[&str],
) -> anyhow::Result<String> {
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    loop {
        running.check_running()?;
        match ctl(&[args, zenoh].concat()) {
            Ok(out) => return Ok(out),
            Err(e) if e.contains("not at rest") && std::time::Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => anyhow::bail!("rtg-ctl {}: {e}", args.join(" ")),
        }
    }
}

/// Issue 31, items 3 and 4, on the HIL chain: a 20 ft container on 10 m
/// ropes (the physical model; its parameters only this test knows) at
/// rest under the controller. `rtg-ctl test` has the gateway excite the
/// couple itself with a PRBS, refusing the controller's commands, then
/// record the free decay; the identification, told nothing but the
/// gateway's own run record, recovers the crane, and the replay of the
/// CAN log with the test in it is exact.
#[test]
fn hil_a_twist_test_through_rtg_ctl_is_identified_from_the_gateways_record() {
    const G: f64 = 9.81;
    let (mass, a, b, l, k_c) = (24_000.0, 6.058, 2.438, 10.0, 500.0);
    let text = std::fs::read_to_string(root().join("scenarios/paper-physical.toml"))
        .unwrap()
        .replacen("mass_kg = 40000.0", &format!("mass_kg = {mass}"), 1)
        .replacen(
            "container_length_m = 12.0",
            &format!("container_length_m = {a}"),
            1,
        )
        .replacen(
            "air_damping_coefficient = 0.01",
            &format!("air_damping_coefficient = {k_c}"),
            1,
        )
        .replace(
            "kind = \"paper-hoist-hold-lower\"",
            &format!("kind = \"constant\"\nrope_length_m = {l}"),
        )
        .replace("duration_s = 45.0", "duration_s = 50.0")
        .replace("initial_twist_deg = 2.5", "initial_twist_deg = 0.0");
    let mut spec = spec(
        "twist-test",
        "paper-physical",
        "full-size",
        LawName::Lqr,
        &[],
    );
    std::fs::create_dir_all(&spec.work_dir).unwrap();
    spec.scenario = spec.work_dir.join("twenty-foot.toml");
    std::fs::write(&spec.scenario, &text).unwrap();
    spec.periods = Scenario::load(&spec.scenario, &[])
        .unwrap()
        .plant
        .sample_count();
    let mut said = Vec::new();
    let outcome = run_hil_with(&launcher(), &spec, Duration::from_secs(300), |running| {
        let crane = running.crane.to_string();
        let endpoint = running.endpoint.clone();
        let zenoh = ["--crane", &crane, "--connect", &endpoint];
        status_showing(running, &zenoh, "Running")?;
        // Too large for the crane: refused by name, nothing moved.
        let too_large = ["test", "--signal", "step", "--amplitude-mm", "150"];
        let refused = ctl(&[&too_large[..], &zenoh].concat());
        said.push(refused.clone().unwrap_err());
        let test = [
            "test",
            "--signal",
            "prbs",
            "--amplitude-mm",
            "10",
            "--hold-ms",
            "600",
            "--excite-s",
            "30",
            "--observe-s",
            "10",
            "--bound-deg",
            "3",
            "--wait",
            "--timeout-s",
            "60",
        ];
        said.push(test_when_at_rest(running, &test, &zenoh)?);
        Ok(())
    })
    .unwrap();
    assert!(
        said[0].contains("more than 25 % of the travel"),
        "{}",
        said[0]
    );
    assert!(said[1].contains("twist test done"), "{}", said[1]);
    let g = outcome.gateway.clone().unwrap();
    eprintln!(
        "{} samples in {:.1} s; the controller's commands refused {:?}",
        g.edge.samples, g.edge.loop_wall_s, g.edge.commands_rejected_by_reason
    );
    let refused = g.edge.commands_rejected_by_reason.get("testing").copied();
    assert!(
        refused.unwrap_or(0) >= 3_900,
        "the controller's commands refused during the test: {:?}",
        g.edge.commands_rejected_by_reason
    );
    let r = assert_replay_exact(&spec, &g);
    // Nothing latched: the test ran through the gate like any command.
    assert!(r.events.is_empty(), "{:?}", r.events);
    assert!(r.summary.operator_commands >= 2, "{:?}", r.summary);

    let (trace, test) = commission::record::trace_of_test(&spec.gateway_record())
        .unwrap()
        .expect("the record holds the test");
    assert_eq!(test.excite_ms, 30_000);
    assert_eq!(trace.twist_angle_rad.len(), 4_001);
    let found = commission::identify(&trace, &commission::Options::default()).unwrap();
    let inertia = mass * (a * a + b * b) / 12.0;
    let truth = [
        (
            "stiffness",
            found.stiffness_s2.value,
            3.0 * G / l + 0.01 / inertia,
        ),
        (
            "b(l)",
            found.authority.value,
            6.0 * G * a / (l * (a * a + b * b)),
        ),
    ];
    eprintln!("identified from the gateway's record: {found:?}");
    for (what, value, true_value) in truth {
        let err = (value - true_value).abs() / true_value * 100.0;
        assert!(
            err < 2.0,
            "{what}: {value} against {true_value} ({err:.2} %)"
        );
    }
    assert_eq!(
        found.stiffness_model,
        commission::identify::StiffnessModel::GravityAtCorners
    );
    assert!(found.validation_fit_percent > 90.0, "{found:?}");
    // The same test checks the wiring: as shipped, the couple's authority
    // is the container's own (ropes at its corners).
    let recorded = commission::record::test_of_record(&spec.gateway_record())
        .unwrap()
        .unwrap();
    let checked = commission::check::check(
        (&recorded.trace, test.amplitude_m(), &recorded.at_rest),
        &config_of(&spec).can,
        &commission::check::Measured {
            container_length_m: a,
            container_width_m: b,
            moved_mm: None,
            from_centre_mm: None,
            twist_at_rest_deg: Some(0.0),
        },
    )
    .unwrap();
    assert!(checked.ok(), "{checked:?}");
    let _ = std::fs::remove_dir_all(&spec.work_dir);

    // Items 5 and 6: the design from what was measured, then a release
    // on the crane with the designed configuration (a step of 80 mm held
    // 4 s, then the controller's closed loop), against its prediction.
    let base: toml::Table = toml::from_str(&text).unwrap();
    let band = 0.1;
    let designed = commission::design::design(
        std::slice::from_ref(&found),
        &base,
        commission::design::Preset::Standard,
        band,
        Some(1.0),
    )
    .unwrap();
    let mut controller_file = toml::Table::new();
    controller_file.insert("controller".into(), designed.controller.clone().into());
    let cut = text.find("\n[controller]\n").unwrap();
    let released = format!(
        "{}\n{}\n[evaluation]\nsettle_band_deg = {band}\n",
        &text[..cut].replace("duration_s = 50.0", "duration_s = 32.0"),
        toml::to_string(&controller_file).unwrap()
    );
    let mut spec = self::spec("release", "paper-physical", "full-size", LawName::Lqr, &[]);
    std::fs::create_dir_all(&spec.work_dir).unwrap();
    spec.scenario = spec.work_dir.join("designed.toml");
    std::fs::write(&spec.scenario, &released).unwrap();
    spec.periods = Scenario::load(&spec.scenario, &[])
        .unwrap()
        .plant
        .sample_count();
    run_hil_with(&launcher(), &spec, Duration::from_secs(300), |running| {
        let crane = running.crane.to_string();
        let endpoint = running.endpoint.clone();
        let zenoh = ["--crane", &crane, "--connect", &endpoint];
        status_showing(running, &zenoh, "Running")?;
        let release = [
            "test",
            "--signal",
            "step",
            "--amplitude-mm",
            "100",
            "--excite-s",
            "4",
            "--observe-s",
            "20",
            "--bound-deg",
            "4",
            "--release",
            "--wait",
            "--timeout-s",
            "60",
        ];
        test_when_at_rest(running, &release, &zenoh).map(drop)
    })
    .unwrap();
    let (trace, test) = commission::record::trace_of_test(&spec.gateway_record())
        .unwrap()
        .unwrap();
    let mut config = controller::ControllerConfig::from_table(&controller_file).unwrap();
    config.law = LawName::Lqr;
    let verified = commission::verify::verify(
        &trace,
        &test,
        &found,
        &config,
        band,
        (Some(1.0), Some(30.0)),
    )
    .unwrap();
    eprintln!("{}", serde_json::to_string_pretty(&verified).unwrap());
    if let Ok(path) = std::env::var("RTG_RELEASE_FIGURE") {
        commission::figure::draw_verification(std::path::Path::new(&path), &verified).unwrap();
    }
    assert!(verified.accepted, "{}", verified.verdict);
    assert!(verified.twist_at_release_deg.abs() > 0.5, "{verified:?}");
    let _ = std::fs::remove_dir_all(&spec.work_dir);
}
