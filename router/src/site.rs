//! `rtg-router make-site`: a site's certificates, credentials and Zenoh
//! configs, made where they will be used. Nothing here is ever committed:
//! tests make a throw-away site at test time, a crane engineer makes the
//! real one on the crane's IPC.
//!
//! The site directory (mode 0700):
//! - `ca.crt`, `ca.key`: the site's certificate authority;
//! - `router.crt`, `router.key`: the router's TLS identity, naming `host`;
//! - `users.txt`: the router's user dictionary, one `user:password` per
//!   role (0600);
//! - `router.json5` and one client config per role (`gateway.json5`,
//!   `controller.json5`, `operator.json5`, `monitor.json5`, each 0600 since
//!   it holds its password), rendered from deploy/zenoh/.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use rand::Rng;
use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, KeyPair, KeyUsagePurpose};
use thiserror::Error;

/// The router's template (deploy/zenoh/router.json5).
pub const ROUTER_TEMPLATE: &str = include_str!("../../deploy/zenoh/router.json5");
/// Every role's client template (deploy/zenoh/client.json5).
pub const CLIENT_TEMPLATE: &str = include_str!("../../deploy/zenoh/client.json5");

/// The roles the router's access control knows, each a user of its own.
pub const ROLES: [&str; 4] = ["gateway", "controller", "operator", "monitor"];

/// The roles that run on the crane's IPC beside the router, and reach it
/// by its Unix socket; the others come over TLS.
pub const LOCAL_ROLES: [&str; 2] = ["gateway", "controller"];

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
    /// The site exists already.
    #[error("{0} already holds a site (its router.json5 exists): pass --force to replace it")]
    Exists(PathBuf),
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
    /// the site's directory.
    pub local_endpoint: String,
}

impl Site {
    /// The router's config.
    pub fn router_config(&self) -> PathBuf {
        self.dir.join("router.json5")
    }

    /// A role's client config.
    pub fn client_config(&self, role: &str) -> PathBuf {
        self.dir.join(format!("{role}.json5"))
    }
}

fn write(path: &Path, text: &str, mode: u32) -> Result<(), SiteError> {
    use std::os::unix::fs::OpenOptionsExt;
    let io = |source| SiteError::Io {
        path: path.to_owned(),
        source,
    };
    let _ = fs::remove_file(path);
    let mut f = fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .map_err(io)?;
    f.write_all(text.as_bytes()).map_err(io)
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
    // Comments may mention "@...@" fields; only string values must be filled.
    if let Some(at) = out.find("\"@") {
        let field = out[at + 1..].split('"').next().unwrap_or("").to_owned();
        return Err(SiteError::Unfilled { template, field });
    }
    Ok(out)
}

/// Makes a site.
pub fn make_site(spec: &SiteSpec) -> Result<Site, SiteError> {
    use std::os::unix::fs::DirBuilderExt;
    let io = |source| SiteError::Io {
        path: spec.dir.clone(),
        source,
    };
    if spec.dir.join("router.json5").exists() && !spec.force {
        return Err(SiteError::Exists(spec.dir.clone()));
    }
    fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(&spec.dir)
        .map_err(io)?;
    let dir = spec.dir.canonicalize().map_err(io)?;
    let cert = |what| move |source| SiteError::Certificate { what, source };

    let ca_key = KeyPair::generate().map_err(cert("CA key"))?;
    let mut ca = CertificateParams::new(Vec::<String>::new()).map_err(cert("CA"))?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name
        .push(DnType::CommonName, "RTG anti-twist site CA");
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_cert = ca.self_signed(&ca_key).map_err(cert("CA"))?;

    let router_key = KeyPair::generate().map_err(cert("router key"))?;
    let mut router =
        CertificateParams::new(vec![spec.host.clone()]).map_err(cert("router certificate"))?;
    router
        .distinguished_name
        .push(DnType::CommonName, "rtg-router");
    let router_cert = router
        .signed_by(&router_key, &ca_cert, &ca_key)
        .map_err(cert("router certificate"))?;

    write(&dir.join("ca.crt"), &ca_cert.pem(), 0o644)?;
    write(&dir.join("ca.key"), &ca_key.serialize_pem(), 0o600)?;
    write(&dir.join("router.crt"), &router_cert.pem(), 0o644)?;
    write(&dir.join("router.key"), &router_key.serialize_pem(), 0o600)?;

    let site_dir = dir.display().to_string();
    let endpoint = format!("tls/{}:{}", spec.host, spec.port);
    let listen = format!("tls/{}:{}", spec.listen_address, spec.port);
    let local_endpoint = format!("unixsock-stream/{site_dir}/router.sock");
    let passwords: Vec<(&str, String)> = ROLES.iter().map(|r| (*r, password())).collect();
    let users: String = passwords
        .iter()
        .map(|(user, pw)| format!("{user}:{pw}\n"))
        .collect();
    write(&dir.join("users.txt"), &users, 0o600)?;
    let router_password = password();
    let router_text = render(
        "router",
        ROUTER_TEMPLATE,
        &[
            ("ROUTER_ENDPOINT", &listen),
            ("LOCAL_ENDPOINT", &local_endpoint),
            ("SITE_DIR", &site_dir),
            ("ROUTER_PASSWORD", &router_password),
        ],
    )?;
    write(&dir.join("router.json5"), &router_text, 0o600)?;
    for (user, pw) in &passwords {
        let reach = if LOCAL_ROLES.contains(user) {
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
    Ok(Site {
        dir,
        endpoint,
        local_endpoint,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_site_has_every_file_its_configs_load_and_no_field_is_left() {
        let tmp = tempfile::tempdir().unwrap();
        let spec = SiteSpec {
            dir: tmp.path().join("site"),
            host: "127.0.0.1".into(),
            port: 7447,
            listen_address: "127.0.0.1".into(),
            force: false,
        };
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
        assert!(matches!(make_site(&spec), Err(SiteError::Exists(_))));
        make_site(&SiteSpec {
            force: true,
            ..spec
        })
        .unwrap();
    }
}
