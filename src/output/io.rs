//! File reading and writing for reports; writes go through the crate's one atomic writer.

use std::fs;
use std::path::Path;
#[cfg(test)]
use std::path::PathBuf;

use super::error::ReportError;

fn io_err<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> ReportError + 'a {
    move |source| ReportError::Io {
        op,
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` to `path` atomically through [`crate::atomic_file`] (temporary file,
/// sync, rename, directory sync); an error names the path.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    crate::atomic_file::write_atomic(path, bytes).map_err(io_err("write", path))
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
