"""Snapshots: a trained network read back with Python's safetensors package gives, by
hand in numpy, exactly the Q-values and greedy actions igoal's loaded policy computes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from safetensors import safe_open
from safetensors.numpy import load_file

import igoal


@pytest.fixture(scope="module")
def snapshot(tmp_path_factory):
    from conftest import tiny_config

    out = tmp_path_factory.mktemp("policy") / "run"
    config = tiny_config(seeds=1)
    config["dqn"]["hidden"] = [32, 16]
    result = igoal.train(config, out)
    return result["seeds"][0]["snapshot"], config


def numpy_q_values(path, inputs):
    tensors = load_file(str(path))
    with safe_open(str(path), framework="numpy") as handle:
        meta = handle.metadata()
    sizes = json.loads(meta["layer_sizes"])
    activations = inputs.astype(np.float32)
    for layer in range(len(sizes) - 1):
        weight = tensors[f"layers.{layer}.weight"]
        bias = tensors[f"layers.{layer}.bias"]
        assert weight.shape == (sizes[layer + 1], sizes[layer]) and weight.dtype == np.float32
        activations = activations @ weight.T + bias
        if layer < len(sizes) - 2:
            activations = np.maximum(activations, 0.0)
    return activations, meta


def test_snapshot_round_trip_through_python_safetensors(snapshot):
    path, config = snapshot
    policy = igoal.load_policy(path)
    encoded = igoal.IgoalVectorEnv(config["env"], 64, encoding="one-hot", copy=True)
    compact = igoal.IgoalVectorEnv(config["env"], 64, copy=True)
    e, _ = encoded.reset(seed=9)
    c, _ = compact.reset(seed=9)
    expected, meta = numpy_q_values(path, encoded.network_input)
    assert meta["format"] == "igoal.nn.mlp" and meta["env_id"] == config["env"]

    from_encoded = policy.q_values(encoded.network_input)
    from_compact = policy.q_values(c["observation"], c["desired_goal"])
    assert from_encoded.shape == (64, 2) and from_encoded.dtype == np.float32
    np.testing.assert_allclose(from_encoded, expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(from_compact, from_encoded)
    np.testing.assert_array_equal(policy.q_values(c), from_encoded)
    # Strided views (achieved_goal is a view of the observation rows) are read as they are.
    views, _ = igoal.IgoalVectorEnv(config["env"], 64).reset(seed=9)
    assert not views["achieved_goal"].flags.c_contiguous
    np.testing.assert_array_equal(
        policy.q_values(views["observation"], views["achieved_goal"]),
        policy.q_values(c["observation"], c["achieved_goal"]),
    )
    np.testing.assert_array_equal(policy.q_values(e), from_encoded)
    np.testing.assert_array_equal(policy.q_values(e["observation"], e["desired_goal"]), from_encoded)
    actions = policy.act(c["observation"], c["desired_goal"])
    assert actions.dtype == np.int64
    # Ties (none expected with trained floats) would go to the lowest action, as argmax does.
    np.testing.assert_array_equal(actions, expected.argmax(axis=1))


def test_policy_metadata_and_acting_in_the_env(snapshot):
    path, config = snapshot
    policy = igoal.load_policy(path)
    meta = policy.metadata
    assert meta["env_id"] == config["env"]
    assert meta["training_step"] == config["steps"]
    assert meta["layer_sizes"] == [32, 32, 16, 2]
    assert meta["encoding"] == "one-hot"
    assert meta["seed"] == 0 and meta["algo"] == config.get("algo", "her")
    assert meta["adversary"] == "none" and meta["parent_run"] == str(path.parent.parent)
    assert policy.num_actions == 2 and policy.input_size == 32
    env = igoal.IgoalVectorEnv(config["env"], 16)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step(policy.act(obs["observation"], obs["desired_goal"]))


def test_policy_errors(snapshot, tmp_path):
    path, _ = snapshot
    policy = igoal.load_policy(path)
    with pytest.raises(ValueError, match="network inputs have 3 columns"):
        policy.q_values(np.zeros((2, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="observation rows have 9 elements"):
        policy.act(np.zeros((2, 9), dtype=np.uint8), np.zeros((2, 4), dtype=np.uint8))
    with pytest.raises(OSError):
        igoal.load_policy(tmp_path / "missing.safetensors")
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="broken.safetensors"):
        igoal.load_policy(broken)


def test_a_snapshot_or_a_pool_as_the_vector_envs_adversary(snapshot, tmp_path):
    path, config = snapshot
    moves = {}
    for adversary in ["none", f"snapshot:{path}", f"pool:{path.parent}"]:
        env = igoal.IgoalVectorEnv(config["env"], 16, adversary=adversary, copy=True)
        obs, _ = env.reset(seed=3)
        rows = []
        for _ in range(12):
            # The agent only moves its cursor: the digits change only by the adversary's flips.
            obs, *_ = env.step(np.ones(16, dtype=np.int64))
            rows.append(obs["observation"])
        moves[adversary] = np.stack(rows)
    assert not np.array_equal(moves["none"], moves[f"snapshot:{path}"])
    # A pool of one snapshot is that snapshot.
    np.testing.assert_array_equal(moves[f"snapshot:{path}"], moves[f"pool:{path.parent}"])
    with pytest.raises(ValueError, match="holds no"):
        igoal.IgoalVectorEnv(config["env"], 4, adversary=f"pool:{tmp_path}")
    with pytest.raises(ValueError, match="names no network"):
        igoal.IgoalVectorEnv(config["env"], 4, adversary="policy")
