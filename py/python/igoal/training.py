"""Training runs and policies from Python: ``igoal.train``, ``igoal.preset``,
``igoal.load_policy``.

A run config is what ``igoal train --config`` reads (``RunConfig`` in the Rust core), given
as a dict, as TOML text, as a path to a ``.toml`` file, or as a preset name. Unknown keys
are errors naming the key.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from igoal import _native

ConfigLike = Mapping[str, Any] | str | os.PathLike


def _json_default(value: Any) -> Any:
    # Search spaces (Ray Tune's randint, numpy grids) hand out numpy scalars and arrays.
    if hasattr(value, "item") and getattr(value, "ndim", None) == 0:
        return value.item()
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"config value {value!r} ({type(value).__name__}) is not JSON-like")


def _to_native(config: ConfigLike) -> tuple[str, str]:
    """``(text, format)`` for the native side: json, toml or preset."""
    if isinstance(config, Mapping):
        return json.dumps(dict(config), default=_json_default), "json"
    if isinstance(config, os.PathLike) or (
        isinstance(config, str) and config.endswith(".toml") and "\n" not in config
    ):
        return Path(config).read_text(), "toml"
    if isinstance(config, str):
        # TOML text has an `=` or a `[table]`; a preset name has neither.
        if "=" in config or "[" in config or "\n" in config:
            return config, "toml"
        return config, "preset"
    raise TypeError(
        f"config must be a dict, TOML text, a .toml path or a preset name, got {type(config)}"
    )


def presets() -> list[str]:
    """The names of the bundled presets (``presets/*.toml`` in the repository)."""
    return list(_native.presets())


def preset(name: str) -> dict[str, Any]:
    """A preset as a full config dict, every field filled in, to edit and pass to
    ``train`` (how a Tune search space is built)."""
    return json.loads(_native.config_json(name, "preset"))


def resolve_config(config: ConfigLike) -> dict[str, Any]:
    """Any accepted config form as a full, validated config dict."""
    return json.loads(_native.config_json(*_to_native(config)))


def config_toml(config: ConfigLike) -> str:
    """Any accepted config form as the TOML that ``igoal train --config`` reads."""
    return _native.config_toml(*_to_native(config))


def train(
    config: ConfigLike,
    out: str | os.PathLike | None = None,
    *,
    on_eval: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Trains every seed of ``config`` in Rust (seeds in parallel, the GIL released).

    Args:
        config: a config dict, TOML text, a ``.toml`` path or a preset name.
        out: a run folder to write (CSV, figures, ``snapshots/seed-K.safetensors``,
            ``summary.json``); a folder holding an incomplete run of the same config resumes it
            from its checkpoints, a complete run is refused.
        on_eval: called with ``{"seed", "step", "success_rate", "mean_success_length",
            "mean_td_error", "chosen_td_error", "candidate_td_error", "ranked_fraction"}``
            after each evaluation of each seed, in the calling thread,
            while training goes on. If it raises (or on Ctrl-C), every seed stops at its
            next evaluation and the exception propagates.

    Returns:
        ``{"config": dict, "summary": dict, "seeds": [per-seed dict], "out": Path | None}``;
        a per-seed dict holds numpy curves ``steps``, ``success_rate``,
        ``mean_success_length``, ``mean_td_error``, ``chosen_td_error``,
        ``candidate_td_error``, ``ranked_fraction`` (NaN where undefined) and ``env_steps``,
        ``episodes``, ``gradient_steps``, ``seconds``, ``snapshot`` (path or None).
    """
    text, form = _to_native(config)
    return _native.train(text, form, None if out is None else Path(out), on_eval)


def load_policy(path: str | os.PathLike) -> _native.Policy:
    """Loads a snapshot as a greedy policy: ``.act(observation, desired_goal)``,
    ``.q_values(...)`` and ``.metadata``."""
    return _native.load_policy(Path(path))
