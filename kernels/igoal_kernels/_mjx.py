"""`mjx` backend: MuJoCo XLA (MJX, the JAX implementation) on CPU or GPU.

The batch size is fixed per kernel instance: XLA compiles one program per shape
(6-8 s on the 2-core CPU machine), on the first step() or in warmup().
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from ._common import (DV_TABLE, NUM_ACTIONS, SUBSTEPS, VMAX, KernelBase, scene_path)

# XLA:CPU's concurrency-optimised scheduler can hang the first batched call for good at
# N >= 256 (measured here); this flag must be in XLA_FLAGS before the CPU backend starts.
XLA_CPU_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"


def _ensure_xla_flag() -> None:
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_enable_concurrency_optimized_scheduler" not in flags:
        os.environ["XLA_FLAGS"] = (flags + " " + XLA_CPU_FLAG).strip()
        import sys
        if "jax" in sys.modules:
            try:
                from jax._src import xla_bridge
                started = bool(getattr(xla_bridge, "_backends", {}))
            except Exception:  # pragma: no cover
                started = True
            if started:
                warnings.warn(
                    "igoal_kernels mjx: JAX backends were initialised before XLA_FLAGS got "
                    f"{XLA_CPU_FLAG}; MJX on CPU may hang at num_envs >= 256. Import "
                    "igoal_kernels (or set XLA_FLAGS) before using JAX.", RuntimeWarning)


class MjxKernel(KernelBase):
    backend = "mjx"

    def __init__(self, num_envs: int, device: str | None = None, x64: bool = False,
                 substep_mode: str = "fused", check_finite: bool = True,
                 model_path: str | None = None):
        super().__init__(num_envs, check_finite)
        _ensure_xla_flag()
        import jax
        if x64:
            jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp
        import mujoco
        import contextlib
        import io
        # mujoco.mjx prints "Failed to import warp" when warp-lang is absent (CPU venv):
        # harmless for impl="jax"; keep it off stdout.
        with contextlib.redirect_stdout(io.StringIO()):
            from mujoco import mjx
        if substep_mode not in ("fused", "loop"):
            raise ValueError(f"substep_mode must be 'fused' or 'loop', got {substep_mode!r}")
        self.substep_mode = substep_mode
        self._jax, self._jnp = jax, jnp
        if device is None:
            self.device = jax.devices()[0]
        else:
            try:
                self.device = jax.devices(device)[0]
            except RuntimeError as e:
                raise RuntimeError(f"mjx: no JAX device of platform {device!r}: {e}") from e
        self.x64 = bool(x64)
        fdt = jnp.float64 if x64 else jnp.float32
        self.physics_dtype = np.float64 if x64 else np.float32
        self.model = mujoco.MjModel.from_xml_path(str(model_path or scene_path()))
        mx = mjx.put_model(self.model, device=self.device, impl="jax")
        d0 = mjx.make_data(mx, device=self.device, impl="jax")
        dv_table = jnp.asarray(DV_TABLE, dtype=fdt)
        vmax = fdt(VMAX)
        nact = NUM_ACTIONS

        def apply_dv(qvel, act):
            idx = jnp.where(act < 0, nact, act)
            v = qvel[0:2] + dv_table[idx]
            speed = jnp.sqrt(jnp.sum(v * v))
            v = jnp.where(speed > vmax, v * (vmax / jnp.maximum(speed, 1e-30)), v)
            return qvel.at[0:2].set(v)

        def substep(qpos, qvel):
            d = d0.replace(qpos=qpos, qvel=qvel)
            d = mjx.step(mx, d)
            return d.qpos, d.qvel

        def move_one(qpos, qvel, act):
            qvel = apply_dv(qvel, act)

            def body(_, s):
                return substep(*s)
            return jax.lax.fori_loop(0, SUBSTEPS, body, (qpos, qvel))

        v_move = jax.vmap(move_one)
        v_dv = jax.vmap(apply_dv)
        v_sub = jax.vmap(substep)

        # One compiled program per kernel instance for a move (velocity change + K
        # substeps); the adversary's move reuses it, and a tiny program keeps the
        # agent-only state of envs without an adversary action.
        self._move = jax.jit(lambda q, v, a: v_move(q.astype(fdt), v.astype(fdt), a))

        def select(b, q2, v2, q1, v1):
            m = (b >= 0)[:, None]
            return jnp.where(m, q2, q1), jnp.where(m, v2, v1)
        self._select = jax.jit(select)
        self._dv = jax.jit(lambda qvel, a: v_dv(qvel.astype(fdt), a))
        self._sub = jax.jit(v_sub)
        self._fdt = fdt

    def _put(self, x):
        return self._jax.device_put(x, self.device)

    def _move_loop(self, qpos, qvel, act):
        qvel = self._dv(qvel, act)
        qpos = qpos.astype(self._fdt)
        for _ in range(SUBSTEPS):
            qpos, qvel = self._sub(qpos, qvel)
        return qpos, qvel

    def _run(self, qpos, qvel, a, b):
        qpos, qvel = self._put(qpos), self._put(qvel)
        a = self._put(a.astype(np.int32))
        move = self._move if self.substep_mode == "fused" else self._move_loop
        q1, v1 = move(qpos, qvel, a)
        if b is None:
            return q1, v1
        bj = self._put(b.astype(np.int32))
        q2, v2 = move(q1, v1, bj)
        return self._select(bj, q2, v2, q1, v1)

    def _move_into(self, qpos, qvel, act, out_qpos, out_qvel):
        q = self._put(qpos).astype(self._fdt)
        v = self._put(qvel).astype(self._fdt)
        aj = self._put(act.astype(np.int32))
        move = self._move if self.substep_mode == "fused" else self._move_loop
        q2, v2 = move(q, v, aj)
        q, v = self._select(aj, q2, v2, q, v)
        out_qpos[...] = np.asarray(q)
        out_qvel[...] = np.asarray(v)

    def _step_into(self, qpos, qvel, a, b, out_qpos, out_qvel):
        q, v = self._run(qpos, qvel, a, b)
        out_qpos[...] = np.asarray(q)
        out_qvel[...] = np.asarray(v)

    def warmup(self, with_adversary: bool = True) -> None:
        """Compile the programs so that the first timed step() is fast."""
        from ._common import NQ
        n = self.num_envs
        q = np.zeros((n, NQ)); q[:, 1] = -0.2
        q[:, 2:] = np.array([-0.4, 0.0, 0.0, 0.3, 0.4, 0.0, -0.4, 0.5, 0.4, 0.5])
        v = np.zeros((n, NQ))
        a = np.full(n, 8, np.int64)
        self.step(q, v, a, None)
        if with_adversary:
            self.step(q, v, a, a)
