//! One physics kernel and the numpy arrays it steps in place, and the one place the env side
//! meets Python's lock: [`PhysicsKernel::attached`] holds it for a whole lockstep step, its
//! kernel calls run attached, and the Rust work between them runs detached
//! ([`Attached::detached`]) so that other Python threads (JAX's, a caller's) run meanwhile.

use std::path::PathBuf;
use std::ptr::NonNull;
use std::sync::atomic::{AtomicBool, Ordering};

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use super::{Backend, DV, NQ, NUM_ACTIONS, NV, SUBSTEPS, python};
use crate::config_enum::ConfigName;
use crate::env::parallel::CHUNK_ENVS;
use crate::error::{Error, Result};

/// How to build a kernel: which backend, from which module and venv, with which options.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KernelConfig {
    pub backend: Backend,
    /// The venv holding the kernels; `None`: `$IGOAL_VENV`, else `<repo>/.venv`.
    pub venv: Option<PathBuf>,
    /// The Python module whose `make_kernel(backend, num_envs, **options)` builds the kernel.
    /// `igoal_kernels` (the contract of `kernels/README.md`); tests substitute fakes.
    pub module: String,
    /// Directories put first on `sys.path` before the import (for such fakes).
    pub python_path: Vec<PathBuf>,
    /// `mujoco`: the C engine's thread count; `None`: `$IGOAL_MUJOCO_THREADS` or all CPUs.
    pub nthread: Option<usize>,
    /// `mjx` / `warp`: the device (`cpu`, `gpu`, `cuda:0`); `None`: the backend's default.
    pub device: Option<String>,
    /// Whether the kernel validates inputs and outputs for NaN/inf (the bridge checks the
    /// outputs itself either way).
    pub check_finite: bool,
}

impl Default for KernelConfig {
    fn default() -> Self {
        KernelConfig {
            backend: Backend::Mujoco,
            venv: None,
            module: "igoal_kernels".into(),
            python_path: Vec::new(),
            nthread: None,
            device: None,
            check_finite: true,
        }
    }
}

/// A kernel for `num_envs` envs with its state arrays: `qpos` and `qvel` (`N x 12`
/// float64, C-contiguous) and `actions` (`N` int64), created once by numpy and stepped in
/// place, one Python call per [`Attached::step`] or [`Attached::move_envs`].
pub struct PhysicsKernel {
    backend: Backend,
    num_envs: usize,
    /// The kernel object (kept alive; `step` is its bound method).
    _kernel: Py<PyAny>,
    step_method: Py<PyAny>,
    /// The kernel's `move` (one move per env, action -1 = stay), if it has one.
    move_method: Option<Py<PyAny>>,
    /// `(qpos, qvel, actions, None)`, built once.
    args: Py<PyTuple>,
    /// `(qpos, qvel, actions)`, built once.
    move_args: Py<PyTuple>,
    /// `{out_qpos: qpos, out_qvel: qvel}`, built once.
    kwargs: Py<PyDict>,
    qpos: Py<PyArray2<f64>>,
    qvel: Py<PyArray2<f64>>,
    /// Kept alive for `actions_data`.
    _actions: Py<PyArray1<i64>>,
    qpos_data: NonNull<f64>,
    qvel_data: NonNull<f64>,
    actions_data: NonNull<i64>,
}

// SAFETY: the raw pointers point into the data buffers of the three numpy arrays that this
// struct owns through `Py` handles (which are `Send`). numpy never moves an array's buffer
// while references to the array exist (`resize` refuses), and Python code touches the
// arrays only inside `step`, which takes `&mut self`; so moving the struct to another
// thread moves sole access to the buffers with it.
unsafe impl Send for PhysicsKernel {}

/// Mutable views of a kernel's arrays, for writing states and actions between steps.
pub struct StateArrays<'a> {
    /// `N x 12` row-major.
    pub qpos: &'a mut [f64],
    /// `N x 12` row-major.
    pub qvel: &'a mut [f64],
    /// `N` actions: the move the next [`Attached::step`] (`0..9`) or
    /// [`Attached::move_envs`] (`-1..9`, -1 = stay) applies.
    pub actions: &'a mut [i64],
}

impl PhysicsKernel {
    /// Imports the kernel module from the venv, builds `make_kernel(backend, num_envs,
    /// **options)`, checks its constants against this crate's ([`NQ`], [`NV`],
    /// [`SUBSTEPS`], [`DV`], [`NUM_ACTIONS`]) and allocates the arrays.
    pub fn new(config: &KernelConfig, num_envs: usize) -> Result<Self> {
        Python::attach(|py| Self::new_attached(py, config, num_envs))
    }

    fn new_attached(py: Python<'_>, config: &KernelConfig, num_envs: usize) -> Result<Self> {
        let venv = python::venv_path(config.venv.as_deref());
        let module = python::import_module(py, &venv, &config.python_path, &config.module)?;
        let backend = config.backend;
        let start_error = |error: PyErr| {
            Error::Message(format!(
                "physics backend `{backend}` could not start {num_envs} envs: {}",
                describe_python_error(py, &error)
            ))
        };
        let options = PyDict::new(py);
        let set = |key: &str, value: Bound<'_, PyAny>| options.set_item(key, value);
        (|| -> PyResult<()> {
            set(
                "check_finite",
                config.check_finite.into_pyobject(py)?.to_owned().into_any(),
            )?;
            if let (Backend::Mujoco, Some(threads)) = (backend, config.nthread) {
                set("nthread", threads.into_pyobject(py)?.into_any())?;
            }
            if let (Backend::Mjx | Backend::Warp, Some(device)) = (backend, &config.device) {
                set("device", device.into_pyobject(py)?.into_any())?;
            }
            Ok(())
        })()
        .map_err(start_error)?;
        let kernel = module
            .getattr("make_kernel")
            .and_then(|make| make.call((backend.name(), num_envs), Some(&options)))
            .map_err(start_error)?;
        check_constants(py, &kernel, backend)?;

        let qpos = PyArray2::<f64>::zeros(py, [num_envs, NQ], false);
        let qvel = PyArray2::<f64>::zeros(py, [num_envs, NV], false);
        let actions = PyArray1::<i64>::zeros(py, [num_envs], false);
        let (Some(qpos_data), Some(qvel_data), Some(actions_data)) = (
            NonNull::new(qpos.data()),
            NonNull::new(qvel.data()),
            NonNull::new(actions.data()),
        ) else {
            return Err(Error::Message(format!(
                "numpy returned an empty buffer for {num_envs} envs' state arrays"
            )));
        };
        debug_assert!(qpos.is_c_contiguous() && qvel.is_c_contiguous());
        let step_method = kernel.getattr("step").map_err(start_error)?;
        let args = PyTuple::new(
            py,
            [
                qpos.as_any().clone(),
                qvel.as_any().clone(),
                actions.as_any().clone(),
                py.None().into_bound(py),
            ],
        )
        .map_err(start_error)?;
        let move_method = kernel.getattr("move").ok();
        let move_args = PyTuple::new(
            py,
            [
                qpos.as_any().clone(),
                qvel.as_any().clone(),
                actions.as_any().clone(),
            ],
        )
        .map_err(start_error)?;
        let kwargs = PyDict::new(py);
        kwargs.set_item("out_qpos", &qpos).map_err(start_error)?;
        kwargs.set_item("out_qvel", &qvel).map_err(start_error)?;
        Ok(PhysicsKernel {
            backend,
            num_envs,
            _kernel: kernel.unbind(),
            step_method: step_method.unbind(),
            move_method: move_method.map(Bound::unbind),
            args: args.unbind(),
            move_args: move_args.unbind(),
            kwargs: kwargs.unbind(),
            qpos: qpos.unbind(),
            qvel: qvel.unbind(),
            _actions: actions.unbind(),
            qpos_data,
            qvel_data,
            actions_data,
        })
    }

    pub fn backend(&self) -> Backend {
        self.backend
    }

    pub fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Positions, `N x 12` row-major.
    pub fn qpos(&self) -> &[f64] {
        // SAFETY: `qpos_data` is the buffer of an owned C-contiguous `N x 12` float64 array
        // (see the `Send` impl); `&self` excludes writers for the borrow's lifetime.
        unsafe { std::slice::from_raw_parts(self.qpos_data.as_ptr(), self.num_envs * NQ) }
    }

    /// Velocities, `N x 12` row-major.
    pub fn qvel(&self) -> &[f64] {
        // SAFETY: as in `qpos`.
        unsafe { std::slice::from_raw_parts(self.qvel_data.as_ptr(), self.num_envs * NV) }
    }

    /// The three arrays, mutably, at once.
    pub fn arrays_mut(&mut self) -> StateArrays<'_> {
        let num_envs = self.num_envs;
        // SAFETY: three distinct owned numpy buffers of these lengths (see the `Send`
        // impl); `&mut self` makes these the only views for the borrow's lifetime.
        unsafe {
            StateArrays {
                qpos: std::slice::from_raw_parts_mut(self.qpos_data.as_ptr(), num_envs * NQ),
                qvel: std::slice::from_raw_parts_mut(self.qvel_data.as_ptr(), num_envs * NV),
                actions: std::slice::from_raw_parts_mut(self.actions_data.as_ptr(), num_envs),
            }
        }
    }

    /// Runs `turn` with the interpreter attached (once, however many kernel calls it makes):
    /// the kernel calls go through the [`Attached`] handle it is given, and Rust work through
    /// [`Attached::detached`], with the interpreter released.
    pub fn attached<R>(&mut self, turn: impl FnOnce(&mut Attached<'_, '_>) -> R) -> R {
        Python::attach(|py| turn(&mut Attached { kernel: self, py }))
    }

    /// One move of every env from the state in the arrays with `actions`, in place: one
    /// Python call. `lockstep_step` only labels errors. A Python exception becomes
    /// [`Error::Physics`] with the env ids the exception names (`env_ids`, as the kernels'
    /// `NonFiniteStateError` has); a kernel that returns other arrays than the in-place
    /// outputs has them checked (float64, `N x 12`) and copied in.
    fn call_step(&mut self, py: Python<'_>, lockstep_step: u64) -> Result<()> {
        let result = self
            .step_method
            .bind(py)
            .call(self.args.bind(py), Some(self.kwargs.bind(py)))
            .map_err(|error| self.physics_error(py, lockstep_step, &error))?;
        self.check_returned(py, result, lockstep_step)
    }

    /// One move per env with `actions` in `-1..9`, where -1 leaves that env as it is: the
    /// kernel's `move(qpos, qvel, actions, out_qpos=qpos, out_qvel=qvel)`. Errors as in
    /// [`PhysicsKernel::call_step`].
    fn call_move(&mut self, py: Python<'_>, lockstep_step: u64) -> Result<()> {
        let Some(method) = &self.move_method else {
            return Err(self.error(
                lockstep_step,
                "the kernel has no move() (kernels/README.md: one move per env, -1 = stay); \
                 update kernels/ and rerun `igoal setup`"
                    .into(),
            ));
        };
        let result = method
            .bind(py)
            .call(self.move_args.bind(py), Some(self.kwargs.bind(py)))
            .map_err(|error| self.physics_error(py, lockstep_step, &error))?;
        self.check_returned(py, result, lockstep_step)
    }

    /// Every env whose state holds NaN/inf after a kernel call, as a physics error. The
    /// scan runs detached and over the rayon pool: 1.5 M values at N = 65536 take a
    /// fraction of a millisecond on one core, a few percent of a GPU step.
    fn check_finite(&self, py: Python<'_>, step: u64) -> Result<()> {
        use rayon::prelude::*;
        let finite = |values: &[f64]| values.iter().fold(true, |ok, v| ok & v.is_finite());
        let (qpos, qvel) = (self.qpos(), self.qvel());
        let chunk = CHUNK_ENVS * NQ;
        let all_finite = |values: &[f64]| values.par_chunks(chunk).all(finite);
        if py.detach(|| all_finite(qpos) && all_finite(qvel)) {
            return Ok(());
        }
        let env_ids: Vec<usize> = (0..self.num_envs)
            .filter(|&env| {
                !(finite(&qpos[env * NQ..(env + 1) * NQ])
                    && finite(&qvel[env * NV..(env + 1) * NV]))
            })
            .collect();
        Err(Error::Physics {
            backend: self.backend.name().into(),
            step,
            env_ids,
            message: "the kernel returned a non-finite qpos/qvel; reset the batch before \
                      stepping it again"
                .into(),
        })
    }

    /// Checks what `step`/`move` returned: the in-place outputs, or arrays to check and copy.
    fn check_returned(
        &mut self,
        py: Python<'_>,
        result: Bound<'_, PyAny>,
        lockstep_step: u64,
    ) -> Result<()> {
        let returned = result
            .cast_into::<PyTuple>()
            .ok()
            .filter(|tuple| tuple.len() == 2)
            .ok_or_else(|| {
                self.error(
                    lockstep_step,
                    "step() must return a tuple (qpos, qvel)".into(),
                )
            })?;
        for (index, name) in [(0usize, "qpos"), (1, "qvel")] {
            let item = returned
                .get_item(index)
                .map_err(|error| self.physics_error(py, lockstep_step, &error))?;
            let ours = if index == 0 {
                self.qpos.as_ptr()
            } else {
                self.qvel.as_ptr()
            };
            if item.as_ptr() != ours {
                self.copy_returned(&item, name, lockstep_step)?;
            }
        }
        Ok(())
    }

    /// Copies a returned array that is not the in-place output into ours, after checking it.
    fn copy_returned(&mut self, item: &Bound<'_, PyAny>, name: &str, step: u64) -> Result<()> {
        let num_envs = self.num_envs;
        let array = item.cast::<PyArray2<f64>>().map_err(|_| {
            let dtype = item
                .getattr("dtype")
                .map(|dtype| dtype.to_string())
                .unwrap_or_else(|_| item.get_type().to_string());
            let shape = item
                .getattr("shape")
                .map(|shape| shape.to_string())
                .unwrap_or_default();
            self.error(
                step,
                format!(
                    "step() returned {name} as {dtype} {shape}; expected a float64 array of \
                     shape ({num_envs}, {NQ})"
                ),
            )
        })?;
        if array.shape() != [num_envs, NQ] {
            return Err(self.error(
                step,
                format!(
                    "step() returned {name} of shape {:?}; expected ({num_envs}, {NQ})",
                    array.shape()
                ),
            ));
        }
        let readonly = array.readonly();
        let Ok(values) = readonly.as_slice() else {
            return Err(self.error(step, format!("step() returned a non-contiguous {name}")));
        };
        let arrays = self.arrays_mut();
        let target = if name == "qpos" {
            arrays.qpos
        } else {
            arrays.qvel
        };
        target.copy_from_slice(values);
        Ok(())
    }

    fn error(&self, step: u64, message: String) -> Error {
        Error::Physics {
            backend: self.backend.name().into(),
            step,
            env_ids: Vec::new(),
            message,
        }
    }

    fn physics_error(&self, py: Python<'_>, step: u64, error: &PyErr) -> Error {
        let env_ids = error
            .value(py)
            .getattr("env_ids")
            .ok()
            .and_then(|ids| {
                let list = ids.call_method0("tolist").unwrap_or(ids);
                list.extract::<Vec<i64>>().ok()
            })
            .map(|ids| ids.into_iter().map(|id| id.max(0) as usize).collect())
            .unwrap_or_default();
        Error::Physics {
            backend: self.backend.name().into(),
            step,
            env_ids,
            message: describe_python_error(py, error),
        }
    }
}

/// A kernel while [`PhysicsKernel::attached`] holds the interpreter: its calls, and Rust work
/// on its arrays with the interpreter released.
pub struct Attached<'k, 'py> {
    kernel: &'k mut PhysicsKernel,
    py: Python<'py>,
}

impl Attached<'_, '_> {
    /// Runs `work` on the kernel's arrays with the interpreter detached (other Python threads
    /// run meanwhile).
    pub fn detached<T: Send>(&mut self, work: impl FnOnce(StateArrays<'_>) -> T + Send) -> T {
        let arrays = self.kernel.arrays_mut();
        self.py.detach(|| work(arrays))
    }

    /// The kernel's `step(qpos, qvel, actions, None, out_qpos=qpos, out_qvel=qvel)`: one
    /// move of every env with the actions in the arrays (`0..9`), in place, then the
    /// outputs checked finite. Meanwhile `alongside` runs on the rayon pool until the call
    /// returns, when the flag it is given is set (it should then stop soon; the step waits
    /// for it). `alongside` must not call Python: this thread waits for it with the
    /// interpreter attached, so it would deadlock. Errors: a Python exception or a
    /// non-finite output is an [`Error::Physics`] labelled with `lockstep_step`, naming the
    /// env ids it can (the kernels' `NonFiniteStateError` carries them).
    pub fn step(
        &mut self,
        lockstep_step: u64,
        alongside: impl FnOnce(&AtomicBool) + Send,
    ) -> Result<()> {
        let (kernel, py) = (&mut *self.kernel, self.py);
        let stop = AtomicBool::new(false);
        rayon::in_place_scope(|scope| {
            scope.spawn(|_| alongside(&stop));
            let stepped = kernel.call_step(py, lockstep_step);
            stop.store(true, Ordering::Relaxed);
            stepped
        })?;
        kernel.check_finite(py, lockstep_step)
    }

    /// [`step`](Self::step) with nothing beside the kernel call. Unlike `step` it
    /// allocates nothing on the Rust side (`step`'s job for `alongside` is one small
    /// allocation of rayon's per call).
    pub fn step_alone(&mut self, lockstep_step: u64) -> Result<()> {
        self.kernel.call_step(self.py, lockstep_step)?;
        self.kernel.check_finite(self.py, lockstep_step)
    }

    /// The kernel's `move(qpos, qvel, actions, out_qpos=qpos, out_qvel=qvel)`: one move per
    /// env with the actions in the arrays (`-1..9`, -1 = stay), in place, the second call of
    /// a lockstep step with an adversary (`kernels/README.md`, "one env step"); outputs
    /// checked and errors as in [`Attached::step`].
    pub fn move_envs(&mut self, lockstep_step: u64) -> Result<()> {
        self.kernel.call_move(self.py, lockstep_step)?;
        self.kernel.check_finite(self.py, lockstep_step)
    }
}

/// Checks that the kernel's constants are the ones this crate's env semantics assume.
fn check_constants(py: Python<'_>, kernel: &Bound<'_, PyAny>, backend: Backend) -> Result<()> {
    let read = |name: &str| -> Result<f64> {
        kernel
            .getattr(name)
            .and_then(|value| value.extract::<f64>())
            .map_err(|error| {
                Error::Message(format!(
                    "physics backend `{backend}`: the kernel has no numeric `{name}` \
                     (kernels/README.md lists the attributes): {}",
                    describe_python_error(py, &error)
                ))
            })
    };
    let expected = [
        ("nq", NQ as f64),
        ("nv", NV as f64),
        ("substeps", SUBSTEPS as f64),
        ("dv", DV),
        ("num_actions", NUM_ACTIONS as f64),
    ];
    for (name, value) in expected {
        let actual = read(name)?;
        if actual != value {
            return Err(Error::Message(format!(
                "physics backend `{backend}`: the kernel's {name} = {actual}, but igoal's \
                 CLEVR-Play assumes {value}; kernels/ and src/physics/ are out of step"
            )));
        }
    }
    Ok(())
}

/// `"ValueError: message"` for a Python exception.
pub fn describe_python_error(py: Python<'_>, error: &PyErr) -> String {
    let name = error
        .get_type(py)
        .name()
        .map(|name| name.to_string())
        .unwrap_or_else(|_| "exception".into());
    format!("{name}: {}", error.value(py))
}
