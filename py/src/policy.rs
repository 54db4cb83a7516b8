//! `Policy`: a Q-network snapshot loaded from a safetensors file, acting greedily on
//! batches of observations.
//!
//! It reads compact rows (`uint8`, as the vector env returns without an encoding; they are
//! encoded with the snapshot's env codec and encoding) or encoded network inputs
//! (`float32`, `[rows, observation + goal]`).

use std::borrow::Cow;
use std::path::PathBuf;

use igoal::algo::FrozenPolicy;
use igoal::algo::policy::{PolicyMeta, load_policy as load_snapshot};
use igoal::config_enum::ConfigName;
use igoal::env::registry::{self, AnyEnv, EnvOptions};
use igoal::env::{BatchEnv, Encoding, RowCodec};
use igoal::nn::{Mlp, argmax_rows};
use numpy::prelude::*;
use numpy::{PyArray1, PyArray2, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// A frozen greedy policy.
#[pyclass(module = "igoal._native", name = "Policy", frozen)]
pub struct Policy {
    network: Mlp,
    meta: PolicyMeta,
    path: PathBuf,
    encoding: Encoding,
    /// The snapshot's env codec, to encode compact rows.
    codec: Box<dyn RowCodec<u8>>,
}

impl Policy {
    fn width(&self) -> usize {
        self.network.input_size()
    }

    fn forward(&self, py: Python<'_>, inputs: &[f32], rows: usize) -> Vec<f32> {
        py.detach(|| self.network.predict(inputs, rows))
    }

    /// Encoded inputs for compact `(states, goals)` rows.
    fn encode(&self, states: &[u8], goals: &[u8], state_len: usize) -> PyResult<Vec<f32>> {
        let codec = &self.codec;
        if codec.state_len() != state_len {
            return Err(PyValueError::new_err(format!(
                "observation rows have {state_len} elements; this {} snapshot reads rows of {} \
                 (or encoded float32 inputs of width {})",
                self.meta.env_id,
                codec.state_len(),
                self.width()
            )));
        }
        let rows = states.len() / state_len;
        let mut inputs = vec![0f32; rows * self.width()];
        if goals.len() != rows * codec.goal_len() {
            return Err(PyValueError::new_err(format!(
                "desired_goal must have {} columns and as many rows as observation",
                codec.goal_len()
            )));
        }
        codec.encode(states, goals, self.encoding, &mut inputs);
        Ok(inputs)
    }

    fn inputs_from(
        &self,
        observation: &Bound<'_, PyAny>,
        desired_goal: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<(Vec<f32>, usize)> {
        // An observation dict as the vector env returns it.
        if let (Ok(dict), None) = (observation.cast::<PyDict>(), desired_goal) {
            let item = |key: &str| {
                dict.get_item(key)?.ok_or_else(|| {
                    PyValueError::new_err(format!("the observation dict has no `{key}`"))
                })
            };
            return self.inputs_from(&item("observation")?, Some(&item("desired_goal")?));
        }
        // Encoded observation and goal rows: the network input is their concatenation.
        if let (Ok(states), Some(goal)) = (
            observation.extract::<PyReadonlyArray2<'_, f32>>(),
            desired_goal,
        ) {
            let goals: PyReadonlyArray2<'_, f32> = goal.extract()?;
            let (rows, observation_width) = (states.shape()[0], states.shape()[1]);
            if goals.shape()[0] != rows || observation_width + goals.shape()[1] != self.width() {
                return Err(PyValueError::new_err(format!(
                    "encoded observation {:?} and desired_goal {:?} must have as many rows and \
                     {} columns together",
                    states.shape(),
                    goals.shape(),
                    self.width()
                )));
            }
            let (states, goals) = (states.as_array(), goals.as_array());
            let mut inputs = Vec::with_capacity(rows * self.width());
            for (state, goal) in states.outer_iter().zip(goals.outer_iter()) {
                inputs.extend(state.iter().chain(goal.iter()));
            }
            return Ok((inputs, rows));
        }
        match desired_goal {
            Some(goal) => {
                let states: PyReadonlyArray2<'_, u8> = observation.extract()?;
                let goals: PyReadonlyArray2<'_, u8> = goal.extract()?;
                let state_len = states.shape()[1];
                let rows = states.shape()[0];
                if goals.shape()[0] != rows {
                    return Err(PyValueError::new_err(
                        "observation and desired_goal must have as many rows",
                    ));
                }
                let inputs = self.encode(&contiguous(&states), &contiguous(&goals), state_len)?;
                Ok((inputs, rows))
            }
            None => {
                let inputs: PyReadonlyArray2<'_, f32> = observation.extract()?;
                let [rows, width] = [inputs.shape()[0], inputs.shape()[1]];
                if width != self.width() {
                    return Err(PyValueError::new_err(format!(
                        "network inputs have {width} columns; this snapshot reads {}",
                        self.width()
                    )));
                }
                Ok((contiguous(&inputs).into_owned(), rows))
            }
        }
    }
}

/// The elements of a 2-D array in row-major order, borrowed when it is contiguous (any numpy
/// view works, the vector env's strided `achieved_goal` included).
pub(crate) fn contiguous<'a, T: numpy::Element + Copy>(
    array: &'a PyReadonlyArray2<'_, T>,
) -> Cow<'a, [T]> {
    match array.as_slice() {
        Ok(slice) => Cow::Borrowed(slice),
        Err(_) => Cow::Owned(array.as_array().iter().copied().collect()),
    }
}

#[pymethods]
impl Policy {
    /// Q-values, `[rows, actions]` float32. Give an observation dict as the vector env
    /// returns it, `observation` and `desired_goal` rows (compact uint8 or encoded float32,
    /// 2-D), or one float32 array of encoded `[observation | goal]` rows.
    #[pyo3(signature = (observation, desired_goal=None))]
    fn q_values<'py>(
        &self,
        py: Python<'py>,
        observation: &Bound<'py, PyAny>,
        desired_goal: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let (inputs, rows) = self.inputs_from(observation, desired_goal)?;
        let q = self.forward(py, &inputs, rows);
        PyArray1::from_vec(py, q).reshape([rows, self.network.output_size()])
    }

    /// Greedy actions (int64, one per row; ties go to the lowest action), for the same
    /// inputs as `q_values`.
    #[pyo3(signature = (observation, desired_goal=None))]
    fn act<'py>(
        &self,
        py: Python<'py>,
        observation: &Bound<'py, PyAny>,
        desired_goal: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let (inputs, rows) = self.inputs_from(observation, desired_goal)?;
        let q = self.forward(py, &inputs, rows);
        let mut actions = vec![0u32; rows];
        argmax_rows(&q, self.network.output_size(), &mut actions);
        Ok(PyArray1::from_vec(
            py,
            actions.into_iter().map(i64::from).collect(),
        ))
    }

    /// Snapshot metadata: env id, the training env's adversary, encoding, layer sizes, algo,
    /// training step, seed, config hash, parent run folder (None if not written by a run),
    /// path.
    #[getter]
    fn metadata<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let meta = PyDict::new(py);
        let typed = &self.meta;
        meta.set_item("env_id", &typed.env_id)?;
        meta.set_item("adversary", &typed.adversary)?;
        meta.set_item("encoding", typed.encoding.name())?;
        meta.set_item("layer_sizes", self.network.layer_sizes().to_vec())?;
        meta.set_item("algo", typed.algo.name())?;
        meta.set_item("training_step", typed.training_step)?;
        meta.set_item("seed", typed.seed)?;
        meta.set_item("config_hash", &typed.config_hash)?;
        meta.set_item("parent_run", typed.parent_run.clone())?;
        meta.set_item("path", self.path.clone())?;
        Ok(meta)
    }

    #[getter]
    fn num_actions(&self) -> usize {
        self.network.output_size()
    }

    #[getter]
    fn input_size(&self) -> usize {
        self.width()
    }

    fn __repr__(&self) -> String {
        format!(
            "Policy({:?}, env={}, layers={:?}, step={})",
            self.path.display().to_string(),
            self.meta.env_id,
            self.network.layer_sizes(),
            self.meta.training_step
        )
    }
}

/// Loads a snapshot written by `igoal.train(..., out=...)` (or the CLI).
#[pyfunction]
pub fn load_policy(py: Python<'_>, path: PathBuf) -> PyResult<Policy> {
    let (network, meta) = py
        .detach(|| load_snapshot(&path))
        .map_err(crate::error::to_py)?;
    let env = registry::parse(&meta.env_id)
        .and_then(|id| registry::make(&id, 1, &EnvOptions::default()))
        .map_err(crate::error::to_py)?;
    if matches!(env, AnyEnv::ClevrPlay(_)) {
        return Err(crate::clevr_play_not_offered());
    }
    // The rows the network reads must be the env's rows today (a DigitFlip snapshot from
    // before the rows carried the adversary cursor does not fit, and is refused here).
    FrozenPolicy::freeze(&network, meta.encoding, path.display().to_string())
        .check_fits(env.spec())
        .map_err(crate::error::to_py)?;
    Ok(Policy {
        encoding: meta.encoding,
        codec: discrete!(&env, env => Box::new(env.codec().clone())),
        network,
        meta,
        path,
    })
}
