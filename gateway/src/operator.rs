//! Operator commands as the gateway takes them: decoded, for this crane,
//! named, and signed by an operator of the site's roster.
//!
//! The router's access control says which session may put on
//! `rtg/<crane>/operator`, but not who sits behind it once a site router
//! is in between (each hop authenticates only its neighbour). With the
//! site's roster (`--operators`, operators.toml) the gateway takes a
//! command only when its signature is that of the operator it names
//! ([`protocol::operator_auth`]): that name, and no free text, goes into
//! the log and the record. Without a roster (a test bench, the demo) it
//! takes unsigned commands under the name they give, and says so at start.

use std::path::Path;
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::time::Duration;

use anyhow::Context as _;
use protocol::operator_auth::{OperatorRoster, OperatorVerifier};
use protocol::{decode, CraneId, OperatorAction, OperatorCommand};

/// A command off the operator key, judged.
pub enum Received {
    /// Taken: act on it (and record `bytes`).
    Taken {
        /// The command, its name verified when there is a roster.
        command: OperatorCommand,
        /// Its payload, for the run record.
        bytes: Vec<u8>,
    },
    /// Refused before anything was touched: answered in the status.
    Refused {
        /// What it asked for.
        action: OperatorAction,
        /// Why, in words for the operator.
        reason: String,
    },
}

/// The channel of operator commands with the gateway's check of them.
pub struct OperatorInbox {
    rx: Receiver<Vec<u8>>,
    crane: CraneId,
    verifier: Option<OperatorVerifier>,
}

impl OperatorInbox {
    /// Subscribes to `rtg/<crane>/operator` (the subscriber lives as long
    /// as the first value) and takes its commands with the roster's check.
    pub fn subscribe(
        session: &net::zenoh::Session,
        crane: CraneId,
        roster: Option<&Path>,
    ) -> anyhow::Result<(net::zenoh::pubsub::Subscriber<()>, Self)> {
        use net::zenoh::Wait as _;
        let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<u8>>(64);
        let subscriber = session
            .declare_subscriber(protocol::keys::operator(crane))
            .callback(move |sample| {
                let _ = tx.try_send(sample.payload().to_bytes().into_owned());
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to operator commands: {e}"))?;
        Ok((subscriber, Self::new(rx, crane, roster)?))
    }

    /// Commands from `rx` for `crane`, checked against the roster in
    /// `roster` (an operators.toml) when there is one.
    pub fn new(
        rx: Receiver<Vec<u8>>,
        crane: CraneId,
        roster: Option<&Path>,
    ) -> anyhow::Result<Self> {
        let verifier = match roster {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading the operators' roster {}", path.display()))?;
                let roster = OperatorRoster::from_toml(&text)
                    .with_context(|| format!("the operators' roster {}", path.display()))?;
                let names: Vec<&str> = roster.names().collect();
                anyhow::ensure!(
                    !names.is_empty(),
                    "the operators' roster {} names no operator: no operator command could be taken",
                    path.display()
                );
                tracing::info!(operators = ?names, "operator commands taken when signed by these operators");
                Some(OperatorVerifier::new(roster, protocol::unix_now_ns()))
            }
            None => {
                tracing::warn!(
                    "operator commands are not authenticated (no --operators roster): any session \
                     the router lets put on rtg/{crane}/operator acts, under the name it gives"
                );
                None
            }
        };
        Ok(Self {
            rx,
            crane,
            verifier,
        })
    }

    /// The next command that is for this crane and names an operator,
    /// waiting up to `wait` (zero: only what has arrived). Others are
    /// logged and dropped: their text is never logged nor recorded.
    pub fn recv(&mut self, wait: Duration) -> anyhow::Result<Option<Received>> {
        loop {
            let bytes = if wait.is_zero() {
                match self.rx.try_recv() {
                    Ok(bytes) => bytes,
                    Err(TryRecvError::Empty) => return Ok(None),
                    Err(TryRecvError::Disconnected) => {
                        anyhow::bail!("the operator subscription closed")
                    }
                }
            } else {
                match self.rx.recv_timeout(wait) {
                    Ok(bytes) => bytes,
                    Err(RecvTimeoutError::Timeout) => return Ok(None),
                    Err(RecvTimeoutError::Disconnected) => {
                        anyhow::bail!("the operator subscription closed")
                    }
                }
            };
            if let Some(received) = self.judge(bytes) {
                return Ok(Some(received));
            }
        }
    }

    fn judge(&mut self, bytes: Vec<u8>) -> Option<Received> {
        let command = match decode::<OperatorCommand>(&bytes) {
            Ok(c) => c,
            Err(e) => {
                tracing::warn!(error = %e, "malformed operator command ignored");
                return None;
            }
        };
        if !command.operator_name_is_valid() {
            tracing::warn!(
                bytes = command.operator.len(),
                "operator command ignored: its operator name is not a name \
                 (1-64 letters, digits, ._@-)"
            );
            return None;
        }
        if command.crane_id != self.crane {
            tracing::warn!(
                crane = command.crane_id,
                "operator command for another crane ignored"
            );
            return None;
        }
        if let Some(verifier) = self.verifier.as_mut() {
            if let Err(refused) = verifier.admit(&command, protocol::unix_now_ns()) {
                // A signer the roster knows who asked beyond its duty is
                // authenticated, and refused as such.
                let why = match refused {
                    protocol::operator_auth::Refused::NotPermitted { .. } => "not permitted",
                    _ => "not authenticated",
                };
                tracing::warn!(
                    claimed = command.operator,
                    action = ?command.action,
                    %refused,
                    "operator command refused: {why}"
                );
                return Some(Received::Refused {
                    action: command.action,
                    reason: format!("{why}: {refused}"),
                });
            }
        }
        Some(Received::Taken { command, bytes })
    }
}
