//! The operator's side of the cycle: the acknowledge that clears the
//! latched faults and re-enables the drives from where they stand, disable
//! and enable, and the rebooted nodes configured again before it.

use super::*;

impl Cycle {
    /// Nodes that rebooted and wait to be configured again, by index
    /// (drive 1, drive 2, encoder, hoist) with their CANopen ids.
    pub fn rebooted_nodes(&self) -> Vec<u8> {
        (0..NODES)
            .filter(|n| self.rebooted[*n])
            .filter_map(|n| self.node_ref(n).canopen_node_id)
            .collect()
    }

    /// The service configured and started a rebooted node again (its SDO
    /// configuration and NMT start, as at bring-up): an acknowledge may now
    /// clear its fault.
    pub fn reconfigured(&mut self, node_id: u8) {
        if let Some(n) = self.node_index(node_id) {
            self.rebooted[n] = false;
            // Its loss is timed from now: its TPDOs resume at the next SYNC.
            self.missed_tpdos[n] = 0;
        }
    }

    /// The operator's disable: the couple ramps to zero at the rate limit,
    /// then the drives are told "disable operation" and commands are
    /// refused until [`Cycle::enable`].
    pub fn disable(&mut self) {
        self.stop_test("an operator disabled the drives");
        self.disabled = true;
        self.gate.safe_stop();
    }

    /// The operator's enable after a disable: the drives are brought back
    /// to Operation enabled over the next SYNCs, from where they stand.
    /// Refused while a fault is latched (that needs an acknowledge).
    pub fn enable(&mut self) -> Result<(), Rejection> {
        if !self.latched.is_empty() {
            return Err(Rejection::FaultLatched);
        }
        if self.disabled {
            self.disabled = false;
            self.awaiting_sample = true;
            self.restart_from_rest();
        }
        Ok(())
    }

    /// Whether an operator disabled the drives.
    pub fn disabled(&self) -> bool {
        self.disabled
    }

    /// Starts the re-enable of every drive not in Operation enabled; a drive
    /// that is enabled keeps following (its controlword stays "enable
    /// operation", so a healthy drive is never switched off by the
    /// acknowledge of its partner's fault).
    pub(super) fn restart_from_rest(&mut self) {
        for i in 0..2 {
            if !self.drive_enabled(i) {
                self.reenable[i] = Some(0);
                self.joined[i] = false;
            }
        }
    }

    /// The operator's acknowledge: clears the latched faults and re-enables
    /// the drives that are not enabled over the next SYNCs (fault reset,
    /// shutdown, switch on, enable), each from where it stands. Refused,
    /// touching nothing, while a node is missing, a rebooted node is not
    /// configured again, a sensor's reading is in doubt (that needs
    /// [`Cycle::confirm_sensor`]) or a drive stands outside the travel
    /// (that needs [`Cycle::bring_inside`]). Returns the cleared faults.
    pub fn acknowledge(&mut self) -> Result<Vec<SafetyEvent>, AckRefused> {
        self.acknowledge_where(true)
    }

    /// [`Cycle::acknowledge`]; with `!refuse_outside`, a drive standing
    /// outside the travel does not refuse it (its re-enable latches
    /// [`FaultCode::OutsideTravel`] at its enable step).
    fn acknowledge_where(&mut self, refuse_outside: bool) -> Result<Vec<SafetyEvent>, AckRefused> {
        self.refuse_unless_ready()?;
        for i in 0..2 {
            let p = self.positions[i].0;
            if refuse_outside && self.outside_travel(i, p) {
                return Err(self.refused(AckRefused::OutsideTravel {
                    node_id: self.config.can.drive_node_ids[i],
                    detail: self.outside_travel_words(i, p),
                }));
            }
        }
        let cleared = self.clear_latched();
        self.restart_from_rest();
        Ok(cleared)
    }

    /// The operator's signed confirmation that node `node_id`'s sensor was
    /// checked: its lost position or sensor jump is cleared, its present
    /// reading becomes the reference, and the faults are acknowledged
    /// ([`Cycle::acknowledge`], refused as it is, touching nothing, but
    /// for a drive standing outside the travel: that one's enable latches
    /// [`FaultCode::OutsideTravel`], for a bring-inside next).
    pub fn confirm_sensor(&mut self, node_id: u8) -> Result<Vec<SafetyEvent>, AckRefused> {
        let doubted = self.node_index(node_id).is_some_and(|n| {
            let node = self.node_ref(n);
            self.latched
                .iter()
                .any(|e| e.node == node && e.code.needs_confirmation())
        });
        if !doubted {
            return Err(self.refused(AckRefused::NothingToConfirm { node_id }));
        }
        let cleared = self.acknowledge_confirmed(node_id)?;
        match self.node_index(node_id) {
            Some(ENCODER) => self.twist_ref = None,
            Some(HOIST) => self.rope_ref = None,
            _ => {}
        }
        Ok(cleared)
    }

    /// [`Cycle::acknowledge`] with node `node_id`'s doubted reading
    /// confirmed.
    fn acknowledge_confirmed(&mut self, node_id: u8) -> Result<Vec<SafetyEvent>, AckRefused> {
        let node = self.node_index(node_id).map(|n| self.node_ref(n));
        let kept: Vec<SafetyEvent> = self.latched.clone();
        self.latched
            .retain(|e| !(Some(e.node) == node && e.code.needs_confirmation()));
        match self.acknowledge_where(false) {
            Ok(mut cleared) => {
                cleared.extend(
                    kept.iter()
                        .filter(|e| Some(e.node) == node && e.code.needs_confirmation())
                        .map(|e| SafetyEvent {
                            active: false,
                            ..*e
                        }),
                );
                Ok(cleared)
            }
            Err(refused) => {
                self.latched = kept;
                Err(refused)
            }
        }
    }

    /// The operator's signed bring-inside of drive `node_id`, standing
    /// outside the travel: the faults are acknowledged (as
    /// [`Cycle::acknowledge`], refused as it is but for the drives'
    /// positions), the drive is enabled where it stands and moved alone,
    /// at the jog's speed ([`crate::config::JOG_RATE_SHARE`]), to the
    /// nearest end of the travel; then the couple is enabled
    /// ([`Cycle::take_brought_inside`] tells the service, which restores the
    /// drive's software limits it had widened). Commands stay refused
    /// until both drives follow the couple.
    pub fn bring_inside(&mut self, node_id: u8) -> Result<Vec<SafetyEvent>, AckRefused> {
        let Some((i, _)) = self.drive_outside_travel(node_id) else {
            return Err(self.refused(AckRefused::NotOutsideTravel { node_id }));
        };
        self.refuse_unless_ready()?;
        let cleared = self.clear_latched();
        self.bringing_inside = Some(i);
        self.bring_inside_arrived = None;
        if !self.drive_enabled(i) {
            self.reenable[i] = Some(0);
        }
        self.joined = [false; 2];
        Ok(cleared)
    }

    /// An acknowledging operator action (acknowledge, confirm a sensor,
    /// bring a drive inside) as the cycle takes it; `None` for the others
    /// (enable and disable).
    pub fn acknowledging(
        &mut self,
        action: protocol::OperatorAction,
    ) -> Option<Result<Vec<SafetyEvent>, AckRefused>> {
        use protocol::OperatorAction as A;
        Some(match action {
            A::AcknowledgeFault => self.acknowledge(),
            A::ConfirmSensor { node_id } => self.confirm_sensor(node_id),
            A::BringInsideTravel { node_id } => self.bring_inside(node_id),
            A::Enable | A::Disable | A::StartTest { .. } => return None,
        })
    }

    /// Drive `node_id`'s index and last position, counts, if it stands
    /// outside the travel (what a bring-inside needs).
    pub fn drive_outside_travel(&self, node_id: u8) -> Option<(usize, i32)> {
        let i = self
            .config
            .can
            .drive_node_ids
            .iter()
            .position(|id| *id == node_id)?;
        let at = self.positions[i].0;
        self.outside_travel(i, at).then_some((i, at))
    }

    /// Counts a refused acknowledge.
    fn refused(&mut self, refused: AckRefused) -> AckRefused {
        self.counts.acknowledges_refused += 1;
        refused
    }

    /// What every acknowledge needs: frames going out, every node present
    /// and configured, and no reading in doubt.
    fn refuse_unless_ready(&mut self) -> Result<(), AckRefused> {
        if self.untransmitted_periods > 0 {
            return Err(self.refused(AckRefused::TransmitFailing));
        }
        if self.syncs > 0 {
            for n in 0..NODES {
                let node = self.node_ref(n);
                let (role, node_id) = (node.role, node.canopen_node_id.unwrap_or(0));
                if self.rebooted[n] {
                    return Err(self.refused(AckRefused::NotReconfigured { role, node_id }));
                }
                // Missing: no TPDO for the node loss time, counted from its
                // latest TPDO whenever it came (a lost node's come after
                // the sample, which does not wait for it).
                let since = self.syncs.saturating_sub(self.last_tpdo_sync[n]);
                if u64::from(self.missed_tpdos[n]).min(since) >= self.loss_syncs() {
                    return Err(self.refused(AckRefused::NodeMissing { role, node_id }));
                }
            }
        }
        let doubted = self
            .latched
            .iter()
            .find(|e| e.code.needs_confirmation())
            .copied();
        if let Some(e) = doubted {
            let node_id = e.node.canopen_node_id.unwrap_or(0);
            let detail = self
                .fault_detail(e.node, e.code)
                .map_or_else(|| format!("{:?} on node {node_id}", e.code), str::to_owned);
            return Err(self.refused(AckRefused::NeedsConfirmation { node_id, detail }));
        }
        Ok(())
    }

    /// Clears every latched fault and what the cycle keeps about it.
    fn clear_latched(&mut self) -> Vec<SafetyEvent> {
        let cleared: Vec<SafetyEvent> = self
            .latched
            .drain(..)
            .map(|e| SafetyEvent { active: false, ..e })
            .collect();
        self.details.clear();
        self.awaiting_sample = true;
        self.lost = [false; NODES];
        self.missed_tpdos = [0; NODES];
        self.frozen = (None, 0);
        self.disabled = false;
        cleared
    }
}
