//! The real kernel's CAN stack (issue 20): the HIL chain on Linux's own
//! SocketCAN, in a virtual machine with Debian's kernel (tests/vm/run.sh;
//! this machine's kernel has no CAN), checked against the socketcand run
//! of the same scenario and against can-utils, which we did not write.
//!
//! Every process of the guest's run (the emulated crane on vcan0, the
//! gateway's SocketCAN backend, the controller, candump) runs in the
//! guest; the host compares.

use std::path::{Path, PathBuf};
use std::process::Command;

use protocol::StateSample;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Runs `script` (bash) in the VM with `dir` writable; its output and
/// whether it succeeded. A machine without the VM's packages fails the
/// test naming them (tests/vm/run.sh exits 3).
fn in_vm(dir: &Path, timeout_s: u32, script: &str) -> (bool, String) {
    let out = Command::new(root().join("tests/vm/run.sh"))
        .args(["--timeout", &timeout_s.to_string(), "--rwdir"])
        .arg(dir)
        .args(["--", "bash", "-c", script])
        .output()
        .expect("running tests/vm/run.sh");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert_ne!(out.status.code(), Some(3), "{text}");
    (out.status.success(), text)
}

/// The states and commands of a gateway record, wall times zeroed.
fn samples(record: &Path) -> (Vec<StateSample>, Vec<(u64, u64)>) {
    let (states, commands) = bench::distributed::read_record(record)
        .unwrap_or_else(|e| panic!("{}: {e:#}", record.display()));
    let states = states
        .into_iter()
        .map(|s| StateSample {
            publish_unix_ns: 0,
            ..s
        })
        .collect();
    let commands = commands
        .into_iter()
        .map(|c| (c.answers_state_seq, c.skew_displacement_m.to_bits()))
        .collect();
    (states, commands)
}

/// Lockstep on paper-digital (a short run: software emulation is slow),
/// through the gateway's SocketCAN backend and the emulated crane on the
/// guest's vcan0: the same state samples (every field: seq, sample time,
/// twist angle and rate, rope length, both skew positions, status) and the
/// same commands, bit for bit, as through socketcand on the host. can-utils'
/// `candump -l` records the bus independently, without direction marks;
/// `rtg-gateway replay` of that log with the gateway's record reproduces
/// every sample exactly.
#[test]
#[ignore = "needs qemu, Debian's kernel, can-utils and virtme-ng: ./test.sh sets it up"]
fn the_hil_chain_over_the_kernels_vcan0_equals_the_socketcand_run() {
    let dir = root().join(format!("target/vm/hil-vcan0-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(root().join("scenarios/paper-digital.toml")).unwrap();
    let scenario = dir.join("short.toml");
    std::fs::write(
        &scenario,
        text.replace("duration_s = 45.0", "duration_s = 1.0"),
    )
    .unwrap();
    let demo = env!("CARGO_BIN_EXE_rtg-demo");
    let args = |keep: &Path| {
        format!(
            "{demo} --scenario {} --hil full-size --controller irl --deadline-ms 30000 --keep {}",
            scenario.display(),
            keep.display()
        )
    };

    // The host: socketcand.
    let host = dir.join("host");
    let out = Command::new("bash")
        .args(["-c", &args(&host)])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // The guest: vcan0, candump beside it. The chain's work directory is
    // the guest's own /tmp (a Unix socket does not live on the shared
    // folder), copied out at the end.
    let guest_script = format!(
        "set -e; cd {dir}; candump -l vcan0 & candump=$!; sleep 0.5; \
         {run} --can-interface vcan0 || {{ kill $candump; cp -r /tmp/guest {dir}/guest 2>/dev/null; exit 1; }}; \
         sleep 0.2; kill -INT $candump; wait $candump || true; \
         mv candump-*.log {dir}/candump.log; cp -r /tmp/guest {dir}/guest",
        dir = dir.display(),
        run = args(Path::new("/tmp/guest")),
    );
    let (ok, output) = in_vm(&dir, 600, &guest_script);
    assert!(ok, "the guest's run failed:\n{output}");
    eprintln!("{output}");

    let (host_states, host_commands) = samples(&host.join("hil-irl/gateway.rtgrun"));
    let guest_record = dir.join("guest/hil-irl/gateway.rtgrun");
    let (guest_states, guest_commands) = samples(&guest_record);
    assert_eq!(host_states.len(), 101, "every sample of the 1 s run");
    let first_difference = guest_states
        .iter()
        .zip(&host_states)
        .position(|(g, h)| g != h);
    assert_eq!(
        (guest_states.len(), first_difference),
        (host_states.len(), None),
        "the same samples on vcan0; the first that differs, guest then host: {:?}",
        first_difference.map(|i| (guest_states[i], host_states[i]))
    );
    assert_eq!(guest_commands, host_commands, "the same commands on vcan0");

    // candump's log, replayed through the gateway's cycle.
    let config = gateway::config::GatewayConfig::from_toml_str(
        &std::fs::read_to_string(root().join("deploy/can/full-size.toml")).unwrap(),
    )
    .unwrap();
    let open = |p: PathBuf| {
        std::io::BufReader::new(
            std::fs::File::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
        )
    };
    let replayed =
        gateway::replay::replay(&config, open(dir.join("candump.log")), open(guest_record))
            .unwrap();
    assert!(replayed.summary.exact(), "{:?}", replayed.summary);
    assert_eq!(replayed.summary.identical, 101, "{:?}", replayed.summary);
    let _ = std::fs::remove_dir_all(&dir);
}
