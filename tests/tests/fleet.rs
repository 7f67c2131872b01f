//! A fleet through one router: ten simulated cranes (one plant-sim process
//! each, or one process for all), one controller serving all ten, a monitor recording every crane,
//! all clients of the site's router with authentication and access control.
//! Each crane settles as it does alone (within 10 percent: a sample the
//! loop drops under load is counted, not waited for), and no message
//! crosses cranes.

use std::path::Path;
use std::time::Duration;

use controller::LawName;
use lab::distributed::{self, read_record, Children, Launcher, LoopSpec, RouterClients};
use rtg_tests::site::TestSite;

fn demo() -> &'static str {
    env!("CARGO_BIN_EXE_rtg-testbed")
}

#[test]
fn ten_cranes_through_one_router_each_settle_and_nothing_crosses() {
    ten_cranes_through_one_router(false);
}

/// The same fleet simulated by one plant-sim process (a thread per crane,
/// one Zenoh session).
#[test]
fn ten_cranes_of_one_plant_process_each_settle_and_nothing_crosses() {
    ten_cranes_through_one_router(true);
}

fn ten_cranes_through_one_router(plants_in_one_process: bool) {
    let site = TestSite::new("fleet").unwrap();
    let work = tempfile::tempdir().unwrap();
    let mut children = Children::default();
    site.start_router(&mut children, Path::new(demo())).unwrap();
    let recording = work.path().join("recording");
    let recorder = site
        .start_recorder(
            &mut children,
            Path::new(demo()),
            &["--mcap-only"],
            &recording,
        )
        .unwrap();

    // Each test its own cranes: the two may share a machine, never keys.
    let first = if plants_in_one_process { 221 } else { 201 };
    let cranes: Vec<u32> = (first..first + 10).collect();
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/ci-short.toml");
    let spec = LoopSpec {
        scenario: scenario.clone(),
        law: LawName::Irl,
        cranes: cranes.clone(),
        deadline_ms: 2000,
        work_dir: work.path().join("loop"),
        realtime: false,
        spin_us: 0,
        realtime_priority: None,
        loop_cpus: None,
        controller_connect: vec![],
        via_router: Some(RouterClients {
            plant: site.client("gateway"),
            controller: site.client("controller"),
            plants_in_one_process,
        }),
    };
    let launcher = Launcher {
        plant: (demo().into(), vec!["plant-sim".into(), "serve".into()]),
        controller: (demo().into(), vec!["controller".into()]),
    };
    let outcome = distributed::run_lockstep(&launcher, &spec, Duration::from_secs(600)).unwrap();

    // Alone, in-process: what each crane must match.
    let alone = lab::experiment::run(
        &lab::scenario::Scenario::load(&scenario, &[]).unwrap(),
        LawName::Irl,
        || {},
        None::<&mut protocol::record::RecordWriter<std::io::Sink>>,
    )
    .and_then(lab::experiment::Run::completed)
    .unwrap();
    let (mut missed, mut worst_settle) = (0, 0.0f64);
    for (crane, plant) in cranes.iter().zip(&outcome.plants) {
        // Every sample is answered or counted as missed (through one
        // router, a loaded machine drops some under the loop's
        // drop-on-congestion QoS: a late sample is worth less than the
        // next one, and the plant holds its setpoint).
        assert_eq!(plant.samples, 601, "crane {crane}");
        assert_eq!(
            plant.commands_accepted + plant.missed_deadlines,
            plant.samples - 1,
            "crane {crane}: {plant:?}"
        );
        assert_eq!(plant.commands_rejected, 0, "crane {crane}: {plant:?}");
        let (states, commands) = read_record(&spec.record(*crane)).unwrap();
        assert!(states.iter().all(|s| s.crane_id == *crane));
        assert!(
            commands.iter().all(|c| c.crane_id == *crane),
            "crane {crane} accepted another crane's command"
        );
        let run = distributed::run_from_records(
            LawName::Irl,
            &spec.record(*crane),
            &spec
                .controller_records()
                .join(format!("crane-{crane}.rtgrun")),
            alone.metrics.settle_band_deg,
        )
        .unwrap();
        let settle = run.metrics.settling_time_s.expect("settles");
        let reference = alone.metrics.settling_time_s.expect("settles alone");
        assert!(
            (settle - reference).abs() <= 0.1 * reference,
            "crane {crane} settles in {settle} s, alone in {reference} s"
        );
        missed += plant.missed_deadlines;
        worst_settle = worst_settle.max(settle);
    }

    std::thread::sleep(Duration::from_millis(300));
    let printed = site.stop_recorder(&mut children, recorder).unwrap();
    let summary = &printed.recording;
    assert_eq!(summary.crossed, 0, "{summary:?}");
    let mut monitor_missed = 0;
    for crane in &cranes {
        let state = summary
            .channels
            .iter()
            .find(|c| c.topic == format!("/rtg/{crane}/state"))
            .unwrap_or_else(|| panic!("crane {crane} not recorded: {summary:?}"));
        let (first, last) = state.seq_range.unwrap();
        assert_eq!(
            state.messages + state.missing + first + (600 - last),
            601,
            "crane {crane}: every sample recorded or counted missing"
        );
        monitor_missed += state.missing + first + (600 - last);
    }
    eprintln!(
        "fleet ({}): 10 cranes settled within {worst_settle:.2} s ({:?} s alone), {missed} samples of 6010 unanswered in time; the monitor recorded {} messages on {} channels, {monitor_missed} states missed, {} dropped, none crossed",
        if plants_in_one_process { "one plant process" } else { "a plant process per crane" },
        alone.metrics.settling_time_s,
        summary.channels.iter().map(|c| c.messages).sum::<u64>(),
        summary.channels.len(),
        printed.dropped
    );
}
