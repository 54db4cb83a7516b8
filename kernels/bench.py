#!/usr/bin/env python3
"""Throughput of a CLEVR-Play step kernel: env-steps/s, state copied to the host each step.

  python kernels/bench.py --backend mujoco --envs 1024 --steps 200 [--adversary] [--json]

An env step is one agent move (K substeps); with --adversary every env also gets an
adversary move (another K substeps), as in training against an adversary.
"""

import argparse
import json
import os
import platform
import sys
import time

import numpy as np


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backend", required=True, choices=["mujoco", "mjx", "warp"])
    p.add_argument("--envs", type=int, required=True)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--warmup", type=int, default=3, help="untimed steps first (compiles)")
    p.add_argument("--adversary", action="store_true", help="random adversary action every step")
    p.add_argument("--device", default=None, help="mjx: cpu|gpu; warp: cuda:0")
    p.add_argument("--threads", type=int, default=None, help="mujoco: worker threads")
    p.add_argument("--substep-mode", default=None, choices=["fused", "loop"], help="mjx only")
    p.add_argument("--no-graph", action="store_true", help="warp: launch kernels without a CUDA graph")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)

    import igoal_kernels as ik
    opts = {}
    if args.backend == "mujoco" and args.threads is not None:
        opts["nthread"] = args.threads
    if args.backend in ("mjx", "warp") and args.device:
        opts["device"] = args.device
    if args.backend == "mjx" and args.substep_mode:
        opts["substep_mode"] = args.substep_mode
    if args.backend == "warp" and args.no_graph:
        opts["use_graph"] = False
    t0 = time.perf_counter()
    k = ik.make_kernel(args.backend, args.envs, **opts)
    rng = np.random.default_rng(args.seed)
    base = min(args.envs, 8192)  # layouts for big N: 8192 sampled ones, tiled
    qpos, qvel = ik.random_layout(rng, base)
    if base < args.envs:
        reps = -(-args.envs // base)
        qpos = np.ascontiguousarray(np.tile(qpos, (reps, 1))[:args.envs])
        qvel = np.zeros_like(qpos)
    acts = rng.integers(0, 9, size=(args.warmup + args.steps, args.envs))
    advs = rng.integers(0, 9, size=(args.warmup + args.steps, args.envs)) if args.adversary else None
    oq, ov = np.empty_like(qpos), np.empty_like(qvel)
    for t in range(args.warmup):
        k.step(qpos, qvel, acts[t], None if advs is None else advs[t], oq, ov)
        qpos, oq = oq, qpos
        qvel, ov = ov, qvel
    setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    c0 = time.process_time()
    for t in range(args.warmup, args.warmup + args.steps):
        k.step(qpos, qvel, acts[t], None if advs is None else advs[t], oq, ov)
        qpos, oq = oq, qpos
        qvel, ov = ov, qvel
    el = time.perf_counter() - t0
    cpu = time.process_time() - c0
    res = {
        "backend": args.backend, "envs": args.envs, "steps": args.steps,
        "adversary": bool(args.adversary), "seconds": el,
        "env_steps_per_s": args.envs * args.steps / el,
        "ms_per_step": el / args.steps * 1e3, "setup_s": setup_s,
        # CPU seconds of this process (all its threads) per env-step: a load-independent
        # measure on a shared machine
        "cpu_s": cpu, "env_steps_per_cpu_s": args.envs * args.steps / max(cpu, 1e-9),
        "loadavg_1m": os.getloadavg()[0],
        "options": {kk: str(vv) for kk, vv in opts.items()},
        "host": platform.node(), "cpus": os.cpu_count(), "python": platform.python_version(),
        "versions": _versions(args.backend),
    }
    if args.json:
        print(json.dumps(res))
    else:
        print(f"{args.backend:6s} N={args.envs:<7d} {res['env_steps_per_s']:12,.0f} env-steps/s  "
              f"({res['ms_per_step']:.3f} ms/step, {res['env_steps_per_cpu_s']:,.0f} per CPU-s, "
              f"{args.steps} steps, setup {setup_s:.1f} s, load {res['loadavg_1m']:.1f}"
              f"{', adversary' if args.adversary else ''})")
    return 0


def _versions(backend):
    out = {}
    import mujoco
    out["mujoco"] = mujoco.__version__
    if backend == "mjx":
        import jax
        out["jax"] = jax.__version__
        out["jax_backend"] = jax.default_backend()
    if backend == "warp":
        import warp
        out["warp"] = warp.__version__
        try:
            import importlib.metadata as md
            out["mujoco_warp"] = md.version("mujoco-warp")
        except Exception:
            pass
    return out


if __name__ == "__main__":
    sys.exit(main())
