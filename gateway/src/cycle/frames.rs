//! The frames a SYNC brings back: TPDOs into the period's collection,
//! heartbeats, EMCYs, error frames and reboots into safety events.

use super::*;

impl Cycle {
    /// A frame seen on the bus at `t_ns`; returns the safety events it
    /// raised (an EMCY, a restarted node).
    pub fn on_frame(&mut self, frame: &CanFrame, t_ns: u64) -> Vec<SafetyEvent> {
        let events = self.take_frame(frame, t_ns);
        if self.completed_ns.is_none() && self.syncs > 0 && self.complete() {
            self.completed_ns = Some(t_ns);
        }
        events
    }

    fn take_frame(&mut self, frame: &CanFrame, t_ns: u64) -> Vec<SafetyEvent> {
        let mut events = Vec::new();
        self.counts.frames += 1;
        if let Some(e) = protocol::can::error::BusError::decode(frame) {
            self.counts.bus_errors += 1;
            // Bus-off: the gateway's controller has left the bus; its
            // frames reach no node, and the drives' own timeouts stop
            // them. Latched on the gateway, named.
            if e.bus_off {
                self.counts.bus_off += 1;
                self.latch_about(self.own_node(), FaultCode::BusOff, &mut events);
            }
            return events;
        }
        if !frame.is_extended() && !frame.is_remote() {
            for i in 0..2 {
                if frame.id() == self.tpdo_cobs[i] {
                    match self.tpdo.unpack(frame.data()) {
                        Ok(values) => {
                            let mut sw = None;
                            let mut pos = None;
                            for (o, v) in self.tpdo.objects().iter().zip(values) {
                                if *o == STATUSWORD {
                                    sw = Some(v as u16);
                                } else if *o == POSITION_ACTUAL {
                                    pos = Some(v as i32);
                                }
                            }
                            if let (Some(sw), Some(pos)) = (sw, pos) {
                                if let Some((before, moving_s)) = self.before_reboot[i].take() {
                                    self.check_position_kept(
                                        i,
                                        (before, moving_s),
                                        pos,
                                        &mut events,
                                    );
                                }
                                self.collected.drives[i] = Some((sw, pos));
                                self.positions[i] = (pos, self.syncs);
                                self.last_heard_ns[i] = t_ns;
                                self.last_tpdo_sync[i] = self.syncs;
                                self.last_tpdo_ns[i] = t_ns;
                            }
                        }
                        Err(_) => self.counts.invalid += 1,
                    }
                    return events;
                }
            }
            let [_, _, encoder_cob, hoist_cob] = self.tpdo_cobs;
            if frame.id() == encoder_cob || frame.id() == hoist_cob {
                match position_from_payload(frame.data()).filter(|_| frame.len() == 4) {
                    Some(p) if frame.id() == encoder_cob => {
                        self.collected.encoder = Some(p);
                        self.last_heard_ns[ENCODER] = t_ns;
                        self.last_tpdo_sync[ENCODER] = self.syncs;
                        self.last_tpdo_ns[ENCODER] = t_ns;
                    }
                    Some(p) => {
                        self.collected.hoist = Some(p);
                        self.last_heard_ns[HOIST] = t_ns;
                        self.last_tpdo_sync[HOIST] = self.syncs;
                        self.last_tpdo_ns[HOIST] = t_ns;
                    }
                    None => self.counts.invalid += 1,
                }
                return events;
            }
        }
        match Message::decode(frame) {
            Ok(Message::Heartbeat { node, state }) => match self.node_index(node.get()) {
                None if node.get() == self.config.gateway.node_id => {
                    self.counts.own_heartbeats += 1;
                }
                Some(n) => {
                    self.counts.heartbeats += 1;
                    self.last_heard_ns[n] = t_ns;
                    match state {
                        NmtState::Operational => {}
                        // Boot-up, or back in pre-operational: it rebooted
                        // (power glitch, watchdog) with its defaults, so it
                        // must be configured again before it is used.
                        NmtState::BootUp | NmtState::PreOperational
                            if self.mutated(Mutation::IgnoreBootUp) => {}
                        NmtState::BootUp | NmtState::PreOperational => {
                            self.rebooted[n] = true;
                            if n < 2 {
                                self.last_states[n] = None;
                                self.joined[n] = false;
                                // Its first position after the reboot is
                                // held against its last before it.
                                // The trolley may have moved at the rate
                                // limit from its last report to the
                                // reboot (one period and more, in SYNCs
                                // or on the bus's clock, whichever is
                                // longer: a stalled loop's SYNCs come late
                                // while the crane moves on).
                                if self.before_reboot[n].is_none() {
                                    let (at, sync) = self.positions[n];
                                    let periods = self.syncs.saturating_sub(sync) + 1;
                                    let moving_s = (periods as f64 * self.period_ns as f64 * 1e-9)
                                        .max(
                                            self.since_tpdo_s(n, t_ns)
                                                + self.period_ns as f64 * 1e-9,
                                        );
                                    self.before_reboot[n] = Some((at, moving_s));
                                }
                            }
                            self.latch(n, FaultCode::NodeRebooted, &mut events);
                        }
                        NmtState::Stopped => self.latch(n, FaultCode::NodeLost, &mut events),
                    }
                }
                None => self.counts.unknown += 1,
            },
            Ok(Message::Emcy {
                node,
                error_code,
                error_register,
                ..
            }) => match self.node_index(node.get()) {
                Some(n) => {
                    self.counts.emergencies += 1;
                    // Error code 0x0000 is "error reset / no error".
                    if error_code != 0 {
                        self.latch(
                            n,
                            FaultCode::Emergency {
                                error_code,
                                error_register,
                            },
                            &mut events,
                        );
                    }
                }
                None => self.counts.unknown += 1,
            },
            Ok(_) => self.counts.unknown += 1,
            Err(_) => {
                // A known service's identifier with a bad shape (an empty
                // heartbeat, a short EMCY) is invalid; anything else is
                // simply not ours.
                let id = frame.id();
                if !frame.is_extended()
                    && (canopen::HEARTBEAT_BASE..canopen::HEARTBEAT_BASE + 0x80).contains(&id)
                    || (canopen::EMCY_BASE + 1..canopen::EMCY_BASE + 0x80).contains(&id)
                {
                    self.counts.invalid += 1;
                } else {
                    self.counts.unknown += 1;
                }
            }
        }
        events
    }

    /// A drive's first position after its reboot against its last before
    /// it (`moving_s` before the reboot): farther than its trolley could
    /// have moved at the rate limit meanwhile, plus the file's tolerance
    /// (its brake, its sensor), it lost its position.
    fn check_position_kept(
        &mut self,
        i: usize,
        (before, moving_s): (i32, f64),
        after: i32,
        events: &mut Vec<SafetyEvent>,
    ) {
        let can = &self.config.can;
        let g = &self.config.gateway;
        let tolerance_m = g.position_loss_tolerance_m + g.skew_rate_limit_m_s * moving_s;
        if self.mutated(Mutation::NoPositionLost) {
            return;
        }
        let moved_m = (i64::from(after) - i64::from(before)).abs() as f64 / can.drive_counts_per_m;
        if moved_m <= tolerance_m {
            return;
        }
        let detail = format!(
            "drive node {} came back from its reboot at {:+.4} m; it stood at {:+.4} m before ({:.1} mm away; moving at most at the rate limit before it, at most {:.1} mm): position lost?",
            can.drive_node_ids[i],
            can.drive_metres(i, after),
            can.drive_metres(i, before),
            moved_m * 1e3,
            tolerance_m * 1e3,
        );
        tracing::error!(detail, "drive position lost");
        let code = FaultCode::PositionLost {
            before_counts: before,
            after_counts: after,
        };
        self.latch_with(i, code, detail, events);
    }

    /// Whether this SYNC's TPDOs have all arrived, a lost node's aside
    /// (nothing is waited for from a node already declared lost).
    pub fn complete(&self) -> bool {
        let c = &self.collected;
        [
            c.drives[0].is_some(),
            c.drives[1].is_some(),
            c.encoder.is_some(),
            c.hoist.is_some(),
        ]
        .iter()
        .zip(self.lost)
        .all(|(present, lost)| *present || lost)
    }

    /// Each bus node as the cycle sees it (for the status query).
    pub fn node_statuses(&self) -> Vec<protocol::NodeStatus> {
        (0..NODES)
            .map(|n| protocol::NodeStatus {
                node: self.node_ref(n),
                lost: self.lost[n],
                statusword: self.last_statuswords.get(n).copied().flatten(),
            })
            .collect()
    }

    /// Whether any node is still awaited (not declared lost).
    pub fn awaits_a_node(&self) -> bool {
        self.lost.iter().any(|l| !l)
    }
}
