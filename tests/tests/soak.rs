//! The soak: the loop in real time at 100 Hz with impairment on (2 ms
//! delay, 3 ms jitter, 1 % loss and bursts each way). RTG_SOAK_S sets its
//! length (40 s by default, the CI version; BENCHMARKS.md has a 10-minute
//! run). It asserts what does not depend on the machine's noise: the
//! services' memory does not grow (RSS a few seconds in and at the end),
//! and every sample is accounted for (published when the link delivered
//! it, or lost by the impairment, counted). Latency is reported, not
//! asserted: the round trip's p99 over the first and the last minute (or
//! the first and last sixth of a shorter run).

use std::path::Path;
use std::time::{Duration, Instant};

use controller::LawName;
use lab::distributed::{self, Children, Launcher, LoopSpec};

/// A process's resident set, KiB. A reading that cannot be made fails the
/// test: a 0 in its place would pass the memory-growth check (issue 37).
fn rss_kib(pid: u32) -> u64 {
    let path = format!("/proc/{pid}/status");
    let status = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or_else(|| panic!("{path} has no VmRSS line: {status}"))
}

fn p99_us(mut v: Vec<u64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_unstable();
    v[(v.len() * 99 / 100).min(v.len() - 1)] as f64 / 1e3
}

#[test]
fn soak_with_impairment_holds_memory_and_accounts_for_every_sample() {
    let seconds: f64 = std::env::var("RTG_SOAK_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40.0);
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/ci-short.toml"),
    )
    .unwrap();
    let scenario = dir.path().join("soak.toml");
    std::fs::write(
        &scenario,
        text.replace("duration_s = 6.0", &format!("duration_s = {seconds:.1}"))
            + "\n[impairment]\nseed = 5\ndelay_ms = 2.0\njitter_ms = 3.0\nloss = 0.01\n\
               burst_enter = 0.002\nburst_exit = 0.5\n",
    )
    .unwrap();
    let crane = 80_000 + std::process::id() % 10_000;
    let demo = std::path::PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed"));
    let launcher = Launcher {
        plant: (demo.clone(), vec!["plant-sim".into(), "serve".into()]),
        controller: (demo, vec!["controller".into()]),
    };
    let spec = LoopSpec {
        scenario: scenario.clone(),
        law: LawName::Irl,
        cranes: vec![crane],
        deadline_ms: 1000,
        work_dir: dir.path().join("loop"),
        realtime: true,
        spin_us: 0,
        realtime_priority: None,
        loop_cpus: None,
        controller_connect: vec![],
        via_router: None,
    };
    let mut children = Children::default();
    let plant = distributed::start_plants(&launcher, &spec, &mut children).unwrap()[0];
    let controller = children.push(
        "controller",
        distributed::start_controller(&launcher, &spec).unwrap(),
    );
    let (plant_pid, controller_pid) = (children.pid(plant), children.pid(controller));
    let started = Instant::now();
    let sample_rss = |at: f64, children: &mut Children| {
        while started.elapsed().as_secs_f64() < at {
            children.check_running().unwrap();
            std::thread::sleep(Duration::from_millis(100));
        }
        (rss_kib(plant_pid), rss_kib(controller_pid))
    };
    let early = sample_rss(5.0, &mut children);
    let late = sample_rss(seconds - 1.0, &mut children);
    let out = children
        .wait_output(plant, Duration::from_secs_f64(seconds + 60.0))
        .unwrap();
    let summary: plant_sim::service::ServeSummary = serde_json::from_str(out.trim()).unwrap();
    let _ = children.wait_output(controller, Duration::from_secs(30));

    let report = summary.impairment.clone().expect("an impaired run");
    let expected_samples = (seconds / 0.01).round() as u64 + 1;
    // Every sample taken went into the state link; each was published
    // (delivered, duplicates included), lost (counted), or still in flight
    // at the end (a few, at most the link's delay).
    assert_eq!(report.states.sent, expected_samples, "{report:?}");
    assert_eq!(summary.samples, report.states.delivered, "{summary:?}");
    let lost = report.states.lost_random + report.states.lost_burst;
    let accounted = report.states.delivered - report.states.duplicated + lost;
    assert!(
        accounted <= report.states.sent && report.states.sent - accounted <= 5,
        "{report:?}"
    );
    // Commands: each that reached the plant went into the command link;
    // each the link delivered met the gate.
    assert_eq!(
        report.commands.delivered,
        report.accepted + report.rejected.values().sum::<u64>(),
        "{report:?}"
    );
    // Memory: no growth beyond allocator noise.
    let growth = |(a, b): (u64, u64)| b.saturating_sub(a);
    let (plant_growth, controller_growth) = (growth((early.0, late.0)), growth((early.1, late.1)));
    let rtt = distributed::round_trips(&spec.record(crane)).unwrap();
    let window = (rtt.len() / 6).min(6000);
    eprintln!(
        "soak {seconds} s: {} samples, {} lost by the link, {} missed periods, {} watchdog trips; \
         RSS plant {} -> {} KiB, controller {} -> {} KiB; round trip p99 first {:.0} us, last {:.0} us",
        summary.samples,
        lost,
        summary.missed_deadlines,
        summary.watchdog_trips,
        early.0,
        late.0,
        early.1,
        late.1,
        p99_us(rtt[..window].to_vec()),
        p99_us(rtt[rtt.len() - window..].to_vec())
    );
    assert!(plant_growth < 4096, "plant RSS grew by {plant_growth} KiB");
    assert!(
        controller_growth < 4096,
        "controller RSS grew by {controller_growth} KiB"
    );
}
