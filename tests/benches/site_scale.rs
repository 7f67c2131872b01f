//! A terminal's monitoring at scale (issue 23, item 6): one site router
//! and one recording monitor (`rtg-monitor record`, MCAP) carrying the
//! monitoring traffic of N cranes, in the two-level layout (each crane's
//! router linked to the site router over QUIC, state and controller
//! telemetry downsampled to the monitoring rate on that link) and, for
//! comparison, in the one-router layout (every crane a client of the one
//! router, the monitor receiving everything at the loop's rate).
//!
//! The cranes' PCs are stand-ins (rtg_tests::stand_in): 200 control
//! loops do not fit on 2 cores, and neither do 200 crane routers each
//! carrying its crane's loop (measured: about 4 % of a core per crane
//! router at the loop's rate, and the stand-ins late from 50 cranes on).
//! In the two-level layouts each stand-in therefore publishes what the
//! crane's router passes to the site link: state and controller telemetry
//! at the monitoring rate, loop telemetry and health whole; the crane PC's
//! full-rate traffic stays on its PC. Two ways:
//! - `two-level`: through its crane's own router, a real `rtg-router`
//!   process per crane (its config as make-site writes it, over QUIC to
//!   the site router), a stand-in process per crane. Each router process
//!   costs about 1 % of a core even at this rate, so from 50 cranes on the
//!   crane side saturates this machine before the site does.
//! - `two-level-hosted`: the crane routers themselves hosted by the
//!   stand-ins, `RTG_SCALE_CRANES_PER_PROCESS` (default 25) to a process:
//!   each crane a router-mode session opened from its crane router's own
//!   config (its user, access control, downsampling rule, QUIC link),
//!   publishing in it. The site router sees the same links from the same
//!   users; the crane side costs this machine a fraction of a router
//!   process per crane, so the site's figures can be read at 100 and 200
//!   cranes.
//!
//! In the one-router layout each stand-in publishes what its gateway and
//! controller do at the loop's rate (state and commands 100 Hz), all of
//! which today's monitor receives. Everything shares this machine's 2
//! cores: the crane routers' and the stand-ins' CPU is reported beside the
//! site's.
//!
//! Measured per run: the site router's and the monitor's CPU per crane,
//! the latency from a message's publication (its `publish_unix_ns`) to the
//! monitor (the MCAP's log time, taken on receipt), and the messages lost:
//! the monitor's seq gaps, exact (what a stand-in publishes crosses whole:
//! the site link's rule is set a tenth above the monitoring rate).
//!
//! `cargo bench -p rtg-tests --bench site_scale`; `RTG_SCALE_CRANES`
//! (default `10,50,100,200`), `RTG_SCALE_SECONDS` (default 20),
//! `RTG_SCALE_LAYOUTS` (default `two-level-hosted,two-level,one-router`),
//! `RTG_SCALE_CRANES_PER_PROCESS` (default 25, for two-level-hosted),
//! `RTG_SCALE_SITE_LINK` (`quic`, the default, or `tls`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::Context;
use hdrhistogram::Histogram;
use lab::distributed::Children;
use protocol::CraneId;
use router::site::{make_site, CraneRouters, SiteLink, SiteSpec};
use rtg_tests::site::{
    cpu_s, free_port, start_recorder, start_router, stop_recorder, RecorderSummary,
};
use rtg_tests::stand_in::Published;

/// The site link's monitoring rate (make-site's default).
const MONITOR_HZ: f64 = 10.0;
/// From the stand-ins' start to the measured window, unless
/// `RTG_SCALE_WARM_UP_S` says otherwise.
const WARM_UP: Duration = Duration::from_secs(2);

fn warm_up() -> anyhow::Result<Duration> {
    match std::env::var("RTG_SCALE_WARM_UP_S") {
        Err(_) => Ok(WARM_UP),
        Ok(s) => Ok(Duration::from_secs(
            s.parse().context("RTG_SCALE_WARM_UP_S")?,
        )),
    }
}

fn demo() -> &'static Path {
    Path::new(env!("CARGO_BIN_EXE_rtg-testbed"))
}

fn stand_in() -> &'static Path {
    Path::new(env!("CARGO_BIN_EXE_rtg-stand-in"))
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Layout {
    /// A crane router process and a stand-in process per crane.
    TwoLevel,
    /// The crane routers hosted by the stand-ins, this many to a process.
    TwoLevelHosted(usize),
    OneRouter,
}

impl Layout {
    fn name(self) -> &'static str {
        match self {
            Layout::TwoLevel => "two-level",
            Layout::TwoLevelHosted(_) => "two-level-hosted",
            Layout::OneRouter => "one-router",
        }
    }
}

/// What one run measured.
struct Measured {
    site_router_cpu: f64,
    monitor_cpu: f64,
    crane_routers_cpu: f64,
    stand_ins_cpu: f64,
    published: u64,
    late_periods: u64,
    /// The latest stand-in process's sessions opened this long after the
    /// common start, ms.
    opened_late_ms: u64,
    received: u64,
    /// Seq gaps at the monitor (every stream crosses whole).
    lost: u64,
    /// Dropped in the monitor's own queue before its writer.
    recorder_dropped: u64,
    /// The site links' accounts (their routers' reports, two-level
    /// layouts): dropped by the rule, dropped in the crane routers' send
    /// queues, and lost beyond the rule, over all cranes.
    site_links: Option<(u64, u64, i64)>,
    /// State samples: publication to the monitor, us.
    state_latency_us: Histogram<u64>,
    /// Every message with a publication time, us.
    all_latency_us: Histogram<u64>,
    /// Messages per second per crane at the monitor, and seq gaps, by
    /// stream.
    rates: BTreeMap<String, (f64, u64)>,
}

/// One MCAP channel's arrivals: (log time, publish time), in arrival order.
type Arrivals = BTreeMap<String, Vec<(u64, u64)>>;

fn read_recording(files: &[PathBuf]) -> anyhow::Result<Arrivals> {
    let mut arrivals = Arrivals::new();
    for file in files {
        if file.extension().is_none_or(|e| e != "mcap") {
            continue;
        }
        let bytes = std::fs::read(file).with_context(|| format!("{}", file.display()))?;
        for message in mcap::MessageStream::new(&bytes)? {
            let message = message?;
            arrivals
                .entry(message.channel.topic.clone())
                .or_default()
                .push((message.log_time, message.publish_time));
        }
    }
    Ok(arrivals)
}

/// The stream's name in a topic `/rtg/<crane>/<stream>`.
fn stream_of(topic: &str) -> &str {
    topic.rsplit('/').next().unwrap_or(topic)
}

fn run(layout: Layout, site_link: SiteLink, cranes: u32, seconds: u64) -> anyhow::Result<Measured> {
    let ids: Vec<CraneId> = (0..cranes).map(|i| 1001 + i as CraneId).collect();
    let tmp = tempfile::tempdir()?;
    let site = make_site(&SiteSpec {
        dir: tmp.path().join("site"),
        host: "127.0.0.1".into(),
        port: free_port()?,
        listen_address: "127.0.0.1".into(),
        force: false,
        cranes: ids.clone(),
        runtime_dir: None,
        ca_key_out: None,
        operators: Vec::new(),
        commissioners: Vec::new(),
        crane_routers: (layout != Layout::OneRouter).then_some(CraneRouters {
            monitor_hz: MONITOR_HZ,
            installed_at: None,
            site_link,
        }),
    })?;
    let mut children = Children::default();
    let router = |children: &mut Children, name: &str, config: &Path| {
        start_router(children, std::process::Command::new(demo()), (name, config))
    };
    let site_router = router(&mut children, "site router", &site.router_config())?;
    let mut crane_routers = Vec::new();
    if layout == Layout::TwoLevel {
        for crane in &ids {
            let name = format!("crane {crane}'s router");
            let i = router(&mut children, &name, &site.crane_router_config(*crane))?;
            crane_routers.push(children.pid(i));
        }
    }
    let out = tmp.path().join("recording");
    let recorder = start_recorder(
        &mut children,
        demo(),
        (&site.client_config("monitor"), &["--mcap-only"]),
        &out,
    )?;
    // Each crane's PC: its stand-in, publishing through its router (or the
    // one router, or as its router) from its own start, over the window
    // and a little after.
    let warm_up = warm_up()?;
    let publishing = warm_up + Duration::from_secs(seconds + 1);
    // Once all are open (about 50 ms of start-up each here), each at its
    // own phase of the slowest stream's period (cranes' PCs keep their
    // own clocks).
    let start_unix_ns = protocol::unix_now_ns() + 2_000_000_000 + u64::from(cranes) * 50_000_000;
    let period_ns = match layout {
        Layout::OneRouter => 1e7,
        _ => 1e9 / MONITOR_HZ,
    };
    let phase_step_ns = (period_ns / f64::from(cranes)) as u64;
    let per_process = match layout {
        Layout::TwoLevelHosted(k) => k.max(1),
        _ => 1,
    };
    let mut stand_ins = Vec::new();
    for (p, group) in ids.chunks(per_process).enumerate() {
        let mut command = std::process::Command::new(stand_in());
        command
            .arg("--rates")
            .arg(match layout {
                Layout::OneRouter => "loop",
                _ => "site-link",
            })
            .arg("--start-unix-ns")
            .arg((start_unix_ns + (p * per_process) as u64 * phase_step_ns).to_string())
            .arg("--phase-step-ns")
            .arg(phase_step_ns.to_string())
            .arg("--seconds")
            .arg(publishing.as_secs_f64().to_string());
        for crane in group {
            command.args(["--crane", &crane.to_string()]);
            if let Layout::TwoLevelHosted(_) = layout {
                command
                    .arg("--crane-router-config")
                    .arg(site.crane_router_config(*crane));
            } else {
                command
                    .arg("--gateway-config")
                    .arg(site.crane_client_config("gateway", *crane))
                    .arg("--controller-config")
                    .arg(site.crane_client_config("controller", *crane));
            }
        }
        let child = command
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?;
        let i = children.push(&format!("stand-ins from crane {}", group[0]), child);
        stand_ins.push((i, children.pid(i)));
    }
    let until_start = start_unix_ns.saturating_sub(protocol::unix_now_ns());
    std::thread::sleep(Duration::from_nanos(until_start) + warm_up);
    let cpu = |children: &Children| {
        (
            cpu_s(children.pid(site_router)),
            cpu_s(recorder.1),
            crane_routers.iter().map(|p| cpu_s(*p)).sum::<f64>(),
            stand_ins.iter().map(|(_, p)| cpu_s(*p)).sum::<f64>(),
        )
    };
    let (started, at_start) = (Instant::now(), cpu(&children));
    std::thread::sleep(Duration::from_secs(seconds));
    let at_end = cpu(&children);
    let wall = started.elapsed().as_secs_f64();
    let mut published = Published::default();
    for (i, _) in &stand_ins {
        let printed = children.wait_output(*i, Duration::from_secs(30))?;
        let p: Published = serde_json::from_str(printed.trim())
            .with_context(|| format!("a stand-in's summary: {printed}"))?;
        published.messages += p.messages;
        published.late_periods += p.late_periods;
        published.opened_late_ms = published.opened_late_ms.max(p.opened_late_ms);
    }
    children.check_running()?;
    std::thread::sleep(Duration::from_secs(1));
    let summary = stop_recorder(&mut children, recorder)?;
    let per_s = |d: f64| 100.0 * d / wall;
    let cpu = [
        per_s(at_end.0 - at_start.0),
        per_s(at_end.1 - at_start.1),
        per_s(at_end.2 - at_start.2),
        per_s(at_end.3 - at_start.3),
    ];
    measured(&summary, cpu, &published, cranes)
}

/// What the recording holds: latencies, rates and gaps, with the run's CPU
/// (site router, monitor, crane routers, stand-ins; % of a core).
fn measured(
    summary: &RecorderSummary,
    cpu: [f64; 4],
    published: &Published,
    cranes: u32,
) -> anyhow::Result<Measured> {
    let arrivals = read_recording(&summary.recording.files)?;
    let mut state_latency_us = net::latency_histogram();
    let mut all_latency_us = net::latency_histogram();
    // Messages per second over each channel's own span, summed by stream.
    let mut per_stream: BTreeMap<String, f64> = BTreeMap::new();
    let mut received = 0;
    for (topic, messages) in &arrivals {
        let stream = stream_of(topic);
        for (log, publish) in messages {
            let us = log.saturating_sub(*publish) / 1000;
            all_latency_us.saturating_record(us);
            if stream == "state" {
                state_latency_us.saturating_record(us);
            }
        }
        received += messages.len() as u64;
        if let (Some(first), Some(last)) = (messages.first(), messages.last()) {
            let span_s = last.0.saturating_sub(first.0) as f64 / 1e9;
            if span_s > 0.0 {
                *per_stream.entry(stream.to_owned()).or_default() +=
                    (messages.len() - 1) as f64 / span_s;
            }
        }
    }
    let mut lost = 0;
    let mut gaps: BTreeMap<String, u64> = BTreeMap::new();
    for channel in &summary.recording.channels {
        *gaps
            .entry(stream_of(&channel.topic).to_owned())
            .or_default() += channel.missing;
        lost += channel.missing;
    }
    Ok(Measured {
        site_router_cpu: cpu[0],
        monitor_cpu: cpu[1],
        crane_routers_cpu: cpu[2],
        stand_ins_cpu: cpu[3],
        published: published.messages,
        late_periods: published.late_periods,
        opened_late_ms: published.opened_late_ms,
        received,
        lost,
        recorder_dropped: summary.dropped,
        site_links: (!summary.recording.site_links.is_empty()).then(|| {
            let accounts = &summary.recording.site_links;
            (
                accounts.iter().map(|a| a.rule_dropped).sum(),
                accounts.iter().map(|a| a.queue_dropped).sum(),
                accounts.iter().map(|a| a.lost).sum(),
            )
        }),
        state_latency_us,
        all_latency_us,
        rates: per_stream
            .into_iter()
            .map(|(s, r)| {
                let gaps = gaps.get(&s).copied().unwrap_or(0);
                (s, (r / cranes as f64, gaps))
            })
            .collect(),
    })
}

/// This machine's timer wake-up overshoot now (a 1 ms sleep, 500 times),
/// p50 and p99 in us: the same bench on the same machine differs by
/// several times between a quiet and a busy host, and this says which.
fn wake_up_overshoot_us() -> (u64, u64) {
    let mut overshoot: Vec<u64> = (0..500)
        .map(|_| {
            let t = Instant::now();
            std::thread::sleep(Duration::from_millis(1));
            (t.elapsed().as_micros() as u64).saturating_sub(1000)
        })
        .collect();
    overshoot.sort_unstable();
    (overshoot[250], overshoot[495])
}

fn main() -> anyhow::Result<()> {
    let cranes: Vec<u32> = std::env::var("RTG_SCALE_CRANES")
        .unwrap_or_else(|_| "10,50,100,200".into())
        .split(',')
        .map(|n| {
            n.trim()
                .parse()
                .context("RTG_SCALE_CRANES: a list of numbers")
        })
        .collect::<anyhow::Result<_>>()?;
    let seconds: u64 = std::env::var("RTG_SCALE_SECONDS")
        .ok()
        .map(|s| s.parse().context("RTG_SCALE_SECONDS"))
        .transpose()?
        .unwrap_or(20);
    let per_process: usize = std::env::var("RTG_SCALE_CRANES_PER_PROCESS")
        .ok()
        .map(|s| s.parse().context("RTG_SCALE_CRANES_PER_PROCESS"))
        .transpose()?
        .unwrap_or(25);
    let site_link = match std::env::var("RTG_SCALE_SITE_LINK").as_deref() {
        Err(_) | Ok("quic") => SiteLink::Quic,
        Ok("tls") => SiteLink::Tls,
        Ok(other) => anyhow::bail!("RTG_SCALE_SITE_LINK: {other:?} is neither quic nor tls"),
    };
    let layouts: Vec<Layout> = std::env::var("RTG_SCALE_LAYOUTS")
        .unwrap_or_else(|_| "two-level-hosted,two-level,one-router".into())
        .split(',')
        .map(|l| match l.trim() {
            "two-level" => Ok(Layout::TwoLevel),
            "two-level-hosted" => Ok(Layout::TwoLevelHosted(per_process)),
            "one-router" => Ok(Layout::OneRouter),
            other => anyhow::bail!(
                "RTG_SCALE_LAYOUTS: {other:?} is none of two-level-hosted, two-level, one-router"
            ),
        })
        .collect::<anyhow::Result<_>>()?;
    let (p50, p99) = wake_up_overshoot_us();
    println!("this machine now: a 1 ms sleep overshoots by {p50} us (p50), {p99} us (p99)");
    println!("site link {site_link:?}; {seconds} s measured per run; CPU in % of one core, per crane; latency: publication to the monitor's receipt");
    println!(
        "| layout | cranes | site router CPU / crane | monitor CPU / crane | crane routers (all) | stand-ins (all) | published | received | lost | site links: rule dropped / queues dropped / lost beyond the rule | monitor queue drops | state p50 / p99 (us) | all p99 (us) | late periods | opened late (ms) | at the monitor: msg/s per crane (seq gaps) |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|");
    for layout in layouts {
        for &n in &cranes {
            let m = run(layout, site_link, n, seconds)
                .with_context(|| format!("{} with {n} cranes", layout.name()))?;
            let rates: Vec<String> = m
                .rates
                .iter()
                .map(|(s, (r, gaps))| format!("{s} {r:.1} ({gaps} gaps)"))
                .collect();
            // Zenoh counts the puts its router receives over links: a
            // hosted router's own puts are not among them, so there what
            // is lost beyond the rule is the seq gaps less the rule's drops
            // (the stand-ins' seqs are contiguous at the site link's rate).
            let site_links = match (layout, m.site_links) {
                (Layout::TwoLevelHosted(_), Some((rule, queue, _))) => {
                    format!("{rule} / {queue} / {}", m.lost as i64 - rule as i64)
                }
                (_, Some((rule, queue, lost))) => format!("{rule} / {queue} / {lost}"),
                (_, None) => "-".into(),
            };
            let crane_routers = match layout {
                Layout::TwoLevel => format!("{:.1} %", m.crane_routers_cpu),
                Layout::TwoLevelHosted(_) => "in the stand-ins".into(),
                Layout::OneRouter => "-".into(),
            };
            println!(
                "| {} | {n} | {:.3} % | {:.3} % | {crane_routers} | {:.1} % | {} | {} | {} | {site_links} | {} | {} / {} | {} | {} | {} | {} |",
                layout.name(),
                m.site_router_cpu / n as f64,
                m.monitor_cpu / n as f64,
                m.stand_ins_cpu,
                m.published,
                m.received,
                m.lost,
                m.recorder_dropped,
                m.state_latency_us.value_at_quantile(0.5),
                m.state_latency_us.value_at_quantile(0.99),
                m.all_latency_us.value_at_quantile(0.99),
                m.late_periods,
                m.opened_late_ms,
                rates.join(", "),
            );
        }
    }
    Ok(())
}
