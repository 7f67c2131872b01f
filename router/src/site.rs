//! `rtg-router make-site`: a site's certificates, credentials and Zenoh
//! configs, made where they will be used. Nothing here is ever committed:
//! tests make a throw-away site at test time, a crane engineer makes the
//! real one on the crane's IPC.
//!
//! The site directory (mode 0711, owned by the router's user: services
//! read its public files by name, and get their own client config from
//! systemd's credentials):
//! - `ca.crt`, `ca.key`: the site's certificate authority (the key
//!   elsewhere with `--ca-key`);
//! - `router.crt`, `router.key`: the router's TLS identity, naming `host`;
//! - `users.txt`: the router's user dictionary, one `user:password` per
//!   user (0600);
//! - `router.json5` and one client config per user (`gateway-41.json5`,
//!   `controller-41.json5`, `operator-alice.json5`, `monitor.json5`, each 0600
//!   since it holds its password), rendered from deploy/zenoh/;
//! - `site.toml`: what the configs were rendered from (0600: it holds the
//!   router's own password), so that a crane can be added later;
//! - per operator a signing key beside its client config
//!   (`operator-alice.key`, 0600) and `operators.toml`, the roster of
//!   their public keys that the gateways check operator commands against.
//!
//! A site made for its cranes (`--crane`, the deployment) has a gateway
//! and a controller user per crane, each allowed on its own crane's keys
//! only: a crane's credentials, copied or leaked, command no other crane.
//! A site made without cranes has one user per role for every crane (test
//! benches, and one controller serving a fleet).

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use protocol::operator_auth::{Duty, OperatorKey, OperatorRoster};
use protocol::CraneId;
use rand::Rng;
use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, KeyPair, KeyUsagePurpose};
use serde::{Deserialize, Serialize};
use thiserror::Error;

mod crane_routers;
use crane_routers::write_crane_dir;
pub use crane_routers::{
    crane_router_user, CraneRouters, SiteLink, CRANE_ROUTER_TEMPLATE, DEFAULT_MONITOR_HZ,
};

/// The router's template (deploy/zenoh/router.json5).
pub const ROUTER_TEMPLATE: &str = include_str!("../../deploy/zenoh/router.json5");
/// Every role's client template (deploy/zenoh/client.json5).
pub const CLIENT_TEMPLATE: &str = include_str!("../../deploy/zenoh/client.json5");

/// The roles the router's access control knows, each a user of its own.
pub const ROLES: [&str; 4] = ["gateway", "controller", "operator", "monitor"];

/// The roles that run on the crane's IPC beside the router: they reach it
/// by its Unix socket (the others come over TLS), and on a site made for
/// its cranes each has a user per crane.
pub const CRANE_ROLES: [&str; 2] = ["gateway", "controller"];

/// The user of a crane role for one crane on a site made for its cranes:
/// `gateway-41`.
pub fn crane_user(role: &str, crane: CraneId) -> String {
    format!("{role}-{crane}")
}

/// What a site is made for.
#[derive(Debug, Clone)]
pub struct SiteSpec {
    /// Where to write it.
    pub dir: PathBuf,
    /// The router's host name or IP address, as clients reach it (the
    /// certificate names it; clients verify it).
    pub host: String,
    /// The router's TCP port.
    pub port: u16,
    /// The address the router listens on (e.g. 0.0.0.0, or `host`).
    pub listen_address: String,
    /// Replace the files of an existing site.
    pub force: bool,
    /// The cranes the site serves, a gateway and a controller user each;
    /// none: one user per role for every crane.
    pub cranes: Vec<CraneId>,
    /// Where the router makes its Unix socket (and Zenoh its lock file
    /// beside it): the unit's `RuntimeDirectory=` (/run/rtg) when the
    /// router runs under systemd, whose sandbox keeps the site read-only;
    /// none: the site's own directory (a try on one machine).
    pub runtime_dir: Option<PathBuf>,
    /// Where the CA's private key goes: off the crane's PC (removable
    /// media, the site office's vault), since whoever holds it can make a
    /// router certificate every client trusts. None: the site directory's
    /// ca.key (a try on one machine).
    pub ca_key_out: Option<PathBuf>,
    /// The site's operators, each a user `operator-NAME` and a signing key
    /// of their own (`operator-NAME.key`) listed in the roster that the
    /// gateways check operator commands against (operators.toml). None:
    /// one operator named `operator` (a try on one machine).
    pub operators: Vec<String>,
    /// The site's commissioning consoles, each a user `commissioner-NAME`
    /// of the operator role at the router, with a signing key of its own
    /// (`commissioner-NAME.key`) listed in the roster as a commissioner:
    /// the gateways take from it a twist test with its free decay and a
    /// disable, nothing that closes the loop.
    pub commissioners: Vec<String>,
    /// The two-level layout (the terminal's): each crane's PC runs a
    /// router of its own, which its loop's services reach by its Unix
    /// socket and which links to this site's router over TLS as the user
    /// `crane-router-N`; the crane's files go in `crane-N/`, to be copied
    /// to its PC. None: one router for every crane (the IPC of one crane,
    /// a test bench).
    pub crane_routers: Option<CraneRouters>,
}

/// Why a site cannot be made.
#[derive(Debug, Error)]
pub enum SiteError {
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A certificate could not be made.
    #[error("making the {what}: {source}")]
    Certificate {
        /// Which one.
        what: &'static str,
        /// Why.
        source: rcgen::Error,
    },
    /// The site's record of what its configs were rendered from is
    /// unreadable (a site made by an older version, or edited by hand).
    #[error("{path}: {reason}")]
    Params {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A crane added to a site whose users serve every crane.
    #[error("{0} was made without --crane: its gateway and controller users serve every crane; make it again with --crane for each crane")]
    NotPerCrane(PathBuf),
    /// A crane named twice.
    #[error("crane {0} is named twice, or is in the site already")]
    CraneTwice(CraneId),
    /// The site's directory, or a parent, is not safe to keep secrets in.
    #[error(transparent)]
    Untrusted(#[from] crate::trust::Untrusted),
    /// An operator name that cannot be a user's and a file's name, or one
    /// named twice.
    #[error("--operator {0:?}: not an operator name (1-{max} letters, digits, ._@-), or named twice", max = protocol::MAX_OPERATOR_NAME)]
    OperatorName(String),
    /// The site exists already.
    #[error("{0} already holds a site (its router.json5 exists): pass --force to replace it")]
    Exists(PathBuf),
    /// The runtime directory is named relative to where make-site ran,
    /// which the router's unit does not share.
    #[error("--runtime-dir {0}: not an absolute path (the router's unit names /run/rtg)")]
    RelativeRuntimeDir(PathBuf),
    /// A template field is not filled in (a template out of step with
    /// this code).
    #[error("the {template} template still has a field after rendering: {field}")]
    Unfilled {
        /// The template.
        template: &'static str,
        /// The field.
        field: String,
    },
}

/// What was made.
#[derive(Debug, Clone)]
pub struct Site {
    /// The directory.
    pub dir: PathBuf,
    /// The endpoint remote clients connect to, `tls/host:port`.
    pub endpoint: String,
    /// The endpoint the IPC's own services connect to: a Unix socket in
    /// the site's runtime directory (or its own directory).
    pub local_endpoint: String,
    /// The cranes it was made for (none: role users for every crane).
    pub cranes: Vec<CraneId>,
    /// Its operators' names.
    pub operators: Vec<String>,
    /// Its commissioning consoles' names.
    pub commissioners: Vec<String>,
    /// The two-level layout's choices, if the site has crane routers.
    pub crane_routers: Option<CraneRouters>,
}

impl Site {
    /// A crane's directory in the two-level layout (its router's config
    /// and dictionary, its services' client configs, the site's CA and
    /// operator roster): what is copied to the crane's PC.
    pub fn crane_dir(&self, crane: CraneId) -> PathBuf {
        self.dir.join(format!("crane-{crane}"))
    }

    /// A crane's router's config in the two-level layout.
    pub fn crane_router_config(&self, crane: CraneId) -> PathBuf {
        self.crane_dir(crane).join("router.json5")
    }

    /// The router's config.
    pub fn router_config(&self) -> PathBuf {
        self.dir.join("router.json5")
    }

    /// A user's client config: a role's (`monitor`), or on a site made
    /// for its cranes a crane role's per-crane user (`gateway-41`).
    pub fn client_config(&self, user: &str) -> PathBuf {
        self.dir.join(format!("{user}.json5"))
    }

    /// The config a role's service for `crane` uses: its per-crane user's
    /// on a site made for its cranes, else the role's.
    pub fn crane_client_config(&self, role: &str, crane: CraneId) -> PathBuf {
        if self.cranes.is_empty() || !CRANE_ROLES.contains(&role) {
            self.client_config(role)
        } else if self.crane_routers.is_some() {
            self.crane_dir(crane)
                .join(format!("{}.json5", crane_user(role, crane)))
        } else {
            self.client_config(&crane_user(role, crane))
        }
    }

    /// Every user of the site (the dictionary may list them in another
    /// order: add-crane appends).
    pub fn users(&self) -> Vec<String> {
        users_of(
            &self.cranes,
            (&self.operators, &self.commissioners),
            self.crane_routers.is_some(),
        )
    }

    /// The roster of the site's operators' public keys, which the gateways
    /// are given (`rtg-gateway run --operators`).
    pub fn operator_roster(&self) -> PathBuf {
        self.dir.join(ROSTER_FILE)
    }

    /// An operator's user: `operator-NAME` (`operator` for the site's one
    /// unnamed operator).
    pub fn operator_user(&self, name: &str) -> String {
        operator_user(name)
    }

    /// An operator's signing key, beside its client config (where rtg-ctl
    /// looks for it).
    pub fn operator_key(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{}.key", operator_user(name)))
    }

    /// A commissioning console's user: `commissioner-NAME`.
    pub fn commissioner_user(&self, name: &str) -> String {
        commissioner_user(name)
    }

    /// A commissioning console's signing key, beside its client config.
    pub fn commissioner_key(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{}.key", commissioner_user(name)))
    }
}

/// The site directory's mode: its owner's (the router's user), and
/// traversable but not listable by the services, which read its public
/// files by name (ca.crt, operators.toml); every secret in it is 0600.
pub const SITE_DIR_MODE: u32 = 0o711;

/// The roster's file in the site directory.
pub const ROSTER_FILE: &str = "operators.toml";

/// The operator of a site made without `--operator`.
pub const DEFAULT_OPERATOR: &str = "operator";

fn operator_user(name: &str) -> String {
    if name == DEFAULT_OPERATOR {
        DEFAULT_OPERATOR.to_owned()
    } else {
        format!("operator-{name}")
    }
}

fn commissioner_user(name: &str) -> String {
    format!("commissioner-{name}")
}

/// The users a site's router has: per crane its crane roles' (or, with
/// crane routers, the crane's router's: its services are its own
/// router's users), then the other roles' (an operator role user per
/// operator and per commissioning console).
fn users_of(
    cranes: &[CraneId],
    (operators, commissioners): (&[String], &[String]),
    crane_routers: bool,
) -> Vec<String> {
    let per_crane = cranes.iter().flat_map(move |c| match crane_routers {
        true => vec![crane_router_user(*c)],
        false => CRANE_ROLES.iter().map(|r| crane_user(r, *c)).collect(),
    });
    // Without cranes, the crane roles are site-wide users too.
    let site_wide = ROLES
        .iter()
        .filter(|r| cranes.is_empty() || !CRANE_ROLES.contains(r))
        .flat_map(|r| match *r {
            "operator" => operators
                .iter()
                .map(|o| operator_user(o))
                .chain(commissioners.iter().map(|c| commissioner_user(c)))
                .collect(),
            role => vec![role.to_string()],
        });
    per_crane.chain(site_wide).collect()
}

/// What a site's configs are rendered from, kept beside them (site.toml).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct SiteParams {
    host: String,
    port: u16,
    listen_address: String,
    router_password: String,
    cranes: Vec<CraneId>,
    /// Absent in a site made before it: the socket in the site directory.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    runtime_dir: Option<PathBuf>,
    /// The operators' names (never empty; a site made before operators
    /// were named has the default one).
    #[serde(default = "default_operators")]
    operators: Vec<String>,
    /// The commissioning consoles' names (absent in a site made before
    /// them: none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    commissioners: Vec<String>,
    /// Absent in a site of one router.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    crane_routers: Option<CraneRouters>,
}

fn default_operators() -> Vec<String> {
    vec![DEFAULT_OPERATOR.to_owned()]
}

const PARAMS_FILE: &str = "site.toml";

/// How long the router's TLS listener lets a connection stay silent in its
/// handshake, ms (deploy/zenoh/router.json5 says why: Zenoh's listener
/// pauses 100 ms after each failed handshake, so silent connections timing
/// out often lock consoles out).
pub const TLS_HANDSHAKE_TIMEOUT_MS: u64 = 600_000;

/// Writes the site's dictionary, its router's and every user's config and
/// its params, from `params` and each user's password.
fn write_configs(
    dir: &Path,
    params: &SiteParams,
    passwords: &[(String, String)],
) -> Result<Site, SiteError> {
    let site_dir = dir.display().to_string();
    let endpoint = format!("tls/{}:{}", params.host, params.port);
    let listen = format!(
        "tls/{}:{}#tls_handshake_timeout_ms={TLS_HANDSHAKE_TIMEOUT_MS}",
        params.listen_address, params.port
    );
    let socket_dir = params
        .runtime_dir
        .as_ref()
        .map_or_else(|| site_dir.clone(), |d| d.display().to_string());
    let local_endpoint = format!("unixsock-stream/{socket_dir}/router.sock");
    let users: String = passwords
        .iter()
        .map(|(user, pw)| format!("{user}:{pw}\n"))
        .collect();
    write(&dir.join("users.txt"), &users, 0o600)?;
    let operator_users = params
        .operators
        .iter()
        .map(|o| format!("{:?}", operator_user(o)))
        .chain(
            params
                .commissioners
                .iter()
                .map(|c| format!("{:?}", commissioner_user(c))),
        )
        .collect::<Vec<_>>()
        .join(", ");
    // With crane routers the crane's services are their own router's
    // users, and the site router knows each crane by its router.
    let (local, routed): (&[CraneId], &[CraneId]) = match params.crane_routers {
        None => (&params.cranes, &[]),
        Some(_) => (&[], &params.cranes),
    };
    let expanded = expand_scopes(
        ROUTER_TEMPLATE,
        "EACH_SCOPE",
        local,
        params.cranes.is_empty(),
    );
    let quic_listen = match &params.crane_routers {
        Some(CraneRouters {
            site_link: SiteLink::Quic,
            ..
        }) => format!(", \"quic/{}:{}\"", params.listen_address, params.port),
        _ => String::new(),
    };
    let router_text = render(
        "router",
        &expand_scopes(&expanded, "EACH_CRANE_ROUTER", routed, false),
        &[
            ("QUIC_LISTEN", &quic_listen),
            ("ROUTER_ENDPOINT", &listen),
            ("LOCAL_ENDPOINT", &local_endpoint),
            ("SITE_DIR", &site_dir),
            ("ROUTER_PASSWORD", &params.router_password),
            ("OPERATOR_USERS", &operator_users),
        ],
    )?;
    write(&dir.join("router.json5"), &router_text, 0o600)?;
    // A crane router's credentials live in its crane's directory only.
    let clients = passwords
        .iter()
        .filter(|(user, _)| !user.starts_with("crane-router-"));
    for (user, pw) in clients {
        let role = user.split('-').next().unwrap_or(user);
        let reach = if CRANE_ROLES.contains(&role) {
            &local_endpoint
        } else {
            &endpoint
        };
        let text = render(
            "client",
            CLIENT_TEMPLATE,
            &[
                ("ROUTER_ENDPOINT", reach),
                ("SITE_DIR", &site_dir),
                ("USER", user),
                ("PASSWORD", pw),
            ],
        )?;
        write(&dir.join(format!("{user}.json5")), &text, 0o600)?;
    }
    if let Some(layout) = &params.crane_routers {
        for crane in &params.cranes {
            let router_pw = passwords
                .iter()
                .find(|(u, _)| *u == crane_router_user(*crane))
                .map_or_else(password, |(_, pw)| pw.clone());
            let site_endpoint = match layout.site_link {
                SiteLink::Tls => endpoint.clone(),
                SiteLink::Quic => format!("quic/{}:{}", params.host, params.port),
            };
            write_crane_dir(dir, params, *crane, (&site_endpoint, &router_pw), layout)?;
        }
    }
    let params_text = toml::to_string(params).map_err(|e| SiteError::Params {
        path: dir.join(PARAMS_FILE),
        reason: e.to_string(),
    })?;
    write(&dir.join(PARAMS_FILE), &params_text, 0o600)?;
    Ok(Site {
        dir: dir.to_owned(),
        endpoint,
        local_endpoint,
        cranes: params.cranes.clone(),
        operators: params.operators.clone(),
        commissioners: params.commissioners.clone(),
        crane_routers: params.crane_routers.clone(),
    })
}

/// A dictionary's `user:password` lines.
fn read_dictionary(path: &Path) -> Result<Vec<(String, String)>, SiteError> {
    let text = fs::read_to_string(path).map_err(|source| SiteError::Io {
        path: path.to_owned(),
        source,
    })?;
    let mut out = Vec::new();
    for (number, line) in text.lines().enumerate() {
        if line.is_empty() {
            continue;
        }
        // The line holds a password: the error names its number only.
        let (user, pw) = line.split_once(':').ok_or_else(|| SiteError::Params {
            path: path.to_owned(),
            reason: format!("line {} is not user:password", number + 1),
        })?;
        out.push((user.to_owned(), pw.to_owned()));
    }
    Ok(out)
}

/// Draws each operator's and commissioning console's signing key and
/// writes it (0600, beside its client config) and the roster of their
/// public halves with their duties (operators.toml, readable: it holds no
/// secret).
fn write_operator_keys(
    dir: &Path,
    operators: &[String],
    commissioners: &[String],
) -> Result<(), SiteError> {
    let draw = |name: &String, user: String| -> Result<OperatorKey, SiteError> {
        let mut seed = [0u8; 32];
        rand::rngs::OsRng.fill(&mut seed);
        let key = OperatorKey::from_seed(name, seed)
            .map_err(|_| SiteError::OperatorName(name.clone()))?;
        write(&dir.join(format!("{user}.key")), &key.to_toml(), 0o600)?;
        Ok(key)
    };
    let operator_keys = operators
        .iter()
        .map(|o| draw(o, operator_user(o)))
        .collect::<Result<Vec<_>, _>>()?;
    let commissioner_keys = commissioners
        .iter()
        .map(|c| draw(c, commissioner_user(c)))
        .collect::<Result<Vec<_>, _>>()?;
    let roster = OperatorRoster::of(&operator_keys).with(&commissioner_keys, Duty::Commissioner);
    write(&dir.join(ROSTER_FILE), &roster.to_toml(), 0o644)
}

/// The template with each `@MARKER@` ... `@END_MARKER@` block written
/// once per crane scope: `rtg/N/` with users suffixed `-N` per crane in
/// `cranes`, or, when `every_crane`, once as `rtg/*/` with the roles' own
/// users (a site made without cranes); no crane, no block.
fn expand_scopes(template: &str, marker: &str, cranes: &[CraneId], every_crane: bool) -> String {
    let scopes: Vec<(String, String)> = if every_crane {
        vec![("*".into(), String::new())]
    } else {
        cranes
            .iter()
            .map(|c| (c.to_string(), format!("-{c}")))
            .collect()
    };
    let (open, close) = (format!("// @{marker}@"), format!("// @END_{marker}@"));
    let mut out = String::with_capacity(template.len() * (scopes.len() + 1));
    let mut block: Option<Vec<&str>> = None;
    for line in template.lines() {
        match (line.trim(), block.as_mut()) {
            (l, None) if l == open => block = Some(Vec::new()),
            (l, Some(lines)) if l == close => {
                for (scope, suffix) in &scopes {
                    for l in lines.iter() {
                        out.push_str(&l.replace("@SCOPE@", scope).replace("@SUFFIX@", suffix));
                        out.push('\n');
                    }
                }
                block = None;
            }
            (_, Some(lines)) => lines.push(line),
            (_, None) => {
                out.push_str(line);
                out.push('\n');
            }
        }
    }
    out
}

/// Writes a file whole or not at all (a new file renamed over the old), so
/// a site interrupted while it changes keeps each file as it was or as it
/// becomes, created with `mode` so a secret is never readable by others.
fn write(path: &Path, text: &str, mode: u32) -> Result<(), SiteError> {
    use std::os::unix::fs::OpenOptionsExt;
    let io = |source| SiteError::Io {
        path: path.to_owned(),
        source,
    };
    let mut staged = path.as_os_str().to_owned();
    staged.push(".new");
    let staged = PathBuf::from(staged);
    let _ = fs::remove_file(&staged);
    let mut f = fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(&staged)
        .map_err(io)?;
    f.write_all(text.as_bytes()).map_err(io)?;
    f.sync_all().map_err(io)?;
    fs::rename(&staged, path).map_err(io)
}

fn password() -> String {
    const ALPHABET: &[u8] = b"ABCDEFGHJKLMNPQRSTUVWXYZabcdefghijkmnopqrstuvwxyz23456789";
    let mut rng = rand::rngs::OsRng;
    (0..24)
        .map(|_| char::from(ALPHABET[rng.gen_range(0..ALPHABET.len())]))
        .collect()
}

fn render(
    template: &'static str,
    text: &str,
    fields: &[(&str, &str)],
) -> Result<String, SiteError> {
    let mut out = text.to_owned();
    for (k, v) in fields {
        out = out.replace(&format!("@{k}@"), v);
    }
    // Comments may mention "@...@" fields; every other line must be filled.
    let code = out.lines().filter(|l| !l.trim_start().starts_with("//"));
    if let Some(field) = code
        .flat_map(|l| l.split('@').skip(1).step_by(2))
        .find(|f| !f.is_empty() && f.chars().all(|c| c.is_ascii_uppercase() || c == '_'))
    {
        return Err(SiteError::Unfilled {
            template,
            field: format!("@{field}@"),
        });
    }
    Ok(out)
}

/// How long the site's CA is valid, days (ten years: it is renewed with
/// the site, rarely).
pub const CA_LIFETIME_DAYS: i64 = 3650;
/// How long the router's certificate is valid, days (two years); renewed
/// by `rtg-router renew-certificate` with the site's CA.
pub const ROUTER_CERTIFICATE_LIFETIME_DAYS: i64 = 730;

/// Today (UTC) plus `days`, as a certificate date.
fn date_in(days: i64) -> time_date::Date {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64);
    time_date::civil(now / 86_400 + days)
}

/// Civil dates from day numbers (Howard Hinnant's algorithm), so that no
/// date crate is needed for two validity stamps.
mod time_date {
    /// A date.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub struct Date {
        pub year: i32,
        pub month: u8,
        pub day: u8,
    }

    /// The date of day `z` counted from 1970-01-01.
    pub fn civil(z: i64) -> Date {
        let z = z + 719_468;
        let era = z.div_euclid(146_097);
        let doe = z.rem_euclid(146_097);
        let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
        let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
        let mp = (5 * doy + 2) / 153;
        let day = (doy - (153 * mp + 2) / 5 + 1) as u8;
        let month = if mp < 10 { mp + 3 } else { mp - 9 } as u8;
        let year = (yoe + era * 400 + i64::from(month <= 2)) as i32;
        Date { year, month, day }
    }
}

/// A date as a certificate's validity bound.
macro_rules! stamp {
    ($d:expr) => {{
        let d = $d;
        rcgen::date_time_ymd(d.year, d.month, d.day)
    }};
}

/// The site CA's parameters (the same each time, so that the CA rebuilt
/// from its key signs certificates that chain to the ca.crt clients hold).
fn ca_params() -> Result<CertificateParams, SiteError> {
    let mut ca = CertificateParams::new(Vec::<String>::new())
        .map_err(|source| SiteError::Certificate { what: "CA", source })?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name
        .push(DnType::CommonName, "RTG anti-twist site CA");
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    ca.not_before = stamp!(date_in(-1));
    ca.not_after = stamp!(date_in(CA_LIFETIME_DAYS));
    Ok(ca)
}

/// A new router key and certificate for `host`, signed by the CA's key,
/// valid [`ROUTER_CERTIFICATE_LIFETIME_DAYS`] from yesterday; returns its
/// last day.
fn issue_router_certificate(
    dir: &Path,
    host: &str,
    ca_key: &KeyPair,
) -> Result<time_date::Date, SiteError> {
    let cert = |what| move |source| SiteError::Certificate { what, source };
    // The issuer is the CA's parameters and key: the same each time, so the
    // certificate chains to the ca.crt clients hold.
    let ca = ca_params()?;
    let issuer = rcgen::Issuer::from_params(&ca, ca_key);
    let router_key = KeyPair::generate().map_err(cert("router key"))?;
    let mut router =
        CertificateParams::new(vec![host.to_owned()]).map_err(cert("router certificate"))?;
    router
        .distinguished_name
        .push(DnType::CommonName, "rtg-router");
    let until = date_in(ROUTER_CERTIFICATE_LIFETIME_DAYS);
    router.not_before = stamp!(date_in(-1));
    router.not_after = stamp!(until);
    let router_cert = router
        .signed_by(&router_key, &issuer)
        .map_err(cert("router certificate"))?;
    write(&dir.join("router.crt"), &router_cert.pem(), 0o644)?;
    write(&dir.join("router.key"), &router_key.serialize_pem(), 0o600)?;
    Ok(until)
}

/// Renews the router's certificate with the site's CA (its key from
/// `ca_key`, by default the site's ca.key): clients keep their ca.crt and
/// configs; the router takes the new certificate when it restarts.
/// Returns the new certificate's last day, as YYYY-MM-DD.
pub fn renew_router_certificate(dir: &Path, ca_key: Option<&Path>) -> Result<String, SiteError> {
    let dir = dir.canonicalize().map_err(|source| SiteError::Io {
        path: dir.to_owned(),
        source,
    })?;
    crate::trust::check_site_dir(&dir, crate::trust::caller_uid())?;
    let params_path = dir.join(PARAMS_FILE);
    let params: SiteParams = toml::from_str(&fs::read_to_string(&params_path).map_err(
        |source| SiteError::Io {
            path: params_path.clone(),
            source,
        },
    )?)
    .map_err(|e| SiteError::Params {
        path: params_path.clone(),
        reason: e.to_string(),
    })?;
    let key_path = ca_key.map_or_else(|| dir.join("ca.key"), Path::to_owned);
    let pem = fs::read_to_string(&key_path).map_err(|source| SiteError::Io {
        path: key_path.clone(),
        source,
    })?;
    let key = KeyPair::from_pem(&pem).map_err(|source| SiteError::Certificate {
        what: "CA key",
        source,
    })?;
    let until = issue_router_certificate(&dir, &params.host, &key)?;
    Ok(format!(
        "{:04}-{:02}-{:02}",
        until.year, until.month, until.day
    ))
}

/// Makes a site.
pub fn make_site(spec: &SiteSpec) -> Result<Site, SiteError> {
    use std::os::unix::fs::DirBuilderExt;
    let io = |source| SiteError::Io {
        path: spec.dir.clone(),
        source,
    };
    if let Some(twice) = spec
        .cranes
        .iter()
        .enumerate()
        .find_map(|(i, c)| spec.cranes[..i].contains(c).then_some(*c))
    {
        return Err(SiteError::CraneTwice(twice));
    }
    let operators = if spec.operators.is_empty() {
        default_operators()
    } else {
        spec.operators.clone()
    };
    // One name, one member of the roster: an operator and a commissioning
    // console never share one.
    let members: Vec<&String> = operators.iter().chain(&spec.commissioners).collect();
    if let Some(bad) = members.iter().enumerate().find_map(|(i, o)| {
        (!protocol::is_operator_name(o) || members[..i].contains(o)).then_some(*o)
    }) {
        return Err(SiteError::OperatorName(bad.clone()));
    }
    if let Some(runtime) = spec.runtime_dir.as_ref().filter(|d| !d.is_absolute()) {
        return Err(SiteError::RelativeRuntimeDir(runtime.clone()));
    }
    crate::trust::check_site_dir(&spec.dir, crate::trust::caller_uid())?;
    if spec.dir.join("router.json5").exists() && !spec.force {
        return Err(SiteError::Exists(spec.dir.clone()));
    }
    if let Some(parent) = spec.dir.parent().filter(|p| !p.as_os_str().is_empty()) {
        // As /etc is: the crane's files beside the site are the services'.
        fs::DirBuilder::new()
            .recursive(true)
            .mode(0o755)
            .create(parent)
            .map_err(io)?;
    }
    if !spec.dir.exists() {
        // Not recursive: a directory that appears meanwhile (someone
        // racing to make it first) is an error, not a site.
        fs::DirBuilder::new()
            .mode(SITE_DIR_MODE)
            .create(&spec.dir)
            .map_err(io)?;
    }
    crate::trust::check_site_dir(&spec.dir, crate::trust::caller_uid())?;
    {
        use std::os::unix::fs::PermissionsExt;
        fs::set_permissions(&spec.dir, fs::Permissions::from_mode(SITE_DIR_MODE)).map_err(io)?;
    }
    let dir = spec.dir.canonicalize().map_err(io)?;
    let cert = |what| move |source| SiteError::Certificate { what, source };
    let ca_key = KeyPair::generate().map_err(cert("CA key"))?;
    let ca_cert = ca_params()?.self_signed(&ca_key).map_err(cert("CA"))?;
    write(&dir.join("ca.crt"), &ca_cert.pem(), 0o644)?;
    let key_out = spec
        .ca_key_out
        .clone()
        .unwrap_or_else(|| dir.join("ca.key"));
    if spec.ca_key_out.is_some() && key_out.exists() {
        // Another site's key is not overwritten.
        return Err(SiteError::Io {
            path: key_out,
            source: std::io::Error::from(std::io::ErrorKind::AlreadyExists),
        });
    }
    write(&key_out, &ca_key.serialize_pem(), 0o600)?;
    issue_router_certificate(&dir, &spec.host, &ca_key)?;

    let params = SiteParams {
        host: spec.host.clone(),
        port: spec.port,
        listen_address: spec.listen_address.clone(),
        router_password: password(),
        cranes: spec.cranes.clone(),
        runtime_dir: spec.runtime_dir.clone(),
        operators,
        commissioners: spec.commissioners.clone(),
        crane_routers: spec.crane_routers.clone(),
    };
    let passwords: Vec<(String, String)> = users_of(
        &params.cranes,
        (&params.operators, &params.commissioners),
        params.crane_routers.is_some(),
    )
    .into_iter()
    .map(|u| (u, password()))
    .collect();
    write_operator_keys(&dir, &params.operators, &params.commissioners)?;
    write_configs(&dir, &params, &passwords)
}

/// Adds a crane to a site made for its cranes: its gateway and controller
/// users and configs, and the router's rules for them. Every other user
/// keeps its password, so no remote console needs a new config; the
/// router reads the new dictionary and rules when it restarts.
pub fn add_crane(dir: &Path, crane: CraneId) -> Result<Site, SiteError> {
    let dir = dir.canonicalize().map_err(|source| SiteError::Io {
        path: dir.to_owned(),
        source,
    })?;
    crate::trust::check_site_dir(&dir, crate::trust::caller_uid())?;
    let read = |name: &str| {
        let path = dir.join(name);
        fs::read_to_string(&path).map_err(|source| SiteError::Io { path, source })
    };
    let mut params: SiteParams =
        toml::from_str(&read(PARAMS_FILE)?).map_err(|e| SiteError::Params {
            path: dir.join(PARAMS_FILE),
            reason: e.to_string(),
        })?;
    if params.cranes.is_empty() {
        return Err(SiteError::NotPerCrane(dir));
    }
    if params.cranes.contains(&crane) {
        return Err(SiteError::CraneTwice(crane));
    }
    let mut passwords = read_dictionary(&dir.join("users.txt"))?;
    params.cranes.push(crane);
    for user in users_of(
        &params.cranes,
        (&params.operators, &params.commissioners),
        params.crane_routers.is_some(),
    ) {
        if !passwords.iter().any(|(u, _)| *u == user) {
            passwords.push((user, password()));
        }
    }
    write_configs(&dir, &params, &passwords)
}

#[cfg(test)]
mod tests;
