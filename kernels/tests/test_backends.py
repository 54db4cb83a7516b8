"""Cross-backend agreement: `mjx` (XLA:CPU, float32) and `warp` (CUDA, float32) against
the `mujoco` C engine (float64), from the same states with the same actions.

Tolerances (max abs difference over all envs and coordinates; m for qpos, m/s for qvel),
set with margin over what was measured (kernels/README.md has the numbers):
  FREE:    10 steps without contact (the demo layout, player moving in free space)
  PUSH:    10 steps of the player pushing a sphere into the north wall
  RANDOM:  10 steps from random layouts with random agent and adversary actions. A
           contact that starts within float32 rounding of a substep boundary (a body
           arriving at a wall or another sphere) starts one substep earlier or later, a
           jump of up to v*dt ~ 6 mm that then decays: hence a loose bound on the worst
           env and a tight one on the 99th percentile over envs.
  X64:     mjx with float64 physics must match the C engine to rounding (same model).
"""

import numpy as np
import pytest

import igoal_kernels as ik
from conftest import FREE_ACTIONS, push_states

N = 16
TOL = {
    "free": (1e-6, 1e-6),
    "push": (1e-5, 2e-5),
    "random": (2e-2, 1e-1),
}
RANDOM_P99 = 1e-4   # m: 99th percentile over envs of the per-env max |dqpos|


def _compare(k_ref, k, scenario, seed=0):
    rng = np.random.default_rng(seed)
    if scenario == "free":
        q, v = ik.demo_state(N)
        acts = np.tile(FREE_ACTIONS, (N, 1)).T
        advs = [None] * 10
    elif scenario == "push":
        q, v = push_states(N)
        acts = np.zeros((10, N), np.int64)
        advs = [None] * 10
    else:
        q, v = ik.random_layout(rng, N)
        acts = rng.integers(0, 9, (10, N))
        advs = rng.integers(-1, 9, (10, N))
    qa, va, qb, vb = q.copy(), v.copy(), q.copy(), v.copy()
    for t in range(10):
        qa, va = k_ref.step(qa, va, acts[t], advs[t])
        qb, vb = k.step(qb, vb, acts[t], advs[t])
    per_env = np.abs(qa - qb).max(axis=1)
    return (float(per_env.max()), float(np.abs(va - vb).max()),
            float(np.quantile(per_env, 0.99)))


def _check(k_ref, k, scenario, seeds=(0,), tol=None):
    tq, tv = tol or TOL[scenario]
    for s in seeds:
        dq, dv, p99 = _compare(k_ref, k, scenario, s)
        print(f"{k.backend} vs mujoco, {scenario} seed {s}: max |dqpos| {dq:.2e} m, "
              f"max |dqvel| {dv:.2e} m/s, p99 env |dqpos| {p99:.2e} (tolerance {tq:g}, {tv:g})")
        assert dq <= tq and dv <= tv, (scenario, s, dq, dv)
        if scenario == "random":
            assert p99 <= RANDOM_P99, (scenario, s, p99)


# --- mjx on CPU ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def mjx_kernel():
    pytest.importorskip("jax")
    k = ik.make_kernel("mjx", N, device="cpu")
    k.warmup()
    return k


def test_mjx_metadata(mjx_kernel):
    assert mjx_kernel.physics_dtype == np.float32 and mjx_kernel.nq == 12


@pytest.mark.parametrize("scenario", ["free", "push"])
def test_mjx_agrees_with_mujoco(mujoco_kernel_16, mjx_kernel, scenario):
    _check(mujoco_kernel_16, mjx_kernel, scenario)


def test_mjx_agrees_with_mujoco_random(mujoco_kernel_16, mjx_kernel):
    _check(mujoco_kernel_16, mjx_kernel, "random", seeds=(0, 1, 2, 3))


def test_mjx_split_equivalence(mjx_kernel):
    q, v = push_states(N)
    a = np.zeros(N, np.int64)
    b = np.where(np.arange(N) % 3 == 0, -1, np.arange(N) % 9)
    qc, vc = mjx_kernel.step(q, v, a, b)
    q1, v1 = mjx_kernel.move(q, v, a)
    q2, v2 = mjx_kernel.move(q1, v1, b)
    # float32 state is rounded to float64 between the two calls: equal to rounding
    np.testing.assert_allclose(qc, q2, rtol=0, atol=1e-6)
    np.testing.assert_allclose(vc, v2, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(q2[b < 0], q1[b < 0])


def test_mjx_deterministic_and_validates(mjx_kernel):
    q, v = push_states(N)
    a = np.arange(N) % 9
    r1 = mjx_kernel.step(q, v, a, a[::-1].copy())
    r2 = mjx_kernel.step(q, v, a, a[::-1].copy())
    np.testing.assert_array_equal(r1[0], r2[0])
    np.testing.assert_array_equal(r1[1], r2[1])
    assert r1[0].dtype == np.float64 and r1[0].flags["C_CONTIGUOUS"]
    with pytest.raises(TypeError, match="qpos must have dtype float64"):
        mjx_kernel.step(q.astype(np.float32), v, a)


# --- warp (CUDA only) --------------------------------------------------------------------

def _cuda_reason():
    try:
        import warp as wp
    except ImportError:
        return "warp-lang not installed (kernels/setup_venv.sh --gpu)"
    try:
        import mujoco_warp  # noqa: F401
    except ImportError:
        return "mujoco-warp not installed (kernels/setup_venv.sh --gpu)"
    wp.config.quiet = True
    wp.init()
    if wp.get_cuda_device_count() == 0:
        return "no CUDA GPU on this machine: the warp backend is GPU-only"
    return None


def test_warp_without_cuda_is_a_clear_error():
    if _cuda_reason() is None:
        pytest.skip("a CUDA GPU is present")
    with pytest.raises(RuntimeError, match="warp backend"):
        ik.make_kernel("warp", 4)


@pytest.fixture(scope="module")
def warp_kernel():
    reason = _cuda_reason()
    if reason:
        print(f"skipping warp tests: {reason}")
        pytest.skip(reason)
    return ik.make_kernel("warp", N)


@pytest.mark.parametrize("scenario", ["free", "push"])
def test_warp_agrees_with_mujoco(mujoco_kernel_16, warp_kernel, scenario):
    _check(mujoco_kernel_16, warp_kernel, scenario)


def test_warp_agrees_with_mujoco_random(mujoco_kernel_16, warp_kernel):
    _check(mujoco_kernel_16, warp_kernel, "random", seeds=(0, 1, 2, 3))


def test_warp_split_equivalence_and_no_hidden_state(warp_kernel):
    q, v = push_states(N)
    a = np.zeros(N, np.int64)
    b = np.where(np.arange(N) % 3 == 0, -1, np.arange(N) % 9)
    qc, vc = warp_kernel.step(q, v, a, b)
    q1, v1 = warp_kernel.move(q, v, a)
    q2, v2 = warp_kernel.move(q1, v1, b)
    np.testing.assert_allclose(qc, q2, rtol=0, atol=1e-6)
    np.testing.assert_allclose(vc, v2, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(q2[b < 0], q1[b < 0])
    qd, vd = warp_kernel.step(q, v, a, b)
    np.testing.assert_array_equal(qc, qd)
    np.testing.assert_array_equal(vc, vd)


# --- last: flips JAX's global jax_enable_x64 for the rest of this process ---------------

def test_mjx_x64_matches_mujoco_to_rounding(mujoco_kernel_16):
    pytest.importorskip("jax")
    k = ik.make_kernel("mjx", N, device="cpu", x64=True)
    assert k.physics_dtype == np.float64
    _check(mujoco_kernel_16, k, "random", seeds=(0,), tol=(1e-11, 1e-10))
