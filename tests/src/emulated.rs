//! A crane's real gateway against plant-sim's emulated CAN crane
//! (`plant-sim serve-can`, over socketcand), in real time and with no
//! controller (the gateway's watchdog holds the couple; operator commands
//! work all the same), for the tests of who may command a crane: the
//! gateway started with the site's operator roster, the way its unit does.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use lab::distributed::Children;
use protocol::CraneId;

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// ci-short lengthened to 600 s and the full-size crane file made crane
/// `crane`'s, with the drives' and the gateway's timeouts patient (a
/// second, not 100 ms), in `dir`: (scenario, CAN config). What these tests check is who may
/// command, and a machine busy with other tests must not trip the drives
/// meanwhile (it did once: EMCY 0x8250, the RPDO timeout).
pub fn patient_crane_files(dir: &Path, crane: CraneId) -> anyhow::Result<(PathBuf, PathBuf)> {
    let scenario = dir.join("scenario.toml");
    let text = std::fs::read_to_string(root().join("scenarios/ci-short.toml"))?;
    anyhow::ensure!(
        text.contains("duration_s = 6.0"),
        "ci-short's duration changed"
    );
    std::fs::write(
        &scenario,
        text.replace("duration_s = 6.0", "duration_s = 600.0"),
    )?;
    let can_file = dir.join("can.toml");
    let mut can = std::fs::read_to_string(root().join("deploy/can/full-size.toml"))?;
    let crane = crane.to_string();
    for (key, value) in [
        ("crane", crane.as_str()),
        ("node_loss_ms", "1000"),
        ("drive_consumer_heartbeat_ms", "1000"),
        ("drive_rpdo_timeout_ms", "1000"),
        ("bring_up_budget_ms", "4000"),
        ("sdo_timeout_ms", "1000"),
    ] {
        let line = can
            .lines()
            .find(|l| l.starts_with(&format!("{key} = ")))
            .with_context(|| format!("{key} in full-size.toml"))?
            .to_owned();
        can = can.replace(&line, &format!("{key} = {value}"));
    }
    std::fs::write(&can_file, can)?;
    Ok((scenario, can_file))
}

/// The emulated crane and its gateway, as `children`' indices.
pub struct GatewayOnEmulatedCrane {
    /// `plant-sim serve-can`.
    pub plant: usize,
    /// `rtg-gateway run`.
    pub gateway: usize,
}

/// Starts crane `crane`'s emulated CAN devices and its gateway, each from
/// `program` (the test binary, or it inside the crane PC's namespace),
/// the gateway on `zenoh_config` checking operator commands against
/// `roster`, and waits until both drives are enabled.
pub fn start_gateway(
    children: &mut Children,
    program: impl Fn() -> Command,
    (dir, crane): (&Path, CraneId),
    (zenoh_config, roster): (&Path, &Path),
) -> anyhow::Result<GatewayOnEmulatedCrane> {
    let (scenario, can_file) = patient_crane_files(dir, crane)?;
    let plant = program()
        .args(["plant-sim", "serve-can", "--listen", "127.0.0.1:0"])
        .arg("--scenario")
        .arg(&scenario)
        .arg("--can-config")
        .arg(&can_file)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting plant-sim serve-can")?;
    let plant = children.push(&format!("crane {crane}'s plant-sim serve-can"), plant);
    let url =
        children.wait_for_stderr_line(plant, "emulated crane on ", Duration::from_secs(20))?;
    let gateway = program()
        .args(["gateway", "run", "--crane", &crane.to_string()])
        .arg("--config")
        .arg(&can_file)
        .args(["--bus", url.trim()])
        .arg("--zenoh-config")
        .arg(zenoh_config)
        .arg("--operators")
        .arg(roster)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting the gateway")?;
    let gateway = children.push(&format!("crane {crane}'s gateway"), gateway);
    let deadline = Instant::now() + Duration::from_secs(30);
    while !children
        .stderr_of(gateway)
        .contains("drives in Operation enabled")
    {
        children.check_running()?;
        if Instant::now() > deadline {
            bail!("crane {crane}'s gateway did not enable its drives within 30 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(GatewayOnEmulatedCrane { plant, gateway })
}

/// Runs a console's command (`rtg-ctl ...`) to its end: its stdout if it
/// succeeded, else its stderr (what it says to the operator) as the error.
pub fn console_output(mut command: Command) -> Result<String, String> {
    let out = command
        .output()
        .map_err(|e| format!("running {command:?}: {e}"))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).into_owned())
    }
}
