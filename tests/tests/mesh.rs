//! The two-level deployment (`rtg-router make-site --crane-routers`)
//! across network namespaces made by the test (tests/src/mesh.rs): each
//! crane's PC a namespace with its own router and its loop (plant-sim
//! standing in for the gateway, and the controller) on that router's Unix
//! socket; the site's router in a namespace of its own, linked to each
//! crane's router over TLS on a veth pair; the test's sessions remote
//! consoles on the site router. Real processes, the shipped templates.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lab::distributed::{read_record, Children};
use net::zenoh::Wait;
use net::ZenohArgs;
use protocol::{ActuatorCommand, CraneId, StateSample};
use router::site::{make_site, CraneRouters, Site, SiteLink, SiteSpec};
use rtg_tests::mesh::{Mesh, SITE_ADDRESS};

fn demo() -> &'static Path {
    Path::new(env!("CARGO_BIN_EXE_rtg-testbed"))
}

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// One mesh at a time: each routes the site's address from the test's own
/// namespace.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// The monitoring rate of the site link, Hz.
const MONITOR_HZ: f64 = 10.0;

/// When each crane's state samples reached a remote console.
#[derive(Default)]
struct Seen(Mutex<Vec<(CraneId, u64, Instant)>>);

impl Seen {
    fn of(&self, crane: CraneId) -> Vec<(u64, Instant)> {
        let seen = self.0.lock().unwrap();
        seen.iter()
            .filter(|(c, _, _)| *c == crane)
            .map(|(_, seq, at)| (*seq, *at))
            .collect()
    }

    /// Waits until a sample of `crane` arrives after `after`.
    fn wait_after(&self, crane: CraneId, after: Instant, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if self.of(crane).iter().any(|(_, at)| *at > after) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        false
    }
}

/// A remote console on the site router with a site user's credentials,
/// noting every state sample it receives.
fn console(site: &Site, user: &str, seen: &Arc<Seen>) -> (net::zenoh::Session, impl Drop) {
    watcher(&site.client_config(user), "rtg/*/state", seen)
}

/// A session from `config` noting every message of a stream on `key` it
/// receives (its crane and seq).
fn watcher(config: &Path, key: &str, seen: &Arc<Seen>) -> (net::zenoh::Session, impl Drop) {
    let session = net::open(&ZenohArgs {
        config: Some(config.to_owned()),
        ..Default::default()
    })
    .expect("a watcher connects to its router");
    let seen = seen.clone();
    let subscriber = session
        .declare_subscriber(key.to_owned())
        .callback(move |sample| {
            let message = protocol::Message::decode_any(&sample.payload().to_bytes());
            if let Some(seq) = message.as_ref().ok().and_then(monitor::channel::stream_seq) {
                let crane = message.as_ref().map(|m| m.crane_id()).unwrap_or_default();
                seen.0.lock().unwrap().push((crane, seq, Instant::now()));
            }
        })
        .wait()
        .expect("subscribing");
    (session, subscriber)
}

/// The setpoint that marks a forged command.
const FORGED_M: f64 = 0.123_456;

/// A well-formed command for `crane` that no controller sent.
fn forged(crane: CraneId, seq: u64) -> ActuatorCommand {
    ActuatorCommand {
        crane_id: crane,
        seq,
        answers_state_seq: seq,
        state_receive_unix_ns: 0,
        publish_unix_ns: 0,
        skew_displacement_m: FORGED_M,
        mode: protocol::CommandMode::Track,
    }
}

/// A client config for the site's `user` whose password is in the site's
/// dictionary: the monitor's, with the user and password swapped (a crane
/// router's credentials used as a client's, as a compromised crane's PC
/// could).
fn config_as(site: &Site, user: &str) -> PathBuf {
    let users = std::fs::read_to_string(site.dir.join("users.txt")).unwrap();
    let password = |name: &str| {
        users
            .lines()
            .find_map(|l| l.strip_prefix(&format!("{name}:")))
            .unwrap()
            .to_owned()
    };
    let text = std::fs::read_to_string(site.client_config("monitor"))
        .unwrap()
        .replace(
            &format!("user: \"monitor\", password: \"{}\"", password("monitor")),
            &format!("user: \"{user}\", password: \"{}\"", password(user)),
        );
    assert!(
        text.contains(user),
        "the client template's usrpwd line changed"
    );
    let path = site.dir.join(format!("as-{user}.json5"));
    std::fs::write(&path, text).unwrap();
    path
}

/// A two-level site for `cranes` in `dir`, the site router on
/// [`SITE_ADDRESS`], its link `link`, monitoring at [`MONITOR_HZ`], with
/// the named `operators`.
fn two_level_site(dir: &Path, cranes: &[CraneId], link: SiteLink, operators: &[&str]) -> Site {
    make_site(&SiteSpec {
        dir: dir.join("site"),
        host: SITE_ADDRESS.into(),
        port: 7447,
        listen_address: "0.0.0.0".into(),
        force: false,
        cranes: cranes.to_vec(),
        runtime_dir: None,
        ca_key_out: None,
        operators: operators.iter().map(|o| o.to_string()).collect(),
        commissioners: Vec::new(),
        crane_routers: Some(CraneRouters {
            monitor_hz: MONITOR_HZ,
            installed_at: None,
            site_link: link,
        }),
    })
    .unwrap()
}

/// ci-short lengthened to `seconds`, in `dir`.
fn scenario_of(dir: &Path, seconds: u32) -> PathBuf {
    let path = dir.join(format!("long-{seconds}.toml"));
    let text = std::fs::read_to_string(root().join("scenarios/ci-short.toml")).unwrap();
    assert!(text.contains("duration_s = 6.0"));
    let text = text.replace("duration_s = 6.0", &format!("duration_s = {seconds}.0"));
    std::fs::write(&path, text).unwrap();
    path
}

/// A crane's loop on its PC, in lockstep: plant-sim (standing in for the
/// gateway, with its credentials, recording into `record`) and the
/// controller, on the crane router's socket; the plant's index.
fn start_loop(
    mesh: &Mesh,
    children: &mut Children,
    (site, scenario): (&Site, &Path),
    crane: CraneId,
    record: &Path,
) -> usize {
    let ns = mesh.crane_ns(crane);
    let id = crane.to_string();
    let plant = mesh
        .command(&ns, demo())
        .args(["plant-sim", "serve", "--crane", &id, "--scenario"])
        .arg(scenario)
        .arg("--record")
        .arg(record)
        .arg("--zenoh-config")
        .arg(site.crane_client_config("gateway", crane))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let plant = children.push(&format!("plant {crane}"), plant);
    let controller = mesh
        .command(&ns, demo())
        .args([
            "controller",
            "--law",
            "lqr",
            "--crane",
            &id,
            "--until-plants-leave",
        ])
        .arg("--config")
        .arg(scenario)
        .arg("--zenoh-config")
        .arg(site.crane_client_config("controller", crane))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    children.push(&format!("controller {crane}"), controller);
    plant
}

/// A record's samples and commands without what differs between two
/// cranes' runs of one scenario (the crane's id, the wall-clock stamps).
fn run_of(record: &Path) -> (Vec<StateSample>, Vec<(u64, u64)>) {
    let (states, commands) = read_record(record).unwrap();
    let states = states
        .into_iter()
        .map(|mut s| {
            s.crane_id = 0;
            s.publish_unix_ns = 0;
            s
        })
        .collect();
    let commands = commands
        .iter()
        .map(|c: &ActuatorCommand| (c.answers_state_seq, c.skew_displacement_m.to_bits()))
        .collect();
    (states, commands)
}

/// Two cranes' loops in lockstep on their own PCs, monitored from the
/// site. Crane 81's site link is cut for two seconds mid-run, and later the
/// site router is killed and started again; meanwhile a console with the
/// monitor's credentials forges commands for crane 81, and a session with
/// crane 81's router's credentials (a compromised crane PC) subscribes to
/// everything and forges commands for both cranes: it receives nothing but
/// what the site sends crane 81 (its operator key). Each crane's loop
/// is untouched: both runs deterministic, no deadline missed, no command
/// refused, and crane 81's samples and commands bit for bit crane 82's
/// (the run without the cut). The consoles see both cranes at the
/// monitoring rate, nothing of crane 81 while its link is cut, and both
/// again once the link and the router are back.
#[test]
#[ignore = "needs root and iproute2 (ip netns): ./test.sh sets it up"]
fn a_cut_site_link_and_a_restarted_site_router_leave_each_cranes_loop_untouched() {
    let _serial = serial();
    let cranes: [CraneId; 2] = [81, 82];
    let mesh = Mesh::new("cut", &cranes).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let site = two_level_site(tmp.path(), &cranes, SiteLink::Quic, &[]);
    // A run long enough to cut and restart things under it.
    let scenario = scenario_of(tmp.path(), 300);
    let mut children = Children::default();
    let site_ns = mesh.site_ns();
    let site_router = mesh.start_routers(&mut children, demo(), &site).unwrap();
    // A recording monitor (rtg-monitor record), a remote one on the site
    // router, for the whole run.
    let recording = tmp.path().join("recording");
    let recorder = rtg_tests::site::start_recorder(
        &mut children,
        demo(),
        (
            &site.client_config("monitor"),
            &["--crane", "81", "--crane", "82"],
        ),
        &recording,
    )
    .unwrap();
    let seen = Arc::new(Seen::default());
    let (console_session, console_sub) = console(&site, "monitor", &seen);
    let mut plants = Vec::new();
    for crane in cranes {
        let record = tmp.path().join(format!("plant-{crane}.rtgrun"));
        let plant = start_loop(&mesh, &mut children, (&site, &scenario), crane, &record);
        plants.push((crane, plant, record));
    }
    let started = Instant::now();
    for crane in cranes {
        assert!(
            seen.wait_after(crane, started, Duration::from_secs(60)),
            "the site never saw crane {crane}"
        );
    }

    // Who is alive on each crane, as a dashboard asks the site.
    let replies = console_session
        .liveliness()
        .get("rtg/*/alive/*")
        .timeout(Duration::from_secs(2))
        .wait()
        .unwrap();
    let mut alive = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(token) = reply.result() {
            alive.push(token.key_expr().to_string());
        }
    }
    alive.sort();
    assert_eq!(
        alive,
        [
            "rtg/81/alive/controller",
            "rtg/81/alive/plant",
            "rtg/82/alive/controller",
            "rtg/82/alive/plant"
        ],
        "the site's view of who is alive"
    );

    // A monitor on crane 81's PC (its router's socket) sees the full rate.
    let local_seen = Arc::new(Seen::default());
    let local = watcher(
        &site.crane_dir(81).join("monitor-81.json5"),
        "rtg/81/state",
        &local_seen,
    );
    let window = Instant::now();
    std::thread::sleep(Duration::from_secs(1));
    let at_site = seen.of(81).iter().filter(|(_, at)| *at > window).count();
    let on_pc = local_seen.of(81).len();
    drop(local);
    eprintln!("in 1 s: {on_pc} samples of crane 81 on its PC, {at_site} at the site");
    assert!(
        on_pc as f64 > 5.0 * MONITOR_HZ && (at_site as f64) <= 2.0 * MONITOR_HZ,
        "full rate on the PC, the monitoring rate at the site: {on_pc} and {at_site} in 1 s"
    );

    // A site user forges commands for crane 81 while it runs.
    let forger = console_session
        .declare_publisher(protocol::keys::command(81))
        .wait()
        .unwrap();
    let forge = |seq: u64| {
        let cmd = forged(81, seq);
        forger.put(protocol::encode(&cmd)).wait().unwrap();
    };

    // Crane 81's router's credentials in a session of their own: it sees
    // none of crane 82's traffic and cannot command either crane.
    let stolen = net::open(&ZenohArgs {
        config: Some(config_as(&site, "crane-router-81")),
        ..Default::default()
    })
    .expect("a crane router's user connects to the site router");
    let stolen_seen = Arc::new(Mutex::new(Vec::<String>::new()));
    let stolen_sub = {
        let seen = stolen_seen.clone();
        // Remote samples only: a session's own puts reach its own
        // subscriber without leaving it.
        stolen
            .declare_subscriber("rtg/**")
            .allowed_origin(net::zenoh::sample::Locality::Remote)
            .callback(move |sample| seen.lock().unwrap().push(sample.key_expr().to_string()))
            .wait()
            .unwrap()
    };
    for crane in cranes {
        let p = stolen
            .declare_publisher(protocol::keys::command(crane))
            .wait()
            .unwrap();
        for seq in 0..50 {
            let cmd = forged(crane, 2_000_000 + seq);
            p.put(protocol::encode(&cmd)).wait().unwrap();
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    // Crane 81's site link cut for 2 s.
    mesh.set_site_link(81, false).unwrap();
    let cut = Instant::now();
    for seq in 0..100 {
        forge(1_000_000 + seq);
        std::thread::sleep(Duration::from_millis(20));
    }
    mesh.set_site_link(81, true).unwrap();
    let restored = Instant::now();
    assert!(
        seen.wait_after(81, restored, Duration::from_secs(30)),
        "the site's view of crane 81 did not resume"
    );
    let during: Vec<_> = seen
        .of(81)
        .into_iter()
        .filter(|(_, at)| *at > cut + Duration::from_millis(500) && *at < restored)
        .collect();
    assert!(
        during.is_empty(),
        "crane 81 seen through a cut link: {during:?}"
    );
    assert!(children.check_running().is_ok(), "a crane's process ended");

    drop(stolen_sub);
    drop(stolen);
    let stolen_seen = stolen_seen.lock().unwrap().clone();
    assert!(
        stolen_seen.iter().all(|k| k == "rtg/81/operator"),
        "crane 81's router's user received {stolen_seen:?}"
    );

    // The site router killed and started again, while the loops still run
    // (in lockstep they run as fast as the machine: 30 000 periods took
    // 12-30 s here).
    for (crane, plant, _) in &plants {
        assert!(
            !children.has_exited(*plant),
            "crane {crane}'s run ended before the site router's restart: lengthen it"
        );
    }
    drop(console_sub);
    drop(forger);
    drop(console_session);
    children.kill(site_router);
    std::thread::sleep(Duration::from_secs(1));
    mesh.start_router(&mut children, demo(), (&site_ns, &site.router_config()))
        .unwrap();
    let back = Instant::now();
    let (_console_again, _sub_again) = console(&site, "monitor", &seen);
    for crane in cranes {
        assert!(
            seen.wait_after(crane, back, Duration::from_secs(30)),
            "the site did not see crane {crane} again after its router restarted"
        );
    }

    let mut runs = Vec::new();
    for (crane, plant, record) in &plants {
        let out = children
            .wait_output(*plant, Duration::from_secs(300))
            .unwrap();
        let summary: plant_sim::service::ServeSummary = serde_json::from_str(out.trim()).unwrap();
        assert!(summary.deterministic, "crane {crane}: {summary:?}");
        assert_eq!(summary.missed_deadlines, 0, "crane {crane}: {summary:?}");
        assert_eq!(summary.commands_rejected, 0, "crane {crane}: {summary:?}");
        assert_eq!(summary.samples, 30_001, "crane {crane}: {summary:?}");
        let run = run_of(record);
        assert!(
            run.1.iter().all(|(_, u)| f64::from_bits(*u) != FORGED_M),
            "a forged command reached crane {crane}"
        );
        runs.push(run);
    }
    // The recorder rode out the cut and the site router's restart, and
    // recorded both cranes.
    let recorded = rtg_tests::site::stop_recorder(&mut children, recorder).unwrap();
    for crane in cranes {
        let topic = format!("/rtg/{crane}/state");
        let state = recorded
            .recording
            .channels
            .iter()
            .find(|c| c.topic == topic)
            .unwrap_or_else(|| panic!("no {topic} in {recorded:?}"));
        eprintln!(
            "the recorder: {} of crane {crane}'s states, {} seqs skipped (the site link's {MONITOR_HZ} Hz, the cut, the restart)",
            state.messages, state.missing
        );
        assert!(state.messages > 10, "{state:?}");
        // What the rule dropped, counted apart from what the cut and the
        // restart lost (the recorder's own session was away meanwhile).
        let account = recorded
            .recording
            .site_links
            .iter()
            .find(|a| a.crane == crane);
        eprintln!("crane {crane}'s site link: {account:?}");
        let account = account.unwrap_or_else(|| panic!("no account of crane {crane}'s site link"));
        // The recorder's session was away for the cut and the restart:
        // something was lost, and counted (`lost >= 0` could not fail).
        assert!(
            account.rule_dropped > 20_000 && account.lost > 0,
            "{account:?}"
        );
    }
    assert_eq!(runs[0].0.len(), runs[1].0.len());
    assert!(
        runs[0].0 == runs[1].0,
        "crane 81's samples are not crane 82's"
    );
    assert!(
        runs[0].1 == runs[1].1,
        "crane 81's commands are not crane 82's"
    );

    // The site link carries the monitoring rate, not the loop's.
    let elapsed = started.elapsed().as_secs_f64();
    let of_82 = seen.of(82).len() as f64;
    eprintln!(
        "the site saw {} samples of crane 81 and {of_82} of crane 82 in {elapsed:.1} s (30 001 each were published)",
        seen.of(81).len()
    );
    assert!(
        of_82 <= elapsed * MONITOR_HZ * 1.5 + 10.0,
        "{of_82} samples of crane 82 in {elapsed:.1} s at {MONITOR_HZ} Hz"
    );
}

/// The site link over TLS (`make-site --site-link tls`, where UDP cannot
/// pass): the site sees each crane at the monitoring rate, and each
/// crane's loop is its own. With nothing cut, nothing is lost beyond what
/// the downsampling rule drops, and both are counted: a recording monitor
/// at the site holds what it received against each crane router's own
/// counts (its site link reports), exactly, the loops quiet at both ends
/// of the window.
#[test]
#[ignore = "needs root and iproute2 (ip netns): ./test.sh sets it up"]
fn over_tls_the_site_sees_each_crane_and_the_loops_are_their_own() {
    let _serial = serial();
    let cranes: [CraneId; 2] = [83, 84];
    let mesh = Mesh::new("tls", &cranes).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let site = two_level_site(tmp.path(), &cranes, SiteLink::Tls, &[]);
    let router = std::fs::read_to_string(site.crane_router_config(83)).unwrap();
    assert!(router.contains(&format!("\"tls/{SITE_ADDRESS}:7447\"")));
    let scenario = scenario_of(tmp.path(), 30);
    let mut children = Children::default();
    mesh.start_routers(&mut children, demo(), &site).unwrap();
    let recording = tmp.path().join("recording");
    let recorder = rtg_tests::site::start_recorder(
        &mut children,
        demo(),
        (&site.client_config("monitor"), &["--mcap-only"]),
        &recording,
    )
    .unwrap();
    // The recorder has each crane router's report from before the loops.
    let reports = Arc::new(Seen::default());
    let (_reports_session, _reports_sub) = watcher(
        &site.client_config("monitor"),
        &protocol::keys::fleet(protocol::keys::SITE_LINK),
        &reports,
    );
    let before_loops = Instant::now();
    for crane in cranes {
        assert!(
            reports.wait_after(crane, before_loops, Duration::from_secs(30)),
            "crane {crane}'s router reported no site link"
        );
    }
    let seen = Arc::new(Seen::default());
    let (console_session, _sub) = console(&site, "monitor", &seen);
    let started = Instant::now();
    let plants: Vec<_> = cranes
        .iter()
        .map(|c| {
            let record = tmp.path().join(format!("plant-{c}.rtgrun"));
            (
                start_loop(&mesh, &mut children, (&site, &scenario), *c, &record),
                record,
            )
        })
        .collect();
    for (plant, _) in &plants {
        let out = children
            .wait_output(*plant, Duration::from_secs(300))
            .unwrap();
        let summary: plant_sim::service::ServeSummary = serde_json::from_str(out.trim()).unwrap();
        assert!(summary.deterministic, "{summary:?}");
        assert_eq!(summary.missed_deadlines, 0, "{summary:?}");
    }
    let elapsed = started.elapsed().as_secs_f64();
    for crane in cranes {
        let n = seen.of(crane).len() as f64;
        eprintln!("over TLS: {n} samples of crane {crane} in {elapsed:.1} s");
        assert!(n >= 1.0, "the site never saw crane {crane} over TLS");
        assert!(
            n <= elapsed * MONITOR_HZ * 1.5 + 10.0,
            "{n} in {elapsed:.1} s"
        );
    }
    assert!(run_of(&plants[0].1) == run_of(&plants[1].1));

    // A crane router's counters are its own: the site's consoles cannot
    // read its admin space (nor any other router's).
    let replies = console_session
        .get("@/*/router?_stats=true")
        .timeout(Duration::from_secs(2))
        .wait()
        .unwrap();
    let answered: Vec<String> = std::iter::from_fn(|| replies.recv().ok())
        .filter_map(|r| r.result().ok().map(|s| s.key_expr().to_string()))
        .collect();
    assert!(
        answered.is_empty(),
        "admin space read from the site: {answered:?}"
    );

    // The loops are over: a report of each crane from 3 s after them, then
    // the recording's account of each site link. (A report 1 s after was
    // not enough on a loaded CI host: most likely the report, at another
    // priority, overtook the last second of states still queued for the
    // recorder, which the account then called lost: 25 of 161 in one run,
    // none when the test ran alone.)
    let after_loops = Instant::now();
    for crane in cranes {
        assert!(reports.wait_after(
            crane,
            after_loops + Duration::from_secs(3),
            Duration::from_secs(30)
        ));
    }
    let recorded = rtg_tests::site::stop_recorder(&mut children, recorder).unwrap();
    for crane in cranes {
        let account = recorded
            .recording
            .site_links
            .iter()
            .find(|a| a.crane == crane)
            .unwrap_or_else(|| panic!("no site link account of crane {crane}: {recorded:?}"));
        eprintln!("crane {crane}'s site link over TLS: {account:?}");
        // 3001 states and 301 telemetry reports at least, put; most
        // states dropped by the rule (the loop ran faster than 10 Hz).
        assert!(account.from_crane >= 3302, "{account:?}");
        assert!(account.rule_dropped > 2500, "{account:?}");
        assert_eq!(account.lost, 0, "lost beyond the rule: {account:?}");
    }
}

/// `rtg-ctl VERB --crane CRANE --zenoh-config CONFIG [EXTRA]` from the
/// test's namespace (a remote console on the site router): its stdout, or
/// its stderr as the error.
fn ctl(verb: &str, crane: CraneId, config: &Path, extra: &[&str]) -> Result<String, String> {
    let mut command = std::process::Command::new(demo());
    command
        .args(["ctl", verb, "--crane", &crane.to_string()])
        .args(["--timeout-s", "20", "--zenoh-config"])
        .arg(config)
        .args(extra);
    rtg_tests::emulated::console_output(command)
}

/// The gateway's status through the site: (operator commands counted,
/// whether the drives are disabled, the last outcome's detail).
fn status_of(crane: CraneId, config: &Path) -> (u64, bool, String) {
    let json = ctl("status", crane, config, &["--json"]).unwrap();
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    let s = &v["status"];
    (
        s["operator_commands"].as_u64().unwrap(),
        s["disabled"].as_bool().unwrap(),
        s["last_operator_outcome"]["detail"]
            .as_str()
            .unwrap_or("")
            .to_owned(),
    )
}

/// An operator's signed command from a remote console crosses the site
/// router and the crane's router (over QUIC) to the crane's real gateway,
/// on its PC against plant-sim's emulated CAN crane, with the roster its
/// crane directory carries: the gateway acts on it under the operator's
/// name, and its status answers back the same way. The same signed
/// command sent with a monitor's credentials never reaches the gateway
/// (the site's access control), and the gateway counts nothing of it.
#[test]
#[ignore = "needs root and iproute2 (ip netns): ./test.sh sets it up"]
fn an_operators_signed_command_crosses_both_routers_to_the_cranes_gateway() {
    let _serial = serial();
    let crane: CraneId = 85;
    let mesh = Mesh::new("op", &[crane]).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let site = two_level_site(tmp.path(), &[crane], SiteLink::Quic, &["alice"]);
    let mut children = Children::default();
    mesh.start_routers(&mut children, demo(), &site).unwrap();
    let ns = mesh.crane_ns(crane);
    let on_crane = rtg_tests::emulated::start_gateway(
        &mut children,
        || mesh.command(&ns, demo()),
        (tmp.path(), crane),
        (
            &site.crane_client_config("gateway", crane),
            &site.crane_dir(crane).join(router::site::ROSTER_FILE),
        ),
    )
    .unwrap();
    let alice = site.client_config(&site.operator_user("alice"));

    let out = ctl("disable", crane, &alice, &[]).unwrap();
    assert!(out.contains("Disable delivered"), "{out}");
    let (counted, disabled, detail) = status_of(crane, &alice);
    assert_eq!(counted, 1, "{detail}");
    assert!(
        disabled,
        "the drives are not disabled after Alice's command: {detail}"
    );

    // Alice's key, the monitor's credentials: the site router passes no
    // operator command of the monitor's, so no gateway is seen to listen.
    let key = site.operator_key("alice");
    let err = ctl(
        "enable",
        crane,
        &site.client_config("monitor"),
        &["--operator-key", key.to_str().unwrap()],
    )
    .unwrap_err();
    assert!(
        err.contains("no gateway subscribes to operator commands"),
        "{err}"
    );
    let (counted, disabled, _) = status_of(crane, &alice);
    assert!(
        counted == 1 && disabled,
        "the monitor's command reached the gateway"
    );

    let out = ctl("enable", crane, &alice, &[]).unwrap();
    assert!(out.contains("Enable delivered"), "{out}");
    let (counted, disabled, detail) = status_of(crane, &alice);
    assert!(counted == 2 && !disabled, "{counted} {disabled} {detail}");

    // The gateway on the crane's PC logged who acted, from the signature.
    children.check_running().unwrap();
    let log = children.stderr_of(on_crane.gateway);
    let acted: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("operator command") && !l.contains("refused"))
        .collect();
    for action in ["Disable", "Enable"] {
        assert!(
            acted
                .iter()
                .any(|l| l.contains("alice") && l.contains(action)),
            "no {action} by alice in the gateway's log:\n{log}"
        );
    }
}
