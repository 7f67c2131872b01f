//! The distributed loop, with the real binaries (`rtg-plant-sim serve`,
//! `rtg-controller`) as separate processes talking over Zenoh.
//!
//! These tests are CPU-bound and share 2 cores, so they run one at a time
//! (the `LOOP` lock); each has its own crane ids and its own socket
//! directory, and no Zenoh session scouts, so they cannot hear each other or
//! anything else on the machine.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use controller::LawName;
use lab::distributed::{self, Children, Launcher, LoopSpec};
use lab::experiment;
use lab::scenario::Scenario;
use net::zenoh::Wait;
use protocol::{encode, keys, ActuatorCommand, CommandMode, CraneId, StateSample, StatusBits};

static LOOP: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    LOOP.lock().unwrap_or_else(|e| e.into_inner())
}

fn launcher() -> Launcher {
    let exe = std::env::current_exe().unwrap();
    let demo = PathBuf::from(env!("CARGO_BIN_EXE_rtg-testbed"));
    Launcher::workspace_binaries(&exe, &demo).unwrap_or_else(|why| {
        // Not built, or stale: rtg-demo runs the very same service code.
        eprintln!("the services run as rtg-demo: {why}");
        Launcher {
            plant: (demo.clone(), vec!["plant-sim".into(), "serve".into()]),
            controller: (demo, vec!["controller".into()]),
        }
    })
}

/// Crane ids unique to this test process and test.
fn crane(test: u32) -> CraneId {
    (std::process::id() % 100_000) * 100 + test
}

fn scenario_path(name: &str) -> PathBuf {
    PathBuf::from(format!(
        "{}/../scenarios/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
}

fn work_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rtg-loop-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn in_process(path: &Path, law: LawName) -> experiment::Run {
    let scenario = Scenario::load(path, &[]).unwrap();
    experiment::run::<std::io::Sink>(&scenario, law, || {}, None)
        .and_then(experiment::Run::completed)
        .unwrap()
}

/// The lockstep run's states equal the in-process run's, bit for bit, wall
/// times and the LOCKSTEP flag aside; and the commands too.
fn assert_same_run(
    label: &str,
    reference: &experiment::Run,
    states: &[StateSample],
    commands: &[ActuatorCommand],
) {
    assert_eq!(
        states.len(),
        reference.samples.len(),
        "{label}: sample count"
    );
    for (a, b) in states.iter().zip(&reference.samples) {
        let mut a = *a;
        a.publish_unix_ns = 0;
        a.crane_id = b.crane_id;
        a.status.set(StatusBits::LOCKSTEP, false);
        assert_eq!(&a, b, "{label}: sample {} differs", b.seq);
    }
    assert_eq!(
        commands.len(),
        reference.commands.len(),
        "{label}: command count"
    );
    for (a, b) in commands.iter().zip(&reference.commands) {
        assert_eq!(a.answers_state_seq, b.answers_state_seq, "{label}");
        assert_eq!(
            a.skew_displacement_m.to_bits(),
            b.skew_displacement_m.to_bits(),
            "{label}: command for sample {}",
            b.answers_state_seq
        );
    }
}

#[test]
fn lockstep_over_zenoh_reproduces_the_in_process_run_exactly() {
    let _serial = serial();
    let path = scenario_path("paper-digital");
    for (i, law) in [
        LawName::Lqr,
        LawName::Adaptive,
        LawName::Irl,
        LawName::IrlPi,
    ]
    .into_iter()
    .enumerate()
    {
        let c = crane(10 + i as u32);
        let spec = LoopSpec {
            scenario: path.clone(),
            law,
            cranes: vec![c],
            deadline_ms: 5000,
            work_dir: work_dir(law.key()),
            realtime: false,
            spin_us: 0,
            realtime_priority: None,
            loop_cpus: None,
            controller_connect: vec![],
            via_router: None,
        };
        let outcome =
            distributed::run_lockstep(&launcher(), &spec, Duration::from_secs(300)).unwrap();
        let plant = &outcome.plants[0];
        assert!(plant.deterministic, "{}: {plant:?}", law.key());
        assert_eq!(plant.samples, 4501);
        assert_eq!(plant.commands_rejected + plant.commands_malformed, 0);
        let reference = in_process(&path, law);
        let (states, commands) = distributed::read_record(&spec.record(c)).unwrap();
        assert_same_run(law.key(), &reference, &states, &commands);
        // The same metrics, timing aside.
        let rebuilt = distributed::run_from_records(
            law,
            &spec.record(c),
            &spec.controller_records().join(format!("crane-{c}.rtgrun")),
            1.0,
        )
        .unwrap();
        let (mut a, mut b) = (rebuilt.metrics, reference.metrics);
        a.step_time_ns_median = 0;
        b.step_time_ns_median = 0;
        assert_eq!(a, b, "{}", law.key());
        let _ = std::fs::remove_dir_all(&spec.work_dir);
    }
}

#[test]
fn two_cranes_served_by_one_controller_do_not_cross_talk() {
    let _serial = serial();
    let path = scenario_path("ci-short");
    let cranes = vec![crane(20), crane(21)];
    let spec = LoopSpec {
        scenario: path.clone(),
        law: LawName::Irl,
        cranes: cranes.clone(),
        deadline_ms: 5000,
        work_dir: work_dir("two-cranes"),
        realtime: false,
        spin_us: 0,
        realtime_priority: None,
        loop_cpus: None,
        controller_connect: vec![],
        via_router: None,
    };
    let outcome = distributed::run_lockstep(&launcher(), &spec, Duration::from_secs(120)).unwrap();
    let reference = in_process(&path, LawName::Irl);
    for (plant, &c) in outcome.plants.iter().zip(&cranes) {
        assert_eq!(plant.crane_id, c);
        assert!(plant.deterministic, "{plant:?}");
        // A command for the other crane would have been refused and counted.
        assert_eq!(plant.commands_rejected, 0, "crane {c}");
        let (states, commands) = distributed::read_record(&spec.record(c)).unwrap();
        assert!(states.iter().all(|s| s.crane_id == c));
        assert!(commands.iter().all(|x| x.crane_id == c));
        assert_same_run(&format!("crane {c}"), &reference, &states, &commands);
    }
    assert_eq!(outcome.controller.len(), 2);
    for s in &outcome.controller {
        assert_eq!(s.samples_used, 601, "{s:?}");
        assert_eq!(s.samples_rejected + s.samples_malformed, 0, "{s:?}");
    }
    let _ = std::fs::remove_dir_all(&spec.work_dir);
}

/// A Zenoh session of the test's own, connected to the given sockets, that
/// tracks the newest state seq of a crane.
struct Observer {
    session: net::zenoh::Session,
    latest: Arc<AtomicU64>,
    _sub: net::zenoh::pubsub::Subscriber<()>,
}

impl Observer {
    fn new(connect: &[String], listen: &[String], crane: CraneId) -> Self {
        let args = net::ZenohArgs {
            connect: connect.to_vec(),
            listen: listen.to_vec(),
            ..Default::default()
        };
        let session = net::open(&args).unwrap();
        let latest = Arc::new(AtomicU64::new(0));
        let l = latest.clone();
        let sub = session
            .declare_subscriber(keys::state(crane))
            // The plant's samples, not what this session publishes itself.
            .allowed_origin(net::zenoh::sample::Locality::Remote)
            .callback(move |s| {
                if let Ok(state) = protocol::decode::<StateSample>(&s.payload().to_bytes()) {
                    l.fetch_max(state.seq, Ordering::SeqCst);
                }
            })
            .wait()
            .unwrap();
        Observer {
            session,
            latest,
            _sub: sub,
        }
    }

    /// Records every message on `keys` from now on, with its receive time.
    fn record(&self, keys: &[String]) -> Recording {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let subs = keys
            .iter()
            .map(|key| {
                let seen = seen.clone();
                self.session
                    .declare_subscriber(key.clone())
                    .callback(move |s| {
                        if let Ok(m) = protocol::Message::decode_any(&s.payload().to_bytes()) {
                            seen.lock().unwrap().push((protocol::unix_now_ns(), m));
                        }
                    })
                    .wait()
                    .unwrap()
            })
            .collect();
        Recording { seen, _subs: subs }
    }

    fn wait_for_seq(&self, seq: u64, children: &mut Children) {
        let deadline = Instant::now() + Duration::from_secs(60);
        while self.latest.load(Ordering::SeqCst) < seq {
            children.check_running().unwrap();
            assert!(
                Instant::now() < deadline,
                "the plant never reached sample {seq}"
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

/// What an [`Observer`] saw on some keys.
struct Recording {
    seen: Arc<Mutex<Vec<(u64, protocol::Message)>>>,
    _subs: Vec<net::zenoh::pubsub::Subscriber<()>>,
}

impl Recording {
    /// Everything seen, in order of arrival; the recording stops.
    fn finish(self) -> Vec<(u64, protocol::Message)> {
        let seen = self.seen.clone();
        drop(self);
        let out = seen.lock().unwrap().clone();
        out
    }
}

#[test]
fn a_killed_controller_trips_the_watchdog_and_a_restart_resumes_bumplessly() {
    let _serial = serial();
    let path = scenario_path("ci-short");
    let c = crane(30);
    let spec = LoopSpec {
        scenario: path.clone(),
        law: LawName::Lqr,
        cranes: vec![c],
        deadline_ms: 30,
        work_dir: work_dir("kill"),
        realtime: false,
        spin_us: 0,
        realtime_priority: None,
        loop_cpus: None,
        controller_connect: vec![],
        via_router: None,
    };
    let l = launcher();
    let mut children = Children::default();
    let plants = distributed::start_plants(&l, &spec, &mut children).unwrap();
    // The observer is linked to the plant before the controller exists, so
    // that the run cannot be over before it is watched.
    let observer = Observer::new(&[spec.plant_endpoint(c)], &[], c);
    let controller = children.push(
        "controller",
        distributed::start_controller(&l, &spec).unwrap(),
    );
    observer.wait_for_seq(150, &mut children);
    children.kill(controller);
    observer.wait_for_seq(200, &mut children);
    children.replace(
        controller,
        distributed::start_controller(&l, &spec).unwrap(),
    );
    let out = children
        .wait_output(plants[0], Duration::from_secs(120))
        .unwrap();
    let summary: plant_sim::service::ServeSummary = serde_json::from_str(out.trim()).unwrap();
    drop(observer);
    assert!(
        !summary.deterministic,
        "a run with misses is reported as not deterministic"
    );
    assert!(summary.watchdog_trips >= 1, "{summary:?}");

    let (states, commands) = distributed::read_record(&spec.record(c)).unwrap();
    let answered: std::collections::HashSet<u64> =
        commands.iter().map(|c| c.answers_state_seq).collect();
    // The controller was killed after sample 150 was seen.
    let first_safe_stop = states
        .iter()
        .find(|s| s.seq >= 150 && s.status.contains(StatusBits::SAFE_STOP))
        .unwrap()
        .seq;
    // The outage that tripped it: the run of unanswered samples just before
    // (a loaded machine may miss an odd 30 ms deadline earlier on, which
    // is not the kill).
    let mut first_unanswered = first_safe_stop;
    while first_unanswered > 0 && !answered.contains(&(first_unanswered - 1)) {
        first_unanswered -= 1;
    }
    let k = 3; // [simulation] watchdog_periods
    assert!(
        first_safe_stop - first_unanswered <= k,
        "reaction after {} periods (unanswered from {first_unanswered}, safe stop at {first_safe_stop})",
        first_safe_stop - first_unanswered
    );

    // Bumpless everywhere: the applied skew never moves faster than the rate
    // limit (1 m/s at 10 ms), through the stop and the restart.
    let applied: Vec<f64> = states
        .iter()
        .map(|s| 0.5 * (s.skew_position_1_m - s.skew_position_2_m))
        .collect();
    let max_step = applied
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f64::max);
    assert!(
        max_step <= 1.0 * 0.01 + 1e-12,
        "a step of {max_step} m in one period"
    );

    // At rest within reaction + |u| / rate: the ramp from the applied value
    // at the trip to zero, and it stays there until the controller returns.
    let trip = first_safe_stop as usize;
    let u_trip = applied[trip - 1].abs();
    let ramp_periods = (u_trip / 0.01).ceil() as usize;
    let resumed = states
        .iter()
        .skip(trip)
        .position(|s| !s.status.contains(StatusBits::SAFE_STOP))
        .map(|i| i + trip)
        .expect("the restarted controller resumed the loop");
    let at_rest = trip + ramp_periods;
    assert!(
        at_rest < resumed,
        "the outage was too short to see the trolley at rest"
    );
    assert!(
        applied[at_rest..resumed].iter().all(|u| *u == 0.0),
        "not at rest after the ramp"
    );
    // After the restart, commands are accepted again, to the end of the run.
    assert!(
        answered.contains(&599),
        "the loop did not run to the end after the restart"
    );
    let _ = children.wait_output(controller, Duration::from_secs(20));
    let _ = std::fs::remove_dir_all(&spec.work_dir);
}

#[test]
fn malformed_and_foreign_payloads_are_counted_and_never_applied() {
    let _serial = serial();
    let path = scenario_path("ci-short");
    let c = crane(40);
    let dir = work_dir("rogue");
    let rogue_endpoint = format!("unixsock-stream/{}", dir.join("rogue.sock").display());
    let spec = LoopSpec {
        scenario: path.clone(),
        law: LawName::Adaptive,
        cranes: vec![c],
        deadline_ms: 5000,
        work_dir: dir,
        realtime: false,
        spin_us: 0,
        realtime_priority: None,
        loop_cpus: None,
        // The controller connects to the rogue too (peers do not route for
        // each other, so the rogue needs its own link to reach it).
        controller_connect: vec![rogue_endpoint.clone()],
        via_router: None,
    };
    let l = launcher();
    let mut children = Children::default();
    let plants = distributed::start_plants(&l, &spec, &mut children).unwrap();
    // The rogue is up before the controller, so the run cannot be over
    // before it acts.
    let rogue = Observer::new(&[spec.plant_endpoint(c)], &[rogue_endpoint], c);
    let controller = children.push(
        "controller",
        distributed::start_controller(&l, &spec).unwrap(),
    );
    rogue.wait_for_seq(50, &mut children);
    let cmd_pub = rogue
        .session
        .declare_publisher(keys::command(c))
        .wait()
        .unwrap();
    let state_pub = rogue
        .session
        .declare_publisher(keys::state(c))
        .wait()
        .unwrap();
    let valid = ActuatorCommand {
        crane_id: c,
        seq: 1 << 40,
        answers_state_seq: 0,
        state_receive_unix_ns: 0,
        publish_unix_ns: 0,
        skew_displacement_m: 0.3,
        mode: CommandMode::Track,
    };
    let garbage: Vec<Vec<u8>> = vec![
        vec![],
        vec![0xff; 3],
        vec![protocol::wire::WIRE_VERSION + 1, 2, 0, 0],
        encode(&valid)[..10].to_vec(),
        {
            let mut v = encode(&valid);
            v.push(0);
            v
        },
        encode(&StateSample {
            crane_id: c,
            ..in_process(&path, LawName::None).samples[0]
        }),
    ];
    let foreign = [
        ActuatorCommand {
            crane_id: c + 1,
            ..valid
        },
        ActuatorCommand {
            skew_displacement_m: f64::NAN,
            ..valid
        },
        ActuatorCommand {
            answers_state_seq: 1 << 30,
            ..valid
        },
    ];
    for _ in 0..10 {
        for g in &garbage {
            cmd_pub.put(g.clone()).wait().unwrap();
            state_pub.put(g.clone()).wait().unwrap();
        }
        for f in &foreign {
            cmd_pub.put(encode(f)).wait().unwrap();
        }
    }
    let out = children
        .wait_output(plants[0], Duration::from_secs(120))
        .unwrap();
    let plant: plant_sim::service::ServeSummary = serde_json::from_str(out.trim()).unwrap();
    let out = children
        .wait_output(controller, Duration::from_secs(20))
        .unwrap();
    let ctrl: controller::service::CraneSummary = serde_json::from_str(out.trim()).unwrap();
    drop(rogue);
    // Five of the six garbage payloads do not decode as a command (the
    // state sample decodes, as the wrong kind: also malformed); on the state
    // key, everything but the real state sample is malformed.
    assert_eq!(plant.commands_malformed, 60, "{plant:?}");
    assert_eq!(plant.commands_rejected, 30, "{plant:?}");
    assert_eq!(ctrl.samples_malformed, 50, "{ctrl:?}");
    // The rogue's one well-formed state (sample 0 of this crane, replayed)
    // is refused as out of order, before it can displace a real sample.
    assert_eq!(ctrl.samples_rejected, 10, "{ctrl:?}");
    assert!(plant.deterministic);
    let (states, commands) = distributed::read_record(&spec.record(c)).unwrap();
    assert_same_run(
        "rogue",
        &in_process(&path, LawName::Adaptive),
        &states,
        &commands,
    );
    let _ = std::fs::remove_dir_all(&spec.work_dir);
}

/// Real time at 100 Hz on ci-short: the loop settles into the band as the
/// in-process run does. Misses and latency are reported, not asserted (the
/// machine is shared and noisy; BENCHMARKS.md has the measured rates).
#[test]
fn real_time_at_100_hz_settles_like_the_in_process_run() {
    let _serial = serial();
    let path = scenario_path("ci-short");
    let c = crane(50);
    let spec = LoopSpec {
        scenario: path.clone(),
        law: LawName::Irl,
        cranes: vec![c],
        deadline_ms: 1000,
        work_dir: work_dir("realtime"),
        realtime: true,
        spin_us: 0,
        realtime_priority: None,
        loop_cpus: None,
        controller_connect: vec![],
        via_router: None,
    };
    let outcome = distributed::run_lockstep(&launcher(), &spec, Duration::from_secs(120)).unwrap();
    let plant = &outcome.plants[0];
    eprintln!(
        "real time, 100 Hz: {} of {} deadlines missed, {} overruns, round trip p50 {} us p99 {} us",
        plant.missed_deadlines,
        plant.samples - 1,
        plant.overruns,
        plant.round_trip.p50_ns / 1000,
        plant.round_trip.p99_ns / 1000
    );
    let reference = in_process(&path, LawName::Irl).metrics;
    let live = distributed::run_from_records(
        LawName::Irl,
        &spec.record(c),
        &spec.controller_records().join(format!("crane-{c}.rtgrun")),
        1.0,
    )
    .unwrap()
    .metrics;
    let settled = live
        .settling_time_s
        .expect("the real-time loop did not settle into +-1 deg");
    let expected = reference.settling_time_s.unwrap();
    assert!(
        settled <= expected + 0.5,
        "settled at {settled} s, in-process at {expected} s"
    );
    assert!(live.max_abs_u_m <= 0.4 + 1e-12);
    let _ = std::fs::remove_dir_all(&spec.work_dir);
}

/// Under `[impairment]` (delay, a Pareto jitter, random and burst loss,
/// duplicates, reordering), the lockstep run over Zenoh is the in-process
/// run: the controller answers the same states with the same commands, bit
/// for bit, and every state and command meets the same fate, as counted
/// by both.
#[test]
fn lockstep_under_impairment_reproduces_the_in_process_run_exactly() {
    let _serial = serial();
    let dir = work_dir("impaired");
    let path = dir.join("impaired.toml");
    let text = std::fs::read_to_string(scenario_path("ci-short")).unwrap();
    std::fs::write(
        &path,
        format!(
            "{text}\n[impairment]\nseed = 11\ndelay_ms = 2.0\njitter_ms = 3.0\njitter = \"pareto\"\n\
             loss = 0.05\nburst_enter = 0.01\nburst_exit = 0.3\nduplicate = 0.02\nreorder = 0.02\nreorder_ms = 15.0\n"
        ),
    )
    .unwrap();
    let c = crane(60);
    let spec = LoopSpec {
        scenario: path.clone(),
        law: LawName::Irl,
        cranes: vec![c],
        deadline_ms: 5000,
        work_dir: dir.clone(),
        realtime: false,
        spin_us: 0,
        realtime_priority: None,
        loop_cpus: None,
        controller_connect: vec![],
        via_router: None,
    };
    let outcome = distributed::run_lockstep(&launcher(), &spec, Duration::from_secs(300)).unwrap();
    let plant = &outcome.plants[0];
    assert!(plant.deterministic, "{plant:?}");
    let reference = in_process(&path, LawName::Irl);
    let expected = reference.impairment.clone().expect("an impaired run");
    assert_eq!(plant.impairment.as_ref(), Some(&expected));
    let lost = expected.states.lost_random + expected.states.lost_burst;
    assert!(lost > 10 && expected.states.duplicated > 0, "{expected:?}");
    assert!(expected.rejected.values().sum::<u64>() > 0, "{expected:?}");
    // The plant published the states its link delivered (and the last);
    // each is the in-process run's.
    let (states, commands) = distributed::read_record(&spec.record(c)).unwrap();
    assert_eq!(states.len() as u64, expected.answered + 1);
    for s in &states {
        let mut s = *s;
        s.publish_unix_ns = 0;
        s.crane_id = experiment::CRANE;
        s.status.set(StatusBits::LOCKSTEP, false);
        assert_eq!(s, reference.samples[s.seq as usize], "sample {}", s.seq);
    }
    // The controller's answers: one per delivered state, the same bits.
    let answers: Vec<_> = commands
        .iter()
        .filter(|c| c.answers_state_seq < reference.samples.len() as u64 - 1)
        .collect();
    assert_eq!(answers.len(), reference.commands.len());
    for (a, b) in answers.iter().zip(&reference.commands) {
        assert_eq!(a.answers_state_seq, b.answers_state_seq);
        assert_eq!(
            a.skew_displacement_m.to_bits(),
            b.skew_displacement_m.to_bits()
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// One hostile payload: random bytes, a valid encoding mutated (bytes
/// flipped, cut, extended), or a well-formed message with hostile values
/// (another crane, NaN or huge setpoints, seq far ahead).
fn hostile_payload(
    rng: &mut rand_chacha::ChaCha8Rng,
    crane: CraneId,
    latest: u64,
    seq: &mut u64,
    on_state_key: bool,
) -> Vec<u8> {
    use rand::Rng;
    let extreme = |rng: &mut rand_chacha::ChaCha8Rng| match rng.gen_range(0..6) {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => -1e300,
        3 => rng.gen_range(-100.0..100.0),
        4 => rng.gen_range(-1.0..1.0),
        _ => 0.0,
    };
    *seq += 1;
    let valid = if on_state_key {
        encode(&StateSample {
            crane_id: if rng.gen_bool(0.9) { crane } else { rng.gen() },
            seq: if rng.gen_bool(0.99) {
                latest
            } else {
                rng.gen()
            },
            // Likewise near its time (10 ms a sample): a time far ahead
            // would make every real sample "not advancing".
            sample_time_ns: (latest + rng.gen_range(0..3)) * 10_000_000,
            publish_unix_ns: rng.gen(),
            twist_angle_rad: extreme(rng),
            twist_rate_rad_s: extreme(rng),
            rope_length_m: extreme(rng),
            skew_position_1_m: extreme(rng),
            skew_position_2_m: extreme(rng),
            status: StatusBits::empty(),
        })
    } else {
        encode(&ActuatorCommand {
            crane_id: if rng.gen_bool(0.9) { crane } else { rng.gen() },
            seq: (1 << 40) + *seq,
            answers_state_seq: if rng.gen_bool(0.9) { latest } else { rng.gen() },
            state_receive_unix_ns: rng.gen(),
            publish_unix_ns: rng.gen(),
            skew_displacement_m: extreme(rng),
            mode: if rng.gen_bool(0.9) {
                CommandMode::Track
            } else {
                CommandMode::Neutral
            },
        })
    };
    match rng.gen_range(0..4) {
        0 => (0..rng.gen_range(0..64)).map(|_| rng.gen()).collect(),
        1 => {
            let mut v = valid;
            for _ in 0..rng.gen_range(1..4) {
                let i = rng.gen_range(0..v.len());
                v[i] ^= 1 << rng.gen_range(0..8);
            }
            v
        }
        2 => {
            let mut v = valid;
            if rng.gen_bool(0.5) {
                v.truncate(rng.gen_range(0..v.len()));
            } else {
                v.extend((0..rng.gen_range(1..8)).map(|_| rng.gen::<u8>()));
            }
            v
        }
        _ => valid,
    }
}

/// Random and mutated payloads on a crane's command and state keys while
/// the loop runs in real time: 10^5 by default (the plant's run then lasts
/// 30 s; 2 x 10^5 took 51 s of CI's time), RTG_HOSTILE_PAYLOADS=1000000
/// for the full million (the run is as long as the count needs):
/// neither service panics; every payload is counted, as malformed, refused
/// by reason, or accepted (and clamped where its setpoint was outside the
/// limits); the plant's servo is never sent a setpoint past the travel
/// (counted before its own clamp, where the check can fail) and the
/// trolleys never move faster than the rate limit.
#[test]
fn a_million_hostile_payloads_are_each_counted_and_never_move_the_trolleys_past_their_limits() {
    use rand::SeedableRng;
    let _serial = serial();
    let total: u64 = std::env::var("RTG_HOSTILE_PAYLOADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    let c = crane(70);
    let dir = work_dir("hostile");
    let path = dir.join("long.toml");
    let text = std::fs::read_to_string(scenario_path("ci-short")).unwrap();
    // Long enough for the count at a debug build's 5000 payloads/s, and
    // not much longer: the plant runs its scenario to the end.
    let duration_s = (total as f64 / 5000.0 + 10.0).ceil();
    std::fs::write(
        &path,
        text.replace("duration_s = 6.0", &format!("duration_s = {duration_s:.1}")),
    )
    .unwrap();
    let rogue_endpoint = format!("unixsock-stream/{}", dir.join("rogue.sock").display());
    let spec = LoopSpec {
        scenario: path.clone(),
        law: LawName::Irl,
        cranes: vec![c],
        deadline_ms: 1000,
        work_dir: dir,
        realtime: true,
        spin_us: 0,
        realtime_priority: None,
        loop_cpus: None,
        controller_connect: vec![rogue_endpoint.clone()],
        via_router: None,
    };
    let mut l = launcher();
    // The plant runs its scenario to the end whatever the rogue did to
    // the loop, so that every count is read.
    l.plant.1.extend(["--give-up-after-s".into(), "600".into()]);
    let mut children = Children::default();
    let plants = distributed::start_plants(&l, &spec, &mut children).unwrap();
    let rogue = Observer::new(&[spec.plant_endpoint(c)], &[rogue_endpoint], c);
    let controller = children.push(
        "controller",
        distributed::start_controller(&l, &spec).unwrap(),
    );
    rogue.wait_for_seq(20, &mut children);
    let publisher = |key: String| {
        rogue
            .session
            .declare_publisher(key)
            .congestion_control(net::zenoh::qos::CongestionControl::Block)
            .wait()
            .unwrap()
    };
    let (cmd_pub, state_pub) = (publisher(keys::command(c)), publisher(keys::state(c)));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(70);
    let (mut on_cmd, mut on_state, mut seq) = (0u64, 0u64, 0u64);
    let started = Instant::now();
    for i in 0..total {
        let latest = rogue.latest.load(Ordering::Relaxed);
        let state_key = i % 2 == 1;
        let payload = hostile_payload(&mut rng, c, latest, &mut seq, state_key);
        if state_key {
            state_pub.put(payload).wait().unwrap();
            on_state += 1;
        } else {
            cmd_pub.put(payload).wait().unwrap();
            on_cmd += 1;
        }
        if i % 10_000 == 0 {
            children.check_running().unwrap();
        }
    }
    let blast_s = started.elapsed().as_secs_f64();
    eprintln!("{total} hostile payloads in {blast_s:.1} s");
    assert!(
        blast_s < duration_s - 2.0,
        "the payloads took {blast_s:.0} s, the run lasts {duration_s} s: some arrived after the plant stopped"
    );
    let out = match children.wait_output(plants[0], Duration::from_secs_f64(duration_s + 60.0)) {
        Ok(out) => out,
        Err(e) => {
            let tail: Vec<String> = children
                .stderr_of(controller)
                .lines()
                .rev()
                .take(15)
                .map(str::to_owned)
                .collect();
            panic!(
                "{e:#}\ncontroller's stderr, last lines first:\n{}",
                tail.join("\n")
            );
        }
    };
    let plant: plant_sim::service::ServeSummary = serde_json::from_str(out.trim()).unwrap();
    let out = children
        .wait_output(controller, Duration::from_secs(30))
        .unwrap();
    let ctrl: controller::service::CraneSummary = serde_json::from_str(out.trim()).unwrap();
    drop(rogue);
    eprintln!("plant: {plant:?}\ncontroller: {ctrl:?}");
    if std::env::var("RTG_HOSTILE_DEBUG").is_ok() {
        let err = children.stderr_of(controller);
        let refused: Vec<&str> = err.lines().filter(|l| l.contains("refused")).collect();
        eprintln!(
            "{} refusals, last: {:?}",
            refused.len(),
            refused.iter().rev().take(5).collect::<Vec<_>>()
        );
    }

    // Every payload on the command key is counted: the rogue's all (sent
    // with CongestionControl::Block, so none is lost on the way), the
    // controller's but those its loop publisher dropped under this load (the
    // loop's QoS drops a late command rather than queue it) and the answer
    // to the last sample, which comes after the plant's end.
    let commands_seen = plant.commands_accepted
        + plant.commands_rejected
        + plant.commands_malformed
        + plant.commands_overflowed;
    let commands_sent = on_cmd + ctrl.commands_sent;
    assert!(
        commands_seen >= on_cmd && commands_seen <= commands_sent,
        "{commands_seen} of {commands_sent} commands counted: {plant:?}"
    );
    assert!(
        (commands_sent - commands_seen) * 100 <= ctrl.commands_sent,
        "{} of the controller's {} commands lost: {plant:?}",
        commands_sent - commands_seen,
        ctrl.commands_sent
    );
    assert_eq!(
        plant.commands_rejected,
        plant.commands_rejected_by_reason.values().sum::<u64>()
    );
    assert!(plant.commands_malformed > on_cmd / 4, "{plant:?}");
    assert!(
        plant.commands_clamped > 0,
        "hostile setpoints were clamped: {plant:?}"
    );
    // Every payload on the state key likewise: the rogue's all, the
    // plant's but those dropped under load (and one may still sit in the
    // controller's slot when it stops).
    let states_seen = ctrl.samples_malformed
        + ctrl.samples_rejected
        + ctrl.samples_used
        + ctrl.samples_overwritten;
    let states_sent = plant.samples + on_state;
    assert!(
        states_seen >= on_state
            && states_seen <= states_sent
            && (states_sent - states_seen) * 100 <= plant.samples,
        "{states_seen} of {states_sent} states counted: {ctrl:?}"
    );
    eprintln!(
        "unaccounted by the loop's drop-on-congestion QoS: {} commands, {} states",
        commands_sent - commands_seen,
        states_sent - states_seen
    );
    // The gate's setpoints, counted by the plant before its servo clamps
    // them to the travel (the trolleys' positions cannot pass it, so a
    // check on them could not fail); the trolleys, sample by sample,
    // never faster than the rate limit (1 m/s in ci-short; the servo is
    // ideal there, so its positions are the gate's rate-limited setpoints).
    assert_eq!(plant.setpoints_outside_travel, 0, "{plant:?}");
    let (states, _) = distributed::read_record(&spec.record(c)).unwrap();
    assert_eq!(states.len() as u64, plant.samples);
    for w in states.windows(2) {
        for (a, b) in [
            (w[0].skew_position_1_m, w[1].skew_position_1_m),
            (w[0].skew_position_2_m, w[1].skew_position_2_m),
        ] {
            let dt = (w[1].sample_time_ns - w[0].sample_time_ns) as f64 * 1e-9;
            assert!(
                (b - a).abs() <= 1.0 * dt + 1e-9,
                "sample {}: step {} m",
                w[1].seq,
                b - a
            );
        }
    }
    let _ = std::fs::remove_dir_all(&spec.work_dir);
}

/// A real-time LQR loop of one crane with an [`Observer`] between plant
/// and controller, recording the state, command and health keys.
struct ObservedLoop {
    spec: LoopSpec,
    children: Children,
    plant: usize,
    controller: usize,
    observer: Observer,
    recording: Recording,
}

impl ObservedLoop {
    fn start(c: CraneId, scenario: PathBuf, dir: PathBuf) -> Self {
        let observer_endpoint = format!("unixsock-stream/{}", dir.join("observer.sock").display());
        let spec = LoopSpec {
            scenario,
            law: LawName::Lqr,
            cranes: vec![c],
            deadline_ms: 1000,
            work_dir: dir,
            realtime: true,
            spin_us: 0,
            realtime_priority: None,
            loop_cpus: None,
            controller_connect: vec![observer_endpoint.clone()],
            via_router: None,
        };
        let l = launcher();
        let mut children = Children::default();
        let plant = distributed::start_plants(&l, &spec, &mut children).unwrap()[0];
        let observer = Observer::new(&[spec.plant_endpoint(c)], &[observer_endpoint], c);
        let recording = observer.record(&[keys::state(c), keys::command(c), keys::health(c)]);
        let controller = children.push(
            "controller",
            distributed::start_controller(&l, &spec).unwrap(),
        );
        ObservedLoop {
            spec,
            children,
            plant,
            controller,
            observer,
            recording,
        }
    }
}

/// A plant killed in the middle of a real-time run: the controller
/// reports it lost (a health event with an active NodeLost fault) within
/// 3 periods of the first missing sample's due time, and sends no command
/// after the answer to the last sample it had.
#[test]
fn a_killed_plant_is_reported_lost_and_no_longer_commanded() {
    let _serial = serial();
    let c = crane(80);
    let dir = work_dir("plant-killed");
    let ObservedLoop {
        spec,
        mut children,
        plant,
        controller,
        observer,
        recording,
    } = ObservedLoop::start(c, scenario_path("ci-short"), dir);
    observer.wait_for_seq(200, &mut children);
    children.kill(plant);
    // The controller leaves by itself once the plant is gone
    // (--until-plants-leave): 1 s of silence and no liveliness token.
    children
        .wait_output(controller, Duration::from_secs(30))
        .unwrap();
    let seen = recording.finish();
    let last_state = seen
        .iter()
        .filter_map(|(_, m)| match m {
            protocol::Message::State(s) => Some(*s),
            _ => None,
        })
        .max_by_key(|s| s.seq)
        .unwrap();
    let lost = seen
        .iter()
        .find_map(|(_, m)| match m {
            protocol::Message::Health(h)
                if h.fault
                    .is_some_and(|f| f.code == protocol::FaultCode::NodeLost && f.active) =>
            {
                Some(h.time_unix_ns)
            }
            _ => None,
        })
        .expect("the controller reported its plant lost");
    let period_ns = 10_000_000;
    let detectable = last_state.publish_unix_ns + period_ns;
    let reaction = lost.saturating_sub(detectable);
    eprintln!(
        "plant killed after sample {}: reported lost {:.1} ms after the next sample was due",
        last_state.seq,
        reaction as f64 / 1e6
    );
    assert!(
        reaction <= 3 * period_ns,
        "reported {reaction} ns after it was detectable"
    );
    for (received, m) in &seen {
        if let protocol::Message::Command(cmd) = m {
            assert!(cmd.answers_state_seq <= last_state.seq, "{cmd:?}");
            assert!(
                *received <= last_state.publish_unix_ns + period_ns,
                "a command {} ms after the last sample",
                (received - last_state.publish_unix_ns) / 1_000_000
            );
        }
    }
    drop(observer);
    let _ = std::fs::remove_dir_all(&spec.work_dir);
}

/// The crane's own state leaves what the controller accepts as possible
/// (a gust of some 40 times the skew couple's torque twists the paper's
/// almost undamped container past a quarter turn): the controller refuses
/// every sample from then on, commands nothing, and says so within 3
/// periods of the third refused sample (a health event with an active
/// StateRefused fault); the plant's watchdog holds the trolleys.
#[test]
fn a_state_past_the_plausible_range_is_reported_and_not_commanded() {
    let _serial = serial();
    let c = crane(90);
    let dir = work_dir("state-refused");
    let path = dir.join("gust.toml");
    let text = std::fs::read_to_string(scenario_path("ci-short")).unwrap()
        + "\n[[disturbance.gusts]]\nstart_s = 1.0\nduration_s = 1.0\npeak_torque_nm = 2.0e6\n";
    std::fs::write(&path, text).unwrap();
    let ObservedLoop {
        spec,
        mut children,
        plant,
        controller,
        observer,
        recording,
    } = ObservedLoop::start(c, path, dir);
    let plant: plant_sim::service::ServeSummary = serde_json::from_str(
        children
            .wait_output(plant, Duration::from_secs(60))
            .unwrap()
            .trim(),
    )
    .unwrap();
    children
        .wait_output(controller, Duration::from_secs(30))
        .unwrap();
    let seen = recording.finish();
    let implausible: Vec<StateSample> = seen
        .iter()
        .filter_map(|(_, m)| match m {
            protocol::Message::State(s)
                if s.twist_angle_rad.abs() > controller::crane::MAX_TWIST_RAD =>
            {
                Some(*s)
            }
            _ => None,
        })
        .collect();
    assert!(
        implausible.len() > 100,
        "the gust twists the container past a quarter turn for good"
    );
    let refused_at = seen
        .iter()
        .find_map(|(_, m)| match m {
            protocol::Message::Health(h)
                if h.fault
                    .is_some_and(|f| f.code == protocol::FaultCode::StateRefused && f.active) =>
            {
                Some(h.time_unix_ns)
            }
            _ => None,
        })
        .expect("the controller reported that it refuses its plant's state");
    let period_ns = 10_000_000;
    let detectable = implausible[2].publish_unix_ns;
    let reaction = refused_at.saturating_sub(detectable);
    eprintln!(
        "twist past pi/2 from sample {}: StateRefused {:.1} ms after the third refused sample; plant: {} watchdog trips",
        implausible[0].seq,
        reaction as f64 / 1e6,
        plant.watchdog_trips
    );
    assert!(
        refused_at > implausible[0].publish_unix_ns && reaction <= 3 * period_ns,
        "reported {reaction} ns after it was detectable"
    );
    let refused: std::collections::HashSet<u64> = implausible.iter().map(|s| s.seq).collect();
    for (_, m) in &seen {
        if let protocol::Message::Command(cmd) = m {
            assert!(
                !refused.contains(&cmd.answers_state_seq),
                "a command answers an impossible state: {cmd:?}"
            );
        }
    }
    assert!(plant.watchdog_trips > 0, "{plant:?}");
    drop(observer);
    let _ = std::fs::remove_dir_all(&spec.work_dir);
}

/// The controller's own filters (the service's seq filter with its resync,
/// controller::crane::StateFilter itself, then the law's checks) recover
/// from a burst of hostile states: replayed in-process, the same kind of
/// stream as the hostile-payload test sends, 20 per real sample for 10 s,
/// then the real samples alone; every one of those is used but the first
/// few the resync needs, and none is refused by the law. (A copy of the
/// filter this test kept, which counted every payload toward the resync,
/// had every one used: the shipped filter counts only an advancing stream,
/// so the real one, behind a forged seq far ahead, is followed again after
/// it has advanced RESYNC_AFTER_SAMPLES times; issue 37.)
#[test]
fn the_controllers_filters_recover_after_a_hostile_burst() {
    use rand::SeedableRng;
    let table: toml::Table = std::fs::read_to_string(scenario_path("ci-short"))
        .unwrap()
        .parse()
        .unwrap();
    let config = controller::ControllerConfig::from_table(&table).unwrap();
    let mut ctl = controller::CraneController::new(5, &config).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(70);
    // The service's own filter (controller::crane::StateFilter), not a
    // copy of it.
    let mut filter = controller::crane::StateFilter::default();
    let mut seq = 0u64;
    let reference = in_process(&scenario_path("ci-short"), LawName::Irl).samples;
    let mut ok_after = 0;
    let mut reasons = std::collections::BTreeMap::new();
    for k in 0..2000u64 {
        let mut payloads = Vec::new();
        if k < 1000 {
            for _ in 0..20 {
                payloads.push(hostile_payload(&mut rng, 5, k, &mut seq, true));
            }
        }
        let mut real = reference[(k % 600) as usize];
        real.crane_id = 5;
        real.seq = k;
        real.sample_time_ns = k * 10_000_000;
        payloads.push(encode(&real));
        for p in payloads {
            let Ok(state) = protocol::decode::<StateSample>(&p) else {
                continue;
            };
            if state.crane_id != 5 {
                continue;
            }
            if !filter.admit(state.seq) {
                continue;
            }
            match ctl.on_sample(&state, 0) {
                Ok(_) if k >= 1000 => ok_after += 1,
                Ok(_) => {}
                Err(e) if k >= 1000 => {
                    *reasons
                        .entry(format!("{e:?}").chars().take(40).collect::<String>())
                        .or_insert(0) += 1
                }
                Err(_) => {}
            }
        }
    }
    eprintln!(
        "after the burst: {ok_after} of 1000 used; refusals {reasons:?}; resyncs {}, law resets {}",
        ctl.resyncs(),
        ctl.law_resets()
    );
    let resync = u64::from(controller::crane::RESYNC_AFTER_SAMPLES);
    assert!(
        ok_after >= 1000 - resync && reasons.is_empty(),
        "{ok_after} used, refusals {reasons:?}"
    );
}
