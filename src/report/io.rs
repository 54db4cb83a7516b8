//! Crash-safe file writing: temp file in the target directory, then rename.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::error::ReportError;

fn io_err<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> ReportError + 'a {
    move |source| ReportError::Io {
        op,
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` to `path` atomically: the data go to a temporary file
/// `.<name>.tmp-<pid>-<n>` in the same directory, are flushed and synced, and the
/// temporary file is renamed over `path`. On any error the temporary file is removed and
/// an existing file at `path` is left untouched. Missing parent directories are created.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);

    let name = path.file_name().ok_or_else(|| ReportError::Io {
        op: "write",
        path: path.to_path_buf(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidInput, "path has no file name"),
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    fs::create_dir_all(&dir).map_err(io_err("create directory", &dir))?;
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        n
    ));
    let result = (|| {
        let mut f = fs::File::create(&tmp).map_err(io_err("create", &tmp))?;
        f.write_all(bytes).map_err(io_err("write", &tmp))?;
        f.sync_all().map_err(io_err("sync", &tmp))?;
        drop(f);
        fs::rename(&tmp, path).map_err(io_err("rename", path))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Reads a whole file as UTF-8, mapping errors to [`ReportError::Io`].
pub(super) fn read_to_string(path: &Path) -> Result<String, ReportError> {
    fs::read_to_string(path).map_err(io_err("read", path))
}

#[cfg(test)]
pub(super) fn test_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("igoal-report-test-{}-{}", std::process::id(), name));
    let _ = fs::remove_dir_all(&d);
    fs::create_dir_all(&d).unwrap();
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let d = test_dir("atomic");
        let p = d.join("sub").join("a.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(fs::read_to_string(&p).unwrap(), "two");
        let names: Vec<_> = fs::read_dir(p.parent().unwrap()).unwrap().collect();
        assert_eq!(names.len(), 1, "temp file left behind");
    }

    #[test]
    fn atomic_write_error_names_path_and_keeps_old_file() {
        let d = test_dir("atomic-err");
        // The target is an existing directory: rename must fail, old content stays.
        let target = d.join("isdir");
        fs::create_dir_all(target.join("x")).unwrap();
        let err = write_atomic(&target, b"data").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("isdir"), "{msg}");
        assert!(target.join("x").is_dir());
        assert_eq!(
            fs::read_dir(&d).unwrap().count(),
            1,
            "temp file left behind"
        );
    }
}
