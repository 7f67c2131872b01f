//! What a site trusts on disk. A site's directory holds the CA, the
//! router's key and every password; a router's config decides who may
//! command a crane. Whoever can write either owns the site, so:
//! - `make-site` and `add-crane` refuse a site directory that is not the
//!   caller's or that others may write, and any existing parent that is
//!   neither the caller's nor root's, or that others may write without the
//!   sticky bit (a shared /tmp is fine as a grandparent, as it lets no one
//!   replace what is ours; a predictable path straight in it is not, as
//!   anyone may create it first);
//! - `rtg-router run` refuses a config or a user dictionary that anyone
//!   but its owner may write, or that is owned by another user than the
//!   caller or root.

use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use thiserror::Error;

/// A path the site cannot trust, and why.
#[derive(Debug, Error, PartialEq, Eq)]
#[error("{path}: {why}; nothing was written")]
pub struct Untrusted {
    /// The path.
    pub path: PathBuf,
    /// Why.
    pub why: String,
}

/// The effective user id of this process.
pub fn caller_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

const GROUP_OR_OTHER_WRITE: u32 = 0o022;
const STICKY: u32 = 0o1000;

fn untrusted(path: &Path, why: String) -> Untrusted {
    Untrusted {
        path: path.to_owned(),
        why,
    }
}

/// Checks a site directory (existing or to be made) and its existing
/// parents for `caller`.
pub fn check_site_dir(dir: &Path, caller: u32) -> Result<(), Untrusted> {
    let absolute = if dir.is_absolute() {
        dir.to_owned()
    } else {
        std::env::current_dir()
            .map_err(|e| untrusted(dir, format!("no current directory: {e}")))?
            .join(dir)
    };
    if let Ok(meta) = std::fs::symlink_metadata(&absolute) {
        if meta.file_type().is_symlink() {
            return Err(untrusted(&absolute, "is a symbolic link".into()));
        }
        if !meta.is_dir() {
            return Err(untrusted(&absolute, "is not a directory".into()));
        }
        if meta.uid() != caller {
            return Err(untrusted(
                &absolute,
                format!(
                    "is owned by uid {}, not by this user (uid {caller}): someone else made it, and could have put files in it",
                    meta.uid()
                ),
            ));
        }
        if meta.mode() & GROUP_OR_OTHER_WRITE != 0 {
            return Err(untrusted(
                &absolute,
                format!("may be written by others (mode {:o})", meta.mode() & 0o7777),
            ));
        }
    }
    for parent in absolute.ancestors().skip(1) {
        let Ok(meta) = std::fs::metadata(parent) else {
            continue;
        };
        let owner_ok = meta.uid() == caller || meta.uid() == 0;
        if !owner_ok {
            return Err(untrusted(
                parent,
                format!(
                    "a parent of the site is owned by uid {}, neither this user (uid {caller}) nor root",
                    meta.uid()
                ),
            ));
        }
        let writable = meta.mode() & GROUP_OR_OTHER_WRITE != 0;
        let sticky = meta.mode() & STICKY != 0;
        // The immediate parent may not be shared at all: anyone could
        // create the site's path there first. Higher up, a sticky shared
        // directory (/tmp) lets no one replace what is ours.
        let immediate = Some(parent) == absolute.parent();
        if writable && (immediate || !sticky) {
            return Err(untrusted(
                parent,
                format!(
                    "a parent of the site may be written by others (mode {:o}){}: make the site in a private directory (e.g. `mktemp -d`)",
                    meta.mode() & 0o7777,
                    if sticky { ", and anyone may create the site's path in it first" } else { "" }
                ),
            ));
        }
    }
    Ok(())
}

/// Checks a file the router runs from (its config, its user dictionary):
/// owned by `caller` or root, and writable by its owner only.
pub fn check_router_file(path: &Path, caller: u32) -> Result<(), Untrusted> {
    let meta = std::fs::metadata(path).map_err(|e| untrusted(path, e.to_string()))?;
    if meta.uid() != caller && meta.uid() != 0 {
        return Err(untrusted(
            path,
            format!(
                "is owned by uid {}, neither this user (uid {caller}) nor root",
                meta.uid()
            ),
        ));
    }
    if meta.mode() & GROUP_OR_OTHER_WRITE != 0 {
        return Err(untrusted(
            path,
            format!(
                "may be written by others than its owner (mode {:o}): whoever can write it decides who may command a crane",
                meta.mode() & 0o7777
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn chmod(path: &Path, mode: u32) {
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
    }

    #[test]
    fn a_site_directory_others_own_or_may_write_is_refused() {
        let tmp = tempfile::tempdir().unwrap();
        chmod(tmp.path(), 0o700);
        let me = caller_uid();
        let site = tmp.path().join("site");
        check_site_dir(&site, me).unwrap();
        std::fs::create_dir(&site).unwrap();
        chmod(&site, 0o700);
        check_site_dir(&site, me).unwrap();
        // Pre-created by someone else (here: judged for another uid).
        let e = check_site_dir(&site, me + 1).unwrap_err();
        assert!(e.why.contains("not by this user"), "{e}");
        chmod(&site, 0o777);
        let e = check_site_dir(&site, me).unwrap_err();
        assert!(e.why.contains("may be written by others"), "{e}");
        // Straight in a shared directory, even a sticky one: refused.
        chmod(&site, 0o700);
        chmod(tmp.path(), 0o1777);
        let e = check_site_dir(&site, me).unwrap_err();
        assert!(e.why.contains("anyone may create the site's path"), "{e}");
        // One level further down, under a private directory: fine.
        let private = site.join("inner");
        check_site_dir(&private, me).unwrap();
        chmod(tmp.path(), 0o700);
    }

    #[test]
    fn a_router_file_others_may_write_is_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("router.json5");
        std::fs::write(&file, "{}").unwrap();
        chmod(&file, 0o600);
        check_router_file(&file, caller_uid()).unwrap();
        chmod(&file, 0o666);
        let e = check_router_file(&file, caller_uid()).unwrap_err();
        assert!(e.why.contains("written by others"), "{e}");
        chmod(&file, 0o600);
        // Owned by another user than the caller and root: as root, the
        // file is given to nobody; otherwise judged for another uid.
        let caller = if caller_uid() == 0 {
            std::os::unix::fs::chown(&file, Some(65534), None).unwrap();
            0
        } else {
            caller_uid() + 1
        };
        let e = check_router_file(&file, caller).unwrap_err();
        assert!(e.why.contains("neither this user"), "{e}");
    }
}
