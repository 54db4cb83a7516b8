"""igoal's Rust batch env as a Stable-Baselines3 ``VecEnv`` (``pip install 'igoal[sb3]'``).

SB3 takes its own ``VecEnv`` API, not gymnasium's ``VectorEnv``, so it refuses
``IgoalVectorEnv``; ``SB3VecEnv`` speaks SB3's API over the same Rust batch (every env of
the batch stepped in one call, outside the GIL) instead of SB3's ``DummyVecEnv`` over
``num_envs`` single envs::

    from stable_baselines3 import DQN, HerReplayBuffer
    from igoal.sb3 import SB3VecEnv

    env = SB3VecEnv("digitflip:5,3", num_envs=16, encoding="one-hot")
    model = DQN("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer)

What SB3 expects, as ``DummyVecEnv`` gives it:

- observations are dicts of ``[num_envs, ...]`` arrays (``observation``, ``desired_goal``,
  ``achieved_goal``), fresh copies at every step (SB3 keeps the last observation while it
  steps again, so the zero-copy views of ``IgoalVectorEnv`` would be overwritten under it);
- ``step_wait`` returns ``(obs, rewards, dones, infos)`` with ``dones = terminated |
  truncated``; a done env is already reset (the Rust env resets it inside the step), its
  ``infos[i]`` holds ``terminal_observation`` (the episode's last observation, a dict of
  copies) and ``TimeLimit.truncated`` (truncated and not terminated, so SB3's replay buffer
  bootstraps through time limits); every ``infos[i]`` holds ``is_success`` (SB3 logs the
  success rate from it);
- ``env_method("compute_reward", achieved, desired, infos, indices=[0])`` (what
  ``HerReplayBuffer`` calls for relabelled goals) computes the rewards of the whole
  ``[..., goal width]`` batch in Rust.

The envs of a batch are one Rust object, not ``num_envs`` Python objects: ``get_attr``
reads an attribute of that batch env (``IgoalVectorEnv``) once for each index asked,
``set_attr`` refuses to set one for only some envs, and ``env_method`` calls only the
methods that are the same for every env (``compute_reward``). ``seed(s)`` returns SB3's
list ``[s, s + 1, ...]``, but the next ``reset`` uses only ``s``: the Rust env derives env
``i``'s stream from ``(s, i)``, so one seed fixes the batch. igoal's envs render nothing.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

try:
    from stable_baselines3.common.vec_env import VecEnv
except ImportError as error:  # pragma: no cover - depends on the environment
    raise ImportError(
        "igoal.sb3 needs Stable-Baselines3: pip install 'igoal[sb3]' "
        "(stable-baselines3, which brings PyTorch)"
    ) from error

from igoal.vector import IgoalVectorEnv

# The methods of the batch env that act the same for every env, so that calling them for
# some envs is calling them for the batch.
_SHARED_METHODS = ("compute_reward",)


class SB3VecEnv(VecEnv):
    """``num_envs`` igoal envs, stepped together in Rust, as an SB3 ``VecEnv``.

    Args:
        env: an igoal env id (``"digitflip:5,3"``, ``"bitflip:8"``), or an
            ``IgoalVectorEnv`` to adapt (its ``num_envs`` is the batch's; pass no
            ``num_envs`` or options then).
        num_envs: the batch size, with an env id.
        **kwargs: ``IgoalVectorEnv``'s options (``adversary``, ``anti_goal``,
            ``max_steps``, ``encoding``), with an env id.
    """

    def __init__(self, env: str | IgoalVectorEnv, num_envs: int | None = None, **kwargs: Any):
        if isinstance(env, IgoalVectorEnv):
            if num_envs is not None or kwargs:
                raise TypeError(
                    "SB3VecEnv(IgoalVectorEnv) takes the env as it is: pass no num_envs or "
                    f"options (got num_envs={num_envs!r}, {sorted(kwargs)})"
                )
            venv = env
        elif isinstance(env, str):
            if num_envs is None:
                raise TypeError(f"SB3VecEnv({env!r}) needs num_envs, the batch size")
            venv = IgoalVectorEnv(env, num_envs, **kwargs)
        else:
            raise TypeError(
                f"SB3VecEnv takes an igoal env id or an IgoalVectorEnv, got {type(env).__name__}"
            )
        self.venv = venv
        self._actions: np.ndarray | None = None
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self.metadata = {"render_modes": []}

    # -- SB3 VecEnv API -----------------------------------------------------------------

    def reset(self) -> dict[str, np.ndarray]:
        seed = self._seeds[0]
        observation, _ = self.venv.reset(seed=seed)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return _copy(observation)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, list[dict[str, Any]]]:
        if self._actions is None:
            raise RuntimeError("step_wait without step_async: call step_async(actions) first")
        actions, self._actions = self._actions, None
        # SB3 hands Discrete actions as [num_envs] (some policies as [num_envs, 1]).
        if actions.ndim == 2 and actions.shape[1] == 1:
            actions = actions[:, 0]
        observation, reward, terminated, truncated, info = self.venv.step(actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [
            {"is_success": bool(success), "TimeLimit.truncated": False} for success in terminated
        ]
        if "final_obs" in info:
            final_obs = info["final_obs"]
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = final_obs[i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return _copy(observation), reward.copy(), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """The batch env's attribute ``attr_name``, once per index (the envs of a batch
        share it)."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Sets an attribute of the batch env; only for every env at once."""
        if sorted(self._get_indices(indices)) != list(range(self.num_envs)):
            raise ValueError(
                f"set_attr({attr_name!r}) for some envs only: the envs of an igoal batch are "
                "one Rust env and share their attributes; set it for all (indices=None)"
            )
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        """Calls a method that is the same for every env (``compute_reward``) once per index."""
        if method_name not in _SHARED_METHODS:
            raise AttributeError(
                f"env_method({method_name!r}): the envs of an igoal batch are one Rust env, "
                f"so only methods that act the same for each env are offered: "
                f"{', '.join(_SHARED_METHODS)}"
            )
        method = getattr(self.venv, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        # No gymnasium wrapper sits between SB3 and the Rust batch.
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]

    # -- conveniences -------------------------------------------------------------------

    def compute_reward(
        self, achieved_goal: Any, desired_goal: Any, info: Any = None
    ) -> np.ndarray | np.float32:
        """The batch env's ``compute_reward`` (0 on success, -1 otherwise), in Rust."""
        return self.venv.compute_reward(achieved_goal, desired_goal, info)

    def _get_indices(self, indices: Any) -> Iterable[int]:
        resolved = list(super()._get_indices(indices))
        for i in resolved:
            if not 0 <= int(i) < self.num_envs:
                raise IndexError(f"env index {i} is out of range for {self.num_envs} envs")
        return resolved

    def __repr__(self) -> str:
        return f"SB3VecEnv({self.venv.env_id!r}, num_envs={self.num_envs})"


def _copy(observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {key: value.copy() for key, value in observation.items()}
