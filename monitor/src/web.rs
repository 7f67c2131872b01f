//! `rtg-monitor web`: the web dashboard. A fleet overview and, per crane,
//! live charts of the twist angle and the command, served by the monitor
//! itself (axum, server-sent events; the page and its script are inside
//! the binary, nothing is fetched from elsewhere). Bound to loopback
//! unless told otherwise: the monitor's credentials let it see the whole
//! site, so exposing the page is the operator's decision.
//!
//! The data path: Zenoh's callbacks feed a [`Dashboard`] (a [`LiveModel`]
//! plus the points not yet sent); every [`TICK`] the server takes an
//! [`Update`] from it and broadcasts it to every open page. A page that
//! connects (or falls behind the broadcast) gets a [`Snapshot`] first: the
//! traces as the model holds them, with each series' running count, so
//! the page can tell which points of a later update it already has.
//!
//! On loopback the server answers only requests whose Host header names
//! the loopback address it listens on (127.0.0.1, localhost or [::1], with
//! its port): a page from elsewhere that a DNS name rebinds to 127.0.0.1
//! carries its own name in Host, and is refused (403), so it cannot read
//! the site's live data through the operator's browser. Beyond loopback
//! it serves only behind a login ([`Logins`]: HTTP basic authentication
//! against a file of its own), and refuses to start without one.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{anyhow, Context};
use axum::extract::State;
use axum::http::header;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse};
use axum::routing::get;
use axum::{Json, Router};
use futures_util::stream::{self, Stream, StreamExt};
use net::ZenohArgs;
use protocol::{CraneId, Message};
use serde::Serialize;
use tokio::sync::broadcast;

use crate::live::{CraneView, LiveModel};
use crate::subscribe::LiveSink;

/// How often the pages are sent what arrived: 10 updates/s is smooth to
/// the eye and keeps a page's work per second independent of the rate.
pub const TICK: Duration = Duration::from_millis(100);

/// Updates a page may fall behind before it is resynchronised with a
/// snapshot (5 s of updates).
const BROADCAST_DEPTH: usize = 50;

const INDEX_HTML: &str = include_str!("web/index.html");
const APP_JS: &str = include_str!("web/app.js");

/// One crane's line in the fleet overview.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CraneSummary {
    /// The crane.
    pub crane: CraneId,
    /// Messages received from it.
    pub messages: u64,
    /// Its newest twist angle, degrees.
    pub twist_angle_deg: Option<f64>,
    /// Its newest skew command, m.
    pub command_m: Option<f64>,
    /// The controller's law, if it reports one.
    pub law: Option<String>,
    /// IRL updates accepted so far.
    pub irl_updates: Option<u32>,
    /// The loop's round trip p99 over the plant edge's last window, us.
    pub round_trip_p99_us: Option<f64>,
    /// Missed deadlines in that window.
    pub missed_deadlines: Option<u32>,
    /// Services alive (liveliness tokens), by role.
    pub alive: Vec<String>,
    /// Active faults: "node: code".
    pub faults: Vec<String>,
    /// Each reporting service's "role version config-hash".
    pub services: Vec<String>,
    /// What this monitor cannot see of the crane, and why
    /// ([`CraneView::blind_spots`]).
    pub blind_spots: Vec<String>,
}

impl CraneSummary {
    fn of(crane: CraneId, view: &CraneView) -> Self {
        CraneSummary {
            crane,
            messages: view.messages,
            twist_angle_deg: view.twist_deg.back().map(|p| p.1),
            command_m: view.command_m.back().map(|p| p.1),
            law: view.telemetry.map(|t| format!("{:?}", t.law)),
            irl_updates: view.telemetry.map(|t| t.irl_updates_accepted),
            round_trip_p99_us: view.loop_window.map(|l| l.round_trip.p99_ns as f64 / 1e3),
            missed_deadlines: view.loop_window.map(|l| l.missed_deadlines),
            alive: view.alive.iter().cloned().collect(),
            faults: view
                .faults
                .iter()
                .map(|((node, _), code)| format!("{node}: {code:?}"))
                .collect(),
            services: view
                .services
                .iter()
                .map(|(role, s)| format!("{role} {} {:016x}", s.version, s.config_hash))
                .collect(),
            blind_spots: view.blind_spots(),
        }
    }
}

/// New points of one crane's two series. The i-th point of `twist` is
/// that series' point number `twist_first + i` (counted from the first
/// the monitor saw), and likewise for `command`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Points {
    /// The crane.
    pub crane: CraneId,
    /// Number of the first twist point here.
    pub twist_first: u64,
    /// (sample time s, twist angle deg).
    pub twist: Vec<(f64, f64)>,
    /// Number of the first command point here.
    pub command_first: u64,
    /// (sample time s of the answered sample, command m).
    pub command: Vec<(f64, f64)>,
}

/// What a page is sent every tick: the overview and the points that
/// arrived since the last tick.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Update {
    /// Every crane seen.
    pub fleet: Vec<CraneSummary>,
    /// Cranes with new points.
    pub points: Vec<Points>,
    /// Payloads that were not messages, so far.
    pub malformed: u64,
}

/// What a page is sent when it connects: the overview and the whole of
/// each trace the monitor holds (the points' numbers tell it which of the
/// next update's points it already has).
pub type Snapshot = Update;

/// The dashboard's state, fed by Zenoh and read by the server. Pure.
#[derive(Debug, Default)]
pub struct Dashboard {
    model: LiveModel,
    pending: std::collections::BTreeMap<CraneId, Points>,
}

impl Dashboard {
    /// The live model behind the pages.
    pub fn model(&self) -> &LiveModel {
        &self.model
    }

    fn fleet(&self) -> Vec<CraneSummary> {
        self.model
            .cranes
            .iter()
            .map(|(id, v)| CraneSummary::of(*id, v))
            .collect()
    }

    /// The overview and every trace as held now.
    pub fn snapshot(&self) -> Snapshot {
        let points = self
            .model
            .cranes
            .iter()
            .map(|(id, v)| Points {
                crane: *id,
                twist_first: v.twist_total - v.twist_deg.len() as u64,
                twist: v.twist_deg.iter().copied().collect(),
                command_first: v.command_total - v.command_m.len() as u64,
                command: v.command_m.iter().copied().collect(),
            })
            .collect();
        Update {
            fleet: self.fleet(),
            points,
            malformed: self.model.malformed,
        }
    }

    /// The overview and the points since the last call.
    pub fn take_update(&mut self) -> Update {
        Update {
            fleet: self.fleet(),
            points: std::mem::take(&mut self.pending).into_values().collect(),
            malformed: self.model.malformed,
        }
    }

    fn note_new_points(&mut self, crane: CraneId, before: (u64, u64)) {
        let Some(view) = self.model.cranes.get(&crane) else {
            return;
        };
        let p = self.pending.entry(crane).or_insert_with(|| Points {
            crane,
            twist_first: before.0,
            command_first: before.1,
            ..Points::default()
        });
        if view.twist_total > before.0 {
            p.twist.extend(view.twist_deg.back().copied());
        }
        if view.command_total > before.1 {
            p.command.extend(view.command_m.back().copied());
        }
        // A crane whose message added no point (telemetry, health) leaves
        // nothing pending beyond its summary.
        if p.twist.is_empty() && p.command.is_empty() {
            self.pending.remove(&crane);
        }
    }
}

impl LiveSink for Dashboard {
    fn on_payload(&mut self, payload: &[u8]) {
        let Ok(message) = Message::decode_any(payload) else {
            self.model.on_payload(payload);
            return;
        };
        let crane = message.crane_id();
        let before = self
            .model
            .cranes
            .get(&crane)
            .map_or((0, 0), |v| (v.twist_total, v.command_total));
        self.model.on_message(&message);
        self.note_new_points(crane, before);
    }

    fn on_alive(&mut self, key: &str, alive: bool) {
        self.model.on_alive(key, alive);
    }
}

#[derive(Clone)]
struct Shared {
    dashboard: Arc<Mutex<Dashboard>>,
    updates: broadcast::Sender<Arc<str>>,
}

impl Shared {
    fn snapshot_json(&self) -> String {
        let snapshot = lock(&self.dashboard).snapshot();
        serde_json::to_string(&snapshot).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
    }
}

fn lock(d: &Mutex<Dashboard>) -> std::sync::MutexGuard<'_, Dashboard> {
    d.lock().unwrap_or_else(|e| e.into_inner())
}

/// The dashboard's routes: `/` (the page), `/app.js`, `/api/fleet` (the
/// overview as JSON, for scripts) and `/events` (server-sent events: a
/// `snapshot`, then an `update` per tick).
fn routes(shared: Shared) -> Router {
    Router::new()
        .route("/", get(|| async { Html(INDEX_HTML) }))
        .route(
            "/app.js",
            get(|| async {
                (
                    [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
                    APP_JS,
                )
            }),
        )
        .route("/api/fleet", get(fleet))
        .route("/events", get(events))
        .with_state(shared)
}

async fn fleet(State(shared): State<Shared>) -> impl IntoResponse {
    Json(lock(&shared.dashboard).fleet())
}

async fn events(
    State(shared): State<Shared>,
) -> Sse<impl Stream<Item = Result<Event, std::convert::Infallible>>> {
    // Subscribe before the snapshot, so nothing falls between them; the
    // points' numbers sort out what both carry.
    let rx = shared.updates.subscribe();
    let first = Event::default()
        .event("snapshot")
        .data(shared.snapshot_json());
    let rest = stream::unfold((rx, shared), |(mut rx, shared)| async move {
        let event = match rx.recv().await {
            Ok(update) => Event::default().event("update").data(&*update),
            Err(broadcast::error::RecvError::Lagged(_)) => Event::default()
                .event("snapshot")
                .data(shared.snapshot_json()),
            Err(broadcast::error::RecvError::Closed) => return None,
        };
        Some((Ok(event), (rx, shared)))
    });
    Sse::new(stream::once(async { Ok(first) }).chain(rest)).keep_alive(KeepAlive::default())
}

/// Serves the dashboard of `cranes` (every crane if empty) on `listen`
/// until `stop` is set. `on_listening` is told the bound address (the
/// port may have been 0).
pub fn serve(
    zenoh: &ZenohArgs,
    cranes: &[CraneId],
    listen: SocketAddr,
    logins: Option<Logins>,
    stop: &AtomicBool,
    on_listening: impl FnOnce(SocketAddr),
) -> anyhow::Result<()> {
    // The Zenoh session and its subscriptions are made outside the web
    // server's runtime: Zenoh's blocking calls must not run on it.
    let session = net::open(zenoh).context("opening the Zenoh session")?;
    let dashboard = Arc::new(Mutex::new(Dashboard::default()));
    let feed = crate::subscribe::feed_live(&session, cranes, dashboard.clone())?;
    let (updates, _) = broadcast::channel(BROADCAST_DEPTH);
    let shared = Shared { dashboard, updates };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("rtg-monitor-web")
        .enable_all()
        .build()
        .context("starting the web server's runtime")?;
    let result = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .with_context(|| format!("listening on {listen}"))?;
        let bound = listener.local_addr().context("reading the bound address")?;
        on_listening(bound);
        let ticker = {
            let shared = shared.clone();
            async move {
                let mut tick = tokio::time::interval(TICK);
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                loop {
                    tick.tick().await;
                    let update = lock(&shared.dashboard).take_update();
                    match serde_json::to_string(&update) {
                        // No page open is not an error.
                        Ok(json) => drop(shared.updates.send(json.into())),
                        Err(e) => tracing::error!("encoding an update: {e}"),
                    }
                }
            }
        };
        let stopped = async {
            while !stop.load(Ordering::SeqCst) {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        };
        let app = if let Some(logins) = logins {
            let logins = Arc::new(logins);
            routes(shared.clone()).layer(axum::middleware::from_fn(
                move |request: axum::extract::Request, next: axum::middleware::Next| {
                    let logins = logins.clone();
                    async move {
                        let given = request
                            .headers()
                            .get(header::AUTHORIZATION)
                            .and_then(|h| h.to_str().ok());
                        if logins.admits(given) {
                            next.run(request).await
                        } else {
                            if given.is_some() {
                                tracing::warn!("dashboard login refused");
                            }
                            (
                                axum::http::StatusCode::UNAUTHORIZED,
                                [(header::WWW_AUTHENTICATE, "Basic realm=\"rtg-monitor\"")],
                                "this dashboard needs a login\n",
                            )
                                .into_response()
                        }
                    }
                },
            ))
        } else if bound.ip().is_loopback() {
            let port = bound.port();
            routes(shared.clone()).layer(axum::middleware::from_fn(
                move |request: axum::extract::Request, next: axum::middleware::Next| async move {
                    let host = request
                        .headers()
                        .get(header::HOST)
                        .and_then(|h| h.to_str().ok());
                    if loopback_host_allowed(host, port) {
                        next.run(request).await
                    } else {
                        tracing::warn!(?host, "dashboard request refused: Host is not this loopback address");
                        (
                            axum::http::StatusCode::FORBIDDEN,
                            "this dashboard answers only as 127.0.0.1, localhost or [::1] with its port\n",
                        )
                            .into_response()
                    }
                },
            ))
        } else {
            routes(shared.clone())
        };
        tokio::select! {
            served = axum::serve(listener, app) => {
                served.map_err(|e| anyhow!("serving the dashboard: {e}"))
            }
            _ = ticker => Ok(()),
            _ = stopped => Ok(()),
        }
    });
    // Open event streams never end by themselves: the runtime is dropped
    // with them rather than waiting for the pages to leave.
    runtime.shutdown_timeout(Duration::from_millis(200));
    drop(feed);
    net::zenoh::Wait::wait(session.close()).map_err(|e| anyhow!("closing the session: {e}"))?;
    result
}

/// The dashboard's logins: `user:password` lines from a file only its
/// owner may read (or write).
#[derive(Debug)]
pub struct Logins {
    users: Vec<(String, String)>,
}

impl Logins {
    /// The logins a dashboard on `bind` serves behind: none on loopback
    /// unless a file is given (the Host check guards it); beyond loopback a
    /// file is required.
    pub fn for_bind(
        bind: SocketAddr,
        file: Option<&std::path::Path>,
    ) -> anyhow::Result<Option<Self>> {
        match file {
            Some(file) => Self::read(file).map(Some),
            None if bind.ip().is_loopback() => Ok(None),
            None => Err(anyhow!(
                "--bind {bind} serves the whole site's live data beyond this machine: give --login-file (user:password lines, readable by its owner only) so that the page asks for a login, and reach it through TLS or ssh (the login goes in clear over HTTP)"
            )),
        }
    }

    /// Reads a login file.
    pub fn read(file: &std::path::Path) -> anyhow::Result<Self> {
        use std::os::unix::fs::MetadataExt;
        let meta = std::fs::metadata(file).with_context(|| format!("{}", file.display()))?;
        if meta.mode() & 0o077 != 0 {
            return Err(anyhow!(
                "{}: others may read or write it (mode {:o}): chmod 600",
                file.display(),
                meta.mode() & 0o777
            ));
        }
        let text = std::fs::read_to_string(file).with_context(|| format!("{}", file.display()))?;
        let mut users = Vec::new();
        for (number, line) in text.lines().enumerate() {
            if line.trim().is_empty() || line.starts_with('#') {
                continue;
            }
            // The line holds a password: the error names its number only.
            match line.split_once(':') {
                Some((user, password)) if !user.is_empty() && !password.is_empty() => {
                    users.push((user.to_owned(), password.to_owned()))
                }
                _ => {
                    return Err(anyhow!(
                        "{}: line {} is not user:password",
                        file.display(),
                        number + 1
                    ))
                }
            }
        }
        if users.is_empty() {
            return Err(anyhow!("{}: no login in it", file.display()));
        }
        Ok(Logins { users })
    }

    /// Whether an Authorization header carries one of the logins.
    pub fn admits(&self, authorization: Option<&str>) -> bool {
        use base64::Engine;
        let Some(encoded) = authorization.and_then(|a| a.strip_prefix("Basic ")) else {
            return false;
        };
        let Ok(decoded) = base64::engine::general_purpose::STANDARD.decode(encoded.trim()) else {
            return false;
        };
        let given = String::from_utf8_lossy(&decoded);
        let Some((user, password)) = given.split_once(':') else {
            return false;
        };
        // Every login compared, each in time independent of where it
        // differs: the answer's timing tells nothing about a password.
        self.users.iter().fold(false, |found, (u, p)| {
            found | (same(u.as_bytes(), user.as_bytes()) & same(p.as_bytes(), password.as_bytes()))
        })
    }
}

/// Byte strings equal, in time that depends only on their lengths.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

/// Whether a request's Host header names the loopback dashboard on `port`
/// (DNS rebinding: a rebound name carries its own name in Host).
fn loopback_host_allowed(host: Option<&str>, port: u16) -> bool {
    let Some(host) = host else {
        return false;
    };
    ["127.0.0.1", "localhost", "[::1]"]
        .iter()
        .any(|name| host.eq_ignore_ascii_case(&format!("{name}:{port}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{ActuatorCommand, CommandMode};

    #[test]
    fn beyond_loopback_a_login_is_required_and_checked() {
        use base64::Engine;
        let any: SocketAddr = "0.0.0.0:8080".parse().unwrap();
        let e = Logins::for_bind(any, None).unwrap_err().to_string();
        assert!(e.contains("--login-file"), "{e}");
        assert!(Logins::for_bind("127.0.0.1:8080".parse().unwrap(), None)
            .unwrap()
            .is_none());
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("logins");
        std::fs::write(&file, "ops:s3cret\n").unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = Logins::read(&file).unwrap_err().to_string();
        assert!(e.contains("chmod 600"), "{e}");
        std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o600)).unwrap();
        let logins = Logins::for_bind(any, Some(&file)).unwrap().unwrap();
        let basic = |s: &str| {
            format!(
                "Basic {}",
                base64::engine::general_purpose::STANDARD.encode(s)
            )
        };
        assert!(logins.admits(Some(&basic("ops:s3cret"))));
        for refused in ["ops:s3creT", "ops:", "op:s3cret", "ops:s3cret2", "nocolon"] {
            assert!(!logins.admits(Some(&basic(refused))), "{refused}");
        }
        assert!(!logins.admits(None));
        assert!(!logins.admits(Some("Bearer x")));
    }

    #[test]
    fn only_the_loopback_names_with_the_port_are_answered() {
        for ok in [
            "127.0.0.1:8080",
            "localhost:8080",
            "LOCALHOST:8080",
            "[::1]:8080",
        ] {
            assert!(loopback_host_allowed(Some(ok), 8080), "{ok}");
        }
        for refused in [
            None,
            Some("attacker.example:8080"),
            Some("127.0.0.1.attacker.example:8080"),
            Some("127.0.0.1:9090"),
            Some("127.0.0.1"),
            Some("10.0.0.5:8080"),
        ] {
            assert!(!loopback_host_allowed(refused, 8080), "{refused:?}");
        }
    }

    fn state(crane: CraneId, seq: u64) -> Vec<u8> {
        protocol::encode(&crate::fixtures::state(
            crane,
            seq,
            (seq as f64 * 0.01).to_radians(),
        ))
    }

    fn command(crane: CraneId, answers: u64) -> Vec<u8> {
        protocol::encode(&ActuatorCommand {
            crane_id: crane,
            seq: answers,
            answers_state_seq: answers,
            state_receive_unix_ns: 0,
            publish_unix_ns: 0,
            skew_displacement_m: 0.001 * answers as f64,
            mode: CommandMode::Track,
        })
    }

    /// What a page holds: the snapshot's points, then each update's points
    /// whose numbers it does not have yet (what app.js does).
    #[derive(Default)]
    struct Page {
        twist: std::collections::BTreeMap<CraneId, Vec<Numbered>>,
    }

    /// A point with its number in its series.
    type Numbered = (u64, (f64, f64));

    impl Page {
        fn take(&mut self, u: &Update) {
            for p in &u.points {
                let have = self.twist.entry(p.crane).or_default();
                let next = have.last().map_or(0, |(n, _)| n + 1);
                for (i, point) in p.twist.iter().enumerate() {
                    let n = p.twist_first + i as u64;
                    if n >= next {
                        have.push((n, *point));
                    }
                }
            }
        }
    }

    #[test]
    fn a_page_joining_mid_run_gets_every_point_once() {
        let mut d = Dashboard::default();
        let mut early = Page::default();
        for seq in 0..30 {
            d.on_payload(&state(3, seq));
            d.on_payload(&state(4, seq));
            d.on_payload(&command(3, seq));
            if seq == 9 {
                early.take(&d.take_update());
            }
        }
        // A page joins between two ticks: its snapshot holds points that
        // the next update carries too.
        let mut late = Page::default();
        late.take(&d.snapshot());
        d.on_payload(&state(3, 30));
        let update = d.take_update();
        early.take(&update);
        late.take(&update);
        assert_eq!(late.twist[&3], early.twist[&3]);
        let numbers: Vec<u64> = late.twist[&3].iter().map(|(n, _)| *n).collect();
        assert_eq!(numbers, (0..31).collect::<Vec<_>>());
        assert_eq!(late.twist[&4].len(), 30);
        let three = &update.fleet[0];
        assert_eq!(three.crane, 3);
        assert_eq!(three.command_m, Some(0.029));
        assert!((three.twist_angle_deg.unwrap() - 0.30).abs() < 1e-12);
        d.on_payload(&state(4, 30));
        let quiet = d.take_update();
        assert_eq!(quiet.points.len(), 1, "crane 3 had nothing new");
        assert_eq!(quiet.points[0].twist_first, 30);
    }

    #[test]
    fn garbage_is_counted_not_charted() {
        let mut d = Dashboard::default();
        d.on_payload(b"\x00\x01garbage");
        let u = d.take_update();
        assert_eq!(u.malformed, 1);
        assert!(u.points.is_empty() && u.fleet.is_empty());
    }
}
