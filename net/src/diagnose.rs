//! Why a client found no router, as far as can be told from outside Zenoh.
//!
//! Zenoh 1.10 says "Timeout!" for every failure to open a client session:
//! nothing listening, a firewall, an untrusted certificate, a wrong
//! password, no credentials at all. Each of these needs a different fix, so
//! after a failed open each endpoint is probed the way the link would go:
//! the socket (refused, silent, not allowed), then for TLS a handshake of
//! our own against the config's CA and the router's name (rustls, as
//! Zenoh's TLS link uses), and once both succeed what is left is the login
//! (the router's audit trail then names it).

use std::io::{Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::sync::Arc;
use std::time::Duration;

use zenoh::Config;

/// How long each probe waits.
const PROBE: Duration = Duration::from_secs(2);

/// One line per connect endpoint of `config`: what was found there and
/// what most likely failed.
pub fn why_no_router(config: &Config) -> Vec<String> {
    let has_user = crate::config_string(config, "transport/auth/usrpwd/user").is_some();
    let ca = crate::config_string(config, "transport/link/tls/root_ca_certificate");
    crate::config_strings(config, "connect/endpoints")
        .into_iter()
        .map(|endpoint| {
            let finding = probe(&endpoint, ca.as_deref());
            let login = if has_user {
                "the router refused the session after the link: most likely a wrong user or password (the router's audit trail names the failed login: journalctl -u rtg-router -g unauthorized)"
            } else {
                "this config has no user and password (transport/auth/usrpwd), which the site's router requires"
            };
            match finding {
                Finding::LinkFine => format!("{endpoint}: the link is fine; {login}"),
                Finding::Broken(why) => format!("{endpoint}: {why}"),
            }
        })
        .collect()
}

enum Finding {
    /// Everything below the session works.
    LinkFine,
    /// What stops the link.
    Broken(String),
}

fn probe(endpoint: &str, ca: Option<&str>) -> Finding {
    let endpoint = endpoint.split(['#', '?']).next().unwrap_or(endpoint);
    let Some((protocol, address)) = endpoint.split_once('/') else {
        return Finding::Broken("not an endpoint (protocol/address)".into());
    };
    match protocol {
        "unixsock-stream" => probe_unix(address),
        "tcp" => match connect_tcp(address) {
            Ok(_) => Finding::Broken(
                "the port takes TCP connections, but the session failed: if the router listens with TLS there (the site's router does), the endpoint must say tls/".into(),
            ),
            Err(why) => Finding::Broken(why),
        },
        "tls" => match connect_tcp(address) {
            Ok(stream) => probe_tls(stream, address, ca),
            Err(why) => Finding::Broken(why),
        },
        other => Finding::Broken(format!("protocol {other} is not probed")),
    }
}

fn connect_tcp(address: &str) -> Result<TcpStream, String> {
    let addrs: Vec<_> = address
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve {address}: {e}"))?
        .collect();
    let mut last = format!("{address} resolves to no address");
    for addr in addrs {
        match TcpStream::connect_timeout(&addr, PROBE) {
            Ok(s) => return Ok(s),
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
                last = format!("nothing listens at {addr} (connection refused): is the router running, on this port?");
            }
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                last = format!("{addr} did not answer within {PROBE:?}: a firewall, a wrong address, or the router's machine is down");
            }
            Err(e) => last = format!("{addr}: {e}"),
        }
    }
    Err(last)
}

fn probe_unix(path: &str) -> Finding {
    match std::os::unix::net::UnixStream::connect(path) {
        Ok(_) => Finding::LinkFine,
        Err(e) => Finding::Broken(match e.kind() {
            std::io::ErrorKind::NotFound => format!(
                "no socket at {path}: the router is not running, or makes its socket elsewhere (make-site --runtime-dir)"
            ),
            std::io::ErrorKind::PermissionDenied => format!(
                "this user may not open {path} (the router's directory is its own: run as the services' user)"
            ),
            std::io::ErrorKind::ConnectionRefused => {
                format!("{path} is a socket nobody listens on: a router that is gone left it")
            }
            _ => format!("{path}: {e}"),
        }),
    }
}

fn probe_tls(mut stream: TcpStream, address: &str, ca: Option<&str>) -> Finding {
    let Some(ca) = ca else {
        return Finding::Broken(
            "this config names no root_ca_certificate for TLS (transport/link/tls)".into(),
        );
    };
    let roots = match read_roots(ca) {
        Ok(r) => r,
        Err(why) => return Finding::Broken(why),
    };
    let host = address
        .rsplit_once(':')
        .map_or(address, |(h, _)| h)
        .trim_matches(['[', ']']);
    let Ok(name) = rustls::pki_types::ServerName::try_from(host.to_owned()) else {
        return Finding::Broken(format!("{host} is not a host name or address"));
    };
    // The provider Zenoh's TLS link installs (ring), so the probe offers
    // what the link offers; rustls 0.23.48 deprecates it for lacking
    // post-quantum key exchange, which Zenoh 1.10 does not use either.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = match rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
    {
        Ok(b) => b.with_root_certificates(roots).with_no_client_auth(),
        Err(e) => return Finding::Broken(format!("TLS: {e}")),
    };
    let mut tls = match rustls::ClientConnection::new(Arc::new(config), name) {
        Ok(c) => c,
        Err(e) => return Finding::Broken(format!("TLS: {e}")),
    };
    let _ = stream.set_read_timeout(Some(PROBE));
    let _ = stream.set_write_timeout(Some(PROBE));
    while tls.is_handshaking() {
        if let Err(e) = tls.complete_io(&mut stream) {
            return Finding::Broken(tls_failure(&e, host, ca));
        }
    }
    // The router's first bytes never come: Zenoh waits for ours. Close.
    tls.send_close_notify();
    let _ = tls.complete_io(&mut stream);
    let _ = stream.flush();
    let _ = stream.read(&mut [0u8; 1]);
    Finding::LinkFine
}

fn read_roots(ca: &str) -> Result<rustls::RootCertStore, String> {
    let pem = std::fs::read(ca).map_err(|e| format!("{ca}: {e}"))?;
    let mut roots = rustls::RootCertStore::empty();
    for cert in rustls_pemfile::certs(&mut pem.as_slice()) {
        let cert = cert.map_err(|e| format!("{ca}: {e}"))?;
        roots
            .add(cert)
            .map_err(|e| format!("{ca}: not a CA certificate: {e}"))?;
    }
    if roots.is_empty() {
        return Err(format!("{ca} holds no certificate"));
    }
    Ok(roots)
}

fn tls_failure(e: &std::io::Error, host: &str, ca: &str) -> String {
    use rustls::{CertificateError, Error};
    let inner = e.get_ref().and_then(|i| i.downcast_ref::<Error>()).cloned();
    match inner {
        Some(Error::InvalidCertificate(CertificateError::UnknownIssuer))
        | Some(Error::InvalidCertificate(CertificateError::BadSignature)) => format!(
            "the router's certificate is not signed by {ca}: another site's CA, or a CA made again (copy the site's ca.crt)"
        ),
        Some(Error::InvalidCertificate(CertificateError::NotValidForName))
        | Some(Error::InvalidCertificate(CertificateError::NotValidForNameContext { .. })) => {
            format!("the router's certificate does not name {host}: connect by the name make-site --host gave it")
        }
        Some(Error::InvalidCertificate(CertificateError::Expired))
        | Some(Error::InvalidCertificate(CertificateError::ExpiredContext { .. })) => {
            "the router's certificate has expired: rtg-router renew-certificate on the router's machine".into()
        }
        Some(other) => format!("TLS handshake failed: {other}"),
        None if e.kind() == std::io::ErrorKind::WouldBlock
            || e.kind() == std::io::ErrorKind::TimedOut =>
        {
            format!("the port took the connection but said nothing within {PROBE:?}: not a TLS listener?")
        }
        None => format!("TLS handshake failed: {e} (a plain-TCP listener there?)"),
    }
}
