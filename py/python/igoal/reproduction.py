"""``igoal.reproduce``: the paper's experiment sets, as ``igoal reproduce`` runs them."""

from __future__ import annotations

import json
import os
from typing import Any

from igoal import _native


def reproduce(
    name: str,
    out: str | os.PathLike,
    smoke: bool = False,
    learner: str = "faer",
    threads: int | None = None,
) -> list[dict[str, Any]]:
    """Runs experiment set ``name`` (``difficulty-map``, ``her-hard``, ``mixins``,
    ``comparisons``, ``igoal``, ``competent``, ``control``, ``language``) or a group (``all``,
    ``digitflip``, ``clevr-play``) into ``out``, a folder per set, exactly as
    ``igoal reproduce NAME --out OUT`` does: ``smoke`` is ``--smoke`` (a tiny budget),
    ``learner`` ``--learner`` (``jax``: each run's seeds as one JAX population on the GPU
    where there is one; the runs it does not train stay on ``faer``, each named on stderr),
    ``threads`` ``--threads``. Returns one summary per set, the list ``igoal reproduce
    --json`` prints: ``name``, ``folder``, ``seconds`` and ``presets`` (per preset, its
    variants' median final success). Bad input is a ``ValueError`` naming the problem; the
    training runs with the GIL released.
    """
    text = _native.reproduce(str(name), os.fspath(out), bool(smoke), str(learner), threads)
    return json.loads(text)
