"""Env steps per second seen from Python: igoal's Rust vector env against gymnasium's
``SyncVectorEnv`` of a pure-Python DigitFlip, same N, same autoreset mode (same-step),
same random actions.

    python py/bench/vector_env.py                       # N = 64 and 1024, DigitFlip(9,4)
    python py/bench/vector_env.py --num-envs 64 1024 4096 --seconds 2

A "step" is one env step: one ``step(actions)`` call on a batch of N counts N steps. The
actions are drawn beforehand, outside the timed loop, and the final-observation infos are
built as each env returns them. ``RAYON_NUM_THREADS`` sets igoal's threads (default: all
cores).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import time
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import igoal


class PyDigitFlip(gym.Env):
    """DigitFlip(n, r) without an adversary, in plain Python (the reference the Rust env
    is benchmarked against): digits ``v`` in ``0..=r``, cursor ``p``, goal ``g != v``;
    action 0 flips ``v[p]`` (mod r + 1), 1 moves ``p`` (mod n); reward 0 on ``v == g``
    (terminated) else -1; truncated after ``n (r + 1) + n`` steps."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, n: int, r: int) -> None:
        self.n, self.r = n, r
        self.max_steps = n * (r + 1) + n
        goal = gym.spaces.Box(0, r, (n,), np.uint8)
        high = np.array([r] * n + [n - 1], dtype=np.uint8)
        self.observation_space = gym.spaces.Dict(
            {
                "observation": gym.spaces.Box(0, high, (n + 1,), np.uint8),
                "desired_goal": goal,
                "achieved_goal": goal,
            }
        )
        self.action_space = gym.spaces.Discrete(2)

    def _obs(self) -> dict[str, np.ndarray]:
        digits = np.array(self.digits, dtype=np.uint8)
        return {
            "observation": np.array(self.digits + [self.cursor], dtype=np.uint8),
            "desired_goal": np.array(self.goal, dtype=np.uint8),
            "achieved_goal": digits,
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        self.digits = [int(d) for d in rng.integers(0, self.r + 1, self.n)]
        self.goal = list(self.digits)
        while self.goal == self.digits:
            self.goal = [int(d) for d in rng.integers(0, self.r + 1, self.n)]
        self.cursor = int(rng.integers(0, self.n))
        self.steps = 0
        return self._obs(), {}

    def step(self, action):
        if action == 0:
            self.digits[self.cursor] = (self.digits[self.cursor] + 1) % (self.r + 1)
        else:
            self.cursor = (self.cursor + 1) % self.n
        self.steps += 1
        success = self.digits == self.goal
        truncated = not success and self.steps >= self.max_steps
        return self._obs(), 0.0 if success else -1.0, success, truncated, {}


def steps_per_second(env: gym.vector.VectorEnv, num_envs: int, seconds: float) -> float:
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 2, (256, num_envs))
    env.reset(seed=0)
    for row in actions[:8]:  # warm up
        env.step(row)
    steps, started = 0, time.perf_counter()
    while True:
        for row in actions:
            env.step(row)
        steps += len(actions)
        elapsed = time.perf_counter() - started
        if elapsed >= seconds:
            return steps * num_envs / elapsed
        if steps * num_envs > 50_000 and elapsed < seconds / 8:
            actions = np.concatenate([actions, actions])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[64, 1024])
    parser.add_argument("--n", type=int, default=9)
    parser.add_argument("--r", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=1.5, help="per measurement")
    args = parser.parse_args()

    check_env(PyDigitFlip(args.n, args.r), skip_render_check=True)
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        ).stdout.strip()
    except OSError:
        commit = "?"
    print(
        f"DigitFlip({args.n},{args.r}), random actions, same-step autoreset; "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"RAYON_NUM_THREADS={os.environ.get('RAYON_NUM_THREADS', 'all')}, commit {commit}, "
        f"{time.strftime('%Y-%m-%d')}"
    )
    print(f"{'N':>6} {'python Sync':>14} {'igoal':>14} {'igoal copy':>14} {'speedup':>8}")
    for num_envs in args.num_envs:
        python_env = SyncVectorEnv(
            [lambda: PyDigitFlip(args.n, args.r)] * num_envs,
            autoreset_mode=AutoresetMode.SAME_STEP,
        )
        baseline = steps_per_second(python_env, num_envs, args.seconds)
        python_env.close()
        rust = steps_per_second(
            igoal.DigitFlipVectorEnv(args.n, args.r, num_envs), num_envs, args.seconds
        )
        rust_copy = steps_per_second(
            igoal.DigitFlipVectorEnv(args.n, args.r, num_envs, copy=True),
            num_envs,
            args.seconds,
        )
        print(
            f"{num_envs:>6} {baseline:>14,.0f} {rust:>14,.0f} {rust_copy:>14,.0f} "
            f"{rust / baseline:>7.0f}x"
        )


if __name__ == "__main__":
    main()
