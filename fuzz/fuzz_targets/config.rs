//! Scenario and configuration parsing (files an engineer edits): plant-sim's
//! sections, the controller's, and a gateway's CAN file. Never a panic:
//! every bad value is an error naming its key.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = plant_sim::PlantScenario::from_toml_str(text);
    if let Ok(table) = text.parse::<toml::Table>() {
        let _ = controller::ControllerConfig::from_table(&table);
    }
    let _ = gateway::config::GatewayConfig::from_toml_str(text);
});
