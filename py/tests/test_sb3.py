"""``igoal.sb3.SB3VecEnv``: the Rust batch env under Stable-Baselines3's ``VecEnv`` API,
checked against the gymnasium vector env (the same transitions) and SB3's ``infos``
contract, with SB3's own checks and wrappers, and a short DQN + HER training on it.

Stable-Baselines3 brings PyTorch (several GB from PyPI), so it is an optional extra
(``igoal[sb3]``; ``IGOAL_TEST_SB3=1 py/setup_venv.sh`` installs it): without it these tests
are reported as skipped."""

from __future__ import annotations

import numpy as np
import pytest

sb3 = pytest.importorskip(
    "stable_baselines3",
    reason="stable-baselines3 is not installed (IGOAL_TEST_SB3=1 py/setup_venv.sh, or pip install 'igoal[sb3]')",
)

from stable_baselines3 import DQN, HerReplayBuffer  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402
from stable_baselines3.common.vec_env import VecCheckNan, VecEnv, VecMonitor  # noqa: E402

import igoal  # noqa: E402
from igoal.sb3 import SB3VecEnv  # noqa: E402


def test_sb3s_env_checker_passes_on_the_single_env():
    # What SB3 checks of one env (goal-env dict observations, compute_reward batched).
    check_env(igoal.IgoalEnv("digitflip:5,3"), warn=True)
    check_env(igoal.IgoalEnv("bitflip:6", encoding="one-hot"), warn=True)


@pytest.mark.parametrize("env_id,encoding", [("digitflip:4,2", None), ("bitflip:5", "one-hot")])
def test_transitions_and_infos_match_the_gymnasium_vector_env(env_id, encoding):
    """Seeded alike, the adapter and ``IgoalVectorEnv`` give the same observations, rewards
    and dones, and the adapter's infos follow SB3's ``DummyVecEnv`` contract: a done env's
    ``terminal_observation`` is the episode's last observation, ``TimeLimit.truncated`` is
    truncated-and-not-terminated, ``is_success`` is terminated."""
    n = 6
    ours = SB3VecEnv(env_id, n, encoding=encoding)
    reference = igoal.IgoalVectorEnv(env_id, n, encoding=encoding, copy=True)
    assert isinstance(ours, VecEnv)
    assert ours.num_envs == n
    assert ours.observation_space == reference.single_observation_space
    assert ours.action_space == reference.single_action_space
    ours.seed(9)
    obs = ours.reset()
    ref_obs, _ = reference.reset(seed=9)
    _assert_obs_equal(obs, ref_obs)
    rng = np.random.default_rng(0)
    done_seen = truncated_seen = success_seen = 0
    for _ in range(200):
        actions = rng.integers(0, ours.action_space.n, n)
        obs, rewards, dones, infos = ours.step(actions)
        ref_obs, ref_rewards, terminated, truncated, ref_info = reference.step(actions)
        _assert_obs_equal(obs, ref_obs)
        np.testing.assert_array_equal(rewards, ref_rewards)
        np.testing.assert_array_equal(dones, terminated | truncated)
        assert dones.dtype == np.bool_ and rewards.dtype == np.float32
        assert isinstance(infos, list) and len(infos) == n
        for i, info in enumerate(infos):
            assert info["is_success"] == bool(terminated[i])
            assert info["TimeLimit.truncated"] == bool(truncated[i] and not terminated[i])
            if dones[i]:
                _assert_obs_equal(info["terminal_observation"], ref_info["final_obs"][i])
                done_seen += 1
                truncated_seen += int(info["TimeLimit.truncated"])
                success_seen += int(info["is_success"])
            else:
                assert "terminal_observation" not in info
    assert done_seen > n and truncated_seen > 0 and success_seen > 0
    ours.close()


def _assert_obs_equal(a, b):
    assert set(a) == set(b) == {"observation", "desired_goal", "achieved_goal"}
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_observations_are_fresh_copies():
    env = SB3VecEnv("digitflip:4,2", 4)
    first = env.reset()
    kept = {key: value.copy() for key, value in first.items()}
    second, rewards, *_ = env.step(np.ones(4, dtype=np.int64))
    for key in first:
        assert first[key].flags.owndata and first[key].flags.writeable
        assert not np.shares_memory(first[key], second[key])
        np.testing.assert_array_equal(first[key], kept[key])
    assert rewards.flags.owndata


def test_seed_fixes_the_batch_and_sb3s_api_around_it():
    env = SB3VecEnv("digitflip:5,3", 8, adversary="random")
    assert env.seed(3) == list(range(3, 11))
    a = env.reset()
    env.seed(3)
    b = env.reset()
    env.seed(4)
    c = env.reset()
    np.testing.assert_array_equal(a["observation"], b["observation"])
    assert not np.array_equal(a["observation"], c["observation"])
    # Attributes of the batch env, once per index asked.
    assert env.get_attr("render_mode") == [None] * 8
    assert env.get_attr("env_id", indices=[1, 2]) == ["digitflip:5,3"] * 2
    assert env.has_attr("igoal_spec") and not env.has_attr("nope")
    assert env.env_is_wrapped(VecMonitor) == [False] * 8
    with pytest.raises(ValueError, match="share their attributes"):
        env.set_attr("copy", True, indices=[0])
    with pytest.raises(AttributeError, match="only methods that act the same"):
        env.env_method("reset", indices=[0])
    with pytest.raises(IndexError, match="out of range for 8 envs"):
        env.get_attr("env_id", indices=[8])
    with pytest.raises(RuntimeError, match="step_async"):
        env.step_wait()


def test_env_method_compute_reward_is_what_her_calls():
    env = SB3VecEnv("digitflip:4,2", 4)
    obs = env.reset()
    achieved = np.repeat(obs["achieved_goal"], 3, axis=0).astype(np.float32)
    desired = np.repeat(obs["desired_goal"], 3, axis=0).astype(np.float32)
    (rewards,) = env.env_method("compute_reward", achieved, desired, [{}] * 12, indices=[0])
    np.testing.assert_array_equal(
        rewards, np.where((achieved == desired).all(axis=1), 0.0, -1.0).astype(np.float32)
    )
    (zeros,) = env.env_method("compute_reward", achieved, achieved, None, indices=[0])
    np.testing.assert_array_equal(zeros, np.zeros(12, dtype=np.float32))


def test_constructor_errors_are_named():
    with pytest.raises(TypeError, match="needs num_envs"):
        SB3VecEnv("digitflip:4,2")
    with pytest.raises(TypeError, match="takes the env as it is"):
        SB3VecEnv(igoal.DigitFlipVectorEnv(4, 2, 3), 3)
    with pytest.raises(TypeError, match="an igoal env id or an IgoalVectorEnv"):
        SB3VecEnv(3)
    with pytest.raises(ValueError, match="unknown env family"):
        SB3VecEnv("nope:3", 2)
    adapted = SB3VecEnv(igoal.DigitFlipVectorEnv(4, 2, 3))
    assert adapted.num_envs == 3


def test_vec_check_nan_and_vec_monitor_wrap_it():
    env = VecMonitor(VecCheckNan(SB3VecEnv("digitflip:3,1", 8), raise_exception=True))
    env.seed(0)
    env.reset()
    rng = np.random.default_rng(1)
    episodes = 0
    for _ in range(100):
        *_, infos = env.step(rng.integers(0, 2, 8))
        episodes += sum("episode" in info for info in infos)
    assert episodes > 8


def test_a_short_dqn_with_her_trains_on_it():
    """SB3's DQN with its HER buffer on the batch (8 envs), 800 env steps (100 batch steps):
    it runs through SB3's collect/relabel/train loop, and the relabelled rewards come from
    the batch's compute_reward."""
    import torch

    # One thread: on a shared 2-core machine torch's pool only contends with other jobs.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _train_and_check()
    finally:
        torch.set_num_threads(threads)


def _train_and_check():
    env = VecMonitor(SB3VecEnv("digitflip:3,1", 8, encoding="one-hot"))
    model = DQN(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        learning_starts=200,
        learning_rate=1e-3,
        batch_size=32,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=100,
        exploration_fraction=0.5,
        policy_kwargs={"net_arch": [32]},
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=800)
    assert model.num_timesteps >= 800
    buffer = model.replay_buffer
    assert isinstance(buffer, HerReplayBuffer) and buffer.size() > 0
    # Greedy actions for a batch of observations, through the adapter's spaces.
    obs = env.reset()
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (8,) and set(np.unique(actions)) <= {0, 1}
    # The relabelled samples carry the batch's rewards: 0 where achieved == desired.
    samples = buffer.sample(64, env=None)
    achieved = samples.next_observations["achieved_goal"].numpy()
    desired = samples.observations["desired_goal"].numpy()
    expected = np.where((achieved == desired).all(axis=1), 0.0, -1.0)
    np.testing.assert_array_equal(samples.rewards.numpy().ravel(), expected)
