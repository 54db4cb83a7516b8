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
