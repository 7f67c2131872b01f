//! A service's health events: its own state and faults, and those of the
//! bus devices it speaks for, on `rtg/<crane>/health/<role>`. Every service
//! reports this way (the controller, the gateway, plant-sim's edges), so
//! the monitor reads one stream whatever the process.

use protocol::{encode, CraneId, Fault, HealthEvent, NodeRef, NodeState, Role};
use zenoh::pubsub::Publisher;
use zenoh::Wait;

/// The health reporter of one service: numbers its events and stamps them
/// with the build's version and the configuration's hash.
pub struct Health<'a> {
    publisher: Publisher<'a>,
    crane_id: CraneId,
    role: Role,
    seq: u64,
    config_hash: u64,
}

impl<'a> Health<'a> {
    /// A health reporter of a service in `role`, with its configuration's
    /// hash.
    pub fn new(publisher: Publisher<'a>, crane_id: CraneId, role: Role, config_hash: u64) -> Self {
        Health {
            publisher,
            crane_id,
            role,
            seq: 0,
            config_hash,
        }
    }

    /// Publishes the service's state, with a fault about the service.
    pub fn publish(&mut self, state: NodeState, fault: Option<Fault>) {
        let node = NodeRef {
            role: self.role,
            canopen_node_id: None,
        };
        self.publish_about(node, state, fault);
    }

    /// Publishes an event about `node` (a bus device).
    pub fn publish_about(&mut self, node: NodeRef, state: NodeState, fault: Option<Fault>) {
        let event = HealthEvent {
            crane_id: self.crane_id,
            seq: self.seq,
            time_unix_ns: protocol::unix_now_ns(),
            node,
            state,
            fault,
            version: crate::VERSION.to_owned(),
            config_hash: self.config_hash,
        };
        self.seq += 1;
        if let Err(e) = self.publisher.put(encode(&event)).wait() {
            tracing::warn!(error = %e, "health event not published");
        }
    }
}
