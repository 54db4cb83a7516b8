"""Constants, validation and the action table shared by every backend.

The numbers here are the contract in kernels/README.md; change them only together.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Optional, Tuple

import numpy as np

# --- scene -----------------------------------------------------------------------------

def scene_path() -> Path:
    """kernels/scene.xml (or $IGOAL_SCENE). The package is installed editable from kernels/."""
    env = os.environ.get("IGOAL_SCENE")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent
    for cand in (here / "scene.xml", here.parent / "scene.xml"):
        if cand.is_file():
            return cand
    raise FileNotFoundError(
        f"CLEVR-Play scene.xml not found next to {here} or in its parent; "
        "install igoal_kernels editable from kernels/ or set IGOAL_SCENE")


NQ = 12
NV = 12
OBJECT_NAMES = ("red", "blue", "green", "purple", "cyan")
PLAYER_SLICE = slice(0, 2)            # qpos[:, 0:2] = player x, y
OBJECT_SLICES = {name: slice(2 + 2 * i, 4 + 2 * i) for i, name in enumerate(OBJECT_NAMES)}

TIMESTEP = 0.01                       # s, MuJoCo option timestep
SUBSTEPS = 10                         # K: physics substeps per move
DV = 0.2                              # m/s: velocity change of one compass action
VMAX = 0.6                            # m/s: player speed clamp after each velocity change
OBJECT_RADIUS = 0.13
PLAYER_RADIUS = 0.05
# Region the walls confine centres to (m): objects exactly the arena of docs/envs.md;
# the player 0.08 further out on every side (the walls are 0.13 outside the object box).
OBJECT_BOUNDS = ((-0.6, 0.6), (-0.3, 0.7))
PLAYER_BOUNDS = ((-0.68, 0.68), (-0.38, 0.78))
NUM_ACTIONS = 9
NO_ADVERSARY = -1

_S = 1.0 / math.sqrt(2.0)
# Action -> unit direction (x = east/right, y = north/front). 8 = the zero vector.
ACTION_NAMES = ("N", "NE", "E", "SE", "S", "SW", "W", "NW", "ZERO")
ACTION_DIRECTIONS = np.array(
    [[0.0, 1.0], [_S, _S], [1.0, 0.0], [_S, -_S], [0.0, -1.0],
     [-_S, -_S], [-1.0, 0.0], [-_S, _S], [0.0, 0.0]], dtype=np.float64)
# Extra row 9 = "no adversary" (index -1 maps here): zero velocity change.
DV_TABLE = np.concatenate([ACTION_DIRECTIONS * DV, np.zeros((1, 2))], axis=0)


class KernelError(RuntimeError):
    """Base class of the kernels' run-time errors."""


class NonFiniteStateError(KernelError):
    """The physics produced NaN/inf (or MuJoCo flagged an unstable state) in some envs."""

    def __init__(self, env_ids: np.ndarray, backend: str, detail: str = ""):
        self.env_ids = np.asarray(env_ids, dtype=np.int64)
        shown = ", ".join(str(i) for i in self.env_ids[:16])
        more = ", ..." if len(self.env_ids) > 16 else ""
        super().__init__(
            f"{backend}: non-finite or unstable physics state in {len(self.env_ids)} env(s): "
            f"env ids [{shown}{more}]" + (f" ({detail})" if detail else ""))


def apply_dv_numpy(qvel: np.ndarray, actions: np.ndarray) -> None:
    """In place: add the action's velocity change to the player's qvel, then clamp the
    player's speed (Euclidean norm of (vx, vy)) to VMAX. actions may hold -1 (no-op)."""
    idx = np.where(actions < 0, NUM_ACTIONS, actions)
    v = qvel[:, 0:2] + DV_TABLE[idx]
    speed = np.hypot(v[:, 0], v[:, 1])
    scale = np.where(speed > VMAX, VMAX / np.maximum(speed, 1e-300), 1.0)
    qvel[:, 0:2] = v * scale[:, None]


# --- validation ------------------------------------------------------------------------

def _check_state(name: str, a, n: int, width: int) -> np.ndarray:
    if not isinstance(a, np.ndarray):
        raise TypeError(f"{name} must be a numpy.ndarray of float64, shape ({n}, {width}); "
                        f"got {type(a).__name__}")
    if a.dtype != np.float64:
        raise TypeError(f"{name} must have dtype float64, got {a.dtype}")
    if a.shape != (n, width):
        raise ValueError(f"{name} must have shape ({n}, {width}) = (num_envs, {width}), "
                         f"got {a.shape}")
    if not a.flags["C_CONTIGUOUS"]:
        raise ValueError(f"{name} must be C-contiguous")
    return a


def _check_actions(name: str, a, n: int, lo: int) -> np.ndarray:
    if not isinstance(a, np.ndarray):
        raise TypeError(f"{name} must be a numpy.ndarray of int32 or int64, shape ({n},); "
                        f"got {type(a).__name__}")
    if a.dtype not in (np.int32, np.int64):
        raise TypeError(f"{name} must have dtype int32 or int64, got {a.dtype}")
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    bad = np.nonzero((a < lo) | (a >= NUM_ACTIONS))[0]
    if len(bad):
        shown = ", ".join(f"env {i}: {a[i]}" for i in bad[:8])
        raise ValueError(f"{name} must be in [{lo}, {NUM_ACTIONS - 1}]; bad values at {shown}"
                         + (", ..." if len(bad) > 8 else ""))
    return a


def validate_inputs(n: int, qpos, qvel, agent_action, adversary_action,
                    out_qpos, out_qvel, check_finite: bool = True,
                    name: str = "adversary_action"
                    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, Optional[np.ndarray],
                               np.ndarray, np.ndarray]:
    """Checks the step() arguments; returns them with the adversary normalised
    (None if no env has an adversary) and the output arrays allocated if needed."""
    qpos = _check_state("qpos", qpos, n, NQ)
    qvel = _check_state("qvel", qvel, n, NV)
    agent_action = _check_actions("agent_action", agent_action, n, 0)
    if adversary_action is not None:
        adversary_action = _check_actions(name, adversary_action, n, NO_ADVERSARY)
        if not (adversary_action >= 0).any():
            adversary_action = None
    if check_finite:
        bad = np.nonzero(~(np.isfinite(qpos).all(axis=1) & np.isfinite(qvel).all(axis=1)))[0]
        if len(bad):
            raise ValueError(f"qpos/qvel inputs hold NaN/inf in env ids "
                             f"{bad[:16].tolist()}{' ...' if len(bad) > 16 else ''}")
    if out_qpos is None:
        out_qpos = np.empty((n, NQ), dtype=np.float64)
    else:
        out_qpos = _check_state("out_qpos", out_qpos, n, NQ)
    if out_qvel is None:
        out_qvel = np.empty((n, NV), dtype=np.float64)
    else:
        out_qvel = _check_state("out_qvel", out_qvel, n, NV)
    return qpos, qvel, agent_action, adversary_action, out_qpos, out_qvel


def check_outputs(backend: str, qpos: np.ndarray, qvel: np.ndarray,
                  extra_bad: Optional[np.ndarray] = None, detail: str = "") -> None:
    finite = np.isfinite(qpos).all(axis=1) & np.isfinite(qvel).all(axis=1)
    if extra_bad is not None:
        finite &= ~extra_bad
    if not finite.all():
        raise NonFiniteStateError(np.nonzero(~finite)[0], backend, detail)


class KernelBase:
    """Common metadata. Subclasses implement _step_into."""

    backend = "?"

    def __init__(self, num_envs: int, check_finite: bool = True):
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        self.num_envs = int(num_envs)
        self.check_finite = bool(check_finite)
        self.nq = NQ
        self.nv = NV
        self.substeps = SUBSTEPS
        self.K = SUBSTEPS
        self.dt = TIMESTEP
        self.dv = DV
        self.vmax = VMAX
        self.num_actions = NUM_ACTIONS
        self.dtype = np.float64          # dtype of qpos/qvel in and out
        self.physics_dtype = np.float64  # dtype the backend computes in

    @property
    def metadata(self) -> dict:
        return {
            "backend": self.backend, "num_envs": self.num_envs, "nq": self.nq, "nv": self.nv,
            "substeps": self.substeps, "timestep": self.dt, "move_time": self.dt * self.substeps,
            "dv": self.dv, "vmax": self.vmax, "num_actions": self.num_actions,
            "state_dtype": "float64", "physics_dtype": np.dtype(self.physics_dtype).name,
            "player_bounds": PLAYER_BOUNDS, "object_bounds": OBJECT_BOUNDS,
            "object_names": OBJECT_NAMES,
        }

    def step(self, qpos, qvel, agent_action, adversary_action=None, out_qpos=None, out_qvel=None):
        """One env step for every env: agent move, then (where adversary_action >= 0)
        the adversary's move. Returns (out_qpos, out_qvel); the outputs may alias the inputs."""
        qpos, qvel, a, b, oq, ov = validate_inputs(
            self.num_envs, qpos, qvel, agent_action, adversary_action, out_qpos, out_qvel,
            self.check_finite)
        self._step_into(qpos, qvel, a, b, oq, ov)
        if self.check_finite:
            check_outputs(self.backend, oq, ov, *self._last_bad())
        return oq, ov

    def move(self, qpos, qvel, action, out_qpos=None, out_qvel=None):
        """One move per env: action 0..8 = velocity change + K substeps; -1 = that env
        does not move (its state is copied through). step(s, a, b) equals
        move(move(s, a), b) exactly: use this to run an adversary that must see the
        state after the agent's move (two calls per lockstep step)."""
        qpos, qvel, _, act, oq, ov = validate_inputs(
            self.num_envs, qpos, qvel, np.zeros(self.num_envs, np.int32), action,
            out_qpos, out_qvel, self.check_finite, name="action")
        if act is None:  # nobody moves
            oq[...] = qpos
            ov[...] = qvel
            return oq, ov
        self._move_into(qpos, qvel, act, oq, ov)
        if self.check_finite:
            check_outputs(self.backend, oq, ov, *self._last_bad())
        return oq, ov

    def _last_bad(self):
        return (None, "")

    def _step_into(self, qpos, qvel, a, b, out_qpos, out_qvel):  # pragma: no cover
        raise NotImplementedError

    def __repr__(self):
        return (f"<{type(self).__name__} backend={self.backend} num_envs={self.num_envs} "
                f"K={self.substeps} dv={self.dv} vmax={self.vmax}>")
