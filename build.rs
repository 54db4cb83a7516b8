//! With the `python` feature: links the CPython pyo3 builds against (pyo3's own choice:
//! `PYO3_PYTHON`, else the active venv's, else `python` or `python3` on PATH). Adds
//! libpython's directory to the linker's rpath-link and the binaries' rpath, so `igoal`, the
//! tests and the benches find `libpython3.X.so` without `LD_LIBRARY_PATH`, and records that
//! interpreter for the crate (`IGOAL_PYTHON`, `IGOAL_PYTHON_VERSION`): `igoal setup` makes
//! the kernels' venv with it, and the bridge names it when a venv was made with another.
//! Without the feature there is nothing to do (no Python is looked for).
fn main() {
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
