//! `rtg-monitor foxglove`: the cranes live in the Foxglove app, Lichtblick
//! and any client of the Foxglove WebSocket protocol (its v1, served by the
//! Foxglove SDK, negotiated under the SDK's names `foxglove.sdk.v1` and
//! `foxglove.sdk.v1.1` and under the reference client's
//! `foxglove.websocket.v1`, which [`subprotocol`] translates). Each crane's message kind is a channel (`/rtg/41/state`,
//! `/rtg/41/cmd`, ... as in the monitor's MCAP files), JSON with the JSON
//! schema of its message, so the app plots `twist_angle_rad`,
//! `skew_displacement_m`, the gains and the loop's timing by name.
//!
//! Read-only: the server advertises no capability (no client publishing,
//! no services, no parameters), so a client can only subscribe. It has no
//! login of its own, so it binds to loopback only: reach it from another
//! machine through ssh, as the site's authentication stays the Zenoh
//! router's.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{anyhow, bail, Context as _};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use net::zenoh::Wait;
use net::ZenohArgs;
use protocol::Message;
use serde::Serialize;

use crate::channel::{self, ChannelId};

pub mod subprotocol;
use crate::subscribe::{subscribe_queued, Queued, Watch};

/// What a served session carried, printed when it stops.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Served {
    /// Messages logged to the server's channels.
    pub messages: u64,
    /// Payloads that were not a message.
    pub malformed: u64,
    /// Payloads dropped because the queue from Zenoh was full.
    pub dropped: u64,
    /// Channels advertised.
    pub channels: usize,
    /// Clients that offered only the protocol's old name,
    /// `foxglove.websocket.v1` (the reference client's, Lichtblick's).
    pub legacy_clients: u64,
}

/// Serves the watched cranes on `bind` (loopback only) until `stop` is set
/// or the watch's duration is over; `listening` is told the bound address
/// once clients may connect.
pub fn serve(
    zenoh: &ZenohArgs,
    watch: &Watch,
    bind: SocketAddr,
    stop: &AtomicBool,
    listening: impl FnOnce(SocketAddr),
) -> anyhow::Result<Served> {
    if !bind.ip().is_loopback() {
        bail!(
            "--bind {bind}: the Foxglove server has no login of its own, so it binds to \
             loopback only (reach it through ssh: ssh -L 8765:127.0.0.1:8765 ...)"
        );
    }
    let context = Context::new();
    // The SDK's server on a port of its own on loopback, behind the front
    // that takes every name of the protocol on `bind`.
    let server = WebSocketServer::new()
        .name("rtg-monitor")
        .bind("127.0.0.1", 0)
        .context(&context)
        .start_blocking()
        .map_err(|e| anyhow!("starting the Foxglove server: {e}"))?;
    let front = subprotocol::Front::start(bind, SocketAddr::from(([127, 0, 0, 1], server.port())))
        .with_context(|| format!("listening for Foxglove clients on {bind}"))?;
    listening(front.addr());

    let session = net::open(zenoh).context("opening the Zenoh session")?;
    let Queued {
        subscribers,
        rx,
        dropped,
    } = subscribe_queued(&session, watch)?;

    let mut channels = Channels::new(context);
    let mut served = Served::default();
    let started = std::time::Instant::now();
    while !(stop.load(Ordering::SeqCst) || watch.duration.is_some_and(|d| started.elapsed() >= d)) {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok((_key, received_ns, bytes)) => match Message::decode_any(&bytes) {
                Ok(message) => {
                    channels.log(&message, received_ns)?;
                    served.messages += 1;
                }
                Err(_) => served.malformed += 1,
            },
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }
    drop(subscribers);
    server.stop().wait_blocking();
    served.dropped = dropped.load(Ordering::Relaxed);
    served.channels = channels.by_id.len() + channels.logs.len();
    served.legacy_clients = front.legacy_clients();
    drop(front);
    session
        .close()
        .wait()
        .map_err(|e| anyhow!("closing the session: {e}"))?;
    Ok(served)
}

/// The server's channels, one per crane and message kind, advertised when
/// its first message arrives.
struct Channels {
    context: Arc<Context>,
    by_id: BTreeMap<ChannelId, Arc<RawChannel>>,
    /// Each crane's health events as `foxglove.Log` ([`crate::layout`]).
    logs: BTreeMap<protocol::CraneId, Arc<RawChannel>>,
}

impl Channels {
    fn new(context: Arc<Context>) -> Self {
        Channels {
            context,
            by_id: BTreeMap::new(),
            logs: BTreeMap::new(),
        }
    }

    fn build(&self, topic: &str, name: &str, schema: String) -> anyhow::Result<Arc<RawChannel>> {
        self.context
            .channel_builder(topic)
            .message_encoding("json")
            .schema(Schema::new(name, "jsonschema", schema.into_bytes()))
            .build_raw()
            .map_err(|e| anyhow!("advertising {topic}: {e}"))
    }

    /// A health event once more on the crane's log channel, for the apps'
    /// Log panel.
    fn log_health(
        &mut self,
        event: &protocol::HealthEvent,
        received_ns: u64,
    ) -> anyhow::Result<()> {
        use crate::layout;
        let channel = match self.logs.get(&event.crane_id) {
            Some(channel) => channel,
            None => {
                let topic = layout::log_topic(event.crane_id);
                let channel = self.build(&topic, layout::LOG_SCHEMA_NAME, layout::log_schema())?;
                self.logs.entry(event.crane_id).or_insert(channel)
            }
        };
        let json = serde_json::to_vec(&layout::log_line(event))?;
        channel.log_with_meta(
            &json,
            PartialMetadata {
                log_time: Some(received_ns),
            },
        );
        Ok(())
    }

    fn log(&mut self, message: &Message, received_ns: u64) -> anyhow::Result<()> {
        let id = ChannelId::of(message);
        let channel = match self.by_id.get(&id) {
            Some(channel) => channel,
            None => {
                let (name, schema) = channel::schema(message.kind());
                let channel = self.build(&id.topic(), name, schema)?;
                self.by_id.entry(id).or_insert(channel)
            }
        };
        let json = serde_json::to_vec(&channel::to_json(message))?;
        channel.log_with_meta(
            &json,
            PartialMetadata {
                log_time: Some(received_ns),
            },
        );
        if let Message::Health(event) = message {
            self.log_health(event, received_ns)?;
        }
        Ok(())
    }
}
