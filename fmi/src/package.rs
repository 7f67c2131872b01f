//! Packaging an FMU: a directory (modelDescription.xml, binaries/,
//! resources/) zipped into the `.fmu` file tools open.

use std::io::Write;
use std::path::Path;

use crate::FmiError;

/// The error of an FMU file at `path` that is not one.
pub(crate) fn not_an_fmu(path: &Path, reason: String) -> FmiError {
    FmiError::NotAnFmu {
        path: path.to_owned(),
        reason,
    }
}

/// The FMU file at `path` as a zip archive (an FMU is one).
pub(crate) fn open_archive(path: &Path) -> crate::Result<zip::ZipArchive<std::fs::File>> {
    let file = std::fs::File::open(path).map_err(|source| FmiError::Io {
        path: path.to_owned(),
        source,
    })?;
    zip::ZipArchive::new(file).map_err(|e| not_an_fmu(path, format!("not a zip archive ({e})")))
}

/// Zips every file under `dir` into `out` (deflated, paths relative to
/// `dir`, sorted so that the same tree gives the same archive).
pub fn zip_dir(dir: &Path, out: &Path) -> crate::Result<()> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| FmiError::Io { path, source }
    };
    let mut files = Vec::new();
    collect(dir, dir, &mut files).map_err(io(dir))?;
    files.sort();
    let file = std::fs::File::create(out).map_err(io(out))?;
    let mut zip = zip::ZipWriter::new(file);
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .unix_permissions(0o644);
    let zip_error = |e: zip::result::ZipError| FmiError::Io {
        path: out.to_owned(),
        source: std::io::Error::other(e),
    };
    for relative in files {
        let name = relative.to_string_lossy().replace('\\', "/");
        let bytes = std::fs::read(dir.join(&relative)).map_err(io(&dir.join(&relative)))?;
        zip.start_file(name, options).map_err(zip_error)?;
        zip.write_all(&bytes).map_err(io(out))?;
    }
    zip.finish().map_err(zip_error)?;
    Ok(())
}

fn collect(root: &Path, dir: &Path, files: &mut Vec<std::path::PathBuf>) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if path.is_dir() {
            collect(root, &path, files)?;
        } else {
            files.push(path.strip_prefix(root).unwrap_or(&path).to_owned());
        }
    }
    Ok(())
}
