//! The two-level layout's site link, TLS against QUIC (issue 23, item 3),
//! on the mesh of network namespaces (tests/src/mesh.rs): two cranes'
//! real-time loops (plant-sim at 100 Hz and the controller, on their PCs'
//! routers), each crane's router linked to the site router over the
//! transport measured, a remote console on the site router receiving
//! every state sample (the site link's downsampling set above the loop's
//! rate, so that every sample crosses it), while it asks each crane's
//! liveliness every 100 ms (traffic both ways on the link). Measured per
//! transport: samples at the site and seq gaps (losses), the latency from
//! the plant's publication (its `publish_unix_ns`) to the console, and the
//! site router's CPU over the run.
//!
//! `cargo bench -p rtg-tests --bench site_link` (as root: it makes network
//! namespaces); `RTG_SITE_LINK_SECONDS` for the run's length (default 20),
//! `RTG_SITE_LINK_RUNS` for runs per transport (default 2).

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use lab::distributed::Children;
use net::zenoh::Wait;
use net::ZenohArgs;
use protocol::{CraneId, StateSample};
use router::site::{make_site, CraneRouters, SiteLink, SiteSpec};
use rtg_tests::mesh::{Mesh, SITE_ADDRESS};
use rtg_tests::site::cpu_s;

fn demo() -> &'static Path {
    Path::new(env!("CARGO_BIN_EXE_rtg-testbed"))
}

fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// What the console saw of one run.
struct Measured {
    samples: u64,
    lost: u64,
    latency_us: Histogram<u64>,
    router_cpu_percent: f64,
    liveliness_answers: u64,
}

fn run(link: SiteLink, seconds: u64, tag: &str) -> anyhow::Result<Measured> {
    let cranes: [CraneId; 2] = [91, 92];
    let mesh = Mesh::new(tag, &cranes)?;
    let tmp = tempfile::tempdir()?;
    let site = make_site(&SiteSpec {
        dir: tmp.path().join("site"),
        host: SITE_ADDRESS.into(),
        port: 7447,
        listen_address: "0.0.0.0".into(),
        force: false,
        cranes: cranes.to_vec(),
        runtime_dir: None,
        ca_key_out: None,
        operators: Vec::new(),
        commissioners: Vec::new(),
        crane_routers: Some(CraneRouters {
            // Above the loop's 100 Hz: every sample crosses.
            monitor_hz: 1000.0,
            installed_at: None,
            site_link: link,
        }),
    })?;
    let scenario = tmp.path().join("run.toml");
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/ci-short.toml"
    ))?;
    std::fs::write(
        &scenario,
        text.replace("duration_s = 6.0", &format!("duration_s = {seconds}.0")),
    )?;
    let mut children = Children::default();
    let router = mesh.start_router(
        &mut children,
        demo(),
        (&mesh.site_ns(), &site.router_config()),
    )?;
    let router_pid = children.pid(router);
    for crane in cranes {
        mesh.start_router(
            &mut children,
            demo(),
            (&mesh.crane_ns(crane), &site.crane_router_config(crane)),
        )?;
    }
    let console = net::open(&ZenohArgs {
        config: Some(site.client_config("monitor")),
        ..Default::default()
    })?;
    type Seen = (Histogram<u64>, BTreeMap<CraneId, (u64, u64, u64)>);
    let seen: Arc<Mutex<Seen>> = Arc::new(Mutex::new((net::latency_histogram(), BTreeMap::new())));
    let _subscriber = {
        let seen = seen.clone();
        console
            .declare_subscriber("rtg/*/state")
            .callback(move |sample| {
                let Ok(s) = protocol::decode::<StateSample>(&sample.payload().to_bytes()) else {
                    return;
                };
                let latency_ns = protocol::unix_now_ns().saturating_sub(s.publish_unix_ns);
                let mut seen = seen.lock().unwrap();
                seen.0.saturating_record(latency_ns / 1000);
                // (samples, first seq, last seq) per crane.
                let entry = seen.1.entry(s.crane_id).or_insert((0, s.seq, s.seq));
                entry.0 += 1;
                entry.2 = entry.2.max(s.seq);
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?
    };
    let mut plants = Vec::new();
    for crane in cranes {
        let ns = mesh.crane_ns(crane);
        let id = crane.to_string();
        let plant = mesh
            .command(&ns, demo())
            .args([
                "plant-sim",
                "serve",
                "--realtime",
                "--crane",
                &id,
                "--scenario",
            ])
            .arg(&scenario)
            .arg("--zenoh-config")
            .arg(site.crane_client_config("gateway", crane))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?;
        plants.push(children.push(&format!("plant {crane}"), plant));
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
            .arg(&scenario)
            .arg("--zenoh-config")
            .arg(site.crane_client_config("controller", crane))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?;
        children.push(&format!("controller {crane}"), controller);
    }
    // Traffic the other way: the console asks who is alive, as a
    // dashboard does.
    let started = Instant::now();
    let cpu_at_start = cpu_s(router_pid);
    let mut answers = 0;
    while !plants.iter().all(|p| children.has_exited(*p)) {
        let replies = console
            .liveliness()
            .get("rtg/*/alive/*")
            .timeout(Duration::from_millis(100))
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        // Until the query is answered (or its timeout ends it).
        while replies.recv().is_ok() {
            answers += 1;
        }
        std::thread::sleep(Duration::from_millis(100));
        anyhow::ensure!(
            started.elapsed() < Duration::from_secs(seconds + 60),
            "the loops did not end"
        );
    }
    let cpu = cpu_s(router_pid) - cpu_at_start;
    let wall = started.elapsed().as_secs_f64();
    for p in plants {
        children.wait_output(p, Duration::from_secs(30))?;
    }
    let (latency_us, per_crane) = {
        let seen = seen.lock().unwrap();
        (seen.0.clone(), seen.1.clone())
    };
    let samples = per_crane.values().map(|(n, _, _)| n).sum();
    let lost = per_crane
        .values()
        .map(|(n, first, last)| (last - first + 1).saturating_sub(*n))
        .sum();
    Ok(Measured {
        samples,
        lost,
        latency_us,
        router_cpu_percent: 100.0 * cpu / wall,
        liveliness_answers: answers,
    })
}

fn main() -> anyhow::Result<()> {
    let seconds = env_or("RTG_SITE_LINK_SECONDS", 20);
    let runs = env_or("RTG_SITE_LINK_RUNS", 2);
    println!(
        "two cranes at 100 Hz (real time), every state sample across the site link, {seconds} s per run"
    );
    println!(
        "| site link | run | samples at the site | lost | latency p50 / p99 / max (us) | site router CPU | liveliness answers |"
    );
    println!("|---|---|---|---|---|---|---|");
    for i in 0..runs {
        for (link, name) in [(SiteLink::Tls, "TLS"), (SiteLink::Quic, "QUIC")] {
            let m = run(link, seconds, &format!("sl{i}{}", &name[..1]))?;
            println!(
                "| {name} | {} | {} | {} | {} / {} / {} | {:.1} % | {} |",
                i + 1,
                m.samples,
                m.lost,
                m.latency_us.value_at_quantile(0.5),
                m.latency_us.value_at_quantile(0.99),
                m.latency_us.max(),
                m.router_cpu_percent,
                m.liveliness_answers,
            );
        }
    }
    Ok(())
}
