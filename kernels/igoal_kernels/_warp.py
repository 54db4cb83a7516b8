"""`warp` backend: MuJoCo Warp on a CUDA GPU (float32 physics), one CUDA graph per move."""

from __future__ import annotations

import numpy as np

from ._common import DV_TABLE, NQ, NV, SUBSTEPS, VMAX, KernelBase, scene_path

# Per-world buffer sizes (make_data's nconmax/njmax are per world). The scene has at most
# 6 spheres x 2 walls + 15 sphere pairs = 27 frictionless contacts, one row each.
NCONMAX = 48
NJMAX = 96


def _require_cuda(allow_cpu: bool = False):
    try:
        import warp as wp
    except ImportError as e:
        raise RuntimeError(
            "warp backend: the warp-lang package is not installed (it needs "
            "kernels/requirements-gpu.txt: `kernels/setup_venv.sh --gpu`)") from e
    try:
        import mujoco_warp  # noqa: F401
    except ImportError as e:
        raise RuntimeError("warp backend: mujoco-warp is not installed "
                           "(kernels/setup_venv.sh --gpu)") from e
    wp.config.quiet = True
    wp.init()
    if wp.get_cuda_device_count() == 0 and not allow_cpu:
        raise RuntimeError(
            "warp backend needs a CUDA GPU: Warp found no CUDA device on this machine "
            "(MuJoCo Warp's kernels are GPU-only here; use backend='mujoco' or 'mjx' on CPU)")
    return wp


_KERNELS = {}


def _kernels(wp):
    if _KERNELS:
        return _KERNELS

    @wp.kernel
    def apply_dv(qvel: wp.array2d(dtype=float), act: wp.array(dtype=int),
                 dvt: wp.array2d(dtype=float), vmax: float):
        i = wp.tid()
        a = act[i]
        if a < 0:
            return
        vx = qvel[i, 0] + dvt[a, 0]
        vy = qvel[i, 1] + dvt[a, 1]
        s = wp.sqrt(vx * vx + vy * vy)
        if s > vmax:
            vx = vx * (vmax / s)
            vy = vy * (vmax / s)
        qvel[i, 0] = vx
        qvel[i, 1] = vy

    @wp.kernel
    def restore(act: wp.array(dtype=int), qpos: wp.array2d(dtype=float),
                qvel: wp.array2d(dtype=float), sq: wp.array2d(dtype=float),
                sv: wp.array2d(dtype=float)):
        i, j = wp.tid()
        if act[i] < 0:
            qpos[i, j] = sq[i, j]
            qvel[i, j] = sv[i, j]

    _KERNELS.update(apply_dv=apply_dv, restore=restore)
    return _KERNELS


class WarpKernel(KernelBase):
    backend = "warp"

    def __init__(self, num_envs: int, device: str | None = None, use_graph: bool = True,
                 nconmax: int = NCONMAX, njmax: int = NJMAX, check_finite: bool = True,
                 model_path: str | None = None, _allow_cpu: bool = False):
        # _allow_cpu: run on Warp's CPU device (slow; for testing this file without a GPU)
        super().__init__(num_envs, check_finite)
        wp = _require_cuda(_allow_cpu)
        import mujoco
        import mujoco_warp as mjw
        self._wp, self._mjw = wp, mjw
        self.physics_dtype = np.float32
        self.device = wp.get_device(device or ("cuda:0" if wp.get_cuda_device_count() else "cpu"))
        self.model = mujoco.MjModel.from_xml_path(str(model_path or scene_path()))
        n = self.num_envs
        with wp.ScopedDevice(self.device):
            self.m = mjw.put_model(self.model)
            self.d = mjw.make_data(self.model, nworld=n, nconmax=nconmax, njmax=njmax)
            self._k = _kernels(wp)
            self._dvt = wp.array(DV_TABLE.astype(np.float32), dtype=float)
            self._a = wp.zeros(n, dtype=int)
            self._b = wp.zeros(n, dtype=int)
            self._sq = wp.zeros((n, NQ), dtype=float)
            self._sv = wp.zeros((n, NV), dtype=float)
            pin = self.device.is_cuda
            self._hq = wp.zeros((n, NQ), dtype=float, device="cpu", pinned=pin)
            self._hv = wp.zeros((n, NV), dtype=float, device="cpu", pinned=pin)
            self._ha = wp.zeros(n, dtype=int, device="cpu", pinned=pin)
            self._hb = wp.zeros(n, dtype=int, device="cpu", pinned=pin)
            self._hq_np, self._hv_np = self._hq.numpy(), self._hv.numpy()
            self._ha_np, self._hb_np = self._ha.numpy(), self._hb.numpy()
            self.use_graph = bool(use_graph) and self.device.is_cuda
            self._graph_a = self._graph_b = None
            if self.use_graph:
                self._move_agent()       # compile every kernel before capture
                self._move_adversary()
                wp.synchronize_device(self.device)
                with wp.ScopedCapture(device=self.device) as cap:
                    self._move_agent()
                self._graph_a = cap.graph
                with wp.ScopedCapture(device=self.device) as cap:
                    self._move_adversary()
                self._graph_b = cap.graph

    def _substeps(self):
        for _ in range(SUBSTEPS):
            self._mjw.step(self.m, self.d)

    def _move_agent(self):
        wp = self._wp
        wp.launch(self._k["apply_dv"], dim=self.num_envs,
                  inputs=[self.d.qvel, self._a, self._dvt, float(VMAX)])
        self._substeps()

    def _move_adversary(self):
        wp = self._wp
        wp.copy(self._sq, self.d.qpos)
        wp.copy(self._sv, self.d.qvel)
        wp.launch(self._k["apply_dv"], dim=self.num_envs,
                  inputs=[self.d.qvel, self._b, self._dvt, float(VMAX)])
        self._substeps()
        wp.launch(self._k["restore"], dim=(self.num_envs, NQ),
                  inputs=[self._b, self.d.qpos, self.d.qvel, self._sq, self._sv])

    def _step_into(self, qpos, qvel, a, b, out_qpos, out_qvel):
        wp = self._wp
        with wp.ScopedDevice(self.device):
            self._hq_np[...] = qpos
            self._hv_np[...] = qvel
            self._ha_np[...] = a
            wp.copy(self.d.qpos, self._hq)
            wp.copy(self.d.qvel, self._hv)
            wp.copy(self._a, self._ha)
            self.d.overflow.zero_()
            if self.use_graph:
                wp.capture_launch(self._graph_a)
            else:
                self._move_agent()
            if b is not None:
                self._hb_np[...] = b
                wp.copy(self._b, self._hb)
                if self.use_graph:
                    wp.capture_launch(self._graph_b)
                else:
                    self._move_adversary()
            wp.copy(self._hq, self.d.qpos)
            wp.copy(self._hv, self.d.qvel)
            wp.synchronize_device(self.device)
            out_qpos[...] = self._hq_np
            out_qvel[...] = self._hv_np
            if self.check_finite:
                ov = self.d.overflow.numpy()
                ls = int(self._mjw.OverflowType.LS_ITERATIONS)
                self._bad = (ov & ~ls) != 0

    def _move_into(self, qpos, qvel, act, out_qpos, out_qvel):
        # the adversary-move graph: envs with act < 0 are restored to their input state
        wp = self._wp
        with wp.ScopedDevice(self.device):
            self._hq_np[...] = qpos
            self._hv_np[...] = qvel
            self._hb_np[...] = act
            wp.copy(self.d.qpos, self._hq)
            wp.copy(self.d.qvel, self._hv)
            wp.copy(self._b, self._hb)
            self.d.overflow.zero_()
            if self.use_graph:
                wp.capture_launch(self._graph_b)
            else:
                self._move_adversary()
            wp.copy(self._hq, self.d.qpos)
            wp.copy(self._hv, self.d.qvel)
            wp.synchronize_device(self.device)
            out_qpos[...] = self._hq_np
            out_qvel[...] = self._hv_np
            if self.check_finite:
                ov = self.d.overflow.numpy()
                ls = int(self._mjw.OverflowType.LS_ITERATIONS)
                self._bad = (ov & ~ls) != 0

    def _last_bad(self):
        return (getattr(self, "_bad", None),
                "MuJoCo Warp buffer overflow (nconmax/njmax): raise them in make_kernel")
