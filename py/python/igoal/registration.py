"""igoal's envs in gymnasium's registry, registered when ``igoal`` is imported.

============================ ===================================== ==========================
id                           ``gym.make`` keyword arguments         the igoal env id
============================ ===================================== ==========================
``igoal/DigitFlip-v0``       ``n=5, r=3`` (the paper's easy one)    ``digitflip:{n},{r}``
``igoal/BitFlip-v0``         ``n`` (required)                      ``bitflip:{n}``
============================ ===================================== ==========================

Every other keyword is ``IgoalEnv``'s (``adversary``, ``anti_goal``, ``max_steps``,
``encoding``). ``gym.make`` gives an ``IgoalEnv`` with a spec (so
``gymnasium.utils.env_checker.check_env`` can remake it); ``gym.make_vec(id, num_envs,
vectorization_mode="vector_entry_point", ...)`` gives the Rust batch env,
``IgoalVectorEnv``, instead of gymnasium's ``SyncVectorEnv`` of single envs. No
``max_episode_steps`` is registered: the env truncates its own episodes (``max_steps``),
so gymnasium adds no ``TimeLimit`` wrapper. CLEVR-Play is not registered: its vector env
is not offered from Python yet.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from igoal.vector import IgoalEnv, IgoalVectorEnv

DIGIT_FLIP_ID = "igoal/DigitFlip-v0"
BIT_FLIP_ID = "igoal/BitFlip-v0"
ENV_IDS = (DIGIT_FLIP_ID, BIT_FLIP_ID)


def _digit_flip_id(n: Any, r: Any) -> str:
    for name, value in (("n", n), ("r", r)):
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(f"{DIGIT_FLIP_ID}: {name} must be an int, got {value!r}")
    return f"digitflip:{n},{r}"


def _bit_flip_id(n: Any) -> str:
    if n is None:
        raise TypeError(f"{BIT_FLIP_ID} needs n, the number of bits: gym.make({BIT_FLIP_ID!r}, n=8)")
    if isinstance(n, bool) or not isinstance(n, int):
        raise TypeError(f"{BIT_FLIP_ID}: n must be an int, got {n!r}")
    return f"bitflip:{n}"


def _no_render(render_mode: Any) -> None:
    # gym.make passes render_mode when asked for one; igoal's envs render nothing.
    if render_mode is not None:
        raise ValueError(f"igoal's envs have no render modes, got render_mode={render_mode!r}")


def make_digit_flip(n: int = 5, r: int = 3, render_mode: str | None = None, **kwargs: Any) -> IgoalEnv:
    """``gym.make("igoal/DigitFlip-v0", n=..., r=...)``: ``IgoalEnv(f"digitflip:{n},{r}")``."""
    _no_render(render_mode)
    return IgoalEnv(_digit_flip_id(n, r), **kwargs)


def make_bit_flip(n: int | None = None, render_mode: str | None = None, **kwargs: Any) -> IgoalEnv:
    """``gym.make("igoal/BitFlip-v0", n=...)``: ``IgoalEnv(f"bitflip:{n}")``."""
    _no_render(render_mode)
    return IgoalEnv(_bit_flip_id(n), **kwargs)


def make_digit_flip_vector(
    num_envs: int, n: int = 5, r: int = 3, render_mode: str | None = None, **kwargs: Any
) -> IgoalVectorEnv:
    """``gym.make_vec("igoal/DigitFlip-v0", num_envs, vectorization_mode="vector_entry_point")``."""
    _no_render(render_mode)
    return IgoalVectorEnv(_digit_flip_id(n, r), num_envs, **kwargs)


def make_bit_flip_vector(
    num_envs: int, n: int | None = None, render_mode: str | None = None, **kwargs: Any
) -> IgoalVectorEnv:
    """``gym.make_vec("igoal/BitFlip-v0", num_envs, vectorization_mode="vector_entry_point")``."""
    _no_render(render_mode)
    return IgoalVectorEnv(_bit_flip_id(n), num_envs, **kwargs)


def register_envs() -> None:
    """Registers ``ENV_IDS`` with gymnasium (again after ``gym.registry`` lost them; a
    no-op while they are there)."""
    entries = {
        DIGIT_FLIP_ID: ("make_digit_flip", "make_digit_flip_vector"),
        BIT_FLIP_ID: ("make_bit_flip", "make_bit_flip_vector"),
    }
    for env_id, (single, vector) in entries.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=f"igoal.registration:{single}",
            vector_entry_point=f"igoal.registration:{vector}",
            # Same seed, same episodes: check_env's determinism checks apply.
            nondeterministic=False,
        )
