import os
import sys
from pathlib import Path

import numpy as np
import pytest

# MJX: the XLA:CPU flag against the N >= 256 hang, and a persistent compilation cache so
# that a second test run skips the ~10 s compiles. Both must be set before JAX starts.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      str(Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
                          / "igoal" / "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
if os.environ.get("IGOAL_TEST_GPU") != "1":  # MJX tests run on XLA:CPU unless asked
    os.environ.setdefault("JAX_PLATFORMS", "cpu")

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import igoal_kernels as ik  # noqa: E402  (sets the XLA flag lazily in make_kernel)


def push_states(n):
    """Contact scenario: in each env the player sits 0.20 south of the red sphere (0.02
    from touching it) and the red sphere 0.2 from the north wall; pushing N (action 0)
    makes player-object and object-wall contacts within a few steps."""
    q, v = ik.demo_state(n)
    xs = np.linspace(-0.5, 0.5, n)
    q[:, 2] = xs
    q[:, 3] = 0.5
    q[:, 0] = xs + np.linspace(-0.05, 0.05, n)
    q[:, 1] = 0.30
    q[:, 4:6] = [0.0, -0.2]
    q[:, 6:8] = [0.45, 0.05]
    q[:, 8:10] = [-0.45, 0.05]
    q[:, 10:12] = [0.2, 0.1]
    return q, v


FREE_ACTIONS = np.array([2, 6, 2, 6, 8, 0, 4, 0, 4, 8])  # demo layout: touches nothing


@pytest.fixture(scope="session")
def mujoco_kernel_16():
    return ik.make_kernel("mujoco", 16)
