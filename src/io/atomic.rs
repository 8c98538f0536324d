//! Atomic file writes: temp file in the same directory, fsync, rename over the
//! target. A reader (or a run killed mid-write) sees the old file or the new one,
//! never a partial one.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::{Error, Result};

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes whatever `fill` writes to `path`, atomically.
pub fn write_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    let io = |path: &Path| {
        let path: PathBuf = path.to_path_buf();
        move |source| Error::Io { path, source }
    };
    let file_name = path
        .file_name()
        .ok_or_else(|| Error::Invalid(format!("output path {}: no file name", path.display())))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    // Unique per process and call so concurrent writers never share a temp file.
    let tmp = dir.join(format!(
        ".{}.{}.{}.tmp",
        file_name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    // Errors name `path`, the file the caller asked for, never the hidden temp file.
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .map_err(io(path))?;
    let result = (|| {
        let mut w = std::io::BufWriter::new(file);
        fill(&mut w).map_err(io(path))?;
        let file = w.into_inner().map_err(|e| io(path)(e.into_error()))?;
        file.sync_all().map_err(io(path))?;
        drop(file);
        std::fs::rename(&tmp, path).map_err(io(path))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result?;
    // Persist the rename. Best effort: not every platform can fsync a directory.
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Writes `bytes` to `path`, atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_with(path, |w| w.write_all(bytes))
}

/// `dir` exists, is a directory and takes new files (a probe file is created and
/// removed: permission bits alone miss read-only mounts and root's exemptions).
pub fn check_writable_dir(dir: &Path) -> Result<()> {
    if !dir.is_dir() {
        return Err(Error::Invalid(format!(
            "{}: no such directory",
            dir.display()
        )));
    }
    let probe = dir.join(format!(
        ".mechknow-probe.{}.{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    match std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
    {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => Err(Error::Invalid(format!(
            "{}: cannot write into this directory ({e})",
            dir.display()
        ))),
    }
}

/// An output file can be written at `path`: its directory exists and is writable
/// and `path` is not a directory. Commands check every output with this before
/// their work, so a typo in the last output does not waste the run.
pub fn check_output_file(path: &Path) -> Result<()> {
    if path.is_dir() {
        return Err(Error::Invalid(format!(
            "output {}: is a directory, expected a file name",
            path.display()
        )));
    }
    if path.file_name().is_none() {
        return Err(Error::Invalid(format!(
            "output {}: no file name",
            path.display()
        )));
    }
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Err(Error::Invalid(format!(
            "output {}: directory {} does not exist (create it first)",
            path.display(),
            dir.display()
        )));
    }
    check_writable_dir(dir).map_err(|e| Error::Invalid(format!("output {}: {e}", path.display())))
}

/// An output directory: created when missing (with its parents), then checked
/// writable.
pub fn check_output_dir(dir: &Path) -> Result<()> {
    if dir.exists() && !dir.is_dir() {
        return Err(Error::Invalid(format!(
            "output directory {}: exists and is not a directory",
            dir.display()
        )));
    }
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    check_writable_dir(dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_whole_file_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.bin");
        write_bytes(&path, b"first").unwrap();
        write_bytes(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        let failed = write_with(&path, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("interrupted"))
        });
        assert!(failed.is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"second", "old file kept");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "temp file removed");
        assert!(write_bytes(&dir.path().join("missing/x"), b"x").is_err());
    }

    #[test]
    fn errors_name_the_callers_path_not_the_temp_file() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("missing").join("x.json");
        let e = write_bytes(&target, b"x").unwrap_err().to_string();
        // The temp file would be ".x.json.PID.N.tmp" (the temp dir's own name has ".tmp").
        assert!(
            e.contains("missing/x.json:") && !e.contains(".x.json."),
            "{e}"
        );
        let e = write_with(&dir.path().join("y.json"), |_| {
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("y.json: disk full") && !e.contains(".y.json."),
            "{e}"
        );
    }

    #[test]
    fn output_checks_catch_missing_dirs_and_directories() {
        let dir = tempfile::tempdir().unwrap();
        assert!(check_output_file(&dir.path().join("ok.png")).is_ok());
        let e = check_output_file(&dir.path().join("nope/x.png"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope") && e.contains("does not exist"), "{e}");
        let e = check_output_file(dir.path()).unwrap_err().to_string();
        assert!(e.contains("is a directory"), "{e}");
        let file = dir.path().join("f");
        std::fs::write(&file, b"").unwrap();
        assert!(check_output_dir(&file).is_err());
        assert!(check_output_dir(&dir.path().join("a/b")).is_ok());
        // The probes leave nothing behind.
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 2);
    }
}
