//! Operator commands signed by named operators, through a deployed site:
//! the router (access control), the gateway with the site's roster
//! (`--operators`) against plant-sim's emulated crane, and rtg-ctl with
//! each operator's config and key as make-site wrote them. The gateway
//! acts on a command only when it is signed by the operator it names, and
//! only once; a forged name, an unsigned command, a key of no operator of
//! the site, a replayed or a stale command is refused, touches nothing, and
//! says why to the console that sent it.

use std::os::unix::fs::PermissionsExt as _;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use lab::distributed::Children;
use net::zenoh::Wait;
use protocol::operator_auth::OperatorKey;
use protocol::{OperatorAction, OperatorCommand};
use rtg_tests::site::TestSite;

fn demo() -> &'static str {
    env!("CARGO_BIN_EXE_rtg-testbed")
}

fn root() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `rtg-ctl VERB --crane 1 --zenoh-config CONFIG [EXTRA]`: its stdout, or
/// its stderr as the error.
fn ctl(verb: &str, config: &Path, extra: &[&str]) -> Result<String, String> {
    let mut command = Command::new(demo());
    command
        .args(["ctl", verb, "--crane", "1", "--timeout-s", "10"])
        .arg("--zenoh-config")
        .arg(config)
        .args(extra);
    rtg_tests::emulated::console_output(command)
}

/// The gateway's status as JSON: (operator commands counted, the last
/// one's outcome detail, whether it was taken, whether disabled).
fn status(config: &Path) -> (u64, String, bool, bool) {
    let json = ctl("status", config, &["--json"]).unwrap();
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    let s = &v["status"];
    let outcome = &s["last_operator_outcome"];
    (
        s["operator_commands"].as_u64().unwrap(),
        outcome["detail"].as_str().unwrap_or("").to_owned(),
        outcome["taken"].as_bool().unwrap_or(false),
        s["disabled"].as_bool().unwrap(),
    )
}

/// Waits until the gateway has counted more than `after` operator
/// commands; its status then.
fn counted_after(config: &Path, after: u64) -> (u64, String, bool, bool) {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let s = status(config);
        if s.0 > after || Instant::now() > deadline {
            return s;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn only_commands_signed_by_a_named_operator_of_the_site_are_taken_once() {
    let test_site = TestSite::with_members("operators", &[1], &["alice", "bob"], &["cal"]).unwrap();
    let site = &test_site.site;
    let mut children = Children::default();
    let router = test_site
        .start_router(&mut children, Path::new(demo()))
        .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let crane = rtg_tests::emulated::start_gateway(
        &mut children,
        || Command::new(demo()),
        (tmp.path(), 1),
        (
            &site.crane_client_config("gateway", 1),
            &site.operator_roster(),
        ),
    )
    .unwrap();
    let gateway = crane.gateway;
    let alice = site.client_config(&site.operator_user("alice"));
    let bob = site.client_config(&site.operator_user("bob"));

    // Alice, with her config and the key beside it: taken, under her name.
    let out = ctl("disable", &alice, &[]).unwrap();
    assert!(out.contains("Disable delivered"), "{out}");
    let out = ctl("enable", &bob, &[]).unwrap();
    assert!(out.contains("Enable delivered"), "{out}");

    // Her config without her key: unsigned, refused, nothing touched.
    let unsigned = tmp.path().join("console.json5");
    std::fs::copy(&alice, &unsigned).unwrap();
    let err = ctl("disable", &unsigned, &["--operator", "alice"]).unwrap_err();
    assert!(
        err.contains("delivered and refused by the gateway: not authenticated: not signed"),
        "{err}"
    );
    // A key of no operator of the site's, under its own name.
    let mallory = tmp.path().join("mallory.key");
    let mallory_key = OperatorKey::from_seed("mallory", [9; 32]).unwrap();
    std::fs::write(&mallory, mallory_key.to_toml()).unwrap();
    std::fs::set_permissions(&mallory, std::fs::Permissions::from_mode(0o600)).unwrap();
    let err = ctl(
        "disable",
        &unsigned,
        &["--operator-key", mallory.to_str().unwrap()],
    )
    .unwrap_err();
    assert!(
        err.contains("mallory is not an operator of the site's roster"),
        "{err}"
    );
    // A key others can read is refused by rtg-ctl itself.
    std::fs::set_permissions(&mallory, std::fs::Permissions::from_mode(0o644)).unwrap();
    let err = ctl(
        "disable",
        &unsigned,
        &["--operator-key", mallory.to_str().unwrap()],
    )
    .unwrap_err();
    assert!(err.contains("is readable by others"), "{err}");

    // On the wire, with Alice's session: her signed command under Bob's
    // name, the same signed command twice, and one signed a minute ago.
    let session = net::open(&net::ZenohArgs {
        config: Some(alice.clone()),
        ..Default::default()
    })
    .unwrap();
    let publisher = session
        .declare_publisher(protocol::keys::operator(1))
        .wait()
        .unwrap();
    let alice_key =
        OperatorKey::from_toml(&std::fs::read_to_string(site.operator_key("alice")).unwrap())
            .unwrap();
    let signed = |age_s: u64| {
        let mut cmd = OperatorCommand {
            crane_id: 1,
            seq: 7,
            time_unix_ns: protocol::unix_now_ns() - age_s * 1_000_000_000,
            operator: String::new(),
            action: OperatorAction::Disable,
            signature: None,
        };
        alice_key.sign(&mut cmd);
        cmd
    };
    let offer = |cmd: &OperatorCommand| {
        let (before, ..) = status(&alice);
        publisher.put(protocol::encode(cmd)).wait().unwrap();
        counted_after(&alice, before)
    };
    let mut renamed = signed(0);
    renamed.operator = "bob".into();
    let (_, detail, taken, disabled) = offer(&renamed);
    assert!(
        !taken && !disabled && detail.contains("not bob's over this command"),
        "{detail}"
    );
    let stale = signed(60);
    let (_, detail, taken, disabled) = offer(&stale);
    assert!(
        !taken && !disabled && detail.contains("issued 60."),
        "{detail}"
    );
    let fresh = signed(0);
    let (_, detail, taken, disabled) = offer(&fresh);
    assert!(taken && disabled, "{detail}");
    ctl("enable", &alice, &[]).unwrap();
    let (_, detail, taken, disabled) = offer(&fresh);
    assert!(
        !taken && !disabled && detail.contains("replayed"),
        "{detail}"
    );
    drop(publisher);
    drop(session);

    // The commissioning console (issue 31): its enable and its release
    // into closed loop are refused by its duty, named; its twist test
    // reaches the cycle, which judges the crane (started, or refused as
    // not at rest), never its signature.
    let cal = site.client_config(&site.commissioner_user("cal"));
    for (verb, extra) in [("enable", &[][..]), ("test", &["--release"][..])] {
        let err = ctl(verb, &cal, extra).unwrap_err();
        assert!(
            err.contains("not permitted: cal is a commissioning console"),
            "{err}"
        );
    }
    let small = [
        "--signal",
        "step",
        "--amplitude-mm",
        "5",
        "--excite-s",
        "1",
        "--observe-s",
        "1",
    ];
    match ctl("test", &cal, &small) {
        Ok(out) => assert!(out.contains("twist test started"), "{out}"),
        Err(e) => assert!(
            e.contains("not at rest") && !e.contains("not authenticated"),
            "{e}"
        ),
    }

    // The gateway's log names who acted, from the signature, and what it
    // refused; the roster's names at start.
    children.kill(gateway);
    let log = children.stderr_of(gateway);
    let acted: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("operator command") && !l.contains("refused"))
        .collect();
    assert!(
        acted
            .iter()
            .any(|l| l.contains("alice") && l.contains("Disable"))
            && acted
                .iter()
                .any(|l| l.contains("bob") && l.contains("Enable")),
        "{log}"
    );
    assert!(
        log.contains("operator command refused: not authenticated"),
        "{log}"
    );
    assert!(log.contains(r#"["alice", "bob", "cal"]"#), "{log}");
    assert!(
        log.contains("operator command refused: not permitted"),
        "{log}"
    );
    children.kill(router);
}

/// A console written elsewhere can sign, and ours is checked by another
/// implementation: the PyPI `cryptography` package's Ed25519 (OpenSSL),
/// with the message layout written from the protocol's documents
/// (tests/python/operator_signature.py), signs a command that our
/// gateway's verifier takes, byte for byte the command our key makes
/// (Ed25519 is deterministic), and verifies ours; a changed field fails.
#[test]
#[ignore = "needs the PyPI cryptography package: ./test.sh sets it up"]
fn an_independent_ed25519_signs_what_ours_takes_and_verifies_what_ours_signs() {
    use protocol::operator_auth::{OperatorRoster, OperatorVerifier};
    let python = rtg_tests::external::python(&["cryptography"]);
    let script = root().join("tests/python/operator_signature.py");
    let run = |args: &[String]| {
        let out = Command::new(&python)
            .arg(&script)
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap().trim().to_owned()
    };
    let seed = [5u8; 32];
    let now = protocol::unix_now_ns();
    let printed = run(&[
        "sign".into(),
        seed.iter().map(|b| format!("{b:02x}")).collect(),
        "41".into(),
        "9".into(),
        now.to_string(),
        "alice".into(),
        "0".into(),
    ]);
    let (payload_hex, public) = printed.split_once(' ').unwrap();
    let payload: Vec<u8> = (0..payload_hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&payload_hex[i..i + 2], 16).unwrap())
        .collect();
    let theirs: OperatorCommand = protocol::decode(&payload).unwrap();
    assert_eq!(theirs.action, OperatorAction::AcknowledgeFault);
    let roster =
        OperatorRoster::from_toml(&format!("[operators]\nalice = \"{public}\"\n")).unwrap();
    assert_eq!(OperatorVerifier::new(roster, 0).admit(&theirs, now), Ok(()));

    let key = OperatorKey::from_seed("alice", seed).unwrap();
    assert_eq!(key.public_key_base64(), public);
    let mut ours = OperatorCommand {
        crane_id: 41,
        seq: 9,
        time_unix_ns: now,
        operator: String::new(),
        action: OperatorAction::AcknowledgeFault,
        signature: None,
    };
    key.sign(&mut ours);
    assert_eq!(protocol::encode(&ours), payload, "the same bytes");
    let hex = |cmd: &OperatorCommand| -> String {
        protocol::encode(cmd)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    };
    ours.seq = 10;
    key.sign(&mut ours);
    assert_eq!(
        run(&["verify".into(), public.into(), hex(&ours)]),
        "valid alice"
    );
    ours.action = OperatorAction::Enable;
    assert_eq!(
        run(&["verify".into(), public.into(), hex(&ours)]),
        "invalid"
    );
    // The actions about a node (wire version 4) carry its id after the
    // variant's index: signed there, taken here, and the other way.
    let printed = run(&[
        "sign".into(),
        seed.iter().map(|b| format!("{b:02x}")).collect(),
        "41".into(),
        "11".into(),
        now.to_string(),
        "alice".into(),
        "3:5".into(),
    ]);
    let payload_hex = printed.split_once(' ').unwrap().0;
    let mut confirm = OperatorCommand {
        seq: 11,
        action: OperatorAction::ConfirmSensor { node_id: 5 },
        ..ours.clone()
    };
    key.sign(&mut confirm);
    assert_eq!(hex(&confirm), payload_hex, "the same bytes");
    let mut bring_inside = OperatorCommand {
        seq: 12,
        action: OperatorAction::BringInsideTravel { node_id: 3 },
        ..ours.clone()
    };
    key.sign(&mut bring_inside);
    assert_eq!(
        run(&["verify".into(), public.into(), hex(&bring_inside)]),
        "valid alice"
    );
    bring_inside.action = OperatorAction::BringInsideTravel { node_id: 2 };
    assert_eq!(
        run(&["verify".into(), public.into(), hex(&bring_inside)]),
        "invalid",
        "the node id is signed"
    );
}
