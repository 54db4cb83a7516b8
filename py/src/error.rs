//! How igoal's Rust errors cross into Python: a file problem is an `OSError`, everything
//! else a user can cause (a bad env id, an out-of-range action, a malformed config or
//! snapshot) is a `ValueError`, and both carry the Rust message unchanged.

use pyo3::PyErr;
use pyo3::exceptions::{PyOSError, PyValueError};

pub fn to_py(error: igoal::Error) -> PyErr {
    match &error {
        igoal::Error::Io { .. } | igoal::Error::Nn(igoal::nn::NnError::Io { .. }) => {
            PyOSError::new_err(error.to_string())
        }
        _ => PyValueError::new_err(error.to_string()),
    }
}
