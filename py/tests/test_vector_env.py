"""The gymnasium contract of igoal's vector envs: spaces, shapes and dtypes, same-step
autoreset with final observations, transitions checked against a small Python oracle,
zero-copy outputs, determinism and errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import igoal

ENV_IDS = ["digitflip:4,2", "digitflip:9,4", "bitflip:8"]


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("encoding", [None, "one-hot", "raw"])
def test_gymnasium_env_checker_on_one_env(env_id, encoding):
    env = igoal.IgoalEnv(env_id, encoding=encoding)
    check_env(env, skip_render_check=True)
    env.close()


def test_env_checker_with_an_adversary():
    check_env(igoal.IgoalEnv("digitflip:5,3", adversary="random"), skip_render_check=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("encoding", [None, "one-hot"])
def test_vector_api_shapes_dtypes_and_spaces(env_id, encoding):
    n = 7
    env = igoal.IgoalVectorEnv(env_id, n, encoding=encoding)
    assert env.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert isinstance(env, gym.vector.VectorEnv)
    assert env.num_envs == n
    assert isinstance(env.single_action_space, gym.spaces.Discrete)
    assert set(env.single_observation_space.spaces) == {
        "observation",
        "desired_goal",
        "achieved_goal",
    }
    obs, info = env.reset(seed=3)
    assert info == {}
    assert env.observation_space.contains(obs)
    dtype = np.uint8 if encoding is None else np.float32
    for key, space in env.single_observation_space.spaces.items():
        assert obs[key].shape == (n, *space.shape)
        assert obs[key].dtype == dtype
    env.action_space.seed(0)
    for _ in range(40):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert reward.shape == terminated.shape == truncated.shape == (n,)
        assert reward.dtype == np.float32
        assert terminated.dtype == truncated.dtype == np.bool_
        assert not np.any(terminated & truncated)
        assert set(np.unique(reward)) <= {0.0, -1.0}
    env.close()
    assert env.closed


def _digit_flip_step(state, action, n, r):
    """The oracle: DigitFlip without an adversary, on one compact state row `[v | p | q]`
    (the adversary cursor `q` is in the row whatever the adversary kind; without one it
    stays put)."""
    digits, cursor, adversary_cursor = list(state[:n]), int(state[n]), int(state[n + 1])
    if action == 0:
        digits[cursor] = (digits[cursor] + 1) % (r + 1)
    else:
        cursor = (cursor + 1) % n
    return np.array(digits + [cursor, adversary_cursor], dtype=np.uint8)


@pytest.mark.parametrize("n,r", [(3, 1), (4, 2)])
def test_same_step_autoreset_against_an_oracle(n, r):
    num_envs, limit = 16, n * (r + 1) + n
    env = igoal.DigitFlipVectorEnv(n, r, num_envs, copy=True)
    obs, _ = env.reset(seed=11)
    rng = np.random.default_rng(0)
    lengths = np.zeros(num_envs, dtype=int)
    finished = 0
    for _ in range(300):
        actions = rng.integers(0, 2, num_envs)
        new_obs, reward, terminated, truncated, info = env.step(actions)
        lengths += 1
        done = terminated | truncated
        if done.any():
            assert info["_final_obs"].dtype == np.bool_
            np.testing.assert_array_equal(info["_final_obs"], done)
            np.testing.assert_array_equal(info["_final_info"], done)
            np.testing.assert_array_equal(info["final_info"]["is_success"], terminated)
        else:
            assert info == {}
        for i in range(num_envs):
            expected = _digit_flip_step(obs["observation"][i], actions[i], n, r)
            goal = obs["desired_goal"][i]
            success = np.array_equal(expected[:n], goal)
            assert reward[i] == (0.0 if success else -1.0)
            assert terminated[i] == success
            assert truncated[i] == (not success and lengths[i] == limit)
            if done[i]:
                final = info["final_obs"][i]
                np.testing.assert_array_equal(final["observation"], expected)
                np.testing.assert_array_equal(final["desired_goal"], goal)
                np.testing.assert_array_equal(final["achieved_goal"], expected[:n])
                assert not np.array_equal(new_obs["observation"][i][:n], new_obs["desired_goal"][i])
                lengths[i] = 0
                finished += 1
            else:
                assert info.get("final_obs", [None] * num_envs)[i] is None
                np.testing.assert_array_equal(new_obs["observation"][i], expected)
                np.testing.assert_array_equal(new_obs["desired_goal"][i], goal)
            np.testing.assert_array_equal(
                new_obs["achieved_goal"][i], new_obs["observation"][i][:n]
            )
        obs = new_obs
    assert finished > num_envs


def test_outputs_are_zero_copy_views_of_rust_buffers():
    env = igoal.DigitFlipVectorEnv(9, 4, 64)
    first, _ = env.reset(seed=0)
    second, reward, terminated, truncated, _ = env.step(np.zeros(64, dtype=np.int64))
    third, reward2, terminated2, truncated2, _ = env.step(np.ones(64, dtype=np.int64))
    for key in first:
        assert np.shares_memory(first[key], second[key])
        assert np.shares_memory(second[key], third[key])
    for before, after in [(reward, reward2), (terminated, terminated2), (truncated, truncated2)]:
        assert np.shares_memory(before, after)
    for array in [*third.values(), reward2, terminated2, truncated2]:
        assert isinstance(array.base, igoal._native.VecEnvCore)
        assert array.base is env._core
        assert not array.flags.owndata
        assert not array.flags.writeable
        with pytest.raises(ValueError):
            array.setflags(write=True)
    # The views are overwritten in place: the first observation now shows the third.
    np.testing.assert_array_equal(first["observation"], third["observation"])


def test_copy_mode_returns_fresh_arrays():
    env = igoal.DigitFlipVectorEnv(4, 2, 8, copy=True)
    first, _ = env.reset(seed=0)
    kept = {key: value.copy() for key, value in first.items()}
    second, reward, *_ = env.step(np.ones(8, dtype=np.int64))
    assert first["observation"].flags.owndata and reward.flags.owndata
    assert not np.shares_memory(first["observation"], second["observation"])
    for key in first:
        np.testing.assert_array_equal(first[key], kept[key])


def test_encoded_observations_and_network_input():
    compact = igoal.DigitFlipVectorEnv(4, 2, 5)
    encoded = igoal.DigitFlipVectorEnv(4, 2, 5, encoding="one-hot")
    c, _ = compact.reset(seed=5)
    e, _ = encoded.reset(seed=5)
    # One-hot: digits (4 x 3), then the agent's and the adversary's cursors (4 each);
    # goals 4 x 3.
    assert e["observation"].shape == (5, 20) and e["desired_goal"].shape == (5, 12)
    np.testing.assert_array_equal(e["observation"][:, :12].reshape(5, 4, 3).argmax(-1), c["observation"][:, :4])
    np.testing.assert_array_equal(e["observation"][:, 12:16].argmax(-1), c["observation"][:, 4])
    np.testing.assert_array_equal(e["observation"][:, 16:].argmax(-1), c["observation"][:, 5])
    np.testing.assert_array_equal(e["desired_goal"].reshape(5, 4, 3).argmax(-1), c["desired_goal"])
    np.testing.assert_array_equal(
        encoded.network_input, np.concatenate([e["observation"], e["desired_goal"]], axis=1)
    )
    assert np.shares_memory(encoded.network_input, e["observation"])
    raw = igoal.DigitFlipVectorEnv(4, 2, 5, encoding="raw")
    o, _ = raw.reset(seed=5)
    np.testing.assert_array_equal(o["observation"], c["observation"].astype(np.float32))


@pytest.mark.parametrize("encoding", [None, "one-hot", "raw"])
def test_compute_reward_is_batched_and_matches_step_rewards(encoding):
    env = igoal.DigitFlipVectorEnv(3, 1, 32, encoding=encoding, copy=True)
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    checked_success = 0
    for _ in range(100):
        obs, reward, terminated, truncated, info = env.step(rng.integers(0, 2, 32))
        done = terminated | truncated
        achieved = obs["achieved_goal"].copy()
        desired = obs["desired_goal"].copy()
        for i in np.flatnonzero(done):
            achieved[i] = info["final_obs"][i]["achieved_goal"]
            desired[i] = info["final_obs"][i]["desired_goal"]
        recomputed = env.compute_reward(achieved, desired, info)
        assert recomputed.dtype == np.float32 and recomputed.shape == (32,)
        np.testing.assert_array_equal(recomputed, reward)
        checked_success += int(terminated.sum())
    assert checked_success > 0
    # HER-style relabelling: every achieved goal is a success for itself.
    np.testing.assert_array_equal(env.compute_reward(achieved, achieved, None), np.zeros(32))
    # Leading batch dimensions are kept; a single goal gives a scalar.
    assert env.compute_reward(achieved.reshape(4, 8, -1), desired.reshape(4, 8, -1), None).shape == (4, 8)
    assert env.compute_reward(achieved[0], achieved[0], None) == 0.0


def test_same_seed_same_batch_other_seed_another():
    def rollout(seed):
        env = igoal.DigitFlipVectorEnv(5, 3, 16, adversary="random", copy=True)
        obs, _ = env.reset(seed=seed)
        trace = [obs["observation"]]
        for step in range(30):
            obs, reward, *_ = env.step(np.full(16, step % 2))
            trace += [obs["observation"], reward]
        return np.concatenate([t.ravel() for t in trace])

    np.testing.assert_array_equal(rollout(7), rollout(7))
    assert not np.array_equal(rollout(7), rollout(8))


def test_reset_without_seed_draws_from_np_random():
    env = igoal.BitFlipVectorEnv(16, 4, copy=True)
    a, _ = env.reset(seed=1)
    b, _ = env.reset()
    c, _ = env.reset(seed=1)
    d, _ = env.reset()
    np.testing.assert_array_equal(a["observation"], c["observation"])
    np.testing.assert_array_equal(b["observation"], d["observation"])
    assert not np.array_equal(a["observation"], b["observation"])


def test_rust_errors_become_value_errors_with_the_rust_message():
    with pytest.raises(ValueError, match="unknown env family `nope`"):
        igoal.IgoalVectorEnv("nope:3", 4)
    with pytest.raises(ValueError, match="r must be in 1..=254"):
        igoal.IgoalVectorEnv("digitflip:4,300", 4)
    with pytest.raises(ValueError, match="no adversary slot"):
        igoal.IgoalVectorEnv("bitflip:8", 4, adversary="random")
    with pytest.raises(ValueError, match="is not one of none, random"):
        igoal.IgoalVectorEnv("digitflip:4,2", 4, adversary="sneaky")
    env = igoal.DigitFlipVectorEnv(4, 2, 3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action 2 is out of range; digitflip:4,2"):
        env.step(np.array([0, 2, 1]))
    with pytest.raises(ValueError, match="action -1 is out of range"):
        env.step(np.array([0, -1, 1]))
    with pytest.raises(ValueError, match="integers"):
        env.step(np.array([0.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        env.step(np.array([0, 1]))
    with pytest.raises(TypeError, match="one int"):
        env.reset(seed=[1, 2, 3])


def test_closed_env_refuses_to_step_but_views_stay_valid():
    env = igoal.DigitFlipVectorEnv(4, 2, 3)
    obs, _ = env.reset(seed=0)
    kept = obs["observation"].copy()
    env.close()
    with pytest.raises(ValueError, match="closed"):
        env.step(np.zeros(3, dtype=np.int64))
    del env
    np.testing.assert_array_equal(obs["observation"], kept)


def test_gymnasium_vector_wrappers_accept_it():
    env = gym.wrappers.vector.RecordEpisodeStatistics(igoal.DigitFlipVectorEnv(3, 1, 8))
    env.reset(seed=0)
    episodes = 0
    for _ in range(50):
        *_, info = env.step(env.action_space.sample())
        if "episode" in info:
            episodes += int(info["_episode"].sum())
    assert episodes > 0
