//! A crane's PC as the site sees it, for the scale bench (issue 23, item
//! 6; tests/benches/site_scale.rs): what its gateway and controller
//! publish, at their real rates and QoS, without the loop behind them
//! (200 control loops do not fit on 2 cores; 200 of these do).
//!
//! Two ways to reach the site ([`Via`]). As the crane's gateway and
//! controller, clients of the crane's own router process: one stand-in
//! process per crane, as on a terminal (one process for many cranes'
//! client sessions dropped a tenth of their samples in its own queues at
//! the loop's rate; measured: a counting subscriber on the router saw the
//! same gaps as the monitor). Or as the crane's router itself: a session
//! opened from the crane router's own config, publishing in it, several
//! cranes' routers to a process; the site router then sees each crane's
//! link as it is (router to router, over QUIC, the crane router's user,
//! its access control and downsampling rule) while the crane side costs
//! this machine a fraction of a router process per crane.
//!
//! State and commands 100 Hz on the loop's flow, controller telemetry
//! 10 Hz, loop telemetry 1 Hz, the controller's health every 5 s; the
//! gateway's messages on the gateway's user, the controller's on the
//! controller's.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use net::{Flow, ZenohArgs};
use protocol::{
    keys, ActuatorCommand, CommandMode, ControllerTelemetry, CraneId, HealthEvent, IrlOutcome,
    LawKind, LoopTelemetry, NodeRef, NodeState, Role, StateSample, StatusBits,
};
use serde::Serialize;

/// The loop's period: state and commands at 100 Hz.
pub const PERIOD: Duration = Duration::from_millis(10);
/// Controller telemetry every this many periods (the controller's default).
pub const TELEMETRY_EVERY: u64 = 10;
/// Loop telemetry once a second.
pub const LOOP_EVERY: u64 = 100;
/// The controller's health every 5 s.
pub const HEALTH_EVERY: u64 = 500;

/// One crane's stand-in: the publishers of its gateway and controller.
struct StandIn {
    crane: CraneId,
    state: net::zenoh::pubsub::Publisher<'static>,
    loop_telemetry: net::zenoh::pubsub::Publisher<'static>,
    command: net::zenoh::pubsub::Publisher<'static>,
    telemetry: net::zenoh::pubsub::Publisher<'static>,
    health: net::zenoh::pubsub::Publisher<'static>,
    /// Hosting the crane's router: its site link's report, once a second,
    /// as `rtg-router` makes it.
    site_link: Option<(router::site_link::Reporter, net::zenoh::Session)>,
}

/// How a stand-in's messages reach the site.
#[derive(Debug, Clone)]
pub enum Via {
    /// As the crane's gateway and controller: two client sessions, from
    /// their configs, of the crane's router (or of the one router).
    Clients {
        /// The gateway's client config.
        gateway: PathBuf,
        /// The controller's client config.
        controller: PathBuf,
    },
    /// As the crane's router: one session from the crane router's own
    /// config (router mode, its access control, its downsampling rule, its
    /// link to the site), the gateway's and the controller's publishers in
    /// it.
    CraneRouter(PathBuf),
}

impl StandIn {
    /// Opens the crane's sessions `via`.
    fn open(
        crane: CraneId,
        via: &Via,
        sessions: &mut Vec<net::zenoh::Session>,
    ) -> anyhow::Result<Self> {
        let open = |role: &str, config: &Path| {
            net::open(&ZenohArgs {
                config: Some(config.to_owned()),
                ..Default::default()
            })
            .with_context(|| format!("crane {crane}'s {role} session"))
        };
        let (gateway, controller, site_link) = match via {
            Via::Clients {
                gateway,
                controller,
            } => (
                open("gateway", gateway)?,
                open("controller", controller)?,
                None,
            ),
            Via::CraneRouter(router) => {
                let session = open("router", router)?;
                let reporter = router::site_link::Reporter::new(&session, crane)?;
                (session.clone(), session.clone(), Some((reporter, session)))
            }
        };
        let stand_in = StandIn {
            crane,
            state: net::publisher(&gateway, keys::state(crane), Flow::Loop)?,
            loop_telemetry: net::publisher(&gateway, keys::loop_telemetry(crane), Flow::Telemetry)?,
            command: net::publisher(&controller, keys::command(crane), Flow::Loop)?,
            telemetry: net::publisher(&controller, keys::telemetry(crane), Flow::Telemetry)?,
            health: net::publisher(&controller, keys::health(crane), Flow::Event)?,
            site_link,
        };
        sessions.extend([gateway, controller]);
        Ok(stand_in)
    }

    /// Everything the crane publishes in period `k` at `rates`; the
    /// messages put.
    fn publish(&mut self, k: u64, rates: Rates) -> anyhow::Result<u64> {
        use net::zenoh::Wait;
        let put = |p: &net::zenoh::pubsub::Publisher<'static>, bytes: Vec<u8>| {
            p.put(bytes).wait().map_err(|e| anyhow::anyhow!("{e}"))
        };
        let now = protocol::unix_now_ns;
        let crane_id = self.crane;
        let state_seq = match rates {
            Rates::Loop => k,
            Rates::SiteLink if k.is_multiple_of(TELEMETRY_EVERY) => k / TELEMETRY_EVERY,
            Rates::SiteLink => return Ok(0),
        };
        put(
            &self.state,
            protocol::encode(&StateSample {
                crane_id,
                seq: state_seq,
                sample_time_ns: k * PERIOD.as_nanos() as u64,
                publish_unix_ns: now(),
                twist_angle_rad: 0.01,
                twist_rate_rad_s: 0.0,
                rope_length_m: 20.0,
                skew_position_1_m: 0.0,
                skew_position_2_m: 0.0,
                status: StatusBits::empty(),
            }),
        )?;
        let mut put_count = 1;
        if rates == Rates::Loop {
            put_count += 1;
            put(
                &self.command,
                protocol::encode(&ActuatorCommand {
                    crane_id,
                    seq: k,
                    answers_state_seq: k,
                    state_receive_unix_ns: now(),
                    publish_unix_ns: now(),
                    skew_displacement_m: 0.0,
                    mode: CommandMode::Track,
                }),
            )?;
        }
        if k.is_multiple_of(TELEMETRY_EVERY) {
            put(
                &self.telemetry,
                protocol::encode(&ControllerTelemetry {
                    crane_id,
                    seq: k / TELEMETRY_EVERY,
                    answers_state_seq: k,
                    sample_time_ns: k * PERIOD.as_nanos() as u64,
                    publish_unix_ns: now(),
                    law: LawKind::Irl,
                    feedback_gain_f: [1.0, 0.5],
                    feedforward_gain_g: 0.1,
                    lyapunov_p: [1.0, 0.0, 1.0],
                    irl_updates_accepted: 0,
                    irl_updates_rejected: 0,
                    irl_last_outcome: IrlOutcome::NoAttempt,
                    saturated: false,
                    step_time_ns: 20_000,
                    residence_ns: 50_000,
                }),
            )?;
            put_count += 1;
        }
        if k.is_multiple_of(LOOP_EVERY) {
            put(
                &self.loop_telemetry,
                protocol::encode(&LoopTelemetry {
                    crane_id,
                    seq: k / LOOP_EVERY,
                    publish_unix_ns: now(),
                    first_state_seq: k.saturating_sub(LOOP_EVERY),
                    samples: LOOP_EVERY as u32,
                    round_trip: Default::default(),
                    controller_residence: Default::default(),
                    missed_deadlines: 0,
                    commands_rejected: 0,
                    commands_malformed: 0,
                }),
            )?;
            put_count += 1;
        }
        if let Some((reporter, session)) = self.site_link.as_mut() {
            if k.is_multiple_of(LOOP_EVERY) {
                reporter.report(session)?;
            }
        }
        if k.is_multiple_of(HEALTH_EVERY) {
            put(
                &self.health,
                protocol::encode(&HealthEvent {
                    crane_id,
                    seq: k / HEALTH_EVERY,
                    time_unix_ns: now(),
                    node: NodeRef {
                        role: Role::Controller,
                        canopen_node_id: None,
                    },
                    state: NodeState::Running,
                    fault: None,
                    version: "site_scale".into(),
                    config_hash: 0,
                }),
            )?;
            put_count += 1;
        }
        Ok(put_count)
    }
}

/// What a stand-in publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Rates {
    /// As its gateway and controller do: the loop's rate, into its own
    /// router (or a one-router site).
    Loop,
    /// What its router passes to the site link (state at the monitoring
    /// rate, seq counting those; no commands; telemetry, loop telemetry
    /// and health whole): the site's load without the crane PC's own
    /// full-rate traffic, which runs on the crane's PC, not on this
    /// machine's two cores.
    SiteLink,
}

/// What a stand-in did, printed as JSON when it ends.
#[derive(Debug, Default, Serialize, serde::Deserialize)]
pub struct Published {
    /// Messages put.
    pub messages: u64,
    /// Periods begun more than a period late (the stand-in could not keep
    /// the crane's rate: its numbers are then not a crane's).
    pub late_periods: u64,
    /// Its sessions opened this long after the common start, ms (0: in
    /// time).
    #[serde(default)]
    pub opened_late_ms: u64,
}

/// Publishes each crane's messages at `rates` `via` its sessions, crane
/// `i` of `cranes` from the Unix time `start_unix_ns + i * phase_step_ns`,
/// for `duration`, a thread per crane; what they put, summed.
pub fn run(
    cranes: &[(CraneId, Via)],
    rates: Rates,
    (start_unix_ns, phase_step_ns, duration): (u64, u64, Duration),
) -> anyhow::Result<Published> {
    let mut sessions = Vec::new();
    let mut stand_ins = cranes
        .iter()
        .map(|(crane, via)| StandIn::open(*crane, via, &mut sessions))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let opened_late_ms = protocol::unix_now_ns().saturating_sub(start_unix_ns) / 1_000_000;
    let published = std::thread::scope(|scope| {
        let threads: Vec<_> = stand_ins
            .iter_mut()
            .enumerate()
            .map(|(i, stand_in)| {
                let start = start_unix_ns + i as u64 * phase_step_ns;
                scope.spawn(move || publish_for(stand_in, rates, (start, duration)))
            })
            .collect();
        threads
            .into_iter()
            .map(|t| {
                t.join()
                    .map_err(|_| anyhow::anyhow!("a stand-in's thread panicked"))?
            })
            .collect::<anyhow::Result<Vec<_>>>()
    })?;
    drop(sessions);
    Ok(published.into_iter().fold(
        Published {
            opened_late_ms,
            ..Default::default()
        },
        |sum, p| Published {
            messages: sum.messages + p.messages,
            late_periods: sum.late_periods + p.late_periods,
            ..sum
        },
    ))
}

/// One crane's periods from `start_unix_ns` for `duration`.
fn publish_for(
    stand_in: &mut StandIn,
    rates: Rates,
    (start_unix_ns, duration): (u64, Duration),
) -> anyhow::Result<Published> {
    let mut published = Published::default();
    // Every stand-in starts at the same instant plus its own phase, once
    // all of them are open: the start-up of a few hundred sessions is
    // not the terminal's steady state.
    let wait_ns = start_unix_ns.saturating_sub(protocol::unix_now_ns());
    std::thread::sleep(Duration::from_nanos(wait_ns));
    let start = Instant::now();
    let mut k = 0u64;
    while start.elapsed() < duration {
        let due = start + PERIOD * k as u32;
        let now = Instant::now();
        if now < due {
            std::thread::sleep(due - now);
        } else if now - due > PERIOD {
            published.late_periods += 1;
        }
        published.messages += stand_in.publish(k, rates)?;
        k += 1;
    }
    Ok(published)
}
