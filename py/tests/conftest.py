"""Shared helpers for the igoal Python tests."""

from __future__ import annotations

import copy

import pytest

import igoal


def tiny_config(**overrides):
    """A run that trains in well under a second: DigitFlip(4,2), 2 seeds, 3000 steps."""
    config = copy.deepcopy(igoal.preset("her-easy-4-2"))
    config.update(seeds=2, steps=3000, num_envs=8)
    config["eval"].update(interval=1000, episodes=20)
    config["dqn"].update(learning_starts=200, hidden=[16])
    for key, value in overrides.items():
        if isinstance(value, dict):
            config[key].update(value)
        else:
            config[key] = value
    return config


@pytest.fixture
def tiny():
    return tiny_config()
