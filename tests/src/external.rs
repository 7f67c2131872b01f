//! The programs from outside cargo that some tests need: implementations we
//! did not write (python-can, python canopen, the PyPI mcap reader, npm's
//! Foxglove client, a real browser, systemd's unit checker), which are the
//! point of those tests.
//!
//! `./test.sh` (the README's test command) installs them (the Python
//! packages into the project's own venv, `.venv/`, the Debian packages
//! with apt) and runs every test, these included. Plain `cargo test` needs
//! nothing outside cargo: it lists each of these tests as ignored, with
//! what it needs. When such a test does run and its program is missing, it
//! fails naming the program and the set-up; it never passes by skipping.
//!
//! Each such test carries `#[ignore = "needs ...: ./test.sh sets it up"]`.

use std::path::PathBuf;
use std::process::Command;

/// The environment variable through which `./test.sh` names the venv's
/// interpreter.
pub const PYTHON_VAR: &str = "RTG_PYTHON";

/// The Python interpreter of the test bench: `$RTG_PYTHON` (the project's
/// venv, set by `./test.sh`), else `python3`, checked to import every one
/// of `modules`. Panics naming the missing modules and the set-up.
pub fn python(modules: &[&str]) -> PathBuf {
    let python = std::env::var_os(PYTHON_VAR)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("python3"));
    let check = format!("import {}", modules.join(", "));
    let out = Command::new(&python).args(["-c", &check]).output();
    match out {
        Ok(out) if out.status.success() => python,
        Ok(out) => panic!(
            "{} cannot import {}: {}\nRun ./test.sh, which installs tests/python/requirements.txt into .venv/ and sets {PYTHON_VAR}",
            python.display(),
            modules.join(", "),
            String::from_utf8_lossy(&out.stderr).trim()
        ),
        Err(e) => panic!(
            "cannot run {}: {e}\nRun ./test.sh, which makes the project's venv and sets {PYTHON_VAR}",
            python.display()
        ),
    }
}

/// A program on the PATH, from the named Debian package; panics naming the
/// package if it is not there.
pub fn program(name: &str, debian_package: &str) -> PathBuf {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|dir| dir.join(name))
            .find(|p| p.is_file())
    });
    found.unwrap_or_else(|| {
        panic!(
            "{name} is not on the PATH: it is in Debian's package {debian_package}, which ./test.sh installs"
        )
    })
}

/// `node` running `tests/node/<script>` with the packages of
/// tests/node/package-lock.json (./test.sh installs them with `npm ci`);
/// panics naming the set-up when node or the packages are missing.
pub fn node_script(script: &str) -> Command {
    let node = program("node", "nodejs");
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/node"));
    let lock = dir.join("node_modules/.package-lock.json");
    assert!(
        lock.is_file(),
        "{} is missing: run ./test.sh, which installs tests/node's packages (npm ci)",
        lock.display()
    );
    let mut command = Command::new(node);
    command.current_dir(&dir).arg(dir.join(script));
    command
}
