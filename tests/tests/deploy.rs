//! The deployment's security, proven against a real router process started
//! from the shipped templates (deploy/zenoh/) with a site made at test
//! time: TLS only, every session authenticated by user and password,
//! access control deny by default.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use bench::distributed::{read_record, Children};
use net::zenoh::Wait;
use net::ZenohArgs;
use router::site::{make_site, Site, SiteSpec};

fn demo() -> &'static str {
    env!("CARGO_BIN_EXE_rtg-demo")
}

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// A free TCP port on loopback (bound, read, released: a router started
/// right after takes it).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn site(name: &str) -> (tempfile::TempDir, Site) {
    let tmp = tempfile::Builder::new()
        .prefix(&format!("rtg-deploy-{name}-"))
        .tempdir()
        .unwrap();
    let site = make_site(&SiteSpec {
        dir: tmp.path().join("site"),
        host: "127.0.0.1".into(),
        port: free_port(),
        listen_address: "127.0.0.1".into(),
        force: false,
    })
    .unwrap();
    (tmp, site)
}

/// Starts the router with access-control denials logged, and waits for it
/// to listen.
fn start_router(children: &mut Children, site: &Site) -> usize {
    let child = Command::new(demo())
        .args(["router", "run", "--config"])
        .arg(site.router_config())
        .env(
            "RUST_LOG",
            "zenoh::net::routing::interceptor::access_control=trace",
        )
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let index = children.push("router", child);
    children
        .wait_for_stderr_line(index, "router ", Duration::from_secs(20))
        .unwrap();
    index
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
/// none of them, and the router's log holds the denial.
#[test]
fn the_loop_runs_through_the_router_and_a_monitor_cannot_command() {
    let (_tmp, site) = site("loop");
    let mut children = Children::default();
    let router = start_router(&mut children, &site);
    let scenario = root().join("scenarios/ci-short.toml");
    let crane = "41";
    let record = site.dir.join("plant.rtgrun");
    let plant = Command::new(demo())
        .args(["plant-sim", "serve", "--crane", crane, "--scenario"])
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
    // The rogue: authenticated, but as a monitor.
    let rogue = open(&site.client_config("monitor")).unwrap();
    let publisher = rogue
        .declare_publisher(protocol::keys::command(41))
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
        .arg(site.client_config("controller"))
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
            crane_id: 41,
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
    children.kill(router);
    let log = children.stderr_of(router);
    assert!(
        log.lines().any(|l| l.contains("Username(monitor)")
            && l.contains("is unauthorized to Put (ingress) on rtg/41/cmd")),
        "no denial in the router's log"
    );
}

/// A wrong password, no credentials, plain TCP to the TLS-only router: no
/// session. The same variant with the right password connects, so each
/// failure is the one named.
#[test]
fn wrong_credentials_no_credentials_and_plain_tcp_cannot_connect() {
    let (_tmp, site) = site("auth");
    let mut children = Children::default();
    start_router(&mut children, &site);
    let good = variant(&site, "monitor", "good", |t| t);
    open(&good).expect("the right credentials connect");
    let wrong = variant(&site, "monitor", "wrong", |t| {
        let at = t.find("password: \"").unwrap() + "password: \"".len();
        format!("{}x{}", &t[..at], &t[at..])
    });
    assert!(open(&wrong).is_err(), "a wrong password connected");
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
    assert!(
        open(&anonymous).is_err(),
        "a session without credentials connected"
    );
    let plain = variant(&site, "monitor", "plain", |t| t.replace("\"tls/", "\"tcp/"));
    assert!(
        open(&plain).is_err(),
        "plain TCP reached the TLS-only router"
    );
}
