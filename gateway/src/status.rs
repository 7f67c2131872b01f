//! The gateway's status as an operator's console reads it (`rtg-ctl
//! status`, the `rtg/<crane>/status` queryable): one snapshot that the loop
//! refreshes each period and the queryable answers from, so that a query
//! never waits on the loop and the loop never waits on a query for more
//! than a copy.

use std::sync::{Arc, Mutex, MutexGuard};

use net::zenoh::{Session, Wait};
use protocol::{encode, keys, CraneId, GatewayStatus, NodeRef, NodeState, OperatorAction};

use crate::cycle::Cycle;

/// The snapshot, shared by the loop and the queryable.
#[derive(Clone)]
pub struct StatusBoard(Arc<Mutex<GatewayStatus>>);

impl StatusBoard {
    /// A gateway starting: no SYNC yet, nothing latched.
    pub fn new(crane_id: CraneId, config_hash: u64) -> Self {
        StatusBoard(Arc::new(Mutex::new(GatewayStatus {
            crane_id,
            time_unix_ns: protocol::unix_now_ns(),
            state: NodeState::Starting,
            syncs: 0,
            disabled: false,
            enabling: false,
            applied_skew_m: 0.0,
            latched: Vec::new(),
            nodes: Vec::new(),
            version: net::VERSION.to_owned(),
            config_hash,
            operator_commands: 0,
            last_operator_outcome: None,
            warnings: Vec::new(),
            twist_test: None,
        })))
    }

    /// The snapshot, for the loop to change (a poisoned lock is taken
    /// over: the status is plain data, valid whatever panicked).
    pub fn lock(&self) -> MutexGuard<'_, GatewayStatus> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Answers `rtg/<crane>/status` with the snapshot, stamped with the
    /// time of the answer, for as long as the queryable lives.
    pub fn declare_queryable(
        &self,
        session: &Session,
    ) -> anyhow::Result<net::zenoh::query::Queryable<()>> {
        let board = self.clone();
        let crane = self.lock().crane_id;
        session
            .declare_queryable(keys::status(crane))
            .callback(move |query| {
                let mut s = board.lock().clone();
                s.time_unix_ns = protocol::unix_now_ns();
                let _ = query.reply(query.key_expr().clone(), encode(&s)).wait();
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the status queryable: {e}"))
    }

    /// What the console learns of an operator command: counted (so it
    /// knows it was delivered), and what became of it.
    ///
    /// With the cycle, its state is written under the same lock: a console
    /// that reads "Disable taken" reads the drives disabled, not the state
    /// of the period before (a status query between the two saw the
    /// command counted and `disabled: false`, and the operator test failed
    /// on it).
    pub fn answer_operator(
        &self,
        action: OperatorAction,
        taken: bool,
        detail: String,
        cycle: Option<&Cycle>,
    ) {
        let mut s = self.lock();
        if let Some(cycle) = cycle {
            show_cycle(&mut s, cycle);
        }
        s.operator_commands += 1;
        s.last_operator_outcome = Some(protocol::OperatorOutcome {
            action,
            taken,
            detail,
        });
    }

    /// A drive found in Fault at start-up, before any cycle: the gateway
    /// waits for an acknowledge.
    pub fn show_fault_at_start(&self, node: NodeRef, code: protocol::FaultCode) {
        let mut s = self.lock();
        s.state = NodeState::SafeStop;
        s.latched = vec![(node, code)];
    }

    /// The cycle's state, and the bus's latest error frame as a warning
    /// (`None`: no change to what is shown).
    pub fn show_period(&self, cycle: &Cycle, bus_error: Option<Option<&str>>) {
        let mut s = self.lock();
        show_cycle(&mut s, cycle);
        if let Some(e) = bus_error {
            s.warnings.retain(|w| !w.starts_with("bus: "));
            if let Some(e) = e {
                s.warnings
                    .push(format!("bus: the latest error frame said {e}"));
            }
        }
    }
}

/// The cycle's part of the status: its SYNCs, the couple, the drives'
/// states, what is latched and whether an operator disabled it.
fn show_cycle(s: &mut GatewayStatus, cycle: &Cycle) {
    s.syncs = cycle.syncs();
    s.disabled = cycle.disabled();
    s.enabling = cycle.enabling();
    s.applied_skew_m = cycle.gate().applied_m();
    let latched: Vec<_> = cycle.latched().iter().map(|e| (e.node, e.code)).collect();
    // The words of what is latched (a sensor's readings, a drive's
    // position), refreshed only when the latches change: no string work
    // in the loop otherwise.
    if latched != s.latched {
        s.warnings.retain(|w| !w.starts_with("fault: "));
        for (node, code) in &latched {
            if let Some(detail) = cycle.fault_detail(*node, *code) {
                s.warnings.push(format!("fault: {detail}"));
            }
        }
        s.latched = latched;
    }
    s.nodes = cycle.node_statuses();
    if s.twist_test.as_ref() != cycle.test_progress() {
        s.twist_test = cycle.test_progress().cloned();
    }
    s.state = if s.latched.is_empty() && !s.disabled {
        NodeState::Running
    } else {
        NodeState::SafeStop
    };
}
