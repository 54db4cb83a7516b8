"""DigitFlip's exact success ceilings, and CLEVR-Play's by Monte Carlo, from Python:
``igoal.ceiling``.

The same Rust code as ``igoal ceiling`` (``igoal::ceiling::ceilings``), with the CLI's
options under the same names and defaults; each result is a dict with the fields of
``igoal ceiling --json``, parsed from the very JSON the CLI prints.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from igoal import _native


def ceiling(
    env: str,
    adversary: str = "none",
    anti_goal: str = "farthest",
    max_steps: int | Sequence[int] | None = None,
    limit_multiplier: float | Sequence[float] | None = None,
    method: str = "auto",
    episodes: int = 100_000,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """The best success rate of any policy on DigitFlip ``env``, one dict per step limit.

    ``adversary`` is ``none``, ``random``, ``competent`` (``anti_goal``: ``farthest`` or
    ``halfway``, also the goal a network adversary reads), ``snapshot:FILE`` (or a bare
    ``FILE.safetensors``: a frozen network acting greedily, the DP over the full state up
    to 2^26 starts) or ``pool:DIR`` (one member drawn per episode; the optimum is then the
    mean of the members' optima, an upper bound, as ``note`` says) or ``worst`` (the
    adversary that answers each step with whichever action leaves the agent least: the
    optimum is the game's minimax value; exact DP only). ``env`` may also be
    ``clevr-play``: Monte Carlo of its scripted controller (a lower bound; no optimum).
    Step limits: ``max_steps`` (one or several), or ``limit_multiplier``
    (multiples of the env's default limit, ``n (r + 1) + n`` or CLEVR-Play's 50, rounded
    up), at most one of the two; neither: the default limit. ``method``: ``auto`` (exact DP
    up to 2^25 states per layer, else Monte Carlo of the greedy solver), ``exact`` or
    ``monte-carlo``;
    ``episodes`` and ``seed`` are the Monte Carlo's. Bad input is a ``ValueError`` naming
    the problem. The computation runs with the GIL released.
    """
    if isinstance(max_steps, int):
        max_steps = [max_steps]
    if isinstance(limit_multiplier, (int, float)):
        limit_multiplier = [float(limit_multiplier)]
    return json.loads(
        _native.ceiling(
            env,
            adversary,
            anti_goal,
            None if max_steps is None else list(max_steps),
            None if limit_multiplier is None else [float(m) for m in limit_multiplier],
            method,
            episodes,
            seed,
        )
    )
