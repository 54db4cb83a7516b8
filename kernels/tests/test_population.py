"""The JAX population learner's own contract (kernels/igoal_kernels/population.py). Its
equality with igoal's faer learner is held on the Rust side
(src/algo/population/tests.rs: one_population_update_is_each_members_faer_update)."""

import numpy as np
import pytest

pop = pytest.importorskip("igoal_kernels.population", reason="needs JAX (kernels venv)")


def batch(shape, members, rows, seed):
    rng = np.random.default_rng(seed)
    inputs = (rng.random((members, 2 * rows, shape.input_len)) < 0.3).astype(np.float32)
    actions = rng.integers(0, shape.num_actions, (members, rows))
    rewards = -(rng.random((members, rows)) < 0.7).astype(np.float32)
    return inputs, actions, rewards, rewards == 0.0


def parameters(shape, members, seed):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-0.3, 0.3, (members, shape.count)) * shape.mask()).astype(np.float32)


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="head"):
        pop.Shape((4, 8, 2), head="triple")
    with pytest.raises(ValueError, match="separate value stream needs"):
        pop.Shape((4, 2), head="dueling", value_stream="separate")
    with pytest.raises(ValueError, match="even hidden widths"):
        pop.Shape((4, 7, 2), head="dueling", value_stream="separate")
    shape = pop.Shape((4, 8, 2))
    with pytest.raises(ValueError, match=r"expected \[members, 58\]"):
        pop.Population(shape, np.zeros((2, 57), np.float32))
    population = pop.Population(shape, parameters(shape, 2, 0))
    inputs, actions, rewards, terminated = batch(shape, 2, 8, 1)
    with pytest.raises(ValueError, match="expected"):
        population.update(inputs[:, :, :3], actions, rewards, terminated, 1e-3, 0.9, 10.0)


def test_the_separate_streams_mask_is_block_diagonal_after_the_first_layer():
    shape = pop.Shape((3, 4, 2), head="dueling", value_stream="separate")
    mask = shape.mask()
    first = mask[: 4 * 3]
    assert first.all()
    last = mask[4 * 3 + 4 : 4 * 3 + 4 + 3 * 4].reshape(3, 4)
    # Row 0 is V: it reads the value block (units 2, 3); the advantages the first half.
    np.testing.assert_array_equal(last, [[0, 0, 1, 1], [1, 1, 0, 0], [1, 1, 0, 0]])


def test_identical_members_stay_identical_and_learning_lowers_the_td_error():
    shape = pop.Shape((6, 16, 3), head="dueling")
    one = parameters(shape, 1, 3)
    population = pop.Population(shape, np.repeat(one, 3, axis=0))
    data = batch(shape, 1, 32, 4)
    stacked = tuple(np.repeat(array, 3, axis=0) for array in data)
    first = population.update(*stacked, learning_rate=1e-2, gamma=0.0, max_grad_norm=np.inf)
    assert first[0] == first[1] == first[2]
    for _ in range(200):
        last = population.update(*stacked, learning_rate=1e-2, gamma=0.0, max_grad_norm=np.inf)
    online = population.parameters()[0]
    np.testing.assert_array_equal(online[0], online[2])
    assert last[0] < 0.5 * first[0], (first, last)


def test_a_diverging_member_is_named_and_nothing_is_lost():
    shape = pop.Shape((4, 8, 2))
    population = pop.Population(shape, parameters(shape, 2, 5))
    inputs, actions, rewards, terminated = batch(shape, 2, 8, 6)
    population.update(inputs, actions, rewards, terminated, 1e-3, 0.9, 10.0)
    before = population.parameters()
    rewards = rewards.copy()
    rewards[1, 0] = np.inf
    with pytest.raises(FloatingPointError, match=r"members \[1\]"):
        population.update(inputs, actions, rewards, terminated, 1e-3, 0.9, 10.0)
    after = population.parameters()
    for old, new in zip(before, after):
        np.testing.assert_array_equal(old, new)


def test_members_not_chosen_keep_their_state_and_step_count():
    shape = pop.Shape((4, 8, 2))
    population = pop.Population(shape, parameters(shape, 3, 7))
    before = population.parameters()
    inputs, actions, rewards, terminated = batch(shape, 3, 8, 8)
    population.update(inputs, actions, rewards, terminated, 1e-3, 0.9, 10.0,
                      members=[True, False, True])
    population.polyak(0.5, members=[False, False, True])
    after = population.parameters()
    np.testing.assert_array_equal(after[4], [1, 0, 1])
    for old, new in zip(before[:4], after[:4]):
        np.testing.assert_array_equal(old[1], new[1])
    assert not np.array_equal(before[0][0], after[0][0])
    np.testing.assert_array_equal(after[1][0], before[1][0])  # no Polyak for member 0
    assert not np.array_equal(after[1][2], before[1][2])


def test_rounds_in_one_call_follow_the_rounds_one_by_one():
    shape = pop.Shape((4, 8, 2))
    start = parameters(shape, 2, 9)
    one_by_one, fused = pop.Population(shape, start), pop.Population(shape, start)
    rounds = [batch(shape, 2, 8, 10 + k) for k in range(3)]
    chosen = np.array([[False, True], [True, True], [True, False]])
    for k, rows in enumerate(rounds):
        one_by_one.update(*rows, 1e-3, 0.9, 10.0, members=chosen[k])
        one_by_one.polyak(0.2, members=chosen[k])
    # Member-major: member m's round k at [m, k].
    stacked = [np.stack([rows[i] for rows in rounds], axis=1) for i in range(4)]
    act = stacked[0][:, 0, :5]
    td, greedy = fused.update_many(
        *stacked, chosen.T, 1e-3, 0.9, 10.0, 0.2, True, act_inputs=act
    )
    assert td.shape == (2, 3)
    expected, got = one_by_one.parameters(), fused.parameters()
    for old, new in zip(expected[:4], got[:4]):
        np.testing.assert_allclose(old, new, atol=1e-6)
    np.testing.assert_array_equal(got[4], [2, 2])
    np.testing.assert_array_equal(greedy, fused.act(act))


# A DigitFlip(2,2)-like layout: two digits of 3 values one-hot, a raw cursor; a goal of
# two one-hot digits. Width 3 + 3 + 1 + 3 + 3 = 13.
LAYOUT = pop.Layout(offsets=(0, 3, 6, 7, 10), one_hot=(True, True, False, True, True),
                    state_len=3, width=13)


def compact_batch(members, rounds, rows, seed):
    rng = np.random.default_rng(seed)
    def rows_of(cursor):
        digits = rng.integers(0, 3, (members, rounds, rows, 2))
        if not cursor:
            return digits.astype(np.uint8)
        cursors = rng.integers(0, 2, (members, rounds, rows, 1))
        return np.concatenate([digits, cursors], axis=-1).astype(np.uint8)
    return rows_of(True), rows_of(True), rows_of(False)


def encode_on_host(states, goals):
    out = np.zeros((*states.shape[:-1], LAYOUT.width), np.float32)
    for j, (offset, one_hot) in enumerate(zip(LAYOUT.offsets, LAYOUT.one_hot)):
        values = states[..., j] if j < LAYOUT.state_len else goals[..., j - LAYOUT.state_len]
        if one_hot:
            np.put_along_axis(out, (offset + values[..., None]).astype(np.int64), 1.0, axis=-1)
        else:
            out[..., offset] = values
    return out


def test_compact_rows_encode_on_the_device_as_on_the_host():
    states, _, goals = compact_batch(2, 3, 5, 7)
    np.testing.assert_array_equal(np.asarray(pop.encode(LAYOUT, states, goals)),
                                  encode_on_host(states, goals))


def test_compact_rows_train_bit_for_bit_as_their_encoded_inputs():
    shape = pop.Shape((13, 8, 3))
    start = parameters(shape, 2, 5)
    dense, compact = pop.Population(shape, start), pop.Population(shape, start, layout=LAYOUT)
    states, next_states, goals = compact_batch(2, 3, 6, 8)
    inputs = np.concatenate([encode_on_host(states, goals), encode_on_host(next_states, goals)],
                            axis=2)
    rng = np.random.default_rng(9)
    actions = rng.integers(0, 3, (2, 3, 6))
    rewards = -(rng.random((2, 3, 6)) < 0.7).astype(np.float32)
    chosen = np.array([[True, False, True], [True, True, True]])
    rest = (actions, rewards, rewards == 0.0, chosen, 1e-2, 0.9, 10.0, 0.1, True)
    td_dense, _ = dense.update_many(inputs, *rest)
    td_compact, _ = compact.update_many((states, next_states, goals), *rest)
    np.testing.assert_array_equal(td_dense, td_compact)
    for a, b in zip(dense.parameters(), compact.parameters()):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="compact rows of shapes"):
        compact.update_many((states, next_states, goals[..., :1]), *rest)
    with pytest.raises(ValueError, match="encodes rows of 13 inputs"):
        pop.Population(pop.Shape((12, 8, 3)), parameters(pop.Shape((12, 8, 3)), 2, 5),
                       layout=LAYOUT)


def test_pair_scores_are_each_members_online_td_errors():
    # EHER's scores, against a per-pair numpy forward of the online network (the faer
    # scorer's equality is held in src/algo/population/tests_eher.rs).
    shape = pop.Shape((6, 8, 3), head="dueling")
    members, observation = 2, 4
    flat = parameters(shape, members, 11)
    population = pop.Population(shape, flat)
    population.load(parameters(shape, members, 12), np.zeros_like(flat), np.zeros_like(flat),
                    np.zeros(members, np.int64))
    rng = np.random.default_rng(13)
    pairs, transitions = 7, 3
    inputs = (rng.random((members, pairs, 6)) < 0.4).astype(np.float32)
    next_inputs = (rng.random((members, transitions, 6)) < 0.4).astype(np.float32)
    transition = rng.integers(0, transitions, (members, pairs))
    actions = rng.integers(0, 3, (members, pairs))
    rewards = -(rng.random((members, pairs)) < 0.6).astype(np.float32)
    terminated = rewards == 0.0
    gamma = np.array([0.9, 0.5], np.float32)
    scores = population.score_pairs(inputs, next_inputs, transition, actions, rewards,
                                    terminated, gamma, observation)
    assert scores.shape == (members, pairs)

    def q(member, row):
        x = row
        layers = pop._layers(shape, flat[member])
        for weight, bias in layers[:-1]:
            x = np.maximum(np.asarray(weight) @ x + np.asarray(bias), 0.0)
        weight, bias = layers[-1]
        out = np.asarray(weight) @ x + np.asarray(bias)
        return out[0] + out[1:] - out[1:].mean()

    for m in range(members):
        for i in range(pairs):
            next_row = np.concatenate([next_inputs[m, transition[m, i], :observation],
                                       inputs[m, i, observation:]])
            bootstrap = 0.0 if terminated[m, i] else gamma[m] * q(m, next_row).max()
            expected = abs(rewards[m, i] + bootstrap - q(m, inputs[m, i])[actions[m, i]])
            np.testing.assert_allclose(scores[m, i], expected, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="pair transitions"):
        population.score_pairs(inputs, next_inputs, transition + transitions, actions, rewards,
                               terminated, gamma, observation)
