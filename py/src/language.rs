//! CLEVR-Play's language goals for Python: the 80 triples, their text forms and the
//! relation predicate over numpy arrays of state rows, computed by the same Rust code the
//! high-level env (`clevr-play:language`) and its hindsight relabelling use
//! (`igoal::env::language`). `python/igoal/language.py` wraps these.

use std::borrow::Cow;

use igoal::env::clevr_play::STATE_LEN;
use igoal::env::language::{self, NUM_TRIPLES, Triple, TripleMask};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::error::to_py;
use crate::policy::contiguous;

/// The 80 triples in index order, each as `(compact, text)`: `("red left-of blue", "is
/// there a red sphere left of the blue sphere?")`.
#[pyfunction]
pub fn language_triples() -> Vec<(String, String)> {
    Triple::ALL
        .into_iter()
        .map(|triple| (triple.to_string(), triple.text()))
        .collect()
}

/// The index of a triple written in its compact form, as its question, or as an index.
#[pyfunction]
pub fn language_parse(text: &str) -> PyResult<usize> {
    text.parse::<Triple>().map(Triple::index).map_err(to_py)
}

/// `states` (`[rows, 24]` float32 CLEVR-Play state rows) as a flat slice, borrowed when it
/// is contiguous; a clear error for any other shape.
fn state_rows<'a>(states: &'a PyReadonlyArray2<'_, f32>, what: &str) -> PyResult<Cow<'a, [f32]>> {
    let [rows, columns] = [states.shape()[0], states.shape()[1]];
    if columns != STATE_LEN {
        return Err(PyValueError::new_err(format!(
            "{what}: CLEVR-Play state rows have {STATE_LEN} columns (player x, y, the five \
             spheres' x, y, then the 12 velocities), got an array of shape ({rows}, {columns})"
        )));
    }
    Ok(contiguous(states))
}

/// The masks as a `[rows, 80]` bool array: column `i` is triple `i`.
fn mask_array<'py>(py: Python<'py>, masks: &[TripleMask]) -> PyResult<Bound<'py, PyAny>> {
    let mut cells = Vec::with_capacity(masks.len() * NUM_TRIPLES);
    for mask in masks {
        cells.extend((0..NUM_TRIPLES).map(|index| mask.0 >> index & 1 == 1));
    }
    Ok(PyArray1::from_vec(py, cells)
        .reshape([masks.len(), NUM_TRIPLES])?
        .into_any())
}

/// Which triples hold in each state row: `[rows, 80]` bool.
#[pyfunction]
pub fn language_holds<'py>(
    py: Python<'py>,
    states: PyReadonlyArray2<'py, f32>,
) -> PyResult<Bound<'py, PyAny>> {
    let rows = states.shape()[0];
    let states = state_rows(&states, "states")?;
    let mut masks = vec![TripleMask::EMPTY; rows];
    py.detach(|| language::masks(&states, &mut masks));
    mask_array(py, &masks)
}

/// Which triples each transition made true (hold in `after`, not in `before`): `[rows, 80]`
/// bool, the achieved goals of hindsight instruction relabelling.
#[pyfunction]
pub fn language_became_true<'py>(
    py: Python<'py>,
    before: PyReadonlyArray2<'py, f32>,
    after: PyReadonlyArray2<'py, f32>,
) -> PyResult<Bound<'py, PyAny>> {
    let rows = before.shape()[0];
    if after.shape()[0] != rows {
        return Err(PyValueError::new_err(format!(
            "before has {rows} state rows but after has {}: pass the states a step started \
             from and those it ended in, row for row",
            after.shape()[0]
        )));
    }
    let (before, after) = (state_rows(&before, "before")?, state_rows(&after, "after")?);
    let mut masks = vec![TripleMask::EMPTY; rows];
    py.detach(|| language::became_true(&before, &after, &mut masks));
    mask_array(py, &masks)
}
