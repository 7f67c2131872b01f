//! The router's audit trail: what the access control denied and which
//! logins failed, each said once (rate limited) on the target
//! `rtg_router::audit` with the word "unauthorized", so that
//! `journalctl -u rtg-router -g unauthorized` shows attacks, not noise.
//!
//! Zenoh 1.10 logs every access-control decision at trace level on one
//! target (allowed and denied alike, about 630 lines/s with two cranes), the
//! permission table it builds for each new key as a list of "is
//! unauthorized" lines that deny nothing, and a failed user/password login
//! at debug level without the peer's address. This layer reads those
//! events instead of printing them (the fmt layer no longer sees that
//! target): a denial is an event "Using cached result: ZID is unauthorized
//! to ACTION on KEY", or, on a key without a permission table, "ZID on
//! SUBJECT is unauthorized to ..." outside a table's burst of such lines
//! (told apart by the thread the burst is on), named here with the user
//! the ZID authenticated as (from the lines that name both); a failed login is
//! a handshake step's error, named with the link the router was accepting
//! when there was only one, or the links it may have been. What only Zenoh
//! can change (the address in its own message) is in deploy/README.md.

use std::collections::{HashMap, HashSet, VecDeque};
use std::fmt::Write as _;
use std::sync::mpsc;
use std::sync::Mutex;
use std::thread::ThreadId;
use std::time::{Duration, Instant};

use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::filter::Targets;
use tracing_subscriber::layer::{Context, Layer};

/// Zenoh's access-control target.
pub const ACCESS_CONTROL_TARGET: &str = "zenoh::net::routing::interceptor::access_control";
/// Where Zenoh logs "Accepting link... SRC => DST" (trace).
const MANAGER_TARGET: &str = "zenoh_transport::unicast::manager";
/// Where Zenoh logs a handshake step's error (debug) and a new link.
const ACCEPT_TARGET: &str = "zenoh_transport::unicast::establishment::accept";
/// Our own target for the audit lines.
pub const AUDIT_TARGET: &str = "rtg_router::audit";

/// How often one kind of line (one user's denial of one action on one key;
/// one peer's failed login) is said: the first at once, the rest counted
/// and said with the next one after this long.
pub const REPEAT_EVERY: Duration = Duration::from_secs(10);

/// How long an accepted link is remembered while its handshake goes on
/// (Zenoh's accept timeout is 10 s by default).
const PENDING_FOR: Duration = Duration::from_secs(15);

/// The events this layer reads (its per-layer filter).
pub fn targets() -> Targets {
    Targets::new()
        .with_target(ACCESS_CONTROL_TARGET, Level::TRACE)
        .with_target(MANAGER_TARGET, Level::TRACE)
        .with_target(ACCEPT_TARGET, Level::DEBUG)
}

/// A line of the audit trail.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AuditLine {
    /// What it says (contains "unauthorized").
    pub text: String,
    /// How many lines of the same kind were not said since the last one.
    pub suppressed: u64,
}

/// The layer: reads Zenoh's events, sends audit lines to `sink` (a thread
/// that logs them: an event emitted from inside a layer would reach no
/// subscriber).
pub struct AuditLayer {
    state: Mutex<Audit>,
    sink: mpsc::Sender<AuditLine>,
}

impl AuditLayer {
    /// A layer sending its lines to `sink`.
    pub fn new(sink: mpsc::Sender<AuditLine>) -> Self {
        AuditLayer {
            state: Mutex::new(Audit::default()),
            sink,
        }
    }
}

impl<S: Subscriber> Layer<S> for AuditLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let mut message = Message(String::new());
        event.record(&mut message);
        let target = event.metadata().target();
        let line = {
            let Ok(mut state) = self.state.lock() else {
                return;
            };
            state.read(
                std::thread::current().id(),
                target,
                &message.0,
                Instant::now(),
            )
        };
        if let Some(line) = line {
            let _ = self.sink.send(line);
        }
    }
}

/// The router's logging: `RUST_LOG` as every binary's, Zenoh's
/// access-control target never printed, and the audit trail beside it,
/// printed whatever `RUST_LOG` says (unset, `RUST_LOG=error`): only a
/// `RUST_LOG` naming `rtg_router::audit` (`rtg_router::audit=off`) silences
/// or changes it.
pub fn init_logging() {
    net::init_logging_with(spawn(), targets(), (ACCESS_CONTROL_TARGET, AUDIT_TARGET));
}

/// Starts the thread that logs audit lines as warnings on
/// [`AUDIT_TARGET`]; returns the layer that feeds it.
pub fn spawn() -> AuditLayer {
    let (sink, lines) = mpsc::channel::<AuditLine>();
    std::thread::Builder::new()
        .name("audit".into())
        .spawn(move || {
            for line in lines {
                if line.suppressed > 0 {
                    tracing::warn!(target: AUDIT_TARGET, "{} ({} more like it not shown)", line.text, line.suppressed);
                } else {
                    tracing::warn!(target: AUDIT_TARGET, "{}", line.text);
                }
            }
        })
        .expect("spawning the audit thread");
    AuditLayer::new(sink)
}

struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        }
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.push_str(value);
        }
    }
}

/// What the audit knows: who each session is, which links are being
/// accepted, what was said when.
#[derive(Default)]
pub struct Audit {
    users: HashMap<String, String>,
    /// The threads on which Zenoh is building a key's permission table
    /// (synchronously, so its lines come on one thread in a row).
    caching: HashSet<ThreadId>,
    pending: VecDeque<(Instant, String)>,
    said: HashMap<String, (Instant, u64)>,
}

impl Audit {
    /// Reads one of Zenoh's events (the thread it came on, its target and
    /// message); the audit line it calls for, if any, and if not said too
    /// recently.
    pub fn read(
        &mut self,
        thread: ThreadId,
        target: &str,
        message: &str,
        now: Instant,
    ) -> Option<AuditLine> {
        self.pending
            .retain(|(at, _)| now.duration_since(*at) < PENDING_FOR);
        match target {
            ACCESS_CONTROL_TARGET => self.access_control(thread, message, now),
            MANAGER_TARGET => {
                if let Some(link) = message.strip_prefix("Accepting link... ") {
                    self.pending.push_back((now, link.to_owned()));
                    if self.pending.len() > 256 {
                        self.pending.pop_front();
                    }
                }
                None
            }
            ACCEPT_TARGET => self.handshake(message, now),
            _ => None,
        }
    }

    fn access_control(
        &mut self,
        thread: ThreadId,
        message: &str,
        now: Instant,
    ) -> Option<AuditLine> {
        // Zenoh decides a message from the key's cached permission table
        // ("Using cached result: ZID is ..."), or, for a key that has none
        // (a message whose key was not declared to the router), subject by
        // subject ("ZID on SUBJECT is ..."). A table is built in a burst
        // of the same "ZID on SUBJECT" lines for every action, announced
        // by "ACL (...): caching permissions for ..." and ending with the
        // liveliness subscriber's line: that burst denies nothing. Both
        // kinds of "ZID on SUBJECT" line say who ZID is. (A session that
        // matched several subjects could be allowed by a later one after
        // a denial; a session of this site's routers matches one: its
        // user.)
        if message.starts_with("ACL (") && message.contains("caching permissions for") {
            self.caching.insert(thread);
            return None;
        }
        let cached = message.strip_prefix("Using cached result: ");
        if cached.is_some() {
            self.caching.remove(&thread);
        } else {
            let (zid, rest) = message.split_once(" on ")?;
            if let Some(user) = rest
                .split_once("Username(")
                .and_then(|(_, r)| r.split_once(')'))
                .map(|(u, _)| u)
            {
                if !zid.contains(' ') {
                    self.users.insert(zid.to_owned(), user.to_owned());
                }
            }
            if self.caching.contains(&thread) {
                if message.contains("Declare Liveliness Subscriber (") {
                    self.caching.remove(&thread);
                }
                return None;
            }
        }
        let (zid, what) = match cached {
            Some(decision) => decision.split_once(" is unauthorized to ")?,
            None => {
                let (zid, rest) = message.split_once(" on ")?;
                (zid, rest.split_once(" is unauthorized to ")?.1)
            }
        };
        let (action, key) = what.split_once(" on ").unwrap_or((what, "?"));
        let who = self.users.get(zid).map_or_else(
            || format!("session {zid}"),
            |u| format!("user {u} (session {zid})"),
        );
        self.say(
            format!("denied:{who}:{action}:{key}"),
            format!("unauthorized: {who} denied {action} on {key}"),
            now,
        )
    }

    fn handshake(&mut self, message: &str, now: Instant) -> Option<AuditLine> {
        if let Some(rest) = message.strip_prefix("New transport link accepted from ") {
            self.pending
                .retain(|(_, link)| !rest.contains(link.as_str()));
            return None;
        }
        let reason = if message.contains("UsrPwd") {
            let why = message
                .split("UsrPwd extension - ")
                .nth(1)
                .and_then(|m| m.split_once(". "))
                .map_or(message, |(_, why)| why);
            why.split(" at ").next().unwrap_or(why).trim().to_owned()
        } else {
            return None;
        };
        let from = match self.pending.len() {
            0 => "an unknown peer".to_owned(),
            1 => {
                let (_, link) = self.pending.pop_front().expect("one pending link");
                link
            }
            n => format!(
                "one of {n} links being accepted ({})",
                self.pending
                    .iter()
                    .map(|(_, l)| l.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        // An accepted link is "LOCAL => PEER".
        let peer = from.rsplit(" => ").next().unwrap_or(&from);
        let host = peer.rsplit_once(':').map_or(peer, |(h, _)| h).to_owned();
        self.say(
            format!("login:{host}"),
            format!("unauthorized: failed login from {from}: {reason}"),
            now,
        )
    }

    fn say(&mut self, kind: String, text: String, now: Instant) -> Option<AuditLine> {
        match self.said.get_mut(&kind) {
            Some((last, suppressed)) if now.duration_since(*last) < REPEAT_EVERY => {
                *suppressed += 1;
                None
            }
            Some((last, suppressed)) => {
                let line = AuditLine {
                    text,
                    suppressed: *suppressed,
                };
                *last = now;
                *suppressed = 0;
                Some(line)
            }
            None => {
                if self.said.len() > 10_000 {
                    self.said
                        .retain(|_, (last, _)| now.duration_since(*last) < REPEAT_EVERY);
                }
                self.said.insert(kind, (now, 0));
                Some(AuditLine {
                    text,
                    suppressed: 0,
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ZID: &str = "c9d07050c85c0deab55c0fc1a4e15f19";

    fn me() -> ThreadId {
        std::thread::current().id()
    }

    /// A key without a permission table (a message whose key the router
    /// was not told of) is decided subject by subject: its denial is one
    /// too, unlike a table's lines (the deploy test's forged commands went
    /// unseen once in about ten runs when only cached denials were said).
    #[test]
    fn an_uncached_denial_is_said_and_a_table_is_not() {
        let mut audit = Audit::default();
        let t0 = Instant::now();
        let subject = format!("Username(monitor)+Transport(Tls)+{ZID}");
        let table_thread = std::thread::spawn(|| std::thread::current().id())
            .join()
            .unwrap();
        audit.read(
            table_thread,
            ACCESS_CONTROL_TARGET,
            "ACL (ingress): caching permissions for `rtg/1/cmd` ...",
            t0,
        );
        for action in [
            "Query (ingress)",
            "Put (ingress)",
            "Declare Liveliness Subscriber (ingress)",
        ] {
            let line = format!("{ZID} on {subject} is unauthorized to {action} on rtg/1/cmd");
            assert_eq!(
                audit.read(table_thread, ACCESS_CONTROL_TARGET, &line, t0),
                None
            );
        }
        // A real decision on another thread while a table is built there.
        audit.read(
            table_thread,
            ACCESS_CONTROL_TARGET,
            "ACL (egress): caching permissions for `rtg/1/state` ...",
            t0,
        );
        let denied = format!("{ZID} on {subject} is unauthorized to Put (ingress) on rtg/1/cmd");
        let line = audit
            .read(me(), ACCESS_CONTROL_TARGET, &denied, t0)
            .unwrap();
        assert_eq!(
            line.text,
            format!("unauthorized: user monitor (session {ZID}) denied Put (ingress) on rtg/1/cmd")
        );
        // The same denial cached is the same kind of line: counted.
        let cached =
            format!("Using cached result: {ZID} is unauthorized to Put (ingress) on rtg/1/cmd");
        assert_eq!(audit.read(me(), ACCESS_CONTROL_TARGET, &cached, t0), None);
        let allowed =
            format!("{ZID} on {subject} is authorized to Put (ingress) on rtg/1/operator");
        assert_eq!(audit.read(me(), ACCESS_CONTROL_TARGET, &allowed, t0), None);
    }

    /// The lines Zenoh 1.10 logged on a real router (tests/vm/units.sh's
    /// journal): a permission table says nothing, a denial is said once
    /// with the user's name, its repeats counted.
    #[test]
    fn a_denial_is_said_once_with_the_user_and_the_table_is_not() {
        let mut audit = Audit::default();
        let t0 = Instant::now();
        audit.read(
            me(),
            ACCESS_CONTROL_TARGET,
            "ACL (ingress): caching permissions for `rtg/41/state` ...",
            t0,
        );
        let table = format!("{ZID} on Username(gateway-41)+Transport(UnixsockStream)+{ZID} is unauthorized to Query (ingress) on rtg/41/state");
        assert_eq!(audit.read(me(), ACCESS_CONTROL_TARGET, &table, t0), None);
        let allowed =
            format!("Using cached result: {ZID} is authorized to Put (ingress) on rtg/41/state");
        assert_eq!(audit.read(me(), ACCESS_CONTROL_TARGET, &allowed, t0), None);
        let denied =
            format!("Using cached result: {ZID} is unauthorized to Put (ingress) on rtg/42/cmd");
        let line = audit
            .read(me(), ACCESS_CONTROL_TARGET, &denied, t0)
            .unwrap();
        assert_eq!(
            line.text,
            format!(
                "unauthorized: user gateway-41 (session {ZID}) denied Put (ingress) on rtg/42/cmd"
            )
        );
        for i in 1..100 {
            let at = t0 + Duration::from_millis(i * 10);
            assert_eq!(audit.read(me(), ACCESS_CONTROL_TARGET, &denied, at), None);
        }
        let again = audit
            .read(me(), ACCESS_CONTROL_TARGET, &denied, t0 + REPEAT_EVERY)
            .unwrap();
        assert_eq!(again.suppressed, 99);
    }

    /// A failed login names the link the router was accepting.
    #[test]
    fn a_failed_login_names_the_peer() {
        let mut audit = Audit::default();
        let t0 = Instant::now();
        let link = "tls/127.0.0.1:7447 => tls/127.0.0.1:50122";
        audit.read(
            me(),
            MANAGER_TARGET,
            &format!("Accepting link... {link}"),
            t0,
        );
        let line = audit
            .read(
                me(),
                ACCEPT_TARGET,
                "UsrPwd extension - Recv OpenSyn. Invalid password. at /x/usrpwd.rs:424.",
                t0,
            )
            .unwrap();
        assert_eq!(
            line.text,
            format!("unauthorized: failed login from {link}: Invalid password.")
        );
        // A link that got in is forgotten; with none pending the peer is unknown.
        audit.read(
            me(),
            MANAGER_TARGET,
            &format!("Accepting link... {link}"),
            t0,
        );
        audit.read(
            me(),
            ACCEPT_TARGET,
            &format!("New transport link accepted from {ZID} to 1: {link} "),
            t0,
        );
        let unknown = audit
            .read(
                me(),
                ACCEPT_TARGET,
                "UsrPwd extension - Recv OpenSyn. Invalid user. at x",
                t0 + REPEAT_EVERY,
            )
            .unwrap();
        assert!(unknown.text.contains("an unknown peer"), "{}", unknown.text);
    }
}
