//! The deployment's security, proven against a real router process started
//! from the shipped templates (deploy/zenoh/) with a site made at test
//! time: TLS only, every session authenticated by user and password,
//! access control deny by default.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lab::distributed::{read_record, Children};
use net::zenoh::Wait;
use net::ZenohArgs;
use router::site::Site;
use rtg_tests::site::TestSite;

fn demo() -> &'static str {
    env!("CARGO_BIN_EXE_rtg-testbed")
}

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn site(name: &str) -> (TestSite, Site) {
    let t = TestSite::new(name).unwrap();
    let site = t.site.clone();
    (t, site)
}

/// A config of the site's with `edit` applied.
fn variant(site: &Site, role: &str, name: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let text = std::fs::read_to_string(site.client_config(role)).unwrap();
    let path = site.dir.join(format!("{name}.json5"));
    std::fs::write(&path, edit(text)).unwrap();
    path
}

fn open(config: &Path) -> Result<net::zenoh::Session, String> {
    net::open(&ZenohArgs {
        config: Some(config.to_owned()),
        ..Default::default()
    })
    .map_err(|e| e.to_string())
}

/// The loop runs through the router with authentication and access control
/// on (plant-sim standing in for the gateway with the gateway's
/// credentials). Meanwhile a session with the monitor's credentials
/// publishes commands on the crane's command key: the plant's record holds
/// none of them, and what reaches the router is denied and logged.
///
/// Zenoh's client drops a put at the source once the router has answered
/// its interest and declared no subscriber it may see (a monitor sees none:
/// it has no `sees-subscribers` rule), so a monitor's forgeries reach the
/// router only before that answer: in about one run in ten none did (a
/// clean-clone CI run), and the router had nothing to log. The denial's
/// audit line is asserted on the other crane's controller below, whose
/// client sees the plant subscribe and sends every forgery.
#[test]
fn the_loop_runs_through_the_router_and_a_monitor_cannot_command() {
    loop_with_a_rogue(
        &TestSite::new("loop").unwrap(),
        41,
        "monitor",
        RogueReaches::UntilTold,
    );
}

/// How many of a rogue's forgeries its own Zenoh client sends on.
#[derive(PartialEq)]
enum RogueReaches {
    /// Every one: it sees the plant's subscription.
    Always,
    /// Those before the router told it it may see no subscriber.
    UntilTold,
}

/// On a site made for its cranes (as deployed), crane 48's services run
/// the loop with their own users, and crane 49's controller, authenticated
/// and allowed to command crane 49, cannot command crane 48.
#[test]
fn on_a_site_of_per_crane_users_another_cranes_controller_cannot_command() {
    let site = TestSite::for_cranes("crane-users", &[48, 49]).unwrap();
    loop_with_a_rogue(&site, 48, "controller-49", RogueReaches::Always);
}

/// The loop for `crane` through the router, its services with their
/// site's credentials for it, while `rogue_user` forges commands on the
/// crane's command key: none reaches the plant, and the router logs the
/// denial.
fn loop_with_a_rogue(
    test_site: &TestSite,
    crane_id: protocol::CraneId,
    rogue_user: &str,
    reaches: RogueReaches,
) {
    let site = &test_site.site;
    let mut children = Children::default();
    let router = test_site
        .start_router(&mut children, Path::new(demo()))
        .unwrap();
    let scenario = root().join("scenarios/ci-short.toml");
    let crane = crane_id.to_string();
    let crane = crane.as_str();
    let record = site.dir.join("plant.rtgrun");
    let plant = Command::new(demo())
        .args(["plant-sim", "serve", "--crane", crane, "--scenario"])
        .arg(&scenario)
        .arg("--record")
        .arg(&record)
        .arg("--zenoh-config")
        .arg(site.crane_client_config("gateway", crane_id))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let plant = children.push("plant-sim", plant);
    // The rogue: authenticated, but not as the crane's controller.
    let rogue = open(&site.client_config(rogue_user)).unwrap();
    let publisher = rogue
        .declare_publisher(protocol::keys::command(crane_id))
        .wait()
        .unwrap();
    let controller = Command::new(demo())
        .args([
            "controller",
            "--law",
            "lqr",
            "--crane",
            crane,
            "--until-plants-leave",
        ])
        .arg("--config")
        .arg(&scenario)
        .arg("--zenoh-config")
        .arg(site.crane_client_config("controller", crane_id))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let controller = children.push("controller", controller);
    // While the loop runs: forged commands, one every 10 ms, each marked by
    // an impossible setpoint.
    const FORGED_M: f64 = 0.123_456;
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut seq = 1_000_000;
    let out = loop {
        let cmd = protocol::ActuatorCommand {
            crane_id,
            seq,
            answers_state_seq: seq,
            state_receive_unix_ns: 0,
            publish_unix_ns: 0,
            skew_displacement_m: FORGED_M,
            mode: protocol::CommandMode::Track,
        };
        seq += 1;
        publisher.put(protocol::encode(&cmd)).wait().unwrap();
        std::thread::sleep(Duration::from_millis(10));
        if children.has_exited(plant) {
            break children.wait_output(plant, Duration::from_secs(5)).unwrap();
        }
        children.check_running().unwrap();
        assert!(Instant::now() < deadline, "the loop did not finish");
    };
    let summary: plant_sim::service::ServeSummary = serde_json::from_str(out.trim()).unwrap();
    children
        .wait_output(controller, Duration::from_secs(20))
        .unwrap();
    assert!(summary.deterministic, "{summary:?}");
    assert_eq!(summary.samples, 601, "{summary:?}");
    let (_, commands) = read_record(&record).unwrap();
    assert_eq!(commands.len(), 600, "every sample but the last answered");
    assert!(
        commands.iter().all(|c| c.skew_displacement_m != FORGED_M),
        "a forged command reached the plant"
    );
    assert_eq!(
        summary.commands_rejected, 0,
        "the forged ones never arrived"
    );
    drop(publisher);
    drop(rogue);
    // The audit line goes through the router's audit thread and the
    // test's pipe: give it time to arrive before the router goes.
    let named = format!("user {rogue_user} ");
    let deadline = Instant::now() + Duration::from_secs(5);
    while !children.stderr_of(router).contains(&named) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    children.kill(router);
    let log = children.stderr_of(router);
    // The audit trail names the user and what was denied, once per 10 s
    // with the repeats counted (a forgery every 10 ms), and nothing that
    // was allowed.
    let denial = format!("denied Put (ingress) on rtg/{crane}/cmd");
    let denials: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("unauthorized: ") && l.contains(&denial))
        .collect();
    if reaches == RogueReaches::Always {
        assert!(
            denials
                .iter()
                .any(|l| l.contains(&format!("user {rogue_user} "))),
            "no denial of {rogue_user} in the router's log:\n{log}"
        );
    }
    assert!(
        denials
            .iter()
            .all(|l| l.contains(&format!("user {rogue_user} "))),
        "a denial that does not name {rogue_user}: {denials:#?}"
    );
    assert!(
        denials.len() <= 3,
        "the denials are not rate limited: {denials:#?}"
    );
    assert!(
        !log.contains("is authorized to"),
        "the router logs what it allows"
    );
}

/// A wrong password, no credentials, plain TCP to the TLS-only router,
/// another site's CA, a closed port: no session, and each error says which
/// (Zenoh says "Timeout!" for all: net::diagnose probes the link). The
/// same variant with the right password connects, so each failure is the
/// one named.
#[test]
fn wrong_credentials_no_credentials_and_plain_tcp_cannot_connect() {
    let (test_site, site) = site("auth");
    let mut children = Children::default();
    let router = test_site
        .start_router(&mut children, Path::new(demo()))
        .unwrap();
    let good = variant(&site, "monitor", "good", |t| t);
    open(&good).expect("the right credentials connect");
    assert!(
        !children.stderr_of(router).contains("unauthorized"),
        "a good login is in the audit trail: {}",
        children.stderr_of(router)
    );
    let wrong = variant(&site, "monitor", "wrong", |t| {
        let at = t.find("password: \"").unwrap() + "password: \"".len();
        format!("{}x{}", &t[..at], &t[at..])
    });
    let e = open(&wrong).expect_err("a wrong password connected");
    assert!(e.contains("most likely a wrong user or password"), "{e}");
    // The failed login is in the audit trail with the peer's address
    // (before the fix: at debug level only, without it).
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    let failed = loop {
        let log = children.stderr_of(router);
        if let Some(line) = log
            .lines()
            .find(|l| l.contains("unauthorized: failed login"))
        {
            break line.to_owned();
        }
        assert!(
            std::time::Instant::now() < deadline,
            "no failed login in the router's log:\n{log}"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(
        failed.contains("=> tls/127.0.0.1:") && failed.contains("Invalid password"),
        "{failed}"
    );
    let anonymous = variant(&site, "monitor", "anonymous", |t| {
        let start = t.find("auth: {").unwrap();
        let end = start + t[start..].find("},\n  },").unwrap() + 3;
        format!("{}{}", &t[..start], &t[end..])
    });
    assert!(
        !std::fs::read_to_string(&anonymous)
            .unwrap()
            .contains("usrpwd"),
        "the credentials were removed"
    );
    let e = open(&anonymous).expect_err("a session without credentials connected");
    assert!(e.contains("has no user and password"), "{e}");
    // Another site's CA: the router's certificate is not trusted, and the
    // error says so (before: "no router answered ... Timeout!" for all).
    let other = TestSite::new("auth-other-ca").unwrap();
    let other_ca = other.site.dir.join("ca.crt");
    let untrusted = variant(&site, "monitor", "untrusted", |t| {
        t.replace(
            &site.dir.join("ca.crt").display().to_string(),
            &other_ca.display().to_string(),
        )
    });
    let e = open(&untrusted).expect_err("a session trusting another CA connected");
    assert!(e.contains("is not signed by"), "{e}");
    // Nothing listening.
    let nobody = variant(&site, "monitor", "nobody", |t| {
        t.replace(&site.endpoint, "tls/127.0.0.1:1")
    });
    let e = open(&nobody).expect_err("a session to a closed port connected");
    assert!(e.contains("nothing listens at 127.0.0.1:1"), "{e}");
    let plain = variant(&site, "monitor", "plain", |t| t.replace("\"tls/", "\"tcp/"));
    let e = open(&plain).expect_err("plain TCP reached the TLS-only router");
    assert!(e.contains("the endpoint must say tls/"), "{e}");
}

/// The router killed 3 s into a real-time run and started again 1 s later,
/// with no restart of the plant or the controller: while it is gone the
/// plant's command watchdog latches within its k periods and ramps to zero
/// skew; once it is back the clients reconnect by themselves, the command
/// stream resumes and the plant leaves its safe stop.
#[test]
fn the_router_restarted_mid_run_stops_the_trolleys_and_the_loop_resumes() {
    let (test_site, site) = site("restart");
    let mut children = Children::default();
    let router = test_site
        .start_router(&mut children, Path::new(demo()))
        .unwrap();
    // ci-short, long enough for the outage and the recovery.
    let text = std::fs::read_to_string(root().join("scenarios/ci-short.toml")).unwrap();
    assert!(text.contains("duration_s = 6.0"));
    let scenario = site.dir.join("ci-long.toml");
    std::fs::write(
        &scenario,
        text.replace("duration_s = 6.0", "duration_s = 12.0"),
    )
    .unwrap();
    let record = site.dir.join("plant.rtgrun");
    let plant = Command::new(demo())
        .args(["plant-sim", "serve", "--crane", "42", "--realtime"])
        .arg("--scenario")
        .arg(&scenario)
        .arg("--record")
        .arg(&record)
        .arg("--zenoh-config")
        .arg(site.client_config("gateway"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let plant = children.push("plant-sim", plant);
    let controller = Command::new(demo())
        .args(["controller", "--law", "lqr", "--crane", "42"])
        .arg("--config")
        .arg(&scenario)
        .arg("--zenoh-config")
        .arg(site.client_config("controller"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let controller = children.push("controller", controller);
    std::thread::sleep(Duration::from_secs(3));
    children.check_running().unwrap();
    children.kill(router);
    std::thread::sleep(Duration::from_secs(1));
    children.replace(router, test_site.spawn_router(Path::new(demo())).unwrap());
    let deadline = Instant::now() + Duration::from_secs(60);
    while !children.has_exited(plant) {
        assert!(Instant::now() < deadline, "the plant did not finish");
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = children.wait_output(plant, Duration::from_secs(5)).unwrap();
    let summary: plant_sim::service::ServeSummary = serde_json::from_str(out.trim()).unwrap();
    assert!(
        !children.has_exited(controller),
        "the controller rode the outage out"
    );
    children.kill(controller);

    let (states, commands) = read_record(&record).unwrap();
    assert_eq!(states.len() as u64, summary.samples, "{summary:?}");
    let safe = |s: &protocol::StateSample| s.status.contains(protocol::StatusBits::SAFE_STOP);
    let first_safe = states
        .iter()
        .find(|s| safe(s))
        .expect("the plant never went to its safe stop");
    let last_answered = commands
        .iter()
        .map(|c| c.answers_state_seq)
        .filter(|&a| a < first_safe.seq)
        .max()
        .unwrap();
    // The watchdog counts from the period the last command arrived in (on
    // a loaded machine, a command can arrive a period after its sample):
    // the samples published before it, in the record's order.
    let arrived_in = last_arrival_period(&record, first_safe.seq);
    let k = 3;
    let reaction = first_safe.seq - arrived_in;
    assert!(
        reaction <= k + 1,
        "safe stop {reaction} periods after the period of the last command (k = {k})"
    );
    let resumed = commands
        .iter()
        .find(|c| c.answers_state_seq > first_safe.seq)
        .expect("the command stream never came back");
    let outage_s = (resumed.answers_state_seq - last_answered) as f64 * 0.01;
    // Back in the loop: out of safe stop for most of what follows (a
    // loaded machine may trip the watchdog again now and then, which the
    // plant counts, and which is its job).
    let after: Vec<_> = states
        .iter()
        .filter(|s| s.seq > resumed.answers_state_seq)
        .collect();
    let tripped_after = after.iter().filter(|s| safe(s)).count();
    assert!(
        !after.is_empty() && tripped_after * 2 < after.len(),
        "the plant did not leave its safe stop: {tripped_after} of {} samples after the restart",
        after.len()
    );
    assert!(summary.watchdog_trips >= 1, "{summary:?}");
    eprintln!(
        "router restart: safe stop {reaction} periods after the period of the last command (it answered sample {last_answered}, arrived in period {arrived_in}); commands back after {outage_s:.2} s without one; {tripped_after} samples in safe stop after that; {} of {} samples answered",
        commands.len(),
        states.len()
    );
}

/// The period (the seq of the last sample published before it) in which
/// the last command before `before_seq`'s sample arrived, from a plant's
/// record, whose entries are in the order the plant saw them.
fn last_arrival_period(record: &Path, before_seq: u64) -> u64 {
    let file = std::fs::File::open(record).unwrap();
    let reader = protocol::record::RecordReader::new(std::io::BufReader::new(file)).unwrap();
    let (mut published, mut arrived_in) = (0, 0);
    for entry in reader {
        match entry.unwrap().message().unwrap() {
            protocol::Message::State(s) if s.seq < before_seq => published = s.seq,
            protocol::Message::Command(c) if c.answers_state_seq < before_seq => {
                arrived_in = published
            }
            _ => {}
        }
    }
    arrived_in
}

/// Mistakes in a deployment's configuration are named, and nothing starts:
/// a router endpoint where nothing listens, a certificate that is not
/// there, a crane id that does not match the gateway's file. The gateway
/// checks the network before the bus: its bus here points nowhere either,
/// and the error is the network's, so the bus (and the drives) were never
/// touched.
#[test]
fn configuration_errors_are_named_and_nothing_starts() {
    let (_test_site, site) = site("mistakes");
    // No router runs: the site's endpoint points nowhere.
    let nowhere = site.client_config("gateway");
    let no_ca = variant(&site, "gateway", "no-ca", |t| {
        t.replace("/ca.crt", "/missing.crt")
    });
    let can = root().join("deploy/can/full-size.toml");
    let gateway = |zenoh: &Path, crane: &str| {
        let mut c = Command::new(demo());
        c.args(["gateway", "run", "--crane", crane])
            .arg("--config")
            .arg(&can)
            .args(["--bus", "socketcand://127.0.0.1:9/can0", "--zenoh-config"])
            .arg(zenoh);
        c
    };
    let controller = |zenoh: &Path, crane: &str| {
        let mut c = Command::new(demo());
        c.args(["controller", "--crane", crane])
            .arg("--config")
            .arg(root().join("deploy/controller/full-size.toml"))
            .arg("--zenoh-config")
            .arg(zenoh);
        c
    };
    let cases: Vec<(&str, Command, &str)> = vec![
        (
            "gateway, no router",
            gateway(&nowhere, "1"),
            "no router answered at",
        ),
        (
            "gateway, no CA",
            gateway(&no_ca, "1"),
            "root_ca_certificate names",
        ),
        (
            "gateway, another crane's file",
            gateway(&nowhere, "42"),
            "crane id mismatch",
        ),
        (
            "controller, no router",
            controller(&nowhere, "1"),
            "no router answered at",
        ),
        (
            "controller, no CA",
            controller(&no_ca, "1"),
            "root_ca_certificate names",
        ),
        (
            "controller, another crane's config",
            controller(&nowhere, "42"),
            "crane id mismatch",
        ),
    ];
    // In parallel: each "no router" case waits out the 5 s start timeout.
    let runs: Vec<_> = cases
        .into_iter()
        .map(|(what, mut command, expected)| {
            let child = command
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            (what, child, expected)
        })
        .collect();
    for (what, child, expected) in runs {
        let started = Instant::now();
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{what}: exit 0");
        assert!(
            stderr.contains(expected),
            "{what}: expected \"{expected}\" in {stderr}"
        );
        assert!(
            !stderr.contains("socketcand"),
            "{what}: the bus was touched: {stderr}"
        );
        let last = stderr.lines().last().unwrap_or("");
        eprintln!("{what} ({:.1} s): {last}", started.elapsed().as_secs_f64());
    }
}

/// The access control, key by key: every role puts on every one of a
/// crane's keys, and a monitor (which may receive everything) sees only
/// what the role may send: commands from the controller, state from the
/// gateway, the operator's acknowledge from the operator, nothing from a
/// monitor.
#[test]
fn each_role_may_put_only_on_its_own_keys() {
    let test_site = TestSite::new("matrix").unwrap();
    let roles = router::site::ROLES.map(String::from);
    let seen = who_puts_where(&test_site, &roles, &[43]);
    let allowed = |role: &str, key: &str| match role {
        "controller" => {
            key.ends_with("/cmd") || key.ends_with("/telemetry") || key.ends_with("/health")
        }
        "gateway" => key.ends_with("/state") || key.ends_with("/health"),
        "operator" => key.ends_with("/operator"),
        _ => false,
    };
    assert_matrix(&seen, allowed);
}

/// The same on a site made for cranes 44 and 45: each crane's gateway and
/// controller may put on its own crane's keys only.
#[test]
fn each_cranes_users_may_put_only_on_their_cranes_keys() {
    let test_site = TestSite::for_cranes("crane-matrix", &[44, 45]).unwrap();
    let seen = who_puts_where(&test_site, &test_site.site.users(), &[44, 45]);
    let allowed = |user: &str, key: &str| {
        let own = |crane: &str| key.starts_with(&format!("rtg/{crane}/"));
        match user.split_once('-') {
            Some(("controller", crane)) => {
                own(crane)
                    && (key.ends_with("/cmd")
                        || key.ends_with("/telemetry")
                        || key.ends_with("/health"))
            }
            Some(("gateway", crane)) => {
                own(crane) && (key.ends_with("/state") || key.ends_with("/health"))
            }
            _ => user == "operator" && key.ends_with("/operator"),
        }
    };
    assert_matrix(&seen, allowed);
}

/// What a key-by-key put test saw: for every key of every crane, whether
/// each user's put arrived.
struct Matrix {
    users: Vec<String>,
    keys: Vec<String>,
    arrived: std::collections::BTreeSet<(String, String)>,
}

/// Every user of the site puts its name on each of the cranes' keys, with
/// the services' QoS, while a monitor subscribed to the cranes' keys notes
/// what arrives.
fn who_puts_where(test_site: &TestSite, users: &[String], cranes: &[protocol::CraneId]) -> Matrix {
    use std::sync::{Arc, Mutex};
    let site = &test_site.site;
    let mut children = Children::default();
    test_site
        .start_router(&mut children, Path::new(demo()))
        .unwrap();
    let keys: Vec<String> = cranes
        .iter()
        .flat_map(|&crane| {
            [
                protocol::keys::command(crane),
                protocol::keys::state(crane),
                protocol::keys::operator(crane),
                protocol::keys::telemetry(crane),
                protocol::keys::health(crane),
            ]
        })
        .collect();
    let seen = Arc::new(Mutex::new(std::collections::BTreeSet::new()));
    let watcher = open(&site.client_config("monitor")).unwrap();
    let _subs: Vec<_> = cranes
        .iter()
        .map(|crane| {
            let into = seen.clone();
            watcher
                .declare_subscriber(format!("rtg/{crane}/**"))
                .callback(move |s| {
                    let from = String::from_utf8_lossy(&s.payload().to_bytes()).into_owned();
                    into.lock()
                        .unwrap()
                        .insert((s.key_expr().as_str().to_owned(), from));
                })
                .wait()
                .unwrap()
        })
        .collect();
    let sessions: Vec<_> = users
        .iter()
        .map(|u| open(&site.client_config(u)).unwrap())
        .collect();
    // Declared publishers with the services' QoS, as the services declare
    // them: a publisher that is not told of a subscriber (the router's
    // egress of declarations) drops at the source.
    let flow = |key: &str| match key.rsplit('/').next() {
        Some("cmd") | Some("state") => net::Flow::Loop,
        Some("telemetry") => net::Flow::Telemetry,
        _ => net::Flow::Event,
    };
    let publishers: Vec<Vec<_>> = sessions
        .iter()
        .map(|session| {
            keys.iter()
                .map(|key| net::publisher(session, key.clone(), flow(key)).unwrap())
                .collect()
        })
        .collect();
    // Repeated for a while: declarations take time to reach the router.
    let until = Instant::now() + Duration::from_secs(2);
    while Instant::now() < until {
        for (user, publishers) in users.iter().zip(&publishers) {
            for publisher in publishers {
                publisher.put(user.as_str()).wait().unwrap();
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(300));
    let arrived = seen.lock().unwrap().clone();
    Matrix {
        users: users.to_vec(),
        keys,
        arrived,
    }
}

/// Each user's put arrived exactly where `allowed` says it may.
fn assert_matrix(m: &Matrix, allowed: impl Fn(&str, &str) -> bool) {
    for user in &m.users {
        for key in &m.keys {
            let arrived = m.arrived.contains(&(key.clone(), user.clone()));
            assert_eq!(
                arrived,
                allowed(user, key),
                "{user} on {key}: {}",
                if arrived { "arrived" } else { "denied" }
            );
        }
    }
}

/// Liveliness cannot be forged: on a site made for cranes 46 and 47, each
/// user declares a token on every service's key of both cranes, one user
/// at a time, while a monitor asks who is alive. Only a crane's own
/// gateway appears as its gateway and plant edge, only its own controller
/// as its controller, and operators and monitors appear nowhere (before
/// the fix a monitor made a crane show `alive: controller, gateway, ghost,
/// plant`, which can hide a dead controller).
#[test]
fn each_role_may_declare_liveliness_only_on_its_own_key() {
    let test_site = TestSite::for_cranes("liveliness", &[46, 47]).unwrap();
    let site = &test_site.site;
    let mut children = Children::default();
    test_site
        .start_router(&mut children, Path::new(demo()))
        .unwrap();
    let watcher = open(&site.client_config("monitor")).unwrap();
    let alive_now = || {
        let replies = watcher
            .liveliness()
            .get("rtg/*/alive/*")
            .timeout(Duration::from_millis(500))
            .wait()
            .unwrap();
        let mut keys = std::collections::BTreeSet::new();
        while let Ok(Some(reply)) = replies.recv_timeout(Duration::from_millis(700)) {
            if let Ok(sample) = reply.result() {
                keys.insert(sample.key_expr().as_str().to_owned());
            }
        }
        keys
    };
    assert!(alive_now().is_empty());
    let names = ["gateway", "plant", "controller", "ghost"];
    for user in site.users() {
        let session = open(&site.client_config(&user)).unwrap();
        let _tokens: Vec<_> = [46, 47]
            .iter()
            .flat_map(|crane| names.map(|n| protocol::keys::alive(*crane, n)))
            .map(|key| session.liveliness().declare_token(key).wait().unwrap())
            .collect();
        // Declarations take time to reach the router.
        std::thread::sleep(Duration::from_millis(500));
        let seen = alive_now();
        let expected: std::collections::BTreeSet<String> = match user.split_once('-') {
            Some(("gateway", crane)) => ["gateway", "plant"]
                .iter()
                .map(|n| format!("rtg/{crane}/alive/{n}"))
                .collect(),
            Some(("controller", crane)) => [format!("rtg/{crane}/alive/controller")].into(),
            _ => Default::default(),
        };
        assert_eq!(seen, expected, "tokens of {user}");
        drop(_tokens);
        drop(session);
        let deadline = Instant::now() + Duration::from_secs(5);
        while !alive_now().is_empty() {
            assert!(Instant::now() < deadline, "{user}'s tokens stayed");
        }
    }
}

/// The router's certificate is valid for two years, not until 4096, and
/// `rtg-router renew-certificate` issues a new one from the site's CA that
/// clients still trust with the ca.crt they hold: after a renewal, a
/// client connects through TLS as before.
#[test]
fn the_router_certificate_lives_two_years_and_a_renewed_one_is_trusted() {
    use base64::Engine;
    let test_site = TestSite::new("renew").unwrap();
    let site = &test_site.site;
    let until = router::site::renew_router_certificate(&site.dir, None).unwrap();
    let pem = std::fs::read_to_string(site.dir.join("router.crt")).unwrap();
    let body: String = pem.lines().filter(|l| !l.starts_with("-----")).collect();
    let der = base64::engine::general_purpose::STANDARD
        .decode(body)
        .unwrap();
    // The validity's two UTCTimes (tag 0x17, 13 bytes: YYMMDDHHMMSSZ).
    let times: Vec<String> = der
        .windows(15)
        .filter(|w| w[0] == 0x17 && w[1] == 13 && w[14] == b'Z')
        .map(|w| String::from_utf8_lossy(&w[2..8]).into_owned())
        .collect();
    let yymmdd = format!("{}{}{}", &until[2..4], &until[5..7], &until[8..10]);
    assert_eq!(times.len(), 2, "{times:?}");
    assert_eq!(times[1], yymmdd, "valid until {until}");
    let mut children = Children::default();
    test_site
        .start_router(&mut children, Path::new(demo()))
        .unwrap();
    let session = open(&site.client_config("operator"));
    assert!(
        session.is_ok(),
        "a client trusts the renewed certificate: {:?}",
        session.err()
    );
}

/// A thousand TCP connections to the router's TLS port, held without a
/// word for longer than Zenoh's default TLS handshake timeout (10 s): an
/// operator console still connects within 5 s. Before the fix 300 did it
/// in: each silent connection timing out paused Zenoh's TLS listener for
/// 100 ms (a fixed throttle), so consoles were locked out from the tenth
/// second for as long as the connections were held.
#[test]
fn a_thousand_silent_connections_do_not_lock_an_operator_out() {
    let (test_site, site) = site("silent");
    let mut children = Children::default();
    test_site
        .start_router(&mut children, Path::new(demo()))
        .unwrap();
    let address = site
        .endpoint
        .strip_prefix("tls/")
        .expect("a TLS endpoint")
        .to_owned();
    let held: Vec<std::net::TcpStream> = (0..1000)
        .map(|i| {
            std::net::TcpStream::connect(&address)
                .unwrap_or_else(|e| panic!("silent connection {i} to {address}: {e}"))
        })
        .collect();
    std::thread::sleep(Duration::from_secs(12));
    let started = Instant::now();
    let session = open(&site.client_config("operator"));
    let took = started.elapsed();
    assert!(
        session.is_ok() && took < Duration::from_secs(5),
        "the operator's console with 1000 silent connections held: {:?} after {took:?}",
        session.err()
    );
    drop(held);
}

/// Issue 34, found starting rtg-router by hand as deploy/README.md's
/// one-machine try does: without RUST_LOG (or with RUST_LOG=error) the
/// audit trail wrote nothing, its warnings dropped by the printed log's
/// filter. It is written whatever RUST_LOG says; only a RUST_LOG naming
/// it (`rtg_router::audit=off`) silences it.
#[test]
fn the_audit_trail_is_written_whatever_rust_log_says() {
    let (_test_site, site) = site("audit-levels");
    let good = variant(&site, "monitor", "good", |t| t);
    let wrong = variant(&site, "monitor", "wrong", |t| {
        let at = t.find("password: \"").unwrap() + "password: \"".len();
        format!("{}x{}", &t[..at], &t[at..])
    });
    for rust_log in [None, Some("error"), Some("rtg_router::audit=off")] {
        let mut children = Children::default();
        let mut command = Command::new(demo());
        command
            .args(["router", "run", "--config"])
            .arg(site.router_config())
            .env_remove("RUST_LOG")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        if let Some(level) = rust_log {
            command.env("RUST_LOG", level);
        }
        let router = children.push("router", command.spawn().unwrap());
        // Up when the right credentials connect (nothing is logged at
        // these levels to say so).
        let deadline = Instant::now() + Duration::from_secs(30);
        while open(&good).is_err() {
            children.check_running().unwrap();
            assert!(Instant::now() < deadline, "the router never answered");
            std::thread::sleep(Duration::from_millis(100));
        }
        open(&wrong).expect_err("a wrong password connected");
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut log = children.stderr_of(router);
        while !log.contains("unauthorized: failed login") && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
            log = children.stderr_of(router);
        }
        children.kill(router);
        let written = log.contains("unauthorized: failed login");
        assert_eq!(
            written,
            rust_log != Some("rtg_router::audit=off"),
            "RUST_LOG={rust_log:?}: the audit line {}:\n{log}",
            if written { "written" } else { "missing" }
        );
    }
}
