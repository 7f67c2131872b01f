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
    fn restart_from_rest(&mut self) {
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
    /// touching nothing, while a node is missing or a rebooted node is not
    /// configured again. Returns the cleared faults.
    pub fn acknowledge(&mut self) -> Result<Vec<SafetyEvent>, AckRefused> {
        if self.untransmitted_periods > 0 {
            self.counts.acknowledges_refused += 1;
            return Err(AckRefused::TransmitFailing);
        }
        if self.syncs > 0 {
            for n in 0..NODES {
                let node = self.node_ref(n);
                let (role, node_id) = (node.role, node.canopen_node_id.unwrap_or(0));
                if self.rebooted[n] {
                    self.counts.acknowledges_refused += 1;
                    return Err(AckRefused::NotReconfigured { role, node_id });
                }
                // Missing: no TPDO for the node loss time, counted from its
                // latest TPDO whenever it came (a lost node's come after
                // the sample, which does not wait for it).
                let since = self.syncs.saturating_sub(self.last_tpdo_sync[n]);
                if u64::from(self.missed_tpdos[n]).min(since) >= self.loss_syncs() {
                    self.counts.acknowledges_refused += 1;
                    return Err(AckRefused::NodeMissing { role, node_id });
                }
            }
        }
        let cleared: Vec<SafetyEvent> = self
            .latched
            .drain(..)
            .map(|e| SafetyEvent { active: false, ..e })
            .collect();
        self.lost = [false; NODES];
        self.missed_tpdos = [0; NODES];
        self.frozen = (None, 0);
        self.disabled = false;
        self.restart_from_rest();
        Ok(cleared)
    }
}
