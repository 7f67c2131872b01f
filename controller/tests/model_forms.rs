//! `[controller.model]` in its two forms: the identified one (what
//! `rtg-commission design` writes) designs the same laws as the physical
//! one it equals; mixed, incomplete and wrongly signed tables are refused
//! naming the key.

use controller::design::TwistModel;
use controller::{ControllerConfig, CraneController};

fn scenario() -> toml::Table {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper-digital.toml"
    ))
    .unwrap();
    toml::from_str(&text).unwrap()
}

/// The scenario with its model replaced by the identified form of the
/// same crane.
fn identified(table: &toml::Table, twist: &TwistModel) -> toml::Table {
    let mut t = table.clone();
    let model = t["controller"]["model"].as_table().unwrap().clone();
    let mut new = toml::Table::new();
    for keep in [
        "rope_length_m",
        "rope_length_range_m",
        "actuator_bandwidth_rad_s",
        "rate_filter_bandwidth_rad_s",
    ] {
        if let Some(v) = model.get(keep) {
            new.insert(keep.into(), v.clone());
        }
    }
    new.insert("stiffness_s2".into(), (-twist.a21).into());
    new.insert("damping_s1".into(), (-twist.a22).into());
    new.insert("authority_times_rope_length".into(), twist.b_times_l.into());
    t["controller"]
        .as_table_mut()
        .unwrap()
        .insert("model".into(), new.into());
    t
}

#[test]
fn the_identified_form_of_a_crane_designs_the_same_laws_as_its_physical_form() {
    let physical = scenario();
    let config = ControllerConfig::from_table(&physical).unwrap();
    let twist = TwistModel::new(&config.model);
    let identified = ControllerConfig::from_table(&identified(&physical, &twist)).unwrap();
    assert_eq!(TwistModel::new(&identified.model), twist);
    for law in ["lqr", "adaptive", "irl"] {
        let mut a = config.clone();
        let mut b = identified.clone();
        a.law = controller::LawName::from_key(law).unwrap();
        b.law = a.law;
        let (mut ca, mut cb) = (
            CraneController::new(1, &a).unwrap(),
            CraneController::new(1, &b).unwrap(),
        );
        let mut sample = protocol::StateSample {
            crane_id: 1,
            seq: 0,
            sample_time_ns: 0,
            publish_unix_ns: 0,
            twist_angle_rad: 0.04,
            twist_rate_rad_s: 0.0,
            rope_length_m: 20.0,
            skew_position_1_m: 0.0,
            skew_position_2_m: 0.0,
            status: protocol::StatusBits::TRUE_RATE,
        };
        for k in 0..200 {
            sample.seq = k;
            sample.sample_time_ns = k * 10_000_000;
            sample.twist_angle_rad = 0.04 * (-(k as f64) * 0.01).exp();
            let (sa, sb) = (
                ca.on_sample(&sample, 0).unwrap(),
                cb.on_sample(&sample, 0).unwrap(),
            );
            assert_eq!(
                sa.command.skew_displacement_m.to_bits(),
                sb.command.skew_displacement_m.to_bits(),
                "{law}, sample {k}"
            );
        }
    }
}

fn refused(edit: impl FnOnce(&mut toml::Table)) -> String {
    let mut t = scenario();
    edit(t["controller"]["model"].as_table_mut().unwrap());
    ControllerConfig::from_table(&t).unwrap_err().to_string()
}

#[test]
fn mixed_incomplete_and_wrongly_signed_models_are_refused_by_key() {
    let both = refused(|m| {
        m.insert("stiffness_s2".into(), 1.0.into());
    });
    assert!(both.contains("not both"), "{both}");
    let config = ControllerConfig::from_table(&scenario()).unwrap();
    let twist = TwistModel::new(&config.model);
    let mut t = identified(&scenario(), &twist);
    t["controller"]["model"]
        .as_table_mut()
        .unwrap()
        .remove("damping_s1");
    let e = ControllerConfig::from_table(&t).unwrap_err().to_string();
    assert!(
        e.contains("controller.model.damping_s1") && e.contains("missing"),
        "{e}"
    );
    let mut t = identified(&scenario(), &twist);
    t["controller"]["model"]["authority_times_rope_length"] = (-twist.b_times_l).into();
    let e = ControllerConfig::from_table(&t).unwrap_err().to_string();
    assert!(
        e.contains("authority_times_rope_length") && e.contains("wrong way"),
        "{e}"
    );
    let none = refused(|m| {
        for k in [
            "mass_kg",
            "gravity_m_s2",
            "container_length_m",
            "container_width_m",
            "twist_stiffness_nm_rad",
            "air_damping_coefficient",
        ] {
            m.remove(k);
        }
    });
    assert!(none.contains("missing the model"), "{none}");
}
