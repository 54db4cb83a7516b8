//! `VecEnvCore`: one Rust batch env plus the output buffers that Python sees as numpy views.
//!
//! Every output array (observations, goals, rewards, terminated, truncated, final
//! observations, the done mask) is created once, by [`VecEnvCore::views`], as a read-only
//! numpy array whose memory is a buffer owned by this object and whose `base` is this
//! object, so the buffer lives as long as any view does. `step` and `reset` overwrite the
//! buffers in place: no array is allocated per step, and a view read after the next step
//! shows the next step's values (as EnvPool's outputs do). The Python wrapper offers
//! `copy=True` for callers that keep observations.
//!
//! Invariant: no buffer a view points into is ever reallocated or freed before this object
//! is; `close` only marks the env closed. Rewards, terminated, truncated and final states
//! are the env's own columns; their addresses are checked after every step.

use std::sync::Mutex;

use crate::clevr_play_not_offered;
use igoal::algo::policy::install_adversary;
use igoal::config_enum::ConfigName;
use igoal::env::registry::{self, AnyEnv, EnvKind, EnvOptions};
use igoal::env::{Adversary, AntiGoal, BatchEnv, EncodedLen, Encoding, EnvSpec, RowCodec};
use numpy::ndarray::{ArrayView1, ArrayView2, ShapeBuilder};
use numpy::prelude::*;
use numpy::{Element, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::error::to_py;

/// The buffers behind the views, and the env that fills them.
struct Core {
    env: AnyEnv,
    closed: bool,
    actions: Vec<u32>,
    /// Compact rows: current states, desired goals, achieved goals.
    states: Vec<u8>,
    goals: Vec<u8>,
    achieved: Vec<u8>,
    /// Compact rows of the episodes that ended at the last step (rows of other envs are
    /// stale). Final states are the env's own column.
    final_goals: Vec<u8>,
    final_achieved: Vec<u8>,
    /// `terminated | truncated` of the last step.
    done: Vec<bool>,
    /// Encoded `[observation | goal]` rows when an encoding was asked for: the current
    /// observation with the desired goal, with the achieved goal, and the same for the final
    /// observations.
    inputs: Vec<f32>,
    achieved_inputs: Vec<f32>,
    final_inputs: Vec<f32>,
    final_achieved_inputs: Vec<f32>,
    /// Addresses of the env columns that views borrow, checked after each step.
    env_columns: [usize; 4],
    /// Whether the achieved goal of a state row is its first `goal_len` elements (DigitFlip's
    /// digits, BitFlip's bits): then the compact `achieved_goal` is a view of the
    /// observation rows and costs nothing per step.
    achieved_is_prefix: bool,
}

/// Asks the codec, on a probe row of distinct values, whether achieved goals are state
/// prefixes.
fn achieved_is_prefix(env: &AnyEnv) -> bool {
    discrete!(env, env => {
        let spec = env.spec();
        let state: Vec<u8> = (0..spec.state_len).map(|index| (index % 251 + 1) as u8).collect();
        let mut achieved = vec![0u8; spec.goal_len];
        env.codec().achieved_goals(&state, &mut achieved);
        spec.goal_len <= spec.state_len && achieved == state[..spec.goal_len]
    })
}

fn env_columns(env: &AnyEnv) -> [usize; 4] {
    discrete!(env, env => [
        env.rewards().as_ptr() as usize,
        env.terminated().as_ptr() as usize,
        env.truncated().as_ptr() as usize,
        env.final_states().as_ptr() as usize,
    ])
}

impl Core {
    /// Refreshes every output buffer from the env; `after_step` also fills the final rows of
    /// the envs that were done (their goals are still in `goals`, from before the step).
    fn refresh(&mut self, encoding: Option<Encoding>, spec: &EnvSpec, after_step: bool) -> usize {
        let achieved_is_prefix = self.achieved_is_prefix;
        let (state_len, goal_len) = (spec.state_len, spec.goal_len);
        let input_len = encoding.map_or(0, |encoding| spec.encoded_len(encoding).input());
        let Core {
            env,
            states,
            goals,
            achieved,
            final_goals,
            final_achieved,
            done,
            inputs,
            achieved_inputs,
            final_inputs,
            final_achieved_inputs,
            ..
        } = self;
        discrete!(env, env => {
            let codec = env.codec();
            let mut done_count = 0;
            if after_step {
                let finals = env.final_states();
                for (index, (flag, (&terminated, &truncated))) in done
                    .iter_mut()
                    .zip(env.terminated().iter().zip(env.truncated()))
                    .enumerate()
                {
                    *flag = terminated || truncated;
                    if !*flag {
                        continue;
                    }
                    done_count += 1;
                    let goal_rows = index * goal_len..(index + 1) * goal_len;
                    let state_row = &finals[index * state_len..(index + 1) * state_len];
                    final_goals[goal_rows.clone()].copy_from_slice(&goals[goal_rows.clone()]);
                    codec.achieved_goals(state_row, &mut final_achieved[goal_rows.clone()]);
                    if let Some(encoding) = encoding {
                        let input_rows = index * input_len..(index + 1) * input_len;
                        codec.encode(
                            state_row,
                            &final_goals[goal_rows.clone()],
                            encoding,
                            &mut final_inputs[input_rows.clone()],
                        );
                        codec.encode(
                            state_row,
                            &final_achieved[goal_rows],
                            encoding,
                            &mut final_achieved_inputs[input_rows],
                        );
                    }
                }
            } else {
                done.fill(false);
            }
            env.write_states(states);
            // A goal changes only when its env resets, so a step that ended no episode
            // left every goal row as it was.
            if !after_step || done_count > 0 {
                env.write_goals(goals);
            }
            if !(achieved_is_prefix && encoding.is_none()) {
                codec.achieved_goals(states, achieved);
            }
            if let Some(encoding) = encoding {
                codec.encode(states, goals, encoding, inputs);
                codec.encode(states, achieved, encoding, achieved_inputs);
            }
            done_count
        })
    }
}

/// A batch of igoal envs with numpy views of its outputs (see the module doc).
#[pyclass(module = "igoal._native", name = "VecEnvCore")]
pub struct VecEnvCore {
    core: Mutex<Core>,
    spec: EnvSpec,
    encoding: Option<Encoding>,
    num_envs: usize,
    state_high: Vec<u8>,
    goal_high: Vec<u8>,
}

fn parse_option<T: std::str::FromStr<Err = igoal::Error>>(text: &str) -> PyResult<T> {
    text.parse().map_err(to_py)
}

/// Largest value of each element of the compact state and goal rows, from the spec's
/// per-element bounds (the discrete envs' rows are `u8`, their bounds whole numbers).
fn row_highs(spec: &EnvSpec) -> (Vec<u8>, Vec<u8>) {
    let highs = |bounds: &[(f32, f32)]| bounds.iter().map(|&(_, high)| high as u8).collect();
    (highs(&spec.state_bounds), highs(&spec.goal_bounds))
}

impl VecEnvCore {
    fn lock(&self) -> std::sync::MutexGuard<'_, Core> {
        // A panic while stepping cannot leave the buffers in a state a view could misread
        // as anything but values, so a poisoned lock is still usable.
        self.core
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    fn encoded_len(&self) -> Option<EncodedLen> {
        self.encoding
            .map(|encoding| self.spec.encoded_len(encoding))
    }
}

/// A read-only numpy view of `rows` rows of `columns` elements, `row_stride` elements
/// apart, starting at `data`, kept alive by `owner`.
///
/// # Safety
/// `data` must stay allocated, at the same address, for as long as `owner` is alive.
unsafe fn view2<'py, T: Element>(
    owner: &Bound<'py, VecEnvCore>,
    data: &[T],
    rows: usize,
    columns: usize,
    row_stride: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let view = ArrayView2::from_shape((rows, columns).strides((row_stride, 1)), data)
        .map_err(|error| PyRuntimeError::new_err(format!("view shape: {error}")))?;
    // SAFETY: the caller guarantees the memory outlives `owner`, which becomes the array's
    // base object and so outlives the array.
    let array = unsafe { PyArray2::borrow_from_array(&view, owner.clone().into_any()) };
    read_only(array.into_any())
}

/// [`view2`] for one value per env.
///
/// # Safety
/// As for [`view2`].
unsafe fn view1<'py, T: Element>(
    owner: &Bound<'py, VecEnvCore>,
    data: &[T],
) -> PyResult<Bound<'py, PyAny>> {
    let view = ArrayView1::from(data);
    // SAFETY: as in `view2`.
    let array = unsafe { PyArray1::borrow_from_array(&view, owner.clone().into_any()) };
    read_only(array.into_any())
}

/// Writing through a view would race the next step and could put invalid bytes into a
/// Rust `bool`; numpy refuses to make these arrays writeable again because their base
/// exports no buffer.
fn read_only(array: Bound<'_, PyAny>) -> PyResult<Bound<'_, PyAny>> {
    let kwargs = PyDict::new(array.py());
    kwargs.set_item("write", false)?;
    array.call_method("setflags", (), Some(&kwargs))?;
    Ok(array)
}

#[pymethods]
impl VecEnvCore {
    #[new]
    #[pyo3(signature = (env_id, num_envs, adversary="none", anti_goal="farthest", max_steps=None, encoding=None))]
    fn new(
        py: Python<'_>,
        env_id: &str,
        num_envs: usize,
        adversary: &str,
        anti_goal: &str,
        max_steps: Option<u32>,
        encoding: Option<&str>,
    ) -> PyResult<Self> {
        let adversary: Adversary = parse_option(adversary)?;
        if let Adversary::Igoal(_) = adversary {
            return Err(PyValueError::new_err(format!(
                "adversary `{adversary}` is IGOAL's self-play, whose snapshots exist only while \
                 an agent trains (igoal.train); face them from disk with pool:DIR, or use none, \
                 random, competent, snapshot:FILE"
            )));
        }
        if adversary == Adversary::Policy {
            return Err(PyValueError::new_err(
                "adversary `policy` names no network; use snapshot:FILE (a frozen network) or \
                 pool:DIR (every *.safetensors in DIR, one per env per episode), or none, \
                 random, competent",
            ));
        }
        let options = EnvOptions {
            adversary,
            anti_goal: parse_option::<AntiGoal>(anti_goal)?,
            max_steps,
            backend: None,
            low_level: None,
        };
        let id = registry::parse(env_id).map_err(to_py)?;
        if matches!(id.kind(), EnvKind::ClevrPlay | EnvKind::ClevrLanguage) {
            return Err(clevr_play_not_offered());
        }
        let encoding = encoding.map(parse_option::<Encoding>).transpose()?;
        let env = py
            .detach(|| {
                let mut env = registry::make(&id, num_envs, &options)?;
                // Pool draws are keyed by (seed 0, env, episode): the same on every run.
                igoal::with_env!(&mut env, env => install_adversary(env, &options.adversary, 0))?;
                Ok::<_, igoal::Error>(env)
            })
            .map_err(to_py)?;
        let spec = env.spec().clone();
        let (state_high, goal_high) = row_highs(&spec);
        let input_len = encoding.map_or(0, |encoding| spec.encoded_len(encoding).input());
        let (state_len, goal_len) = (spec.state_len, spec.goal_len);
        let mut core = Core {
            env_columns: env_columns(&env),
            achieved_is_prefix: achieved_is_prefix(&env),
            env,
            closed: false,
            actions: vec![0; num_envs],
            states: vec![0; num_envs * state_len],
            goals: vec![0; num_envs * goal_len],
            achieved: vec![0; num_envs * goal_len],
            final_goals: vec![0; num_envs * goal_len],
            final_achieved: vec![0; num_envs * goal_len],
            done: vec![false; num_envs],
            inputs: vec![0.0; num_envs * input_len],
            achieved_inputs: vec![0.0; num_envs * input_len],
            final_inputs: vec![0.0; num_envs * input_len],
            final_achieved_inputs: vec![0.0; num_envs * input_len],
        };
        core.refresh(encoding, &spec, false);
        Ok(VecEnvCore {
            core: Mutex::new(core),
            spec,
            encoding,
            num_envs,
            state_high,
            goal_high,
        })
    }

    /// The env's spec as a dict (id, row lengths, actions, step limit, encoded sizes).
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let json = serde_json::to_string(&self.spec).expect("specs serialise");
        py.import("json")?.call_method1("loads", (json,))
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }

    #[getter]
    fn encoding(&self) -> Option<&'static str> {
        self.encoding.map(Encoding::name)
    }

    /// Largest value of each element of a compact state row and goal row.
    fn row_highs(&self) -> (Vec<u8>, Vec<u8>) {
        (self.state_high.clone(), self.goal_high.clone())
    }

    /// `(observation, goal)` widths of the encoded rows, or None for compact rows.
    fn encoded_widths(&self) -> Option<(usize, usize)> {
        self.encoded_len().map(|lens| (lens.observation, lens.goal))
    }

    /// The numpy views of every output buffer (see the module doc), keyed by name:
    /// `observation`, `desired_goal`, `achieved_goal`, the same three prefixed `final_`,
    /// `reward`, `terminated`, `truncated`, `done`.
    fn views<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyDict>> {
        let py = slf.py();
        let this = slf.borrow();
        let core = this.lock();
        let views = PyDict::new(py);
        let n = this.num_envs;
        let (state_len, goal_len) = (this.spec.state_len, this.spec.goal_len);
        // SAFETY (every view below): the buffers belong to `core` (or its env), which lives
        // inside this object and is never reallocated, replaced or freed before the object
        // is (module invariant); `step` re-checks the env columns' addresses.
        unsafe {
            discrete!(&core.env, env => {
                views.set_item("reward", view1(slf, env.rewards())?)?;
                views.set_item("terminated", view1(slf, env.terminated())?)?;
                views.set_item("truncated", view1(slf, env.truncated())?)?;
            });
            views.set_item("done", view1(slf, &core.done)?)?;
            match this.encoded_len() {
                None => {
                    let finals: &[u8] = discrete!(&core.env, env => env.final_states());
                    for (name, data, width) in [
                        ("observation", &core.states[..], state_len),
                        ("desired_goal", &core.goals[..], goal_len),
                        ("final_observation", finals, state_len),
                        ("final_desired_goal", &core.final_goals[..], goal_len),
                        ("final_achieved_goal", &core.final_achieved[..], goal_len),
                    ] {
                        views.set_item(name, view2(slf, data, n, width, width)?)?;
                    }
                    let achieved = if core.achieved_is_prefix {
                        view2(slf, &core.states, n, goal_len, state_len)?
                    } else {
                        view2(slf, &core.achieved, n, goal_len, goal_len)?
                    };
                    views.set_item("achieved_goal", achieved)?;
                }
                Some(lens) => {
                    let (observation, input) = (lens.observation, lens.input());
                    for (prefix, desired, achieved) in [
                        ("", &core.inputs, &core.achieved_inputs),
                        ("final_", &core.final_inputs, &core.final_achieved_inputs),
                    ] {
                        views.set_item(
                            format!("{prefix}observation"),
                            view2(slf, desired, n, observation, input)?,
                        )?;
                        views.set_item(
                            format!("{prefix}desired_goal"),
                            view2(slf, &desired[observation..], n, lens.goal, input)?,
                        )?;
                        views.set_item(
                            format!("{prefix}achieved_goal"),
                            view2(slf, &achieved[observation..], n, lens.goal, input)?,
                        )?;
                        // The whole `[observation | desired goal]` row: the network input.
                        views.set_item(
                            format!("{prefix}network_input"),
                            view2(slf, desired, n, input, input)?,
                        )?;
                    }
                }
            }
        }
        Ok(views)
    }

    /// Starts episode 0 of every env from `seed` and refreshes every view.
    fn reset(&self, py: Python<'_>, seed: u64) -> PyResult<()> {
        let mut guard = self.lock();
        let core = &mut *guard;
        if core.closed {
            return Err(PyValueError::new_err("step or reset on a closed env"));
        }
        let (encoding, spec) = (self.encoding, &self.spec);
        py.detach(|| {
            discrete!(&mut core.env, env => env.reset(seed));
            core.refresh(encoding, spec, false);
        });
        Ok(())
    }

    /// Steps every env with one action each (int64, one per env); done envs are reset
    /// inside (gymnasium's same-step autoreset). Returns how many envs were done.
    fn step(&self, py: Python<'_>, actions: PyReadonlyArray1<'_, i64>) -> PyResult<usize> {
        let mut guard = self.lock();
        let core = &mut *guard;
        if core.closed {
            return Err(PyValueError::new_err("step or reset on a closed env"));
        }
        let actions = actions.as_slice().map_err(|_| {
            PyValueError::new_err("actions must be a contiguous one-dimensional array")
        })?;
        if actions.len() != self.num_envs {
            return Err(PyValueError::new_err(format!(
                "expected {} actions (one per env), got {}",
                self.num_envs,
                actions.len()
            )));
        }
        for (index, (slot, &action)) in core.actions.iter_mut().zip(actions).enumerate() {
            *slot = u32::try_from(action).map_err(|_| {
                PyValueError::new_err(format!(
                    "env {index}: action {action} is out of range; {} has {} actions",
                    self.spec.id, self.spec.num_actions
                ))
            })?;
        }
        let (encoding, spec) = (self.encoding, &self.spec);
        let done = py.detach(|| {
            let Core { env, actions, .. } = &mut *core;
            discrete!(env, env => env.step(actions))?;
            Ok::<_, igoal::Error>(core.refresh(encoding, spec, true))
        });
        let done = done.map_err(to_py)?;
        if env_columns(&core.env) != core.env_columns {
            // The views would now point at freed memory: refuse to go on rather than let
            // Python read it.
            core.closed = true;
            return Err(PyRuntimeError::new_err(
                "igoal bug: an env column moved during step; the env is closed",
            ));
        }
        Ok(done)
    }

    /// The env's reward for `achieved` goals when `desired` was the goal: compact goal rows,
    /// `[rows, goal_len]` uint8 each; float32, one per row.
    fn compute_reward<'py>(
        &self,
        py: Python<'py>,
        achieved: PyReadonlyArray2<'py, u8>,
        desired: PyReadonlyArray2<'py, u8>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let (achieved_shape, desired_shape) = (achieved.shape(), desired.shape());
        if achieved_shape != desired_shape || achieved_shape[1] != self.spec.goal_len {
            return Err(PyValueError::new_err(format!(
                "compute_reward: achieved {achieved_shape:?} and desired {desired_shape:?} must \
                 both be [rows, {}]",
                self.spec.goal_len
            )));
        }
        let (achieved, desired) = (achieved.as_slice()?, desired.as_slice()?);
        let mut rewards = vec![0f32; achieved_shape[0]];
        let core = self.lock();
        discrete!(&core.env, env => env.codec().compute_reward(achieved, desired, &mut rewards));
        Ok(PyArray1::from_vec(py, rewards))
    }

    /// Compact goal rows from encoded ones (`[rows, encoded goal width]` float32): each goal
    /// element is a one-hot block (argmax) or, for blocks of width 1, its rounded value.
    fn decode_goals<'py>(
        &self,
        py: Python<'py>,
        encoded: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray2<u8>>> {
        let Some(lens) = self.encoded_len() else {
            return Err(PyValueError::new_err(
                "this env returns compact rows, not encoded ones",
            ));
        };
        let shape = encoded.shape();
        if shape[1] != lens.goal {
            return Err(PyValueError::new_err(format!(
                "encoded goals have {} columns, expected {}",
                shape[1], lens.goal
            )));
        }
        let width = lens.goal / self.spec.goal_len;
        let encoded = encoded.as_slice()?;
        let decoded: Vec<u8> = encoded
            .chunks_exact(width)
            .map(|block| {
                if width == 1 {
                    block[0].round().clamp(0.0, 255.0) as u8
                } else {
                    let mut best = 0;
                    for (index, &value) in block.iter().enumerate() {
                        if value > block[best] {
                            best = index;
                        }
                    }
                    best as u8
                }
            })
            .collect();
        let array = PyArray1::from_vec(py, decoded);
        array.reshape([shape[0], self.spec.goal_len])
    }

    /// gymnasium's `infos["final_obs"]`: an object array with, for each env that was done
    /// at the last step, a dict of fresh copies of its final observation, and None for the
    /// others. Built here because doing it per env in Python costs more than the step.
    fn final_obs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<Py<PyAny>>>> {
        let core = self.lock();
        let (state_len, goal_len) = (self.spec.state_len, self.spec.goal_len);
        let none = py.None();
        let mut entries: Vec<Py<PyAny>> = Vec::with_capacity(self.num_envs);
        for (index, &done) in core.done.iter().enumerate() {
            if !done {
                entries.push(none.clone_ref(py));
                continue;
            }
            let entry = PyDict::new(py);
            let goal_rows = index * goal_len..(index + 1) * goal_len;
            match self.encoded_len() {
                None => {
                    let finals: &[u8] = discrete!(&core.env, env => env.final_states());
                    let state = &finals[index * state_len..(index + 1) * state_len];
                    entry.set_item(intern!(py, "observation"), PyArray1::from_slice(py, state))?;
                    let desired = &core.final_goals[goal_rows.clone()];
                    entry.set_item(
                        intern!(py, "desired_goal"),
                        PyArray1::from_slice(py, desired),
                    )?;
                    let achieved = &core.final_achieved[goal_rows];
                    entry.set_item(
                        intern!(py, "achieved_goal"),
                        PyArray1::from_slice(py, achieved),
                    )?;
                }
                Some(lens) => {
                    let row = index * lens.input()..(index + 1) * lens.input();
                    let (observation, desired) =
                        core.final_inputs[row.clone()].split_at(lens.observation);
                    let achieved = &core.final_achieved_inputs[row][lens.observation..];
                    entry.set_item(
                        intern!(py, "observation"),
                        PyArray1::from_slice(py, observation),
                    )?;
                    entry.set_item(
                        intern!(py, "desired_goal"),
                        PyArray1::from_slice(py, desired),
                    )?;
                    entry.set_item(
                        intern!(py, "achieved_goal"),
                        PyArray1::from_slice(py, achieved),
                    )?;
                }
            }
            entries.push(entry.into_any().unbind());
        }
        Ok(PyArray1::from_vec(py, entries))
    }

    /// Marks the env closed; the buffers stay until the last view is gone.
    fn close(&self) {
        self.lock().closed = true;
    }

    #[getter]
    fn closed(&self) -> bool {
        self.lock().closed
    }
}
