"""Gymnasium vector envs over igoal's Rust batch envs (DigitFlip, BitFlip).

The Rust env steps every env of the batch in one call (in parallel, outside the GIL) and
resets done envs inside that call: gymnasium's SAME_STEP autoreset. So after a step that
ended an episode, the returned observation is already the next episode's first one and the
episode's last observation is in ``infos["final_obs"]`` (an object array with one
observation dict per env, ``None`` for the others) under the mask ``infos["_final_obs"]``,
exactly as ``gymnasium.vector.SyncVectorEnv(..., autoreset_mode=SAME_STEP)`` does.

Zero copy: the arrays ``reset`` and ``step`` return (observation dict, rewards, terminated,
truncated) are read-only numpy views of buffers owned by the Rust env (``arr.base`` is the
Rust object, ``arr.flags.owndata`` is False). They are the same arrays at every step and
**the next step or reset overwrites them**, as EnvPool's outputs are. Keep data across
steps by copying it, or build the env with ``copy=True`` to get fresh arrays every step.
``infos["final_obs_batch"]`` is the zero-copy batch of final observations (rows where
``_final_obs`` is False are stale); the per-env dicts of ``infos["final_obs"]`` are copies.

Observations are goal-conditioned dicts, as gymnasium-robotics' ``GoalEnv`` has them:

============== ==========================================================================
key            compact rows (default)                     encoded (``encoding=...``)
============== ==========================================================================
observation    uint8 ``[v_0..v_{n-1}, p(, q)]`` (DigitFlip) float32 observation encoding
desired_goal   uint8 goal digits / bits                    float32 goal encoding
achieved_goal  uint8 the digits / bits reached              float32 encoding of those
============== ==========================================================================

``encoding="one-hot"`` is the paper's network input, ``"raw"`` the values as floats; with
an encoding, ``infos`` is unchanged and ``env.network_input`` is the whole
``[observation | desired_goal]`` float32 batch, ready for a Q-network.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from igoal import _native

_OBS_KEYS = ("observation", "desired_goal", "achieved_goal")


def _observation_spaces(core: _native.VecEnvCore) -> gym.spaces.Dict:
    spec = core.spec()
    state_high, goal_high = (np.frombuffer(h, dtype=np.uint8) for h in core.row_highs())
    widths = core.encoded_widths()
    if widths is None:
        boxes = {
            "observation": gym.spaces.Box(0, state_high, (spec["state_len"],), np.uint8),
            "desired_goal": gym.spaces.Box(0, goal_high, (spec["goal_len"],), np.uint8),
            "achieved_goal": gym.spaces.Box(0, goal_high, (spec["goal_len"],), np.uint8),
        }
    else:
        observation, goal = widths
        # A raw encoding writes each value as a float; a one-hot one only 0s and 1s.
        obs_high = state_high.astype(np.float32) if observation == spec["state_len"] else 1.0
        goal_high_f = goal_high.astype(np.float32) if goal == spec["goal_len"] else 1.0
        boxes = {
            "observation": gym.spaces.Box(0.0, obs_high, (observation,), np.float32),
            "desired_goal": gym.spaces.Box(0.0, goal_high_f, (goal,), np.float32),
            "achieved_goal": gym.spaces.Box(0.0, goal_high_f, (goal,), np.float32),
        }
    return gym.spaces.Dict(boxes)


def _check_seed(seed: Any) -> int | None:
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(
            f"seed must be one int or None, got {seed!r}; igoal derives every env's stream "
            "from (seed, env index), so one seed fixes the whole batch"
        )
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    return int(seed)


def _compute_reward(
    core: _native.VecEnvCore, achieved_goal: Any, desired_goal: Any
) -> np.ndarray | np.float32:
    achieved = np.asarray(achieved_goal)
    desired = np.asarray(desired_goal)
    if achieved.shape != desired.shape or achieved.ndim == 0:
        raise ValueError(
            f"achieved_goal {achieved.shape} and desired_goal {desired.shape} must have one "
            "shape, [..., goal width]"
        )
    batch_shape, width = achieved.shape[:-1], achieved.shape[-1]
    if core.encoding is None:
        rows = [
            np.ascontiguousarray(np.rint(goal).astype(np.uint8).reshape(-1, width))
            if goal.dtype.kind == "f"
            else np.ascontiguousarray(goal.reshape(-1, width), dtype=np.uint8)
            for goal in (achieved, desired)
        ]
    else:
        rows = [
            core.decode_goals(
                np.ascontiguousarray(goal.reshape(-1, width), dtype=np.float32)
            )
            for goal in (achieved, desired)
        ]
    rewards = core.compute_reward(rows[0], rows[1]).reshape(batch_shape)
    return rewards[()] if rewards.ndim == 0 else rewards


class IgoalVectorEnv(VectorEnv):
    """A batch of ``num_envs`` igoal envs as a gymnasium ``VectorEnv`` (same-step autoreset).

    Args:
        env_id: registry id, e.g. ``"digitflip:9,4"``, ``"digitflip:easy"``, ``"bitflip:50"``.
        num_envs: batch size.
        adversary: ``"none"``, ``"random"``, ``"competent"``, ``"snapshot:FILE"`` (a frozen
            network acting on mirrored observations) or ``"pool:DIR"`` (every
            ``*.safetensors`` in DIR, one drawn per env per episode); DigitFlip only.
        anti_goal: the competent adversary's target, ``"farthest"`` or ``"halfway"``.
        max_steps: step limit (truncation); the env's default when None.
        encoding: None for compact uint8 rows, ``"one-hot"`` or ``"raw"`` for float32 network
            encodings.
        copy: return fresh arrays from every ``reset``/``step`` instead of the zero-copy
            views that the next step overwrites.

    Errors from the Rust core (unknown id, action out of range) are ``ValueError`` with its
    message.
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        env_id: str,
        num_envs: int,
        *,
        adversary: str = "none",
        anti_goal: str = "farthest",
        max_steps: int | None = None,
        encoding: str | None = None,
        copy: bool = False,
    ) -> None:
        self._core = _native.VecEnvCore(
            env_id, num_envs, adversary, anti_goal, max_steps, encoding
        )
        views = self._core.views()
        self.env_id = env_id
        self.num_envs = num_envs
        self.copy = copy
        self.igoal_spec: dict[str, Any] = self._core.spec()
        self.single_observation_space = _observation_spaces(self._core)
        self.single_action_space = gym.spaces.Discrete(self.igoal_spec["num_actions"])
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._observations = {key: views[key] for key in _OBS_KEYS}
        self._finals = {key: views[f"final_{key}"] for key in _OBS_KEYS}
        self._rewards = views["reward"]
        self._terminated = views["terminated"]
        self._truncated = views["truncated"]
        self._done = views["done"]
        self._network_input = views.get("network_input")

    # -- gymnasium API ------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Starts episode 0 of every env. The same seed gives the same batch; with no seed
        one is drawn from ``np_random`` (seeded by the last seeded reset)."""
        seed = _check_seed(seed)
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**63))
        self._core.reset(seed)
        return self._observation(), {}

    def step(
        self, actions: Any
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        actions = np.asarray(actions)
        if actions.dtype.kind not in "iu":
            raise ValueError(f"actions must be integers, got dtype {actions.dtype}")
        if actions.shape != (self.num_envs,):
            raise ValueError(
                f"expected actions of shape ({self.num_envs},), one per env, got {actions.shape}"
            )
        done = self._core.step(np.ascontiguousarray(actions, dtype=np.int64))
        infos: dict[str, Any] = self._final_infos() if done else {}
        if self.copy:
            return (
                self._observation(),
                self._rewards.copy(),
                self._terminated.copy(),
                self._truncated.copy(),
                infos,
            )
        return self._observation(), self._rewards, self._terminated, self._truncated, infos

    def compute_reward(
        self, achieved_goal: Any, desired_goal: Any, info: Any = None
    ) -> np.ndarray | np.float32:
        """The env's reward (0 on success, -1 otherwise) for every ``[..., goal width]`` row,
        computed in Rust for the whole batch (for HER code written against
        gymnasium-robotics); rows may be compact or, for an encoded env, encoded goals."""
        return _compute_reward(self._core, achieved_goal, desired_goal)

    def close_extras(self, **kwargs: Any) -> None:
        # The buffers stay alive while any view does; closing only refuses further steps.
        self._core.close()

    # -- igoal extras -------------------------------------------------------------------

    @property
    def network_input(self) -> np.ndarray:
        """The ``[observation | desired_goal]`` float32 rows (zero-copy), with an encoding."""
        if self._network_input is None:
            raise AttributeError("network_input needs an encoding (one-hot or raw)")
        return self._network_input.copy() if self.copy else self._network_input

    def _observation(self) -> dict[str, np.ndarray]:
        if self.copy:
            return {key: view.copy() for key, view in self._observations.items()}
        return dict(self._observations)

    def _final_infos(self) -> dict[str, Any]:
        mask = self._done.copy()
        return {
            "final_obs": self._core.final_obs(),
            "_final_obs": mask,
            "final_info": {"is_success": self._terminated & mask, "_is_success": mask},
            "_final_info": mask,
            "final_obs_batch": dict(self._finals),
        }

    def __repr__(self) -> str:
        return f"IgoalVectorEnv({self.env_id!r}, num_envs={self.num_envs})"


def DigitFlipVectorEnv(n: int, r: int, num_envs: int, **kwargs: Any) -> IgoalVectorEnv:
    """``IgoalVectorEnv(f"digitflip:{n},{r}", num_envs, **kwargs)``."""
    return IgoalVectorEnv(f"digitflip:{n},{r}", num_envs, **kwargs)


def BitFlipVectorEnv(n: int, num_envs: int, **kwargs: Any) -> IgoalVectorEnv:
    """``IgoalVectorEnv(f"bitflip:{n}", num_envs, **kwargs)``."""
    return IgoalVectorEnv(f"bitflip:{n}", num_envs, **kwargs)


class IgoalEnv(gym.Env):
    """One igoal env as a plain ``gymnasium.Env`` (a batch of 1 underneath), for
    ``gymnasium.utils.env_checker.check_env`` and single-env code. Observations are copies.

    After a step that ends the episode it returns that episode's final observation, as a
    ``gymnasium.Env`` must; call ``reset`` before stepping again.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, env_id: str, **kwargs: Any) -> None:
        self._batch = IgoalVectorEnv(env_id, 1, **kwargs)
        self.observation_space = self._batch.single_observation_space
        self.action_space = self._batch.single_action_space

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        seed = _check_seed(seed)
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**63))
        self._batch._core.reset(seed)
        return self._row(self._batch._observations), {}

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        batch = self._batch
        done = batch._core.step(np.array([int(action)], dtype=np.int64))
        observation = self._row(batch._finals if done else batch._observations)
        terminated = bool(batch._terminated[0])
        return (
            observation,
            float(batch._rewards[0]),
            terminated,
            bool(batch._truncated[0]),
            {"is_success": terminated},
        )

    def compute_reward(
        self, achieved_goal: Any, desired_goal: Any, info: Any = None
    ) -> np.ndarray | np.float32:
        return _compute_reward(self._batch._core, achieved_goal, desired_goal)

    def close(self) -> None:
        self._batch.close()

    @staticmethod
    def _row(views: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {key: view[0].copy() for key, view in views.items()}
