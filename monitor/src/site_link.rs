//! What crossed each crane's site link, held against what its router says
//! was put and what the link's downsampling rule dropped
//! ([`protocol::SiteLinkTelemetry`], deploy/README.md section 8): on the
//! site, "nothing lost" means nothing lost beyond what the rule drops, and
//! this counts both.
//!
//! The account spans a crane's router's first and last reports that this
//! monitor received: the messages of the streams that cross (state,
//! controller telemetry, loop telemetry, health) received between them,
//! against the difference of the router's counters. It is exact when the
//! crane's services are quiet at both ends of the window; inside a running
//! stream it can be off by the few messages in flight beside a report
//! (they travel at other priorities, so they may pass it). A router that
//! restarts starts its counters again: each of its lifetimes is an
//! account of its own, summed.

use std::collections::BTreeMap;

use protocol::{CraneId, Message, SiteLinkTelemetry};
use serde::Serialize;

/// One crane's site link over the recording.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct SiteLinkAccount {
    /// The crane.
    pub crane: CraneId,
    /// The router's reports received (a restarted router's counted anew).
    pub reports: u64,
    /// Put by the crane's services on the streams that cross, in the
    /// window (the router's count).
    pub from_crane: u64,
    /// Of those, dropped by the site link's downsampling rule (the
    /// router's count): by design, not lost.
    pub rule_dropped: u64,
    /// Of those, dropped in the router's queue to the site (its count).
    pub queue_dropped: u64,
    /// Of those, received here in the window.
    pub received: u64,
    /// Neither received nor dropped by the rule: lost on the way (a cut
    /// link, a restarted site router, a queue). Negative only inside a
    /// running stream (see the module's note).
    pub lost: i64,
}

/// A router lifetime's first and last report, with this monitor's count of
/// received messages at each.
#[derive(Debug, Clone, Copy)]
struct Span {
    first: (SiteLinkTelemetry, u64),
    last: (SiteLinkTelemetry, u64),
}

/// Counters of a report that the window's difference is taken of.
fn totals(r: &SiteLinkTelemetry) -> [u64; 3] {
    [
        r.state_from_crane + r.telemetry_from_crane + r.loop_from_crane + r.health_from_crane,
        r.rule_dropped,
        r.queue_dropped,
    ]
}

#[derive(Debug, Default)]
struct Crane {
    received: u64,
    reports: u64,
    /// Closed lifetimes (the router restarted after them), then the open one.
    spans: Vec<Span>,
}

/// Every crane's site link, as messages arrive.
#[derive(Debug, Default)]
pub struct SiteLinkLedger {
    cranes: BTreeMap<CraneId, Crane>,
}

impl SiteLinkLedger {
    /// Takes one received message.
    pub fn observe(&mut self, message: &Message) {
        let crane = self.cranes.entry(message.crane_id()).or_default();
        match message {
            Message::State(_)
            | Message::ControllerTelemetry(_)
            | Message::LoopTelemetry(_)
            | Message::Health(_) => crane.received += 1,
            Message::SiteLink(report) => {
                crane.reports += 1;
                let at = (*report, crane.received);
                match crane.spans.last_mut() {
                    // The same router's later report (its seq and counters
                    // only grow while it runs).
                    Some(span) if report.seq > span.last.0.seq => span.last = at,
                    _ => crane.spans.push(Span {
                        first: at,
                        last: at,
                    }),
                }
            }
            Message::Command(_) | Message::Operator(_) | Message::Status(_) => {}
        }
    }

    /// Each crane that reported its site link, in crane order.
    pub fn accounts(&self) -> Vec<SiteLinkAccount> {
        self.cranes
            .iter()
            .filter(|(_, c)| c.reports > 0)
            .map(|(id, c)| {
                let mut account = SiteLinkAccount {
                    crane: *id,
                    reports: c.reports,
                    ..Default::default()
                };
                for span in &c.spans {
                    let (first, last) = (totals(&span.first.0), totals(&span.last.0));
                    account.from_crane += last[0].saturating_sub(first[0]);
                    account.rule_dropped += last[1].saturating_sub(first[1]);
                    account.queue_dropped += last[2].saturating_sub(first[2]);
                    account.received += span.last.1 - span.first.1;
                }
                account.lost = account.from_crane as i64
                    - account.rule_dropped as i64
                    - account.received as i64;
                account
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{NodeRef, NodeState, Role};

    fn report(seq: u64, state: u64, rule_dropped: u64) -> Message {
        Message::SiteLink(SiteLinkTelemetry {
            crane_id: 7,
            seq,
            publish_unix_ns: 1,
            state_from_crane: state,
            telemetry_from_crane: 0,
            loop_from_crane: 0,
            health_from_crane: 0,
            rule_dropped,
            queue_dropped: 0,
            site_link_up: true,
        })
    }

    fn state(seq: u64) -> Message {
        Message::State(crate::fixtures::state(7, seq, 0.0))
    }

    #[test]
    fn what_the_rule_dropped_is_not_lost_and_what_else_is_missing_is() {
        let mut ledger = SiteLinkLedger::default();
        // Before the first report: outside the window.
        ledger.observe(&state(0));
        ledger.observe(&report(0, 100, 90));
        // 100 states put, 90 dropped by the rule, 8 of the other 10 here.
        for seq in 0..8 {
            ledger.observe(&state(seq));
        }
        ledger.observe(&Message::Command(protocol::ActuatorCommand {
            crane_id: 7,
            seq: 0,
            answers_state_seq: 0,
            state_receive_unix_ns: 0,
            publish_unix_ns: 0,
            skew_displacement_m: 0.0,
            mode: protocol::CommandMode::Track,
        }));
        ledger.observe(&report(1, 200, 180));
        let [account] = ledger.accounts().try_into().unwrap();
        assert_eq!(
            (account.from_crane, account.rule_dropped, account.received),
            (100, 90, 8)
        );
        assert_eq!(account.lost, 2);
    }

    #[test]
    fn a_restarted_router_starts_an_account_of_its_own() {
        let mut ledger = SiteLinkLedger::default();
        ledger.observe(&report(5, 500, 0));
        ledger.observe(&state(1));
        ledger.observe(&report(6, 501, 0));
        // Restarted: its counters from 0 again.
        ledger.observe(&report(0, 0, 0));
        ledger.observe(&Message::Health(protocol::HealthEvent {
            crane_id: 7,
            seq: 0,
            time_unix_ns: 1,
            node: NodeRef {
                role: Role::Gateway,
                canopen_node_id: None,
            },
            state: NodeState::Running,
            fault: None,
            version: String::new(),
            config_hash: 0,
        }));
        ledger.observe(&report(1, 2, 0));
        let [account] = ledger.accounts().try_into().unwrap();
        assert_eq!(
            (account.reports, account.from_crane, account.received),
            (4, 3, 2)
        );
        assert_eq!(account.lost, 1);
    }

    #[test]
    fn cranes_without_reports_have_no_account() {
        let mut ledger = SiteLinkLedger::default();
        ledger.observe(&state(0));
        assert!(ledger.accounts().is_empty());
    }
}
