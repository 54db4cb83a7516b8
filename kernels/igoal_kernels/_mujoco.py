"""`mujoco` backend: MuJoCo's C engine, batched on a thread pool with mujoco.batch.Batch."""

from __future__ import annotations

import os

import numpy as np

from ._common import KernelBase, SUBSTEPS, apply_dv_numpy, scene_path

# MuJoCo warnings that mean the state diverged (MuJoCo then resets that sim to qpos0).
_BAD_WARNINGS = ("mjWARN_BADQACC", "mjWARN_BADQVEL", "mjWARN_BADQPOS")


class MujocoKernel(KernelBase):
    backend = "mujoco"

    def __init__(self, num_envs: int, nthread: int | None = None, check_finite: bool = True,
                 model_path: str | None = None):
        super().__init__(num_envs, check_finite)
        import mujoco
        from mujoco import batch as mjbatch
        self._mujoco = mujoco
        self.model = mujoco.MjModel.from_xml_path(str(model_path or scene_path()))
        if nthread is None:
            nthread = int(os.environ.get("IGOAL_MUJOCO_THREADS", "0")) or (os.cpu_count() or 1)
        self.nthread = int(nthread)
        self.batch = mjbatch.Batch(self.model, nsim=self.num_envs, nthread=self.nthread)
        self._qpos = self.batch.bind("qpos")
        self._qvel = self.batch.bind("qvel")
        self._time = self.batch.bind("time")
        self._warm = self.batch.bind("qacc_warmstart")
        self._bad_idx = [int(getattr(mujoco.mjtWarning, w)) for w in _BAD_WARNINGS]
        self._bad = None
        self._v = np.empty((self.num_envs, self.nv), dtype=np.float64)

    def _warn_counts(self):
        return self.batch.warning[:, self._bad_idx, 1].sum(axis=1).copy()

    def _step_into(self, qpos, qvel, a, b, out_qpos, out_qvel):
        # Load the given state (the batch keeps no state of its own between calls that
        # matters: time and warm start are reset too, and warm start is disabled).
        self._qpos[...] = qpos
        v = self._v
        v[...] = qvel
        apply_dv_numpy(v, a)
        self._qvel[...] = v
        self._time[...] = 0.0
        self._warm[...] = 0.0
        before = self._warn_counts() if self.check_finite else None
        self.batch.step(nstep=SUBSTEPS)
        if b is not None:
            ids = np.nonzero(b >= 0)[0]
            vb = self._qvel[ids]          # only envs with an adversary move are touched
            apply_dv_numpy(vb, b[ids])
            self._qvel[ids] = vb
            self.batch.step(ids=ids.astype(np.int32), nstep=SUBSTEPS)
        out_qpos[...] = self._qpos
        out_qvel[...] = self._qvel
        if self.check_finite:
            self._bad = self._warn_counts() > before

    def _move_into(self, qpos, qvel, act, out_qpos, out_qvel):
        self._qpos[...] = qpos
        self._qvel[...] = qvel
        self._time[...] = 0.0
        self._warm[...] = 0.0
        before = self._warn_counts() if self.check_finite else None
        ids = np.nonzero(act >= 0)[0]
        vb = self._qvel[ids]
        apply_dv_numpy(vb, act[ids])
        self._qvel[ids] = vb
        self.batch.step(ids=ids.astype(np.int32), nstep=SUBSTEPS)
        out_qpos[...] = self._qpos
        out_qvel[...] = self._qvel
        if self.check_finite:
            self._bad = self._warn_counts() > before

    def _last_bad(self):
        return (self._bad, "MuJoCo flagged an unstable qpos/qvel/qacc")
