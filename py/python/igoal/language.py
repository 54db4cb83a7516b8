"""CLEVR-Play's language goals: the 80 questions about the five spheres, answered by Rust.

A goal is a triple ``(subject, relation, anchor)`` of two different sphere colours (``red``,
``blue``, ``green``, ``purple``, ``cyan``, the env's object order) and a relation
(``left-of``, ``right-of``, ``front-of``, ``behind``); 5 x 4 x 4 = 80 triples, each with a
stable index in ``0..80`` (``TRIPLES[i]``). Every form names the subject first::

    >>> from igoal import language
    >>> language.TRIPLES[0]
    'red left-of blue'
    >>> language.text(0)
    'is there a red sphere left of the blue sphere?'
    >>> language.index("is there a red sphere left of the blue sphere?")
    0

The predicate (the same Rust code the ``clevr-play:language`` env and its hindsight
relabelling run): with ``d`` the subject's centre minus the anchor's, ``(subject, R,
anchor)`` holds iff ``unit(d) . d_R > 0.6`` and ``|d| < 0.7``, both strict, where ``d_R`` is
-x for left, +x right, +y front, -y behind. See ``docs/envs.md`` ("CLEVR-Play language goals") in the repository.

State rows are CLEVR-Play's ``[rows, 24]`` float32 rows: player x, y, the spheres' x, y in
colour order, then the 12 velocities.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from igoal import _native

_TRIPLES: list[tuple[str, str]] = _native.language_triples()

#: The compact form of every triple, in index order (``"red left-of blue"``, ...).
TRIPLES: tuple[str, ...] = tuple(compact for compact, _ in _TRIPLES)
#: The question of every triple, in index order.
QUESTIONS: tuple[str, ...] = tuple(question for _, question in _TRIPLES)
#: How many triples there are.
NUM_TRIPLES: int = len(TRIPLES)


def index(goal: str | int) -> int:
    """The index of a triple given in its compact form, as its question, or as an index.

    Raises ``ValueError`` naming the accepted forms for anything else.
    """
    return _native.language_parse(str(goal))


def text(goal: str | int) -> str:
    """The question of a triple: ``"is there a red sphere left of the blue sphere?"``."""
    return QUESTIONS[index(goal)]


def compact(goal: str | int) -> str:
    """The compact form of a triple: ``"red left-of blue"``."""
    return TRIPLES[index(goal)]


def _rows(states: Any, name: str) -> np.ndarray:
    rows = np.asarray(states, dtype=np.float32)
    if rows.ndim == 1:
        rows = rows[np.newaxis, :]
    if rows.ndim != 2:
        raise ValueError(f"{name}: pass one state row or a 2-D array of rows, got shape {rows.shape}")
    return rows


def holds(states: Any) -> np.ndarray:
    """Which triples hold in each state row: ``[rows, 80]`` bool (one row for a 1-D row)."""
    return _native.language_holds(_rows(states, "states"))


def became_true(before: Any, after: Any) -> np.ndarray:
    """Which triples each transition made true: hold after it, not before. ``[rows, 80]``
    bool; these are the achieved goals that hindsight instruction relabelling uses."""
    return _native.language_became_true(_rows(before, "before"), _rows(after, "after"))


def describe(states: Any) -> list[list[str]]:
    """The questions answered "yes" in each state row, as text, for display."""
    return [[QUESTIONS[i] for i in np.flatnonzero(row)] for row in holds(states)]


__all__ = [
    "NUM_TRIPLES",
    "QUESTIONS",
    "TRIPLES",
    "became_true",
    "compact",
    "describe",
    "holds",
    "index",
    "text",
]
