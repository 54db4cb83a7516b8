"""Contract tests of the `mujoco` backend (and the shared validation)."""

import numpy as np
import pytest

import igoal_kernels as ik
from conftest import FREE_ACTIONS, push_states

N = 16


def _inputs(n=N, seed=0):
    rng = np.random.default_rng(seed)
    q, v = ik.random_layout(rng, n)
    return q, v, rng


def test_metadata(mujoco_kernel_16):
    k = mujoco_kernel_16
    assert (k.nq, k.nv, k.K, k.substeps) == (12, 12, 10, 10)
    assert k.dt == 0.01 and k.dv == 0.2 and k.vmax == 0.6 and k.num_actions == 9
    md = k.metadata
    assert md["state_dtype"] == "float64" and md["move_time"] == pytest.approx(0.1)
    assert k.model.nq == 12 and k.model.opt.timestep == 0.01
    names = [k.model.joint(i).name for i in range(k.model.njnt)]
    assert names[:2] == ["player_x", "player_y"]
    assert names[2::2] == [f"{c}_x" for c in ik.OBJECT_NAMES]


def test_unknown_backend():
    with pytest.raises(ValueError, match="unknown physics backend"):
        ik.make_kernel("bullet", 4)
    with pytest.raises(ValueError, match="num_envs"):
        ik.make_kernel("mujoco", 0)


@pytest.mark.parametrize("bad, err, match", [
    (lambda q, v, a: (q.astype(np.float32), v, a), TypeError, "qpos must have dtype float64"),
    (lambda q, v, a: (q, v[:, :11].copy(), a), ValueError, r"qvel must have shape \(16, 12\)"),
    (lambda q, v, a: (q[:8].copy(), v, a), ValueError, r"qpos must have shape \(16, 12\)"),
    (lambda q, v, a: (np.asfortranarray(q), v, a), ValueError, "C-contiguous"),
    (lambda q, v, a: (q.tolist(), v, a), TypeError, "qpos must be a numpy.ndarray"),
    (lambda q, v, a: (q, v, a.astype(np.float64)), TypeError, "agent_action must have dtype int32 or int64"),
    (lambda q, v, a: (q, v, a[:3].copy()), ValueError, r"agent_action must have shape \(16,\)"),
    (lambda q, v, a: (q, v, np.where(np.arange(16) == 5, 9, a)), ValueError, "env 5: 9"),
    (lambda q, v, a: (q, v, np.where(np.arange(16) == 2, -1, a)), ValueError, "agent_action must be in \\[0, 8\\]"),
])
def test_input_validation(mujoco_kernel_16, bad, err, match):
    q, v, _ = _inputs()
    a = np.zeros(N, np.int64)
    q2, v2, a2 = bad(q, v, a)
    with pytest.raises(err, match=match):
        mujoco_kernel_16.step(q2, v2, a2)


def test_adversary_and_output_validation(mujoco_kernel_16):
    q, v, _ = _inputs()
    a = np.zeros(N, np.int32)
    with pytest.raises(ValueError, match="adversary_action must be in \\[-1, 8\\]"):
        mujoco_kernel_16.step(q, v, a, np.full(N, -2))
    with pytest.raises(ValueError, match=r"out_qpos must have shape"):
        mujoco_kernel_16.step(q, v, a, None, out_qpos=np.empty((N, 11)))
    with pytest.raises(TypeError, match="out_qvel must have dtype float64"):
        mujoco_kernel_16.step(q, v, a, None, out_qvel=np.empty((N, 12), np.float32))
    q[3, 4] = np.nan
    with pytest.raises(ValueError, match=r"NaN/inf in env ids \[3\]"):
        mujoco_kernel_16.step(q, v, a)


def test_unstable_state_names_env_ids(mujoco_kernel_16, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the cwd
    q, v, _ = _inputs()
    v[[2, 7], 4] = 1e12  # an object far over MuJoCo's 1e10 limit: flagged, sim reset
    with pytest.raises(ik.NonFiniteStateError, match=r"env ids \[2, 7\]") as ei:
        mujoco_kernel_16.step(q, v, np.full(N, 8))
    assert ei.value.env_ids.tolist() == [2, 7]


def test_velocity_change_and_damping(mujoco_kernel_16):
    q, v = ik.demo_state(N)
    a = np.arange(N) % 9
    q1, v1 = mujoco_kernel_16.step(q, v, a)
    # Free flight for 10 Euler substeps with implicit damping b=2, m=1: v *= 1/(1+0.02) each.
    decay = (1.0 / 1.02) ** 10
    want = ik.ACTION_DIRECTIONS[a] * 0.2 * decay
    np.testing.assert_allclose(v1[:, 0:2], want, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(q1[:, 2:], q[:, 2:])  # objects untouched
    np.testing.assert_array_equal(v1[:, 2:], 0.0)


def test_speed_clamp():
    v = np.zeros((3, 12))
    v[0, 0:2] = [0.55, 0.0]
    v[1, 0:2] = [0.0, -0.1]
    v[2, 0:2] = [0.5, 0.5]
    ik.apply_dv_numpy(v, np.array([2, -1, 1]))
    np.testing.assert_allclose(v[0, 0:2], [0.6, 0.0])
    np.testing.assert_allclose(v[1, 0:2], [0.0, -0.1])
    np.testing.assert_allclose(np.hypot(*v[2, 0:2]), 0.6)


def test_determinism_bit_identical():
    q, v, rng = _inputs()
    acts = rng.integers(0, 9, (30, N))
    advs = rng.integers(-1, 9, (30, N))
    outs = []
    for nthread in (1, 2):
        k = ik.make_kernel("mujoco", N, nthread=nthread)
        qq, vv = q.copy(), v.copy()
        for t in range(30):
            qq, vv = k.step(qq, vv, acts[t], advs[t])
        outs.append((qq, vv))
    for t in range(30):  # the first kernel again, after other work: no hidden state
        q, v = k.step(q, v, acts[t], advs[t])
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    np.testing.assert_array_equal(outs[0][1], outs[1][1])
    np.testing.assert_array_equal(outs[0][0], q)
    np.testing.assert_array_equal(outs[0][1], v)


def test_adversary_order_split_equivalence(mujoco_kernel_16):
    """step(s, a, b) == move(move(s, a), b) exactly; envs with b = -1 only take the agent
    move; step(s, a, None) == move(s, a)."""
    k = mujoco_kernel_16
    q, v = push_states(N)
    a = np.zeros(N, np.int64)
    b = np.where(np.arange(N) % 3 == 0, -1, np.arange(N) % 9)
    qc, vc = k.step(q, v, a, b)
    q1, v1 = k.move(q, v, a)
    q2, v2 = k.move(q1, v1, b)
    np.testing.assert_array_equal(qc, q2)
    np.testing.assert_array_equal(vc, v2)
    np.testing.assert_array_equal(q2[b < 0], q1[b < 0])  # no adversary: no move at all
    qs, vs = k.step(q, v, a, None)
    np.testing.assert_array_equal(qs, q1)
    np.testing.assert_array_equal(vs, v1)
    # b all -1 is the same as no adversary; move with all -1 copies the state
    qn, vn = k.step(q, v, a, np.full(N, -1))
    np.testing.assert_array_equal(qn, q1)
    qm, vm = k.move(q, v, np.full(N, -1))
    np.testing.assert_array_equal(qm, q)
    with pytest.raises(ValueError, match="action must be in \\[-1, 8\\]"):
        k.move(q, v, np.full(N, 9))


def test_outputs_may_alias_inputs(mujoco_kernel_16):
    q, v, rng = _inputs()
    a = rng.integers(0, 9, N)
    want_q, want_v = mujoco_kernel_16.step(q, v, a, a)
    ret = mujoco_kernel_16.step(q, v, a, a, out_qpos=q, out_qvel=v)
    assert ret[0] is q and ret[1] is v
    np.testing.assert_array_equal(q, want_q)
    np.testing.assert_array_equal(v, want_v)


def test_player_stays_inside_walls_long_rollout():
    n, steps = 32, 1500
    k = ik.make_kernel("mujoco", n)
    rng = np.random.default_rng(7)
    q, v = ik.random_layout(rng, n)
    (px0, px1), (py0, py1) = ik.PLAYER_BOUNDS
    (ox0, ox1), (oy0, oy1) = ik.OBJECT_BOUNDS
    tol = 0.01  # soft contacts: measured worst penetration is a few mm
    worst = 0.0
    for t in range(steps):
        # biased random walk: each env pushes one way for a while (drives into walls/corners)
        a = np.where(rng.random(n) < 0.7, (t // 50 + np.arange(n)) % 9, rng.integers(0, 9, n))
        q, v = k.step(q, v, a, rng.integers(-1, 9, n))
        worst = max(worst, (px0 - q[:, 0]).max(), (q[:, 0] - px1).max(),
                    (py0 - q[:, 1]).max(), (q[:, 1] - py1).max())
        ox, oy = q[:, 2::2], q[:, 3::2]
        worst = max(worst, (ox0 - ox).max(), (ox - ox1).max(), (oy0 - oy).max(), (oy - oy1).max())
    assert worst < tol, f"a body left the walls by {worst:.4f} m"
    assert np.isfinite(q).all() and np.abs(v).max() < 5


def test_objects_come_to_rest(mujoco_kernel_16):
    k = mujoco_kernel_16
    q, v = push_states(N)
    for _ in range(5):
        q, v = k.step(q, v, np.zeros(N, np.int64))
    assert np.abs(v[:, 2:4]).max() > 0.05  # red is moving
    for _ in range(15):  # stop pushing: actions S, then zero
        q, v = k.step(q, v, np.full(N, 8))
    assert np.abs(v[:, 2:]).max() < 0.01
