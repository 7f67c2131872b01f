//! Who sent an operator command, whatever the routers in between.
//!
//! Each Zenoh hop authenticates only its neighbour: a router's
//! user/password says who connected to *it*, so behind a site router the
//! gateway cannot learn from its session who acted, and a console could
//! put any name in [`OperatorCommand::operator`]. An operator command
//! therefore carries an ed25519 signature (RFC 8032) by the operator's own
//! key, which `rtg-router make-site --operator NAME` provisions; the
//! gateway checks it against the site's roster ([`OperatorRoster`], the
//! public halves) before it acts or logs the name.
//!
//! The signature covers every field of the command (crane, sequence, time,
//! name, action) behind a context string of its own, so a signed command
//! for crane 1 is no command for crane 2, and a signature made for
//! anything else is none for this. A command is taken only within
//! [`FRESHNESS_NS`] of the gateway's clock, only once, and only if issued
//! after the gateway started ([`OperatorVerifier`]): one recorded off the
//! wire cannot be replayed later, nor across a restart.
//!
//! Pure: keys come from seeds the caller draws, and the verifier is given
//! the time, so a run's decisions can be replayed.

use std::collections::{BTreeMap, VecDeque};

use base64::engine::general_purpose::STANDARD as BASE64;
use base64::Engine as _;
use ed25519_dalek::{Signature, Signer as _, SigningKey, VerifyingKey};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::twist_test::{AfterExcitation, TwistTest};
use crate::{is_operator_name, OperatorAction, OperatorCommand, MAX_OPERATOR_NAME};

/// What a signature is over, before the command's fields: a signature made
/// for another purpose, or another version of this layout, is none here.
pub const SIGNING_CONTEXT: &[u8] = b"rtg operator command, v1";

/// How far a command's time may be from the gateway's clock, either way, ns
/// (30 s: consoles and crane PCs keep NTP time within far less; a command
/// held back longer is refused as stale, so it cannot be replayed later).
pub const FRESHNESS_NS: u64 = 30_000_000_000;

/// The bytes an operator signs: [`SIGNING_CONTEXT`], then every field of
/// the command but the signature, postcard-encoded in order.
pub fn signed_bytes(cmd: &OperatorCommand) -> Vec<u8> {
    let fields = (
        cmd.crane_id,
        cmd.seq,
        cmd.time_unix_ns,
        cmd.operator.as_str(),
        cmd.action,
    );
    let mut out = SIGNING_CONTEXT.to_vec();
    // Encoding plain integers, a string and a unit enum cannot fail.
    out.extend(postcard::to_stdvec(&fields).unwrap_or_default());
    out
}

/// Why a key or a roster cannot be read.
#[derive(Debug, Error)]
pub enum KeyError {
    /// Not TOML of the expected shape.
    #[error("{0}")]
    Syntax(String),
    /// A name that cannot name an operator.
    #[error("{0:?} is not an operator name (1-{MAX_OPERATOR_NAME} letters, digits, ._@-)")]
    Name(String),
    /// A key that is not 32 bytes of base64.
    #[error("the key of {0} is not 32 bytes of base64")]
    Key(String),
}

/// An operator's signing key and name: the secret a console holds
/// (`operator-NAME.key` on the site, mode 0600).
pub struct OperatorKey {
    name: String,
    key: SigningKey,
}

#[derive(Serialize, Deserialize)]
struct KeyFile {
    operator: String,
    secret_key: String,
}

impl OperatorKey {
    /// The key whose secret is `seed` (32 random bytes the caller draws
    /// from the operating system), for the operator `name`.
    pub fn from_seed(name: &str, seed: [u8; 32]) -> Result<Self, KeyError> {
        if !is_operator_name(name) {
            return Err(KeyError::Name(name.to_owned()));
        }
        Ok(Self {
            name: name.to_owned(),
            key: SigningKey::from_bytes(&seed),
        })
    }

    /// The operator this key signs for.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The public half, base64, as the roster lists it.
    pub fn public_key_base64(&self) -> String {
        BASE64.encode(self.key.verifying_key().as_bytes())
    }

    /// The key file's text.
    pub fn to_toml(&self) -> String {
        let file = KeyFile {
            operator: self.name.clone(),
            secret_key: BASE64.encode(self.key.to_bytes()),
        };
        format!(
            "# An operator's signing key: keep it secret (mode 0600). Its public half is in the\n\
             # site's operators.toml, which every gateway checks operator commands against.\n{}",
            toml::to_string(&file).unwrap_or_default()
        )
    }

    /// A key file read back.
    pub fn from_toml(text: &str) -> Result<Self, KeyError> {
        let file: KeyFile = toml::from_str(text).map_err(|e| KeyError::Syntax(e.to_string()))?;
        let seed = decode_key(&file.operator, &file.secret_key)?;
        Self::from_seed(&file.operator, seed)
    }

    /// Signs `cmd` as this operator: its name becomes this key's, and its
    /// signature covers every other field.
    pub fn sign(&self, cmd: &mut OperatorCommand) {
        cmd.operator = self.name.clone();
        cmd.signature = Some(self.key.sign(&signed_bytes(cmd)).to_bytes().to_vec());
    }
}

fn decode_key(name: &str, text: &str) -> Result<[u8; 32], KeyError> {
    BASE64
        .decode(text.trim())
        .ok()
        .and_then(|b| <[u8; 32]>::try_from(b).ok())
        .ok_or_else(|| KeyError::Key(name.to_owned()))
}

/// The site's operators and their public keys (operators.toml): whom a
/// gateway takes operator commands from, and what each may ask.
#[derive(Debug, Clone, Default)]
pub struct OperatorRoster {
    operators: BTreeMap<String, (VerifyingKey, Duty)>,
}

/// What a roster's member may ask of a gateway.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Duty {
    /// Every operator action.
    Operator,
    /// A commissioning console's: a twist test with its free decay
    /// ([`OperatorAction::StartTest`] without a release) and a disable;
    /// never an acknowledge, an enable or a release into closed loop,
    /// which are an operator's.
    Commissioner,
}

impl Duty {
    /// Whether this duty may ask for `action`.
    pub fn permits(self, action: &OperatorAction) -> bool {
        match self {
            Duty::Operator => true,
            Duty::Commissioner => matches!(
                action,
                OperatorAction::Disable
                    | OperatorAction::StartTest {
                        test: TwistTest {
                            after: AfterExcitation::FreeDecay,
                            ..
                        }
                    }
            ),
        }
    }
}

#[derive(Serialize, Deserialize)]
struct RosterFile {
    operators: BTreeMap<String, String>,
    /// Commissioning consoles ([`Duty::Commissioner`]).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    commissioners: BTreeMap<String, String>,
}

impl OperatorRoster {
    /// A roster of these operators' public keys.
    pub fn of<'a>(keys: impl IntoIterator<Item = &'a OperatorKey>) -> Self {
        Self::default().with(keys, Duty::Operator)
    }

    /// This roster and these keys, each with `duty`.
    pub fn with<'a>(mut self, keys: impl IntoIterator<Item = &'a OperatorKey>, duty: Duty) -> Self {
        for k in keys {
            self.operators
                .insert(k.name.clone(), (k.key.verifying_key(), duty));
        }
        self
    }

    /// The roster file's text.
    pub fn to_toml(&self) -> String {
        let of = |duty: Duty| {
            self.operators
                .iter()
                .filter(|(_, (_, d))| *d == duty)
                .map(|(name, (key, _))| (name.clone(), BASE64.encode(key.as_bytes())))
                .collect()
        };
        let file = RosterFile {
            operators: of(Duty::Operator),
            commissioners: of(Duty::Commissioner),
        };
        format!(
            "# The site's operators and their public keys (ed25519, base64): the gateways take\n\
             # operator commands signed by these keys only; a commissioner's only for a twist\n\
             # test (its free decay) and a disable. Made by rtg-router make-site.\n{}",
            toml::to_string(&file).unwrap_or_default()
        )
    }

    /// A roster file read back; every name and key checked.
    pub fn from_toml(text: &str) -> Result<Self, KeyError> {
        let file: RosterFile = toml::from_str(text).map_err(|e| KeyError::Syntax(e.to_string()))?;
        let mut operators = BTreeMap::new();
        let members = file
            .operators
            .into_iter()
            .map(|m| (m, Duty::Operator))
            .chain(
                file.commissioners
                    .into_iter()
                    .map(|m| (m, Duty::Commissioner)),
            );
        for ((name, key), duty) in members {
            if !is_operator_name(&name) || operators.contains_key(&name) {
                return Err(KeyError::Name(name));
            }
            let key = VerifyingKey::from_bytes(&decode_key(&name, &key)?)
                .map_err(|_| KeyError::Key(name.clone()))?;
            operators.insert(name, (key, duty));
        }
        Ok(Self { operators })
    }

    /// The members' names, in order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.operators.keys().map(String::as_str)
    }

    /// A member's duty.
    pub fn duty(&self, name: &str) -> Option<Duty> {
        self.operators.get(name).map(|(_, d)| *d)
    }
}

/// Why a gateway refused an operator command. The name in it is one the
/// command claimed: it is a valid name, but not proof of anything.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Refused {
    /// No signature, and the gateway has a roster.
    #[error("not signed (this gateway takes operator commands signed by an operator of the site's roster only)")]
    Unsigned,
    /// A name the roster does not list.
    #[error("{0} is not an operator of the site's roster")]
    UnknownOperator(String),
    /// A signature that is not the named operator's over this command.
    #[error("the signature is not {0}'s over this command")]
    BadSignature(String),
    /// Issued too long before or after the gateway's clock.
    #[error("issued {age_s:.1} s from this gateway's clock (more than 30 s: a stale or replayed command, or a clock out of step)")]
    Stale {
        /// The claimed operator.
        operator: String,
        /// How far from the gateway's clock, s (negative: in its future).
        age_s: f64,
    },
    /// Issued before this gateway started (it cannot know whether it was
    /// taken before).
    #[error("{0}'s command was issued before this gateway started: send it again")]
    BeforeStart(String),
    /// The very same signed command, taken before.
    #[error("the same command of {0} was taken already (replayed)")]
    Replayed(String),
    /// A commissioner asked for what only an operator may.
    #[error("{operator} is a commissioning console: it may start a twist test with its free decay and disable, not ask for {action}")]
    NotPermitted {
        /// The commissioner.
        operator: String,
        /// What was asked, in words.
        action: String,
    },
}

/// The gateway's check of operator commands: signature by a roster
/// operator, freshness, and once only.
#[derive(Debug, Clone)]
pub struct OperatorVerifier {
    roster: OperatorRoster,
    /// Commands issued before this are refused: the record of those taken
    /// is the process's memory, so a gateway that restarted would take a
    /// command recorded off the wire in the 30 s before again.
    not_before_unix_ns: u64,
    /// The signed bytes of commands taken within the freshness window,
    /// with their times, oldest first: older ones are refused as stale
    /// anyway.
    taken: VecDeque<(u64, Vec<u8>)>,
}

impl OperatorVerifier {
    /// A verifier of commands by `roster`'s operators issued from
    /// `not_before_unix_ns` on (the gateway's start).
    pub fn new(roster: OperatorRoster, not_before_unix_ns: u64) -> Self {
        Self {
            roster,
            not_before_unix_ns,
            taken: VecDeque::new(),
        }
    }

    /// Takes `cmd` if it is signed by the operator it names, within
    /// [`FRESHNESS_NS`] of `now_unix_ns`, and not taken before.
    pub fn admit(&mut self, cmd: &OperatorCommand, now_unix_ns: u64) -> Result<(), Refused> {
        let signature = cmd.signature.as_deref().ok_or(Refused::Unsigned)?;
        let name = cmd.operator.clone();
        let (key, duty) = self
            .roster
            .operators
            .get(&cmd.operator)
            .ok_or_else(|| Refused::UnknownOperator(name.clone()))?;
        let message = signed_bytes(cmd);
        let signature =
            Signature::from_slice(signature).map_err(|_| Refused::BadSignature(name.clone()))?;
        // Strict: no second, malleated encoding of the same signature.
        key.verify_strict(&message, &signature)
            .map_err(|_| Refused::BadSignature(name.clone()))?;
        if now_unix_ns.abs_diff(cmd.time_unix_ns) > FRESHNESS_NS {
            return Err(Refused::Stale {
                operator: name,
                age_s: (now_unix_ns as f64 - cmd.time_unix_ns as f64) * 1e-9,
            });
        }
        if cmd.time_unix_ns < self.not_before_unix_ns {
            return Err(Refused::BeforeStart(name));
        }
        let horizon = now_unix_ns.saturating_sub(FRESHNESS_NS);
        self.taken.retain(|(t, _)| *t >= horizon);
        if self.taken.iter().any(|(_, m)| *m == message) {
            return Err(Refused::Replayed(name));
        }
        // Judged after the signature: a refusal by duty names someone the
        // roster knows, who did ask.
        if !duty.permits(&cmd.action) {
            return Err(Refused::NotPermitted {
                operator: name,
                action: format!("{:?}", cmd.action),
            });
        }
        self.taken.push_back((cmd.time_unix_ns, message));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: u64 = 1_796_000_000_000_000_000;

    fn key(name: &str, seed: u8) -> OperatorKey {
        OperatorKey::from_seed(name, [seed; 32]).unwrap()
    }

    fn command(time_unix_ns: u64) -> OperatorCommand {
        OperatorCommand {
            crane_id: 7,
            seq: 3,
            time_unix_ns,
            operator: String::new(),
            action: OperatorAction::Enable,
            signature: None,
        }
    }

    fn verifier() -> OperatorVerifier {
        OperatorVerifier::new(OperatorRoster::of(&[key("alice", 1), key("bob", 2)]), 0)
    }

    #[test]
    fn a_signed_command_is_taken_once() {
        let mut v = verifier();
        let mut cmd = command(NOW);
        key("alice", 1).sign(&mut cmd);
        assert_eq!(cmd.operator, "alice");
        assert_eq!(v.admit(&cmd, NOW + 1_000_000), Ok(()));
        assert_eq!(
            v.admit(&cmd, NOW + 2_000_000),
            Err(Refused::Replayed("alice".into()))
        );
    }

    #[test]
    fn forged_names_fields_and_signatures_are_refused() {
        let mut v = verifier();
        assert_eq!(v.admit(&command(NOW), NOW), Err(Refused::Unsigned));
        // Bob's signature under Alice's name.
        let mut cmd = command(NOW);
        key("bob", 2).sign(&mut cmd);
        cmd.operator = "alice".into();
        assert_eq!(
            v.admit(&cmd, NOW),
            Err(Refused::BadSignature("alice".into()))
        );
        // A key the roster does not list, under its own name.
        let mut cmd = command(NOW);
        key("mallory", 3).sign(&mut cmd);
        assert_eq!(
            v.admit(&cmd, NOW),
            Err(Refused::UnknownOperator("mallory".into()))
        );
        // Alice's signature, another action or another crane.
        let mut cmd = command(NOW);
        key("alice", 1).sign(&mut cmd);
        let mut other = cmd.clone();
        other.action = OperatorAction::Disable;
        assert_eq!(
            v.admit(&other, NOW),
            Err(Refused::BadSignature("alice".into()))
        );
        other = cmd.clone();
        other.crane_id = 8;
        assert_eq!(
            v.admit(&other, NOW),
            Err(Refused::BadSignature("alice".into()))
        );
        // Not 64 bytes.
        other = cmd.clone();
        other.signature = Some(vec![0; 63]);
        assert_eq!(
            v.admit(&other, NOW),
            Err(Refused::BadSignature("alice".into()))
        );
        assert_eq!(v.admit(&cmd, NOW), Ok(()));
    }

    /// A gateway that restarted remembers nothing it took: what was issued
    /// before its start is refused, so a command recorded off the wire is
    /// not taken twice across a restart.
    #[test]
    fn a_command_issued_before_the_gateway_started_is_refused() {
        let alice = key("alice", 1);
        let mut cmd = command(NOW);
        alice.sign(&mut cmd);
        let roster = OperatorRoster::of(&[key("alice", 1)]);
        let mut before = OperatorVerifier::new(roster.clone(), NOW);
        assert_eq!(before.admit(&cmd, NOW + 1), Ok(()));
        let mut restarted = OperatorVerifier::new(roster, NOW + 1);
        assert_eq!(
            restarted.admit(&cmd, NOW + 2),
            Err(Refused::BeforeStart("alice".into()))
        );
    }

    #[test]
    fn a_command_from_outside_the_window_is_stale() {
        let mut v = verifier();
        let alice = key("alice", 1);
        for (issued, now) in [(NOW, NOW + FRESHNESS_NS + 1), (NOW + FRESHNESS_NS + 1, NOW)] {
            let mut cmd = command(issued);
            alice.sign(&mut cmd);
            assert!(
                matches!(v.admit(&cmd, now), Err(Refused::Stale { .. })),
                "{issued} at {now}"
            );
        }
        let mut cmd = command(NOW);
        alice.sign(&mut cmd);
        assert_eq!(v.admit(&cmd, NOW + FRESHNESS_NS), Ok(()));
    }

    /// A commissioning console's key starts a twist test with its free
    /// decay and disables; an acknowledge, an enable or a release into
    /// closed loop it may not ask for, named. The roster keeps the duty
    /// across its file.
    #[test]
    fn a_commissioner_may_start_a_test_and_nothing_that_closes_the_loop() {
        use crate::twist_test::TestSignal;
        let roster =
            OperatorRoster::of(&[key("alice", 1)]).with(&[key("cal", 4)], Duty::Commissioner);
        let roster = OperatorRoster::from_toml(&roster.to_toml()).unwrap();
        assert_eq!(roster.duty("cal"), Some(Duty::Commissioner));
        assert_eq!(roster.duty("alice"), Some(Duty::Operator));
        let mut v = OperatorVerifier::new(roster, 0);
        let test = TwistTest {
            signal: TestSignal::Step,
            amplitude_mm: 5,
            rate_mm_s: 20,
            excite_ms: 2_000,
            observe_ms: 2_000,
            twist_bound_mdeg: 1_000,
            after: AfterExcitation::FreeDecay,
        };
        let release = TwistTest {
            after: AfterExcitation::ClosedLoop,
            ..test
        };
        for (seq, action, taken) in [
            (1, OperatorAction::StartTest { test }, true),
            (2, OperatorAction::Disable, true),
            (3, OperatorAction::StartTest { test: release }, false),
            (4, OperatorAction::Enable, false),
            (5, OperatorAction::AcknowledgeFault, false),
        ] {
            let mut cmd = OperatorCommand {
                seq,
                action,
                ..command(NOW)
            };
            key("cal", 4).sign(&mut cmd);
            let admitted = v.admit(&cmd, NOW);
            assert_eq!(admitted.is_ok(), taken, "{action:?}: {admitted:?}");
            if !taken {
                assert!(admitted
                    .unwrap_err()
                    .to_string()
                    .contains("commissioning console"));
            }
        }
        let mut cmd = OperatorCommand {
            seq: 6,
            ..command(NOW)
        };
        key("alice", 1).sign(&mut cmd);
        assert_eq!(v.admit(&cmd, NOW), Ok(()));
        // One name, one duty.
        assert!(matches!(
            OperatorRoster::from_toml(&format!(
                "[operators]\ncal = \"{k}\"\n[commissioners]\ncal = \"{k}\"\n",
                k = key("cal", 4).public_key_base64()
            )),
            Err(KeyError::Name(_))
        ));
    }

    #[test]
    fn keys_and_rosters_read_back_what_they_wrote() {
        let alice = OperatorKey::from_toml(&key("alice", 1).to_toml()).unwrap();
        let roster =
            OperatorRoster::from_toml(&OperatorRoster::of(&[key("bob", 2), alice]).to_toml())
                .unwrap();
        assert_eq!(roster.names().collect::<Vec<_>>(), ["alice", "bob"]);
        let mut cmd = command(NOW);
        key("alice", 1).sign(&mut cmd);
        assert_eq!(OperatorVerifier::new(roster, 0).admit(&cmd, NOW), Ok(()));
        assert!(matches!(
            OperatorRoster::from_toml("[operators]\n\"a b\" = \"AAAA\"\n"),
            Err(KeyError::Name(_))
        ));
        assert!(matches!(
            OperatorRoster::from_toml("[operators]\nalice = \"AAAA\"\n"),
            Err(KeyError::Key(_))
        ));
        assert!(matches!(
            OperatorKey::from_seed(&"x".repeat(65), [0; 32]),
            Err(KeyError::Name(_))
        ));
    }
}
