//! The shipped scenarios and crane CAN files, built into the binaries, so
//! that `rtg-demo`, `rtg-experiment`, `rtg-sweep` and `rtg-robustness` run
//! from any directory and once installed: `--scenario paper-digital` names
//! a preset, `--scenario my.toml` a file.
//!
//! A value that names an existing file is that file (a user's own copy of
//! a preset wins over the built-in one); otherwise it must be a preset's
//! name. The services the harness starts take files, so a preset is
//! written into the run's private directory first ([`Source::to_file`]).

use std::path::{Path, PathBuf};

use thiserror::Error;

/// A built-in document: its name and text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Preset {
    /// The name users type (the shipped file's stem).
    pub name: &'static str,
    /// The shipped file's folder in the repository (`scenarios`,
    /// `deploy/can`).
    pub dir: &'static str,
    /// The shipped file's text.
    pub text: &'static str,
}

macro_rules! preset {
    ($dir:literal, $name:literal) => {
        Preset {
            name: $name,
            dir: $dir,
            text: include_str!(concat!("../../", $dir, "/", $name, ".toml")),
        }
    };
}

/// The scenarios of `scenarios/`.
pub const SCENARIOS: &[Preset] = &[
    preset!("scenarios", "paper-digital"),
    preset!("scenarios", "paper-digital-10deg"),
    preset!("scenarios", "paper-physical"),
    preset!("scenarios", "ci-short"),
    preset!("scenarios", "lab-rig"),
];

/// The crane CAN files of `deploy/can/`.
pub const CAN_FILES: &[Preset] = &[
    preset!("deploy/can", "full-size"),
    preset!("deploy/can", "lab-rig"),
];

/// Which kind of document a value names, for messages and help.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A scenario (`--scenario`).
    Scenario,
    /// A crane CAN file (`--hil`).
    CanFile,
}

impl Kind {
    fn presets(self) -> &'static [Preset] {
        match self {
            Kind::Scenario => SCENARIOS,
            Kind::CanFile => CAN_FILES,
        }
    }

    fn noun(self) -> &'static str {
        match self {
            Kind::Scenario => "scenario",
            Kind::CanFile => "crane CAN",
        }
    }

    /// The presets' names, comma separated.
    pub fn names(self) -> String {
        self.presets()
            .iter()
            .map(|p| p.name)
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The help line of an argument that takes this kind.
    pub fn help(self) -> String {
        format!(
            "A {} file (TOML), or a built-in preset by name: {}",
            self.noun(),
            self.names()
        )
    }
}

/// A value that is neither a file nor a preset.
#[derive(Debug, Error)]
#[error("{value:?} is neither a {noun} file nor a preset (the presets: {names})")]
pub struct UnknownSource {
    value: String,
    noun: &'static str,
    names: String,
}

/// Where a document comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    /// A built-in preset.
    Preset(Preset),
    /// A file the user named.
    File(PathBuf),
}

impl Source {
    /// Resolves a command-line value: an existing file, else a preset name.
    pub fn resolve(kind: Kind, value: &str) -> Result<Self, UnknownSource> {
        let path = Path::new(value);
        if path.is_file() {
            return Ok(Source::File(path.to_owned()));
        }
        kind.presets()
            .iter()
            .find(|p| p.name == value)
            .map(|p| Source::Preset(*p))
            .ok_or_else(|| UnknownSource {
                value: value.to_owned(),
                noun: kind.noun(),
                names: kind.names(),
            })
    }

    /// The name a run is known by: the preset's, or the file's stem.
    pub fn name(&self) -> String {
        match self {
            Source::Preset(p) => p.name.to_owned(),
            Source::File(path) => path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
        }
    }

    /// The document's text.
    pub fn text(&self) -> std::io::Result<String> {
        match self {
            Source::Preset(p) => Ok(p.text.to_owned()),
            Source::File(path) => std::fs::read_to_string(path),
        }
    }

    /// A file holding the document, for a service the harness starts: a
    /// file as its absolute path, a preset written under `dir` where the
    /// repository has it (`scenarios/lab-rig.toml`, `deploy/can/lab-rig.toml`:
    /// a scenario and a CAN file may share a name).
    pub fn to_file(&self, dir: &Path) -> std::io::Result<PathBuf> {
        match self {
            Source::File(path) => std::fs::canonicalize(path),
            Source::Preset(p) => {
                let dir = dir.join(p.dir);
                std::fs::create_dir_all(&dir)?;
                let path = dir.join(format!("{}.toml", p.name));
                std::fs::write(&path, p.text)?;
                std::fs::canonicalize(path)
            }
        }
    }
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Source::Preset(p) => write!(f, "preset {}", p.name),
            Source::File(path) => write!(f, "{}", path.display()),
        }
    }
}

/// Puts the preset lists into the help of the arguments that take them
/// (`scenario` and `hil`, where a command has them), so `--help` lists
/// what is built in without a list to keep in step by hand.
pub fn describe_in(mut command: clap::Command) -> clap::Command {
    for (id, kind) in [("scenario", Kind::Scenario), ("hil", Kind::CanFile)] {
        if command.get_arguments().any(|a| a.get_id() == id) {
            command = command.mut_arg(id, |a| a.help(kind.help()));
        }
    }
    command
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shipped_file_is_a_preset() {
        for (dir, kind) in [("scenarios", Kind::Scenario), ("deploy/can", Kind::CanFile)] {
            let shipped = std::fs::read_dir(format!("{}/../{dir}", env!("CARGO_MANIFEST_DIR")))
                .unwrap()
                .filter_map(|e| {
                    let path = e.unwrap().path();
                    (path.extension()? == "toml")
                        .then(|| path.file_stem().unwrap().to_string_lossy().into_owned())
                })
                .collect::<Vec<_>>();
            for name in &shipped {
                assert!(
                    matches!(Source::resolve(kind, name), Ok(Source::Preset(_))),
                    "{dir}/{name}.toml is not built in"
                );
            }
            assert_eq!(shipped.len(), kind.presets().len(), "{dir}");
        }
    }

    #[test]
    fn an_unknown_name_lists_the_presets() {
        let e = Source::resolve(Kind::Scenario, "paper-digitl").unwrap_err();
        let text = e.to_string();
        assert!(text.contains("\"paper-digitl\" is neither a scenario file nor a preset"));
        assert!(
            text.contains("paper-digital, paper-digital-10deg"),
            "{text}"
        );
    }

    #[test]
    fn a_file_wins_over_a_preset_and_a_preset_is_written_for_a_service() {
        let dir = tempfile::tempdir().unwrap();
        let own = dir.path().join("mine.toml");
        std::fs::write(&own, "x = 1").unwrap();
        let source = Source::resolve(Kind::Scenario, own.to_str().unwrap()).unwrap();
        assert_eq!(source.name(), "mine");
        assert_eq!(source.text().unwrap(), "x = 1");
        let preset = Source::resolve(Kind::CanFile, "lab-rig").unwrap();
        let written = preset.to_file(dir.path()).unwrap();
        assert_eq!(
            std::fs::read_to_string(&written).unwrap(),
            preset.text().unwrap()
        );
        let scenario = Source::resolve(Kind::Scenario, "lab-rig").unwrap();
        assert_ne!(scenario.to_file(dir.path()).unwrap(), written);
    }
}
