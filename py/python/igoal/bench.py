"""Throughput benchmarks from Python: ``igoal.bench_env`` and ``igoal.bench_physics``.

They run the same Rust code as ``igoal bench env`` and ``igoal bench physics``, inside this
interpreter: CLEVR-Play's physics kernels (``igoal_kernels``) are imported from this
Python's ``sys.path`` (or the venv of ``$IGOAL_VENV`` / ``igoal setup`` where that exists).
That is how the bridge is measured on a GPU machine whose Python is not the one the
``igoal`` binary embeds.
"""

from __future__ import annotations

import json
from typing import Any

from igoal import _native


def bench_env(
    env_id: str,
    num_envs: int,
    steps: int,
    threads: int = 1,
    backend: str | None = None,
    adversary: str | None = None,
) -> dict[str, Any]:
    """Env-steps/s of ``env_id`` over ``num_envs`` lockstep envs with random actions.

    ``backend`` picks CLEVR-Play's physics (``mujoco``, ``mjx``, ``warp``); ``threads`` is
    the Rust thread count for the env's own work.
    """
    return json.loads(_native.bench_env(env_id, num_envs, steps, threads, backend, adversary))


def bench_physics(
    backend: str, num_envs: int, steps: int, rounds: int = 3, threads: int = 1
) -> dict[str, Any]:
    """CLEVR-Play's Rust bridge against the same kernel stepped from a Python loop.

    Alternating rounds of ``steps`` lockstep steps each; the best round of each side and
    their ratio (``bridge / raw``).
    """
    return json.loads(_native.bench_physics(backend, num_envs, steps, rounds, threads))
