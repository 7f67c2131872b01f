//! The shipped systemd units under a real systemd (issue 22, item 1): the
//! host's own systemd as PID 1 of a virtual machine (tests/vm/run.sh
//! --systemd), the deployment installed as deploy/README.md says
//! (tests/vm/units.sh), the loop started by `systemctl start` of the units
//! as shipped, sandbox and all, and still going after `systemctl restart
//! rtg-router`. Before the fix the router could not make its socket in the
//! read-only site directory and every service then failed.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
#[ignore = "needs qemu, Debian's kernel and virtme-ng: ./test.sh sets it up"]
fn the_shipped_units_start_the_loop_under_systemd_and_ride_out_a_router_restart() {
    let dir = root().join(format!("target/vm/units-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let out = Command::new(root().join("tests/vm/run.sh"))
        .args(["--systemd", "--cpus", "2", "--timeout", "720", "--rwdir"])
        .arg(&dir)
        .arg("--")
        .arg(root().join("tests/vm/units.sh"))
        .arg(&dir)
        .arg(env!("CARGO_BIN_EXE_rtg-testbed"))
        .arg(root())
        .output()
        .expect("running tests/vm/run.sh");
    let console =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert_ne!(out.status.code(), Some(3), "{console}");
    let read = |name: &str| std::fs::read_to_string(dir.join(name)).unwrap_or_default();
    let context = || {
        format!(
            "console:\n{console}\nphases (s since boot):\n{}\nunits:\n{}{}\njournal:\n{}{}",
            read("progress.txt"),
            read("units-started.txt"),
            read("units-resumed.txt"),
            read("journal.txt"),
            read("journal-at-timer.txt")
        )
    };
    assert!(out.status.success(), "{}", context());
    assert!(
        dir.join("started").exists(),
        "the loop did not come up: {}\n{}",
        read("status-started.txt"),
        context()
    );
    // The router's socket lives in its RuntimeDirectory, not in the site.
    assert!(
        read("runtime-dir.txt").contains("router.sock"),
        "{}",
        read("runtime-dir.txt")
    );
    assert!(
        dir.join("resumed").exists(),
        "the loop did not resume after the router's restart: {}\n{}",
        read("status-resumed.txt"),
        context()
    );
    // Only the router restarted: the others kept their process.
    let pids = |name: &str| -> Vec<(String, String)> {
        read(name)
            .lines()
            .map(|l| {
                let mut f = l.split_whitespace();
                let unit = f.next().unwrap_or_default().to_owned();
                let pid = f.find_map(|w| w.strip_prefix("pid=")).unwrap_or_default();
                (unit, pid.to_owned())
            })
            .collect()
    };
    let (started, resumed) = (pids("units-started.txt"), pids("units-resumed.txt"));
    assert_eq!(started.len(), 4, "{}", context());
    for ((unit, before), (_, after)) in started.into_iter().zip(resumed) {
        assert!(!before.is_empty() && before != "0", "{unit} has no process");
        if unit == "rtg-router.service" {
            assert_ne!(before, after, "the router was not restarted");
        } else {
            assert_eq!(before, after, "{unit} restarted with the router");
        }
    }
    // The loop closed again through the new router: commands answer
    // samples published after the restart began, and the gateway's state
    // directory took its CAN log and record.
    let restart_ns: u64 = read("restart-ns").trim().parse().expect("restart-ns");
    let (states, commands) = lab::distributed::read_record(&dir.join("run.rtgrun"))
        .unwrap_or_else(|e| panic!("the gateway's record: {e:#}\n{}", context()));
    let after: std::collections::HashSet<u64> = states
        .iter()
        .filter(|s| s.publish_unix_ns > restart_ns)
        .map(|s| s.seq)
        .collect();
    let answered = commands
        .iter()
        .filter(|c| after.contains(&c.answers_state_seq))
        .count();
    assert!(
        answered > 10,
        "{answered} commands after the router's restart ({} samples after it)\n{}",
        after.len(),
        context()
    );
    assert!(std::fs::metadata(dir.join("can.log")).is_ok_and(|m| m.len() > 0));
    // Normal operation (the loop, a restart, rtg-ctl status every few
    // seconds) leaves nothing in the audit trail: `journalctl -u
    // rtg-router -g unauthorized` shows attacks only.
    let journal = read("journal.txt");
    let noise: Vec<&str> = journal
        .lines()
        .filter(|l| l.contains("rtg-router[") && l.contains("unauthorized"))
        .collect();
    assert!(noise.is_empty(), "{noise:#?}");
    // A named operator's signed commands are taken, and logged with her
    // name; her config without her key is refused by the gateway.
    assert!(
        read("disable.txt").contains("Disable delivered"),
        "{}",
        read("disable.txt")
    );
    assert!(
        read("enable.txt").contains("Enable delivered"),
        "{}",
        read("enable.txt")
    );
    let unsigned = read("unsigned.txt");
    assert!(
        unsigned.contains("refused by the gateway: not authenticated: not signed"),
        "{unsigned}"
    );
    assert!(
        journal.lines().any(|l| l.contains("rtg-gateway@")
            && l.contains("operator command")
            && l.contains("alice")),
        "{journal}"
    );
    // The services' user reads the site's public files only: each unit
    // got its own client config as a credential.
    let as_rtg = read("as-rtg.txt");
    for secret in [
        "users.txt",
        "router.key",
        "gateway-41.json5",
        "controller-41.json5",
        "operator-alice.key",
    ] {
        assert!(as_rtg.contains(&format!("{secret} denied")), "{as_rtg}");
    }
    for public in ["operators.toml", "ca.crt"] {
        assert!(as_rtg.contains(&format!("{public} readable")), "{as_rtg}");
    }
    // The units run the services as docs/realtime.md measures them: the
    // loops' threads and Zenoh's on their path under SCHED_FIFO at the
    // unit's priority, the router's by its limits alone (no capability),
    // the emulated crane at normal priority.
    let threads = read("threads.txt");
    let fifo = |unit: &str, thread: &str, priority: &str| {
        threads.lines().any(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            f.len() == 5
                && f[0].starts_with(unit)
                && f[2] == "FF"
                && f[3] == priority
                && f[4].starts_with(thread)
        })
    };
    for (unit, priority) in [
        ("rtg-router", "60"),
        ("rtg-controller@", "70"),
        ("rtg-gateway@", "80"),
    ] {
        for thread in ["rx-", "tx-"] {
            assert!(
                fifo(unit, thread, priority),
                "{unit}: no {thread}* thread FF {priority}\n{threads}"
            );
        }
    }
    assert!(
        fifo("rtg-gateway@", gateway::heartbeat::THREAD_NAME, "80"),
        "{threads}"
    );
    // And no thread of Zenoh's pools left at the normal policy in them.
    let normal_zenoh: Vec<&str> = threads
        .lines()
        .filter(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            f.len() == 5
                && !f[0].starts_with("rtg-plant-sim@")
                && f[2] != "FF"
                && net::systemd::ZENOH_PATH_THREADS
                    .iter()
                    .any(|p| f[4].starts_with(p))
        })
        .collect();
    assert!(normal_zenoh.is_empty(), "{normal_zenoh:#?}");
    assert!(
        !journal.contains("normal scheduling") && !journal.contains("memory not locked"),
        "{journal}"
    );
    // Every unit's exposure as the running systemd rates it (at most 3,
    // "OK"; deploy/README.md has the table).
    let security = read("security.txt");
    assert_eq!(security.lines().count(), 4, "{security}");
    for line in security.lines() {
        let score: f64 = line
            .split("exposure level for ")
            .nth(1)
            .and_then(|r| r.split_whitespace().nth(1))
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("no score in {line}"));
        assert!(score <= 3.0, "{line}");
    }
    println!("{security}");
}
