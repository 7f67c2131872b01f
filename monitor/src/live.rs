//! What a live view shows, kept from the messages as they arrive: per
//! crane, the recent twist angle and command, the controller's gains, P
//! and IRL updates, the loop's latency percentiles, faults, which services
//! are alive, and each service's version and config hash. Pure: fed by
//! [`LiveModel::on_message`] and [`LiveModel::on_alive`], so a view can be
//! tested without a terminal or a network.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use protocol::{
    ControllerTelemetry, CraneId, FaultCode, LoopTelemetry, Message, NodeRef, Role, StateSample,
};

/// How much of each trace a view keeps, samples (10 s at 100 Hz).
pub const TRACE_LEN: usize = 1000;

/// One service's identity, from its health events.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Service {
    /// Its version (workspace version and commit).
    pub version: String,
    /// The hash of its configuration.
    pub config_hash: u64,
}

/// One crane as the view knows it.
#[derive(Debug, Clone, Default)]
pub struct CraneView {
    /// (sample time s, twist angle deg), oldest first.
    pub twist_deg: VecDeque<(f64, f64)>,
    /// (sample time s of the answered sample, skew command m).
    pub command_m: VecDeque<(f64, f64)>,
    /// The newest state.
    pub last_state: Option<StateSample>,
    /// The newest controller telemetry.
    pub telemetry: Option<ControllerTelemetry>,
    /// The newest loop telemetry (the plant edge's latency window).
    pub loop_window: Option<LoopTelemetry>,
    /// Active faults, by node and kind ([`FaultCode::kind`]): a node can
    /// have several at once (the controller's plant lost while its state
    /// was refused), and clearing one leaves the others.
    pub faults: BTreeMap<(String, &'static str), FaultCode>,
    /// Services alive (liveliness), by role name.
    pub alive: BTreeSet<String>,
    /// Each reporting service's identity, by role.
    pub services: BTreeMap<String, Service>,
    /// Twist points ever added to the trace (the trace keeps the last
    /// [`TRACE_LEN`]), so a client holding a copy knows which are new.
    pub twist_total: u64,
    /// Command points ever added to the trace.
    pub command_total: u64,
    /// Messages received.
    pub messages: u64,
    /// State samples received since the last command (or since the
    /// start): how long the controller's side has been invisible.
    pub states_since_command: u64,
    /// State sample time of each sample's seq, to place commands.
    sample_time_of: VecDeque<(u64, f64)>,
}

fn push<T>(q: &mut VecDeque<T>, v: T) {
    if q.len() == TRACE_LEN {
        q.pop_front();
    }
    q.push_back(v);
}

fn node_name(node: &NodeRef) -> String {
    match node.canopen_node_id {
        Some(id) => format!("{:?} {id}", node.role),
        None => format!("{:?}", node.role),
    }
}

impl CraneView {
    fn on_message(&mut self, message: &Message) {
        self.messages += 1;
        match message {
            Message::State(s) => {
                let t = s.sample_time_ns as f64 * 1e-9;
                push(&mut self.twist_deg, (t, s.twist_angle_rad.to_degrees()));
                self.twist_total += 1;
                push(&mut self.sample_time_of, (s.seq, t));
                self.last_state = Some(*s);
                self.states_since_command += 1;
            }
            Message::Command(c) => {
                self.states_since_command = 0;
                let t = self
                    .sample_time_of
                    .iter()
                    .rev()
                    .find(|(seq, _)| *seq == c.answers_state_seq)
                    .map(|(_, t)| *t);
                if let Some(t) = t {
                    push(&mut self.command_m, (t, c.skew_displacement_m));
                    self.command_total += 1;
                }
            }
            Message::ControllerTelemetry(t) => self.telemetry = Some(*t),
            Message::LoopTelemetry(l) => self.loop_window = Some(*l),
            Message::Health(h) => {
                let reporter = match h.node.role {
                    Role::Drive | Role::Encoder | Role::Hoist => None,
                    role => Some(format!("{role:?}")),
                };
                if let Some(role) = reporter {
                    self.services.insert(
                        role,
                        Service {
                            version: h.version.clone(),
                            config_hash: h.config_hash,
                        },
                    );
                }
                if let Some(f) = h.fault {
                    let key = (node_name(&h.node), f.code.kind());
                    if f.active {
                        self.faults.insert(key, f.code);
                    } else {
                        self.faults.remove(&key);
                    }
                }
            }
            Message::Operator(_) | Message::Status(_) | Message::SiteLink(_) => {}
        }
    }
}

/// State samples without a command after which a view says it may not
/// see the controller: 2 s at the paper's 100 Hz (a lockstep or live loop
/// answers every sample within a period).
pub const BLIND_AFTER_STATES: u64 = 200;

impl CraneView {
    /// What this view cannot see and why, in words for the operator.
    ///
    /// Zenoh peers do not forward each other's messages: a monitor
    /// connected to the plant's endpoint alone receives the plant's states
    /// but not the controller's commands, telemetry or liveliness, which
    /// go from the controller's session to the plant's only. Such a view
    /// would otherwise show an empty command chart and "law -" as though
    /// no controller ran. States arriving with no command and no controller
    /// seen is that case or a crane without a controller; both are said.
    pub fn blind_spots(&self) -> Vec<String> {
        let mut out = Vec::new();
        let controller_seen = self.alive.contains("controller") || self.telemetry.is_some();
        if self.states_since_command >= BLIND_AFTER_STATES && !controller_seen {
            out.push(format!(
                "no command and no controller seen in the last {} states: either no controller runs, \
                 or this monitor cannot see it (Zenoh peers do not forward each other's traffic: \
                 connect the monitor to the controller's endpoint as well, or run the services \
                 through a router)",
                self.states_since_command
            ));
        }
        out
    }
}

/// Every crane seen.
#[derive(Debug, Clone, Default)]
pub struct LiveModel {
    /// By crane id.
    pub cranes: BTreeMap<CraneId, CraneView>,
    /// Payloads that were not messages.
    pub malformed: u64,
}

impl LiveModel {
    /// A payload received (the crane is the message's).
    pub fn on_payload(&mut self, payload: &[u8]) {
        match Message::decode_any(payload) {
            Ok(m) => self.on_message(&m),
            Err(_) => self.malformed += 1,
        }
    }

    /// A decoded message.
    pub fn on_message(&mut self, message: &Message) {
        self.cranes
            .entry(message.crane_id())
            .or_default()
            .on_message(message);
    }

    /// A liveliness token `rtg/<crane>/alive/<role>` appeared (`alive`) or
    /// went.
    pub fn on_alive(&mut self, key: &str, alive: bool) {
        let Some(crane) = protocol::keys::crane_of(key) else {
            return;
        };
        let role = key.rsplit('/').next().unwrap_or(key).to_owned();
        let view = self.cranes.entry(crane).or_default();
        if alive {
            view.alive.insert(role);
        } else {
            view.alive.remove(&role);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn traces_are_bounded_and_commands_sit_at_their_sample_time() {
        let mut model = LiveModel::default();
        for seq in 0..(TRACE_LEN as u64 + 10) {
            let state = crate::fixtures::state(7, seq, 0.01);
            model.on_payload(&protocol::encode(&state));
        }
        let cmd = protocol::ActuatorCommand {
            crane_id: 7,
            seq: 0,
            answers_state_seq: 1005,
            state_receive_unix_ns: 0,
            publish_unix_ns: 0,
            skew_displacement_m: 0.1,
            mode: protocol::CommandMode::Track,
        };
        model.on_payload(&protocol::encode(&cmd));
        model.on_payload(b"garbage");
        let view = &model.cranes[&7];
        assert_eq!(view.twist_deg.len(), TRACE_LEN);
        assert_eq!(view.command_m.back(), Some(&(10.05, 0.1)));
        assert_eq!(model.malformed, 1);
        // Two faults of one node: clearing one leaves the other.
        let health = |code, active| protocol::HealthEvent {
            crane_id: 7,
            seq: 0,
            time_unix_ns: 0,
            node: protocol::NodeRef {
                role: protocol::Role::Controller,
                canopen_node_id: None,
            },
            state: protocol::NodeState::Running,
            fault: Some(protocol::Fault {
                code,
                latched: false,
                active,
            }),
            version: String::new(),
            config_hash: 0,
        };
        for (code, active) in [
            (FaultCode::StateRefused, true),
            (FaultCode::NodeLost, true),
            (FaultCode::NodeLost, false),
        ] {
            model.on_payload(&protocol::encode(&health(code, active)));
        }
        assert_eq!(
            model.cranes[&7].faults.values().collect::<Vec<_>>(),
            [&FaultCode::StateRefused]
        );
        model.on_alive("rtg/7/alive/controller", true);
        model.on_alive("rtg/7/alive/plant", true);
        model.on_alive("rtg/7/alive/plant", false);
        assert_eq!(
            model.cranes[&7].alive.iter().collect::<Vec<_>>(),
            ["controller"]
        );
    }

    #[test]
    fn a_view_that_sees_only_the_plant_says_so() {
        let mut model = LiveModel::default();
        for seq in 0..BLIND_AFTER_STATES {
            model.on_payload(&protocol::encode(&crate::fixtures::state(8, seq, 0.01)));
        }
        let blind = model.cranes[&8].blind_spots();
        assert_eq!(blind.len(), 1, "{blind:?}");
        assert!(blind[0].contains("Zenoh peers do not forward"), "{blind:?}");
        // A controller's liveliness alone (it may be waiting) clears it.
        model.on_alive("rtg/8/alive/controller", true);
        assert!(model.cranes[&8].blind_spots().is_empty());
        model.on_alive("rtg/8/alive/controller", false);
        // So does a command.
        let cmd = protocol::ActuatorCommand {
            crane_id: 8,
            seq: 0,
            answers_state_seq: BLIND_AFTER_STATES - 1,
            state_receive_unix_ns: 0,
            publish_unix_ns: 0,
            skew_displacement_m: 0.0,
            mode: protocol::CommandMode::Track,
        };
        model.on_payload(&protocol::encode(&cmd));
        assert!(model.cranes[&8].blind_spots().is_empty());
    }
}
