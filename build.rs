//! Links the embedded CPython (pyo3's `auto-initialize`): adds libpython's directory to the
//! linker's rpath-link and the binaries' rpath, so `igoal`, the tests and the benches find
//! `libpython3.11.so` without `LD_LIBRARY_PATH`. The interpreter is `PYO3_PYTHON`
//! (`.cargo/config.toml`).
fn main() {
    pyo3_build_config::add_libpython_rpath_link_args();
}
