"""igoal.language: the 80 triples, their forms, and the predicate against a numpy
reference written from the contract (unit vector, dot product, Euclidean norm)."""

from __future__ import annotations

import numpy as np
import pytest

from igoal import language

COLOURS = ["red", "blue", "green", "purple", "cyan"]
DIRECTIONS = {"left-of": (-1.0, 0.0), "right-of": (1.0, 0.0), "front-of": (0.0, 1.0), "behind": (0.0, -1.0)}


def reference(states: np.ndarray) -> np.ndarray:
    """``[rows, 80]``: triple i holds iff unit(subject - anchor) . d_R > 0.6 and |d| < 0.7."""
    out = np.zeros((len(states), language.NUM_TRIPLES), dtype=bool)
    for i, triple in enumerate(language.TRIPLES):
        subject, relation, anchor = triple.split()
        s, a = COLOURS.index(subject), COLOURS.index(anchor)
        d = states[:, 2 + 2 * s : 4 + 2 * s].astype(np.float64) - states[:, 2 + 2 * a : 4 + 2 * a]
        norm = np.hypot(d[:, 0], d[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            cosine = (d @ np.array(DIRECTIONS[relation])) / norm
        out[:, i] = (norm > 0) & (cosine > 0.6) & (norm < 0.7)
    return out


def scenes(rows: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    states = np.zeros((rows, 24), dtype=np.float32)
    states[:, :12] = rng.uniform(-0.7, 0.7, size=(rows, 12))
    states[:, 12:] = rng.normal(size=(rows, 12))
    return states


def test_the_80_triples_are_distinct_and_round_trip_through_every_form():
    assert language.NUM_TRIPLES == 80
    assert len(set(language.TRIPLES)) == 80
    assert language.TRIPLES[0] == "red left-of blue"
    assert language.TRIPLES[79] == "cyan behind purple"
    for i, (triple, question) in enumerate(zip(language.TRIPLES, language.QUESTIONS)):
        assert language.index(triple) == i
        assert language.index(question) == i
        assert language.index(i) == i
        assert language.text(triple) == question
        assert language.compact(question) == triple
    assert language.text("red left-of blue") == "is there a red sphere left of the blue sphere?"


@pytest.mark.parametrize("bad", ["red left-of red", "red above blue", "80", "what?"])
def test_a_bad_goal_is_a_value_error_naming_it(bad):
    with pytest.raises(ValueError, match="language goal"):
        language.index(bad)


def test_holds_matches_the_reference_on_random_scenes():
    states = scenes(4000, seed=3)
    got = language.holds(states)
    assert got.shape == (4000, 80) and got.dtype == np.bool_
    np.testing.assert_array_equal(got, reference(states))
    # Random scenes put some pairs in range: the test is not vacuous.
    assert 0 < got.sum() < got.size


def test_holds_takes_one_row_and_strided_views():
    states = scenes(64, seed=4)
    np.testing.assert_array_equal(language.holds(states[5]), reference(states[5:6]))
    wide = np.zeros((64, 48), dtype=np.float32)
    wide[:, ::2] = states
    np.testing.assert_array_equal(language.holds(wide[:, ::2]), reference(states))


def test_the_boundaries_are_strict():
    row = np.zeros(24, dtype=np.float32)
    row[2:12] = [0.0, 0.0, 5.0, 5.0, -5.0, 5.0, 5.0, -5.0, -5.0, -5.0]  # red at 0, others away
    blue_left_of_red = language.index("blue left-of red")

    def blue_at(x: float, y: float) -> bool:
        row[4:6] = [x, y]
        return bool(language.holds(row)[0, blue_left_of_red])

    assert blue_at(-0.5, 0.0)
    # No float is 0.7: float32(0.7) is 0.69999999 (in range), the next one up 0.70000005.
    assert blue_at(-0.7, 0.0)
    assert not blue_at(np.nextafter(np.float32(-0.7), np.float32(-1)), 0.0)
    # The cone's edge: cos = 0.6 exactly (a 3-4-5 triangle, exact in float32) is outside.
    assert not blue_at(-0.375, 0.5)
    assert blue_at(-0.375, 0.49)
    assert np.array_equal(language.holds(row), reference(row[np.newaxis, :]))


def test_converse_relations_agree():
    held = language.holds(scenes(2000, seed=5))
    converse = {"left-of": "right-of", "right-of": "left-of", "front-of": "behind", "behind": "front-of"}
    for i, triple in enumerate(language.TRIPLES):
        subject, relation, anchor = triple.split()
        j = language.index(f"{anchor} {converse[relation]} {subject}")
        np.testing.assert_array_equal(held[:, i], held[:, j])


def test_became_true_is_after_and_not_before():
    before, after = scenes(3000, seed=6), scenes(3000, seed=7)
    got = language.became_true(before, after)
    np.testing.assert_array_equal(got, reference(after) & ~reference(before))
    assert got.any()
    assert not language.became_true(after, after).any()


def test_describe_lists_the_questions_that_hold():
    states = scenes(10, seed=8)
    held = reference(states)
    for row, questions in zip(held, language.describe(states)):
        assert questions == [language.QUESTIONS[i] for i in np.flatnonzero(row)]


def test_wrong_shapes_are_refused_with_the_row_layout():
    with pytest.raises(ValueError, match="24 columns"):
        language.holds(np.zeros((3, 12), dtype=np.float32))
    with pytest.raises(ValueError, match="row for row"):
        language.became_true(scenes(3, 0), scenes(4, 0))
