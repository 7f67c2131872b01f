//! The gateway's configuration: a crane's CAN file (deploy/can/), its
//! `[can]` section (the devices, as protocol describes them) and its
//! `[gateway]` section (the loop, the timeouts, the safety limits) and,
//! for tests and robustness runs, an optional `[impairment]` section: the
//! network at the gateway's Zenoh edge ([`plant_edge::impairment`]), off when
//! absent. A deployed crane's file has none.

use plant_edge::impairment::LinkImpairment;
use protocol::can::crane::CraneBus;
use protocol::sections::{parse_section, require_positive, ConfigError};
use protocol::CraneId;
use serde::Deserialize;

/// The `[gateway]` section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GatewaySettings {
    /// The crane id of the keys it publishes and the commands it accepts.
    pub crane: CraneId,
    /// The gateway's own CANopen node id (its heartbeat's COB-ID is
    /// 0x700 + id; the drives' consumer heartbeat watches it).
    pub node_id: u8,
    /// SYNC period = the control period, ms.
    pub period_ms: f64,
    /// The gateway's heartbeat period, ms.
    pub heartbeat_ms: u16,
    /// The heartbeat period written to every node's 0x1017, ms.
    pub node_heartbeat_ms: u16,
    /// A node with neither heartbeat nor TPDO for this long is lost, ms.
    pub node_loss_ms: u32,
    /// The drives' consumer heartbeat time for the gateway (0x1016), ms.
    pub drive_consumer_heartbeat_ms: u16,
    /// The drives' RPDO timeout (0x1400:5), ms.
    pub drive_rpdo_timeout_ms: u16,
    /// Budget per drive from configuration to Operation enabled, ms.
    pub bring_up_budget_ms: u32,
    /// How long to wait for an SDO answer, ms.
    pub sdo_timeout_ms: u32,
    /// k: periods without a valid fresh command before the safe stop.
    pub watchdog_periods: u32,
    /// A command may answer a sample at most this many samples old.
    pub command_max_age_samples: u64,
    /// The setpoint's rate limit, m/s (the ramp of a safe stop too).
    pub skew_rate_limit_m_s: f64,
    /// The angular-rate tracker's bandwidth, rad/s.
    pub rate_bandwidth_rad_s: f64,
    /// An unchanged encoder count for this many periods ...
    pub encoder_freeze_periods: u32,
    /// ... while |skew| is at least this is a frozen encoder, m: a twisting
    /// container under a displaced trolley cannot hold its angle to the
    /// count.
    pub encoder_freeze_min_skew_m: f64,
    /// A drive back from a reboot farther than this from where it stood
    /// before it, beyond what its trolley can move at the rate limit from
    /// its last report to the reboot, has lost its position (an
    /// incremental encoder, a lost homing), m: latched, and enabled only
    /// after an operator's signed confirmation. It covers the trolley's
    /// brake distance and the sensor's noise.
    #[serde(default = "default_position_loss_tolerance_m")]
    pub position_loss_tolerance_m: f64,
    /// The container's width, m (ISO: 2.438 for every length): it bounds
    /// the twist a held couple can make, 2 a / (a^2 + b^2) <= 1 / b per
    /// metre of x_s1 with ropes at the corners, for any container length a
    /// (the sensor continuity bound, docs/safety.md).
    #[serde(default = "default_container_width_m")]
    pub container_width_m: f64,
    /// What the continuity bound on the twist encoder allows beyond the
    /// crane's free motion, rad: the rate tracker's error and a gust
    /// during the outage. The encoder's resolution is added to it.
    #[serde(default = "default_twist_continuity_margin_rad")]
    pub twist_continuity_margin_rad: f64,
    /// The hoist's rated top speed, m/s: the rope length can change at
    /// most this fast (the continuity bound on the hoist's sensor).
    #[serde(default = "default_hoist_speed_max_m_s")]
    pub hoist_speed_max_m_s: f64,
    /// What the continuity bound on the rope length allows beyond the
    /// hoist's top speed, m (its drum's resolution is added to it).
    #[serde(default = "default_rope_continuity_margin_m")]
    pub rope_continuity_margin_m: f64,
}

/// A drive's jog and its bring-inside move at most this share of the
/// configured rate limit: slow enough to watch, and to stop by hand.
pub const JOG_RATE_SHARE: f64 = 0.25;

fn default_position_loss_tolerance_m() -> f64 {
    0.002
}

fn default_container_width_m() -> f64 {
    2.438
}

fn default_twist_continuity_margin_rad() -> f64 {
    0.2_f64.to_radians()
}

fn default_hoist_speed_max_m_s() -> f64 {
    1.0
}

fn default_rope_continuity_margin_m() -> f64 {
    0.05
}

/// A crane's CAN file as the gateway reads it.
#[derive(Debug, Clone, PartialEq)]
pub struct GatewayConfig {
    /// The devices.
    pub can: CraneBus,
    /// The loop and its safety.
    pub gateway: GatewaySettings,
    /// `[impairment]`: the network applied to the states the gateway
    /// publishes and the commands it receives; `None`: a perfect link.
    pub impairment: Option<LinkImpairment>,
}

impl GatewayConfig {
    /// Parses and checks a crane's CAN file; errors name the key.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let can = CraneBus::from_crane_file(text)?;
        let table: toml::Table =
            toml::from_str(text).map_err(|e| ConfigError::toml_syntax(text, &e))?;
        let section = table
            .get("gateway")
            .cloned()
            .ok_or_else(|| ConfigError::new("gateway", "missing section"))?;
        let gateway: GatewaySettings = parse_section("gateway", section)?;
        let g = &gateway;
        require_positive("gateway.period_ms", g.period_ms)?;
        require_positive("gateway.skew_rate_limit_m_s", g.skew_rate_limit_m_s)?;
        require_positive("gateway.rate_bandwidth_rad_s", g.rate_bandwidth_rad_s)?;
        require_positive(
            "gateway.encoder_freeze_min_skew_m",
            g.encoder_freeze_min_skew_m,
        )?;
        require_positive(
            "gateway.position_loss_tolerance_m",
            g.position_loss_tolerance_m,
        )?;
        require_positive("gateway.container_width_m", g.container_width_m)?;
        require_positive(
            "gateway.twist_continuity_margin_rad",
            g.twist_continuity_margin_rad,
        )?;
        require_positive("gateway.hoist_speed_max_m_s", g.hoist_speed_max_m_s)?;
        require_positive(
            "gateway.rope_continuity_margin_m",
            g.rope_continuity_margin_m,
        )?;
        let own = g.node_id;
        if protocol::can::canopen::NodeId::new(own).is_none()
            || can.drive_node_ids.contains(&own)
            || [can.encoder_node_id, can.hoist_node_id].contains(&own)
        {
            return Err(ConfigError::new(
                "gateway.node_id",
                format!("{own} must be in 1..=127 and differ from every device's"),
            ));
        }
        for (key, v) in [
            ("gateway.heartbeat_ms", u32::from(g.heartbeat_ms)),
            ("gateway.node_heartbeat_ms", u32::from(g.node_heartbeat_ms)),
            ("gateway.node_loss_ms", g.node_loss_ms),
            (
                "gateway.drive_consumer_heartbeat_ms",
                u32::from(g.drive_consumer_heartbeat_ms),
            ),
            (
                "gateway.drive_rpdo_timeout_ms",
                u32::from(g.drive_rpdo_timeout_ms),
            ),
            ("gateway.bring_up_budget_ms", g.bring_up_budget_ms),
            ("gateway.sdo_timeout_ms", g.sdo_timeout_ms),
            ("gateway.watchdog_periods", g.watchdog_periods),
            ("gateway.encoder_freeze_periods", g.encoder_freeze_periods),
        ] {
            if v == 0 {
                return Err(ConfigError::new(key, "must be at least 1"));
            }
        }
        // A heartbeat must come several times within each detection time, or
        // one late frame is a lost node.
        if u32::from(g.node_heartbeat_ms) * 2 > g.node_loss_ms {
            return Err(ConfigError::new(
                "gateway.node_heartbeat_ms",
                format!(
                    "{} ms is more than half of node_loss_ms ({} ms)",
                    g.node_heartbeat_ms, g.node_loss_ms
                ),
            ));
        }
        if g.heartbeat_ms * 2 > g.drive_consumer_heartbeat_ms {
            return Err(ConfigError::new(
                "gateway.heartbeat_ms",
                "must be at most half of drive_consumer_heartbeat_ms",
            ));
        }
        // The period: at least 1 ms (no CANopen drive takes SYNC faster),
        // and at least the bus time of one cycle's frames at the bitrate,
        // or SYNCs queue up faster than the bus carries them and every
        // node is lost.
        let cycle_ms = cycle_bus_time_ms(&can, g);
        if g.period_ms < 1.0 || g.period_ms < cycle_ms {
            return Err(ConfigError::new(
                "gateway.period_ms",
                format!(
                    "{} ms is below {}: one cycle's frames take {cycle_ms:.3} ms at {} bit/s (can.bitrate_bit_s), and no period is below 1 ms",
                    g.period_ms,
                    if cycle_ms > 1.0 { format!("{cycle_ms:.3} ms") } else { "1 ms".to_owned() },
                    can.bitrate_bit_s
                ),
            ));
        }
        if f64::from(g.drive_rpdo_timeout_ms) < 2.0 * g.period_ms {
            return Err(ConfigError::new(
                "gateway.drive_rpdo_timeout_ms",
                "must be at least two periods",
            ));
        }
        let impairment = match table.get("impairment") {
            Some(v) => {
                let link: LinkImpairment = parse_section("impairment", v.clone())?;
                link.validate("impairment")?;
                Some(link)
            }
            None => None,
        };
        Ok(GatewayConfig {
            can,
            gateway,
            impairment,
        })
    }

    /// The SYNC period, ns.
    pub fn period_ns(&self) -> u64 {
        (self.gateway.period_ms * 1e6).round() as u64
    }

    /// How long the loop collects a SYNC's TPDOs (the service, and the
    /// replay of its CAN log, which must cut the periods alike). Real
    /// time: the period. Lockstep: long enough that a loaded machine does
    /// not turn a late TPDO into a lost sample (the run must repeat
    /// exactly), and no longer than half the drives' RPDO timeout, or
    /// waiting for a silent node would fault the drives; a node already
    /// lost is not waited for.
    pub fn collection_window(&self, lockstep: bool) -> std::time::Duration {
        let period = std::time::Duration::from_nanos(self.period_ns());
        if lockstep {
            let rpdo_timeout =
                std::time::Duration::from_millis(u64::from(self.gateway.drive_rpdo_timeout_ms));
            (rpdo_timeout / 2).max(period)
        } else {
            period
        }
    }
}

/// The bus time of one period's frames at the configured bitrate, ms,
/// with worst-case bit stuffing: each drive's RPDO, the SYNC, each node's
/// TPDO, and the heartbeats that fall in a period (the gateway's and the
/// four nodes'), rounded up.
fn cycle_bus_time_ms(can: &CraneBus, g: &GatewaySettings) -> f64 {
    use protocol::can::CanFrame;
    let bits = |len: usize| {
        CanFrame::new(0x100, &[0u8; 8][..len.min(8)])
            .map(|f| f.worst_case_bits())
            .unwrap_or(160)
    };
    let pdo_bytes = |entries: &[u32]| {
        entries
            .iter()
            .map(|e| (e & 0xFF) as usize / 8)
            .sum::<usize>()
    };
    let heartbeats = |every_ms: u16| (g.period_ms / f64::from(every_ms.max(1))).ceil() as u32;
    let total = 2 * bits(pdo_bytes(&can.drive_rpdo_mapping))
        + bits(0)
        + 2 * bits(pdo_bytes(&can.drive_tpdo_mapping))
        + 2 * bits(4)
        + heartbeats(g.heartbeat_ms) * bits(1)
        + 4 * heartbeats(g.node_heartbeat_ms) * bits(1);
    f64::from(total) / f64::from(can.bitrate_bit_s) * 1e3
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(name: &str) -> String {
        std::fs::read_to_string(format!(
            "{}/../deploy/can/{name}.toml",
            env!("CARGO_MANIFEST_DIR")
        ))
        .unwrap()
    }

    #[test]
    fn the_deploy_files_load_and_bad_values_are_named() {
        for name in ["lab-rig", "full-size"] {
            let c =
                GatewayConfig::from_toml_str(&file(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(
                c.impairment, None,
                "{name}: a crane's file has no impairment"
            );
        }
        let text = file("lab-rig");
        let e = GatewayConfig::from_toml_str(&text.replace("node_id = 1 ", "node_id = 5 "))
            .unwrap_err();
        assert_eq!(e.key, "gateway.node_id");
        let e =
            GatewayConfig::from_toml_str(&text.replace("node_loss_ms = 100", "node_loss_ms = 30"))
                .unwrap_err();
        assert_eq!(e.key, "gateway.node_heartbeat_ms");
        // Issue 17: a period no bus or drive can keep is refused before
        // anything moves, naming the bus time.
        let e = GatewayConfig::from_toml_str(&text.replace("period_ms = 10.0", "period_ms = 1e-7"))
            .unwrap_err();
        assert_eq!(e.key, "gateway.period_ms", "{e}");
        assert!(e.to_string().contains("at 500000 bit/s"), "{e}");
        let slow = text.replace("bitrate_bit_s = 500000", "bitrate_bit_s = 125000");
        let e = GatewayConfig::from_toml_str(&slow.replace("period_ms = 10.0", "period_ms = 5.0"))
            .unwrap_err();
        assert!(e.to_string().contains("one cycle's frames take"), "{e}");
        assert!(
            GatewayConfig::from_toml_str(&slow).is_ok(),
            "10 ms at 125 kbit/s"
        );
        let e = GatewayConfig::from_toml_str(&text.replace("period_ms", "periodms")).unwrap_err();
        assert!(e.key.starts_with("gateway"), "{e}");
        let e = GatewayConfig::from_toml_str(&text.replace("[gateway]", "[gateways]")).unwrap_err();
        assert_eq!(e.key, "gateways");
        assert_eq!(
            GatewayConfig::from_toml_str(&text).unwrap().impairment,
            None
        );
        let impaired = format!("{text}\n[impairment]\nseed = 3\ndelay_ms = 5.0\nloss = 0.1\n");
        let link = GatewayConfig::from_toml_str(&impaired)
            .unwrap()
            .impairment
            .unwrap();
        assert_eq!((link.seed, link.delay_ms, link.loss), (3, 5.0, 0.1));
        let e = GatewayConfig::from_toml_str(&impaired.replace("loss = 0.1", "loss = 1.5"))
            .unwrap_err();
        assert_eq!(e.key, "impairment.loss", "{e}");
        let e = GatewayConfig::from_toml_str(&impaired.replace("loss =", "los =")).unwrap_err();
        assert!(e.key.starts_with("impairment"), "{e}");
    }
}
