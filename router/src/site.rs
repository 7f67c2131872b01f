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

use protocol::operator_auth::{OperatorKey, OperatorRoster};
use protocol::CraneId;
use rand::Rng;
use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, KeyPair, KeyUsagePurpose};
use serde::{Deserialize, Serialize};
use thiserror::Error;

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
}

impl Site {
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
        } else {
            self.client_config(&crane_user(role, crane))
        }
    }

    /// Every user of the site (the dictionary may list them in another
    /// order: add-crane appends).
    pub fn users(&self) -> Vec<String> {
        users_of(&self.cranes, &self.operators)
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

/// The users a site has: per crane its crane roles', then the other
/// roles' (an operator role user per operator).
fn users_of(cranes: &[CraneId], operators: &[String]) -> Vec<String> {
    let per_crane = cranes
        .iter()
        .flat_map(|c| CRANE_ROLES.iter().map(move |r| crane_user(r, *c)));
    // Without cranes, the crane roles are site-wide users too.
    let site_wide = ROLES
        .iter()
        .filter(|r| cranes.is_empty() || !CRANE_ROLES.contains(r))
        .flat_map(|r| match *r {
            "operator" => operators.iter().map(|o| operator_user(o)).collect(),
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
        .collect::<Vec<_>>()
        .join(", ");
    let router_text = render(
        "router",
        &expand_scopes(ROUTER_TEMPLATE, &params.cranes),
        &[
            ("ROUTER_ENDPOINT", &listen),
            ("LOCAL_ENDPOINT", &local_endpoint),
            ("SITE_DIR", &site_dir),
            ("ROUTER_PASSWORD", &params.router_password),
            ("OPERATOR_USERS", &operator_users),
        ],
    )?;
    write(&dir.join("router.json5"), &router_text, 0o600)?;
    for (user, pw) in passwords {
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
    })
}

/// Draws each operator's signing key and writes it (0600, beside the
/// operator's client config) and the roster of their public halves
/// (operators.toml, readable: it holds no secret).
fn write_operator_keys(dir: &Path, operators: &[String]) -> Result<(), SiteError> {
    let mut keys = Vec::new();
    for name in operators {
        let mut seed = [0u8; 32];
        rand::rngs::OsRng.fill(&mut seed);
        let key = OperatorKey::from_seed(name, seed)
            .map_err(|_| SiteError::OperatorName(name.clone()))?;
        write(
            &dir.join(format!("{}.key", operator_user(name))),
            &key.to_toml(),
            0o600,
        )?;
        keys.push(key);
    }
    write(
        &dir.join(ROSTER_FILE),
        &OperatorRoster::of(&keys).to_toml(),
        0o644,
    )
}

/// The template with each `@EACH_SCOPE@` ... `@END_EACH_SCOPE@` block
/// written once per crane scope: `rtg/N/` with users suffixed `-N` per
/// crane, or `rtg/*/` with the roles' own users when there are no cranes.
fn expand_scopes(template: &str, cranes: &[CraneId]) -> String {
    let scopes: Vec<(String, String)> = if cranes.is_empty() {
        vec![("*".into(), String::new())]
    } else {
        cranes
            .iter()
            .map(|c| (c.to_string(), format!("-{c}")))
            .collect()
    };
    let mut out = String::with_capacity(template.len() * (scopes.len() + 1));
    let mut block: Option<Vec<&str>> = None;
    for line in template.lines() {
        match (line.trim(), block.as_mut()) {
            ("// @EACH_SCOPE@", None) => block = Some(Vec::new()),
            ("// @END_EACH_SCOPE@", Some(lines)) => {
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
    let ca_cert = ca_params()?.self_signed(ca_key).map_err(cert("CA"))?;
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
        .signed_by(&router_key, &ca_cert, ca_key)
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
    if let Some(bad) = operators.iter().enumerate().find_map(|(i, o)| {
        (!protocol::is_operator_name(o) || operators[..i].contains(o)).then_some(o)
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
    };
    let passwords: Vec<(String, String)> = users_of(&params.cranes, &params.operators)
        .into_iter()
        .map(|u| (u, password()))
        .collect();
    write_operator_keys(&dir, &params.operators)?;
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
    let mut passwords = Vec::new();
    for (number, line) in read("users.txt")?.lines().enumerate() {
        if line.is_empty() {
            continue;
        }
        // The line holds a password: the error names its number only.
        let (user, pw) = line.split_once(':').ok_or_else(|| SiteError::Params {
            path: dir.join("users.txt"),
            reason: format!("line {} is not user:password", number + 1),
        })?;
        passwords.push((user.to_owned(), pw.to_owned()));
    }
    params.cranes.push(crane);
    for user in users_of(&params.cranes, &params.operators) {
        if !passwords.iter().any(|(u, _)| *u == user) {
            passwords.push((user, password()));
        }
    }
    write_configs(&dir, &params, &passwords)
}

#[cfg(test)]
mod tests {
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
        assert!(
            router.contains(r#"key_exprs: ["rtg/42/cmd", "rtg/42/telemetry", "rtg/42/health"]"#)
        );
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
}
