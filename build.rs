//! Writes `$OUT_DIR/presets.rs`, the table of presets `src/run/presets.rs` embeds: every
//! `presets/*.toml` (`src/preset_files.rs`, which the tests also call), so adding a preset is
//! adding its file.
//!
//! With the `python` feature: links the CPython pyo3 builds against (pyo3's own choice:
//! `PYO3_PYTHON`, else the active venv's, else `python` or `python3` on PATH). Adds
//! libpython's directory to the linker's rpath-link and the binaries' rpath, so `igoal`, the
//! tests and the benches find `libpython3.X.so` without `LD_LIBRARY_PATH`, and records that
//! interpreter for the crate (`IGOAL_PYTHON`, `IGOAL_PYTHON_VERSION`): `igoal setup` makes
//! the kernels' venv with it, and the bridge names it when a venv was made with another.
//! Without the feature no Python is looked for.
//!
//! Records the commit it builds for reports' provenance (`IGOAL_GIT_COMMIT`: the short hash,
//! ` (dirty)` when tracked files had changes, or `unknown` outside a git checkout), rerun
//! when git's HEAD or index changes (a commit, a checkout, an add).

#[path = "src/preset_files.rs"]
mod preset_files;

fn main() {
    println!("cargo:rerun-if-changed=presets");
    println!("cargo:rerun-if-changed=src/preset_files.rs");
    println!("cargo:rerun-if-changed=build.rs");
    let out = std::path::PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR");
    let source = preset_files::generate(&std::path::Path::new(&manifest).join("presets"))
        .unwrap_or_else(|error| panic!("{error}"));
    std::fs::write(out.join("presets.rs"), source)
        .unwrap_or_else(|error| panic!("writing {}: {error}", out.join("presets.rs").display()));

    git_commit();

    #[cfg(feature = "python")]
    {
        pyo3_build_config::add_libpython_rpath_link_args();
        let config = pyo3_build_config::get();
        let version = config.version();
        println!(
            "cargo:rustc-env=IGOAL_PYTHON_VERSION={}.{}",
            version.major, version.minor
        );
        let executable = config.executable().unwrap_or("python3");
        println!("cargo:rustc-env=IGOAL_PYTHON={executable}");
    }
}

/// `git ARGS` in the crate's folder: its trimmed stdout, or `None` (no git, not a checkout).
fn git(args: &[&str]) -> Option<String> {
    let output = std::process::Command::new("git").args(args).output().ok()?;
    let text = String::from_utf8(output.stdout).ok()?;
    output.status.success().then(|| text.trim().to_string())
}

/// Sets `IGOAL_GIT_COMMIT` (see the module docs).
fn git_commit() {
    let commit = git(&["rev-parse", "--short=12", "HEAD"]).filter(|hash| !hash.is_empty());
    let value = match commit {
        Some(hash) => {
            let dirty = git(&["status", "--porcelain", "--untracked-files=no"])
                .is_some_and(|changes| !changes.is_empty());
            format!("{hash}{}", if dirty { " (dirty)" } else { "" })
        }
        None => "unknown".into(),
    };
    println!("cargo:rustc-env=IGOAL_GIT_COMMIT={value}");
    for file in ["HEAD", "index"] {
        if let Some(path) = git(&["rev-parse", "--git-path", file]) {
            let path = std::path::Path::new(&path);
            if path.is_file() {
                println!("cargo:rerun-if-changed={}", path.display());
            }
        }
    }
}
