"""CLEVR-Play physics step kernels for igoal. The contract is kernels/README.md.

    from igoal_kernels import make_kernel
    k = make_kernel("mujoco", num_envs=1024)
    qpos, qvel = k.step(qpos, qvel, agent_action, adversary_action)   # adversary -1: none
"""

from __future__ import annotations

__version__ = "0.1.0"

from ._common import (ACTION_DIRECTIONS, ACTION_NAMES, DV, NO_ADVERSARY, NQ, NUM_ACTIONS, NV,
                      OBJECT_BOUNDS, OBJECT_NAMES, OBJECT_RADIUS, OBJECT_SLICES, PLAYER_BOUNDS,
                      PLAYER_RADIUS, PLAYER_SLICE, SUBSTEPS, TIMESTEP, VMAX, KernelError,
                      NonFiniteStateError, apply_dv_numpy, scene_path)

BACKENDS = ("mujoco", "mjx", "warp")

# Put the XLA:CPU flag against MJX's N >= 256 hang into XLA_FLAGS now (no JAX import): it
# only takes effect if set before JAX starts its backends.
from ._mjx import _ensure_xla_flag as _ensure_xla_flag  # noqa: E402

_ensure_xla_flag()


def make_kernel(backend: str, num_envs: int, **options):
    """A step kernel for num_envs CLEVR-Play envs on backend 'mujoco' | 'mjx' | 'warp'.

    Options (all keyword):
      every backend: check_finite=True (validate inputs are finite and raise
        NonFiniteStateError naming env ids when outputs are not), model_path=None.
      mujoco: nthread=None (default $IGOAL_MUJOCO_THREADS or all CPUs).
      mjx:    device=None ('cpu' | 'gpu' | None = JAX's default), x64=False (float64
              physics; flips JAX's global jax_enable_x64), substep_mode='fused' | 'loop' (fused: one jit of the K substeps; loop: one jit per substep called K times).
      warp:   device=None ('cuda:0'), use_graph=True, nconmax=48, njmax=96 (per world).
    """
    if backend == "mujoco":
        from ._mujoco import MujocoKernel
        return MujocoKernel(num_envs, **options)
    if backend == "mjx":
        from ._mjx import MjxKernel
        return MjxKernel(num_envs, **options)
    if backend == "warp":
        from ._warp import WarpKernel
        return WarpKernel(num_envs, **options)
    raise ValueError(f"unknown physics backend {backend!r}; expected one of {BACKENDS}")


def demo_state(num_envs: int):
    """(qpos, qvel) with every env at the scene's 'demo' keyframe layout, at rest."""
    import numpy as np
    q = np.zeros((num_envs, NQ), dtype=np.float64)
    q[:] = [0.0, -0.2, -0.4, 0.0, 0.0, 0.3, 0.4, 0.0, -0.4, 0.5, 0.4, 0.5]
    return q, np.zeros((num_envs, NV), dtype=np.float64)


def random_layout(rng, num_envs: int, min_sep: float = 0.36):
    """Reference reset sampler (Rust owns resets; this mirrors docs/envs.md for tests
    and benchmarks): objects x ~ U(-0.5, 0.5), y ~ U(-0.3, 0.5), centres >= min_sep apart
    (rejection sampling per env); the player uniform in x ~ U(-0.6, 0.6), y ~ U(-0.3, 0.7)
    and >= 0.19 from every object centre; everything at rest."""
    import numpy as np
    n = num_envs
    obj = np.zeros((n, 5, 2))
    todo = np.arange(n)
    while len(todo):
        p = np.stack([rng.uniform(-0.5, 0.5, (len(todo), 5)),
                      rng.uniform(-0.3, 0.5, (len(todo), 5))], axis=-1)
        d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1) + np.eye(5) * 9
        ok = d.min(axis=(1, 2)) >= min_sep
        obj[todo[ok]] = p[ok]
        todo = todo[~ok]
    pl = np.zeros((n, 2))
    todo = np.arange(n)
    while len(todo):
        c = np.stack([rng.uniform(-0.6, 0.6, len(todo)), rng.uniform(-0.3, 0.7, len(todo))], -1)
        ok = np.linalg.norm(obj[todo] - c[:, None], axis=-1).min(axis=1) >= (
            OBJECT_RADIUS + PLAYER_RADIUS + 0.01)
        pl[todo[ok]] = c[ok]
        todo = todo[~ok]
    q = np.zeros((n, NQ), dtype=np.float64)
    q[:, 0:2] = pl
    q[:, 2:] = obj.reshape(n, 10)
    return q, np.zeros((n, NV), dtype=np.float64)
