//! Zenoh key expressions, all in one place. One crane per prefix:
//! `rtg/<crane>/<topic>`, with `<crane>` the decimal [`crate::CraneId`].
//!
//! Keys are named by direction of flow in their docs; every process builds
//! them through these functions, never by formatting strings of its own.

use crate::CraneId;

/// Root of every key of this system.
pub const ROOT: &str = "rtg";

/// Plant edge -> controller: [`crate::StateSample`].
pub const STATE: &str = "state";
/// Controller -> plant edge: [`crate::ActuatorCommand`].
pub const COMMAND: &str = "cmd";
/// Controller -> monitors: [`crate::ControllerTelemetry`].
pub const TELEMETRY: &str = "telemetry";
/// Plant edge -> monitors: [`crate::LoopTelemetry`].
pub const LOOP: &str = "loop";
/// Any service -> monitors: [`crate::HealthEvent`].
pub const HEALTH: &str = "health";
/// Operator console -> plant edge: [`crate::OperatorCommand`].
pub const OPERATOR: &str = "operator";
/// Gateway -> `rtg-ctl`, on query: [`crate::GatewayStatus`].
pub const STATUS: &str = "status";
/// A crane's router -> the site's monitors: [`crate::SiteLinkTelemetry`].
pub const SITE_LINK: &str = "site_link";
/// Liveliness tokens: `rtg/<crane>/alive/<role>`.
pub const ALIVE: &str = "alive";
/// The liveliness role of a crane's plant edge, whichever it is (plant-sim's
/// direct mode, or the gateway in front of the real or emulated CAN bus):
/// the controller cannot tell them apart, and does not need to.
pub const PLANT_EDGE: &str = "plant";

fn key(crane: CraneId, topic: &str) -> String {
    format!("{ROOT}/{crane}/{topic}")
}

/// `rtg/<crane>/state`.
pub fn state(crane: CraneId) -> String {
    key(crane, STATE)
}

/// `rtg/<crane>/cmd`.
pub fn command(crane: CraneId) -> String {
    key(crane, COMMAND)
}

/// `rtg/<crane>/telemetry`.
pub fn telemetry(crane: CraneId) -> String {
    key(crane, TELEMETRY)
}

/// `rtg/<crane>/loop`.
pub fn loop_telemetry(crane: CraneId) -> String {
    key(crane, LOOP)
}

/// `rtg/<crane>/health`.
pub fn health(crane: CraneId) -> String {
    key(crane, HEALTH)
}

/// `rtg/<crane>/site_link`.
pub fn site_link(crane: CraneId) -> String {
    key(crane, SITE_LINK)
}

/// `rtg/<crane>/operator`.
pub fn operator(crane: CraneId) -> String {
    key(crane, OPERATOR)
}

/// `rtg/<crane>/status` (queryable).
pub fn status(crane: CraneId) -> String {
    key(crane, STATUS)
}

/// `rtg/<crane>/alive/<role>`: the liveliness token of one service.
pub fn alive(crane: CraneId, role: &str) -> String {
    format!("{ROOT}/{crane}/{ALIVE}/{role}")
}

/// `rtg/*/<topic>`: one topic of every crane of the fleet.
pub fn fleet(topic: &str) -> String {
    format!("{ROOT}/*/{topic}")
}

/// `rtg/<crane>/**`: everything about one crane.
pub fn all_of(crane: CraneId) -> String {
    format!("{ROOT}/{crane}/**")
}

/// The crane id in a concrete key `rtg/<crane>/...`, if it has one.
pub fn crane_of(key: &str) -> Option<CraneId> {
    let mut parts = key.split('/');
    if parts.next()? != ROOT {
        return None;
    }
    parts.next()?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_have_the_documented_shape() {
        assert_eq!(state(7), "rtg/7/state");
        assert_eq!(command(7), "rtg/7/cmd");
        assert_eq!(telemetry(7), "rtg/7/telemetry");
        assert_eq!(loop_telemetry(7), "rtg/7/loop");
        assert_eq!(health(7), "rtg/7/health");
        assert_eq!(operator(7), "rtg/7/operator");
        assert_eq!(site_link(7), "rtg/7/site_link");
        assert_eq!(alive(7, "controller"), "rtg/7/alive/controller");
        assert_eq!(fleet(STATE), "rtg/*/state");
        assert_eq!(all_of(7), "rtg/7/**");
        assert_eq!(crane_of("rtg/42/cmd"), Some(42));
        assert_eq!(crane_of("rtg/x/cmd"), None);
        assert_eq!(crane_of("other/42/cmd"), None);
    }
}
