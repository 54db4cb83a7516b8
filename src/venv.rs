//! Where igoal's Python venv is: the kernels' (`kernels/setup_venv.sh`) and the Python
//! package's (`py/setup_venv.sh`) are the same `.venv`. In every build, also one without
//! the `python` feature, which still runs `igoal sweep --ray` in that venv's Python.

use std::path::{Path, PathBuf};

/// The environment variable that overrides the venv location.
pub const VENV_VARIABLE: &str = "IGOAL_VENV";

/// The repository root this crate was built from: `kernels/` and the default `.venv` live
/// there.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The venv to use: `explicit` if given, else `$IGOAL_VENV`, else `<repo>/.venv`.
pub fn venv_path(explicit: Option<&Path>) -> PathBuf {
    if let Some(path) = explicit {
        return path.to_path_buf();
    }
    match std::env::var_os(VENV_VARIABLE) {
        Some(path) if !path.is_empty() => PathBuf::from(path),
        _ => repo_root().join(".venv"),
    }
}
