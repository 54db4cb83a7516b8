"""igoal's gymnasium ids: ``gym.make`` / ``gym.make_vec`` on them, and gymnasium's
``check_env`` with the spec that registration gives (it remakes the env from it)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import igoal
from igoal.registration import ENV_IDS


def test_ids_are_registered_on_import():
    for env_id in ENV_IDS:
        assert env_id in gym.registry
    assert set(ENV_IDS) == {"igoal/DigitFlip-v0", "igoal/BitFlip-v0"}
    # Registering again (a reload) keeps the one entry and warns about nothing.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        igoal.register_envs()


@pytest.mark.parametrize(
    "env_id,kwargs,igoal_id",
    [
        ("igoal/DigitFlip-v0", {"n": 5, "r": 3}, "digitflip:5,3"),
        ("igoal/DigitFlip-v0", {}, "digitflip:5,3"),
        ("igoal/DigitFlip-v0", {"n": 4, "r": 2, "encoding": "one-hot"}, "digitflip:4,2"),
        ("igoal/DigitFlip-v0", {"n": 5, "r": 3, "adversary": "random"}, "digitflip:5,3"),
        ("igoal/BitFlip-v0", {"n": 8}, "bitflip:8"),
    ],
)
def test_make_gives_an_igoal_env_with_a_spec_that_passes_check_env(env_id, kwargs, igoal_id):
    env = gym.make(env_id, **kwargs)
    assert isinstance(env.unwrapped, igoal.IgoalEnv)
    assert env.spec is not None and env.spec.id == env_id
    assert env.spec.kwargs == kwargs
    # The env truncates its own episodes: no TimeLimit wrapper on top.
    assert env.spec.max_episode_steps is None
    assert not any(isinstance(e, gym.wrappers.TimeLimit) for e in _wrappers(env))
    reference = igoal.IgoalEnv(igoal_id, **{k: v for k, v in kwargs.items() if k not in ("n", "r")})
    assert env.observation_space == reference.observation_space
    assert env.action_space == reference.action_space
    a, _ = env.reset(seed=4)
    b, _ = reference.reset(seed=4)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    # With a spec, check_env also remakes the env from it (close check) and checks
    # determinism under the spec's nondeterministic=False; it must warn about nothing.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def _wrappers(env):
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env


def test_make_vec_gives_the_rust_batch_env():
    envs = gym.make_vec("igoal/DigitFlip-v0", num_envs=6, n=4, r=2)
    assert isinstance(envs, igoal.IgoalVectorEnv)
    assert envs.env_id == "digitflip:4,2" and envs.num_envs == 6
    assert envs.spec.id == "igoal/DigitFlip-v0"
    obs, _ = envs.reset(seed=0)
    assert obs["observation"].shape == (6, 6)
    bits = gym.make_vec("igoal/BitFlip-v0", num_envs=3, n=5, copy=True)
    assert isinstance(bits, igoal.IgoalVectorEnv) and bits.env_id == "bitflip:5"
    # gymnasium's own vectorisation over the registered single env still works.
    sync = gym.make_vec("igoal/BitFlip-v0", num_envs=2, vectorization_mode="sync", n=5)
    assert isinstance(sync, gym.vector.SyncVectorEnv)
    sync.reset(seed=0)
    sync.step(np.array([0, 1]))


def test_bad_arguments_are_named_errors():
    with pytest.raises(TypeError, match="needs n, the number of bits"):
        gym.make("igoal/BitFlip-v0")
    with pytest.raises(TypeError, match="n must be an int, got '8'"):
        gym.make("igoal/BitFlip-v0", n="8")
    with pytest.raises(TypeError, match="r must be an int"):
        gym.make("igoal/DigitFlip-v0", n=5, r=2.5)
    with pytest.raises(ValueError, match="r must be in 1..=254"):
        gym.make("igoal/DigitFlip-v0", n=4, r=300)
    with pytest.raises(ValueError, match="no render modes"):
        gym.make("igoal/DigitFlip-v0", render_mode="rgb_array")


def test_igoal_sb3_without_stable_baselines3_names_the_extra():
    # Runs whether or not SB3 is installed: a fresh interpreter where its import fails.
    import subprocess
    import sys

    code = "import sys; sys.modules['stable_baselines3'] = None\nimport igoal.sb3\n"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert "igoal.sb3 needs Stable-Baselines3: pip install 'igoal[sb3]'" in result.stderr
