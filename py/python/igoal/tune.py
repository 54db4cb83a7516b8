"""Ray Tune support: a function trainable that runs one igoal training run per trial and
reports the success rate at every evaluation, as it happens.

Needs Ray Tune (``pip install 'igoal[tune]'``); importing ``igoal`` itself does not.

A trial's config is an igoal run config with two conveniences: ``"base"`` names the
config to start from (a preset name, TOML text, a ``.toml`` path or a dict; default
``"her-easy"``), and keys may be dotted paths into it::

    from ray import tune
    import igoal.tune

    tuner = tune.Tuner(
        igoal.tune.trainable,
        param_space={
            "base": "her-easy-4-2",
            "steps": 20_000,
            "seeds": 1,
            "dqn.learning_rate": tune.loguniform(1e-4, 1e-3),
            "dqn.target_update_interval": tune.choice([500, 1000, 4000]),
        },
        tune_config=tune.TuneConfig(metric="success_rate", mode="max", num_samples=8),
    )
    results = tuner.fit()

Each report is one evaluation step: ``step`` (env steps per seed), ``success_rate`` (the
median over the run's seeds at that step), ``success_rate_mean``,
``mean_success_length`` and ``mean_td_error`` (medians over seeds, NaN where undefined),
``seeds``. With several seeds a step is reported once every seed has evaluated it. A
scheduler that stops a trial (ASHA, ...) stops its Rust run at the next evaluation.

The Rust run uses ``RAYON_NUM_THREADS`` threads; unless it is already set, the trainable
sets it to the trial's CPU count so trials do not oversubscribe the machine.
"""

from __future__ import annotations

import copy
import math
import os
import statistics
from collections.abc import Mapping
from typing import Any

try:
    from ray import tune as _tune
except ImportError as error:  # pragma: no cover - exercised without Ray installed
    raise ImportError(
        "igoal.tune needs Ray Tune, which is an optional extra: pip install 'igoal[tune]' "
        "(or pip install 'ray[tune]')"
    ) from error

import igoal

__all__ = ["run_config", "trainable"]

DEFAULT_BASE = "her-easy"


def _set_path(config: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split(".")
    node = config
    for key in parents:
        child = node.get(key)
        if not isinstance(child, dict):
            raise KeyError(f"`{dotted}`: `{key}` is not a table of the run config")
        node = child
    node[leaf] = value


def _merge(config: dict[str, Any], overrides: Mapping[str, Any], prefix: str = "") -> None:
    for key, value in overrides.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping) and isinstance(config.get(key), dict):
            _merge(config[key], value, f"{path}.")
        elif "." in key:
            _set_path(config, key, value)
        else:
            config[key] = value


def run_config(trial_config: Mapping[str, Any]) -> dict[str, Any]:
    """The full igoal run config of a trial config (``base`` plus overrides), validated."""
    trial_config = dict(trial_config)
    base = trial_config.pop("base", DEFAULT_BASE)
    config = copy.deepcopy(igoal.resolve_config(base))
    _merge(config, trial_config)
    return igoal.resolve_config(config)


def _median(values: list[float]) -> float:
    finite = [value for value in values if not math.isnan(value)]
    return statistics.median(finite) if finite else math.nan


def _cpus_of_trial() -> int | None:
    try:
        resources = _tune.get_context().get_trial_resources()
        return max(1, int(resources.required_resources.get("CPU", 1)))
    except Exception:  # noqa: BLE001 - outside a trial, or an older context API
        return None


def trainable(config: dict[str, Any]) -> None:
    """Ray Tune function trainable: one igoal run, one ``tune.report`` per evaluation step."""
    cpus = _cpus_of_trial()
    if cpus is not None:
        os.environ.setdefault("RAYON_NUM_THREADS", str(cpus))
    run = run_config(config)
    seeds = run["seeds"]
    pending: dict[int, list[dict[str, Any]]] = {}

    def on_eval(point: dict[str, Any]) -> None:
        points = pending.setdefault(point["step"], [])
        points.append(point)
        if len(points) < seeds:
            return
        del pending[point["step"]]
        success = [p["success_rate"] for p in points]
        _tune.report(
            {
                "step": point["step"],
                "success_rate": _median(success),
                "success_rate_mean": statistics.fmean(success),
                "mean_success_length": _median([p["mean_success_length"] for p in points]),
                "mean_td_error": _median([p["mean_td_error"] for p in points]),
                "seeds": seeds,
            }
        )

    result = igoal.train(run, on_eval=on_eval)
    if run["eval"]["interval"] == 0:
        # No evaluations: report the run's end so the trial has a result.
        _tune.report(
            {
                "step": run["steps"],
                "success_rate": result["summary"]["median_final_success"],
                "seeds": seeds,
            }
        )
