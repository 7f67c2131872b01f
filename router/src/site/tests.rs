//! make-site's and add-crane's files, checked.

use super::*;

fn spec(tmp: &tempfile::TempDir, cranes: Vec<CraneId>) -> SiteSpec {
    SiteSpec {
        dir: tmp.path().join("site"),
        host: "127.0.0.1".into(),
        port: 7447,
        listen_address: "127.0.0.1".into(),
        force: false,
        cranes,
        runtime_dir: None,
        ca_key_out: None,
        operators: Vec::new(),
        commissioners: Vec::new(),
        crane_routers: None,
    }
}

#[test]
fn a_site_has_every_file_its_configs_load_and_no_field_is_left() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = spec(&tmp, Vec::new());
    let site = make_site(&spec).unwrap();
    for f in ["ca.crt", "ca.key", "router.crt", "router.key", "users.txt"] {
        assert!(site.dir.join(f).exists(), "{f}");
    }
    net::zenoh::Config::from_file(site.router_config()).unwrap();
    for role in ROLES {
        net::zenoh::Config::from_file(site.client_config(role)).unwrap();
    }
    let users = fs::read_to_string(site.dir.join("users.txt")).unwrap();
    assert_eq!(users.lines().count(), ROLES.len());
    use std::os::unix::fs::PermissionsExt;
    let mode = fs::metadata(site.dir.join("users.txt"))
        .unwrap()
        .permissions()
        .mode();
    assert_eq!(mode & 0o077, 0, "the dictionary is private");
    assert!(!fs::read_to_string(site.router_config())
        .unwrap()
        .contains("-41"));
    assert!(matches!(make_site(&spec), Err(SiteError::Exists(_))));
    assert!(matches!(
        add_crane(&site.dir, 41),
        Err(SiteError::NotPerCrane(_))
    ));
    make_site(&SiteSpec {
        force: true,
        ..spec
    })
    .unwrap();
}

/// The CA's key can be made off the site (the crane's PC keeps no key
/// that signs router certificates), and renews from there.
#[test]
fn the_ca_key_kept_elsewhere_renews_the_router_certificate() {
    let tmp = tempfile::tempdir().unwrap();
    let vault = tmp.path().join("vault.key");
    let site = make_site(&SiteSpec {
        ca_key_out: Some(vault.clone()),
        ..spec(&tmp, vec![41])
    })
    .unwrap();
    assert!(!site.dir.join("ca.key").exists());
    assert!(vault.exists());
    assert!(renew_router_certificate(&site.dir, None).is_err());
    renew_router_certificate(&site.dir, Some(&vault)).unwrap();
    // A second site does not overwrite the first one's key.
    let other = tempfile::tempdir().unwrap();
    assert!(make_site(&SiteSpec {
        ca_key_out: Some(vault),
        ..spec(&other, vec![41])
    })
    .is_err());
}

#[test]
fn civil_dates_and_a_renewal_that_keeps_the_ca() {
    use super::time_date::{civil, Date};
    assert_eq!(
        civil(0),
        Date {
            year: 1970,
            month: 1,
            day: 1
        }
    );
    assert_eq!(
        civil(19_723),
        Date {
            year: 2024,
            month: 1,
            day: 1
        }
    );
    assert_eq!(
        civil(20_513),
        Date {
            year: 2026,
            month: 3,
            day: 1
        }
    );
    let tmp = tempfile::tempdir().unwrap();
    let site = make_site(&spec(&tmp, Vec::new())).unwrap();
    let (ca, router) = (
        fs::read_to_string(site.dir.join("ca.crt")).unwrap(),
        fs::read_to_string(site.dir.join("router.crt")).unwrap(),
    );
    let until = renew_router_certificate(&site.dir, None).unwrap();
    let d = date_in(ROUTER_CERTIFICATE_LIFETIME_DAYS);
    assert_eq!(until, format!("{:04}-{:02}-{:02}", d.year, d.month, d.day));
    assert_eq!(fs::read_to_string(site.dir.join("ca.crt")).unwrap(), ca);
    assert_ne!(
        fs::read_to_string(site.dir.join("router.crt")).unwrap(),
        router
    );
}

#[test]
fn a_site_for_its_cranes_has_users_per_crane_and_takes_one_more() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = spec(&tmp, vec![41, 42]);
    let site = make_site(&spec).unwrap();
    let users = |site: &Site| fs::read_to_string(site.dir.join("users.txt")).unwrap();
    let names = |text: &str| -> Vec<String> {
        text.lines()
            .map(|l| l.split(':').next().unwrap().to_owned())
            .collect()
    };
    assert_eq!(
        names(&users(&site)),
        [
            "gateway-41",
            "controller-41",
            "gateway-42",
            "controller-42",
            "operator",
            "monitor"
        ]
    );
    let router = fs::read_to_string(site.router_config()).unwrap();
    assert!(router.contains(r#"key_exprs: ["rtg/42/cmd", "rtg/42/telemetry", "rtg/42/health"]"#));
    assert!(
        !router.contains("rtg/*/cmd\", \"rtg/*/telemetry"),
        "no controller rule for every crane"
    );
    net::zenoh::Config::from_file(site.router_config()).unwrap();
    for user in site.users() {
        net::zenoh::Config::from_file(site.client_config(&user)).unwrap();
    }
    assert_eq!(
        site.crane_client_config("gateway", 42),
        site.client_config("gateway-42")
    );
    assert_eq!(
        site.crane_client_config("monitor", 42),
        site.client_config("monitor")
    );

    let before = users(&site);
    let grown = add_crane(&site.dir, 43).unwrap();
    let after = users(&grown);
    assert!(after.starts_with(&before), "every other password stays");
    assert_eq!(names(&after).len(), 8);
    assert!(fs::read_to_string(grown.router_config())
        .unwrap()
        .contains("\"rtg/43/state\""));
    net::zenoh::Config::from_file(grown.router_config()).unwrap();
    net::zenoh::Config::from_file(grown.client_config("controller-43")).unwrap();
    assert!(matches!(
        add_crane(&site.dir, 43),
        Err(SiteError::CraneTwice(43))
    ));
    assert!(matches!(
        make_site(&SiteSpec {
            cranes: vec![7, 7],
            dir: tmp.path().join("other"),
            ..spec
        }),
        Err(SiteError::CraneTwice(7))
    ));
    assert!(
        !tmp.path().join("other").exists(),
        "nothing is made for a bad list"
    );
}

/// The two-level layout: the site router knows each crane by its router's
/// user (no crane service is its user), and each crane's directory holds
/// its router's config and dictionary, its services' configs on the crane
/// router's socket, the site's CA and operator roster; add-crane keeps every
/// password and adds a directory.
#[test]
fn a_site_with_crane_routers_has_a_directory_per_crane_and_its_configs_load() {
    let tmp = tempfile::tempdir().unwrap();
    let site = make_site(&SiteSpec {
        crane_routers: Some(CraneRouters {
            monitor_hz: 5.0,
            installed_at: None,
            site_link: SiteLink::Tls,
        }),
        ..spec(&tmp, vec![41, 42])
    })
    .unwrap();
    let config = net::zenoh::Config::from_file(site.router_config()).unwrap();
    assert_eq!(crate::site_link::crane_of_config(&config), None);
    let router = fs::read_to_string(site.router_config()).unwrap();
    assert!(router.contains("\"crane-router-41\"") && router.contains("\"crane-router-42\""));
    assert!(
        !router.contains("gateway-41"),
        "crane services are their router's users"
    );
    let users = fs::read_to_string(site.dir.join("users.txt")).unwrap();
    assert!(users.lines().any(|l| l.starts_with("crane-router-41:")));
    assert!(!users.lines().any(|l| l.starts_with("gateway-41:")));
    assert!(!site.dir.join("crane-router-41.json5").exists());
    for crane in [41, 42] {
        let dir = site.crane_dir(crane);
        for f in ["ca.crt", ROSTER_FILE, "users.txt", "router.json5"] {
            assert!(dir.join(f).exists(), "crane {crane}: {f}");
        }
        let text = fs::read_to_string(site.crane_router_config(crane)).unwrap();
        let config = net::zenoh::Config::from_file(site.crane_router_config(crane)).unwrap();
        // It reports its crane's site link; the site router reports none.
        assert_eq!(crate::site_link::crane_of_config(&config), Some(crane));
        // 5 Hz monitoring: the rule a tenth above it (RULE_OVER_MONITOR_HZ).
        assert!(
            text.contains(&format!("\"rtg/{crane}/state\", freq: 5.5")),
            "{text}"
        );
        assert!(text.contains(&site.endpoint), "it dials the site router");
        let local_monitor = dir.join(format!("monitor-{crane}.json5"));
        net::zenoh::Config::from_file(&local_monitor).unwrap();
        for role in CRANE_ROLES {
            let config = site.crane_client_config(role, crane);
            assert!(config.starts_with(&dir), "{}", config.display());
            net::zenoh::Config::from_file(&config).unwrap();
            let text = fs::read_to_string(&config).unwrap();
            assert!(text.contains(&format!("{}/router.sock", dir.display())));
        }
    }
    let crane_users = fs::read_to_string(site.crane_dir(41).join("users.txt")).unwrap();
    let site_users = users;
    let added = add_crane(&site.dir, 43).unwrap();
    assert!(added.crane_dir(43).join("router.json5").exists());
    let after = fs::read_to_string(site.dir.join("users.txt")).unwrap();
    for line in site_users.lines() {
        assert!(
            after.contains(line),
            "the site's users keep their passwords"
        );
    }
    let crane_after = fs::read_to_string(site.crane_dir(41).join("users.txt")).unwrap();
    assert_eq!(crane_users, crane_after, "crane 41's services keep theirs");
    assert!(after.lines().any(|l| l.starts_with("crane-router-43:")));
}

/// A crane's directory made to be installed elsewhere on its PC names its
/// files there, and its socket in the runtime directory; a QUIC site link
/// is dialled and listened for.
#[test]
fn a_crane_directory_names_its_files_where_it_is_installed() {
    let tmp = tempfile::tempdir().unwrap();
    let site = make_site(&SiteSpec {
        runtime_dir: Some("/run/rtg".into()),
        crane_routers: Some(CraneRouters {
            monitor_hz: DEFAULT_MONITOR_HZ,
            installed_at: Some("/etc/rtg/site".into()),
            site_link: SiteLink::Quic,
        }),
        ..spec(&tmp, vec![41])
    })
    .unwrap();
    let router = fs::read_to_string(site.crane_router_config(41)).unwrap();
    assert!(router.contains("\"/etc/rtg/site/ca.crt\""), "{router}");
    assert!(router.contains("\"/etc/rtg/site/users.txt\""), "{router}");
    assert!(
        router.contains("unixsock-stream//run/rtg/router.sock"),
        "{router}"
    );
    assert!(
        !router.contains(&site.dir.display().to_string()),
        "{router}"
    );
    assert!(
        router.contains("\"quic/127.0.0.1:7447\""),
        "it dials the site over QUIC"
    );
    let site_router = fs::read_to_string(site.router_config()).unwrap();
    assert!(
        site_router.contains(", \"quic/127.0.0.1:7447\"]"),
        "the site listens for QUIC"
    );
    let gateway = fs::read_to_string(site.crane_client_config("gateway", 41)).unwrap();
    assert!(gateway.contains("/etc/rtg/site/ca.crt") && gateway.contains("/run/rtg/router.sock"));
}

/// Issue 31: a commissioning console is a user of the operator role at
/// the router, with a key of its own listed in the roster as a
/// commissioner; its name cannot be an operator's too.
#[test]
fn a_commissioning_console_has_its_user_its_key_and_its_duty_in_the_roster() {
    use protocol::operator_auth::{Duty, OperatorKey, OperatorRoster};
    let tmp = tempfile::tempdir().unwrap();
    let site = make_site(&SiteSpec {
        operators: vec!["alice".into()],
        commissioners: vec!["cal".into()],
        ..spec(&tmp, vec![41])
    })
    .unwrap();
    assert!(site.users().contains(&"commissioner-cal".to_owned()));
    let router = fs::read_to_string(site.router_config()).unwrap();
    assert!(
        router.contains(r#"{ id: "operator", usernames: ["operator-alice", "commissioner-cal"] }"#),
        "{router}"
    );
    net::zenoh::Config::from_file(site.client_config("commissioner-cal")).unwrap();
    let roster =
        OperatorRoster::from_toml(&fs::read_to_string(site.operator_roster()).unwrap()).unwrap();
    assert_eq!(roster.duty("cal"), Some(Duty::Commissioner));
    assert_eq!(roster.duty("alice"), Some(Duty::Operator));
    let key =
        OperatorKey::from_toml(&fs::read_to_string(site.commissioner_key("cal")).unwrap()).unwrap();
    assert_eq!(key.name(), "cal");
    assert!(matches!(
        make_site(&SiteSpec {
            operators: vec!["cal".into()],
            commissioners: vec!["cal".into()],
            ..spec(&tempfile::tempdir().unwrap(), vec![41])
        }),
        Err(SiteError::OperatorName(_))
    ));
}
