//! The embedded Python: where the kernels' venv is and how its packages get imported.
//!
//! pyo3 links the CPython it found at build time ([`LINKED_PYTHON`]: `PYO3_PYTHON`, else the
//! active venv's, else `python` / `python3` on PATH; the kernels' pins want 3.11). An
//! embedded interpreter does not activate any venv, so [`import_module`]
//! adds the venv's `lib/pythonX.Y/site-packages` with `site.addsitedir` (which also runs
//! the `.pth` files an editable install of `igoal_kernels` relies on) before importing.
//!
//! Every failure here is an [`Error::Setup`] that names what is missing and the fix
//! (`igoal setup`), never a panic.

use std::path::{Path, PathBuf};

use pyo3::prelude::*;
use pyo3::types::PyList;

use crate::error::{Error, Result};

pub use crate::venv::{VENV_VARIABLE, repo_root, venv_path};

/// The interpreter pyo3 built this crate against (its executable, as pyo3 found it): the
/// venv must be made with it, or one of the same `major.minor` ([`LINKED_PYTHON_VERSION`]).
pub const LINKED_PYTHON: &str = env!("IGOAL_PYTHON");

/// `major.minor` of [`LINKED_PYTHON`].
pub const LINKED_PYTHON_VERSION: &str = env!("IGOAL_PYTHON_VERSION");

/// The site-packages directory of `venv` for Python `major.minor`, or a setup error saying
/// what is wrong with the venv.
pub fn site_packages(venv: &Path, major: u32, minor: u32) -> Result<PathBuf> {
    if !venv.is_dir() {
        return Err(Error::setup(format!(
            "the CLEVR-Play physics venv {} does not exist",
            venv.display()
        )));
    }
    if !venv.join("bin").join("python").exists() {
        return Err(Error::setup(format!(
            "{} is not a Python venv (it has no bin/python)",
            venv.display()
        )));
    }
    let site = venv
        .join("lib")
        .join(format!("python{major}.{minor}"))
        .join("site-packages");
    if !site.is_dir() {
        let found: Vec<String> = std::fs::read_dir(venv.join("lib"))
            .map(|entries| {
                entries
                    .filter_map(|entry| entry.ok())
                    .map(|entry| entry.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        return Err(Error::setup(format!(
            "the venv {} has no site-packages for Python {major}.{minor}, the interpreter igoal \
             runs in (built against {LINKED_PYTHON}, Python {LINKED_PYTHON_VERSION}; its lib/ \
             holds {found:?}): it was made with another Python; remove it, or rebuild igoal \
             with PYO3_PYTHON set to the venv's interpreter",
            venv.display()
        )));
    }
    Ok(site)
}

/// Puts `extra_paths` and `venv`'s site-packages on `sys.path` (once each) and imports
/// `module`. In the Python extension (built without `embed`), a `module` the host
/// interpreter imports already is used as it is where `venv` does not exist. A missing
/// package is a setup error.
pub fn import_module<'py>(
    py: Python<'py>,
    venv: &Path,
    extra_paths: &[PathBuf],
    module: &str,
) -> Result<Bound<'py, PyModule>> {
    let setup_error = |what: &str, error: PyErr| {
        Error::setup(format!(
            "{what}: {}",
            crate::physics::kernel::describe_python_error(py, &error)
        ))
    };
    // One thread at a time: `addsitedir` puts the folder on `sys.path` before it runs the
    // venv's `.pth` files (editable installs' import hooks), and Python may switch threads
    // in between, so a second seed's thread saw the folder on the path and imported the
    // kernels before their hook existed. Waiting threads detach, so the holder can take
    // Python's lock back whenever it releases it.
    static SETUP: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _setup = loop {
        match SETUP.try_lock() {
            Ok(guard) => break guard,
            Err(std::sync::TryLockError::Poisoned(poisoned)) => break poisoned.into_inner(),
            Err(std::sync::TryLockError::WouldBlock) => {
                py.detach(|| std::thread::sleep(std::time::Duration::from_micros(200)))
            }
        }
    };
    let sys = py
        .import("sys")
        .map_err(|error| setup_error("the embedded Python has no `sys`", error))?;
    let (major, minor): (u32, u32) = sys
        .getattr("version_info")
        .and_then(|info| Ok((info.get_item(0)?.extract()?, info.get_item(1)?.extract()?)))
        .map_err(|error| setup_error("could not read the embedded Python's version", error))?;
    let path = sys
        .getattr("path")
        .and_then(|path| Ok(path.cast_into::<PyList>()?))
        .map_err(|error| setup_error("sys.path is not a list", error))?;
    let on_path = |dir: &Path| -> bool {
        let text = dir.to_string_lossy();
        path.iter()
            .any(|entry| entry.extract::<String>().is_ok_and(|path| path == text))
    };
    for dir in extra_paths {
        if !on_path(dir) {
            path.insert(0, dir.to_string_lossy().as_ref())
                .map_err(|error| setup_error("could not extend sys.path", error))?;
        }
    }
    if !cfg!(feature = "embed") && !venv.exists() {
        // Loaded as an extension module (no `embed`): a host Python that has the kernels
        // already (say a GPU machine's own) needs no venv of igoal's. The embedded
        // interpreter always takes them from its venv.
        if let Ok(found) = py.import(module) {
            return Ok(found);
        }
    }
    let site = site_packages(venv, major, minor)?;
    if !on_path(&site) {
        let site_module = py
            .import("site")
            .map_err(|error| setup_error("the embedded Python has no `site` module", error))?;
        site_module
            .call_method1("addsitedir", (site.to_string_lossy().as_ref(),))
            .map_err(|error| setup_error("could not add the venv's site-packages", error))?;
    }
    py.import(module).map_err(|error| {
        setup_error(
            &format!(
                "could not import the physics kernel module `{module}` from the venv {}",
                venv.display()
            ),
            error,
        )
    })
}
