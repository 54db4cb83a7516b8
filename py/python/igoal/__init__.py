"""igoal: batched goal-conditioned RL in the presence of an adversary, over a Rust core.

- ``IgoalVectorEnv`` (and ``DigitFlipVectorEnv``, ``BitFlipVectorEnv``): gymnasium 1.x
  vector envs with same-step autoreset and zero-copy numpy outputs; ``IgoalEnv`` is one env
  as a plain ``gymnasium.Env``.
- ``train``: a whole multi-seed training run in Rust, with per-evaluation callbacks.
- ``load_policy``: a trained snapshot as a greedy policy.
- ``bench_env``, ``bench_physics``: the ``igoal bench`` throughput benchmarks, run in this
  interpreter (CLEVR-Play's kernels from its ``sys.path``).
- ``ceiling``: DigitFlip's exact success ceilings (the best success rate of any policy, and
  the greedy solver's), as ``igoal ceiling --json`` reports them.
- ``reproduce``: the paper's experiment sets, as ``igoal reproduce --json`` runs and
  reports them (``learner="jax"``: each run's seeds as one population on the GPU).
- ``run_sweep``: an ``igoal sweep`` file trained here, as the CLI trains it (``learner="jax"``:
  trials of one network shape as one population); ``load_sweep``: the trials and
  evaluations of an ``igoal sweep`` store; ``load_run``: a
  run or experiment folder (config, status, summary, ``seeds.csv``, variants). DataFrames
  with pandas (``pip install igoal[pandas]``), else lists of dicts with a warning.
- gymnasium ids, registered on import: ``gym.make("igoal/DigitFlip-v0", n=5, r=3)``,
  ``gym.make("igoal/BitFlip-v0", n=8)``; ``gym.make_vec`` gives the Rust batch env.
- ``igoal.sb3`` (``pip install igoal[sb3]``): ``SB3VecEnv``, the Rust batch env as a
  Stable-Baselines3 ``VecEnv`` (dict observations for ``HerReplayBuffer``).
- ``igoal.language``: CLEVR-Play's 80 language goals (text forms, and which hold in state
  rows), computed by the same Rust code as the high-level env.
- ``igoal.tune`` (``pip install igoal[tune]``): a Ray Tune function trainable, and
  ``igoal.tune.sweep``: an ``igoal sweep`` file run on Ray into the same store.
"""

# Before the extension loads: refuse a CPU without AVX2 with an ImportError, not SIGILL.
from igoal import _cpu

_cpu.check()

from igoal import _native, language
from igoal._native import Policy, __version__
from igoal.bench import bench_env, bench_physics
from igoal.ceilings import ceiling
from igoal.registration import register_envs
from igoal.reproduction import reproduce
from igoal.runs import Run, load_run
from igoal.sweep import SweepData, load_sweep, run_sweep
from igoal.training import config_toml, load_policy, preset, presets, resolve_config, train
from igoal.vector import BitFlipVectorEnv, DigitFlipVectorEnv, IgoalEnv, IgoalVectorEnv

register_envs()

__all__ = [
    "BitFlipVectorEnv",
    "DigitFlipVectorEnv",
    "IgoalEnv",
    "IgoalVectorEnv",
    "Policy",
    "Run",
    "SweepData",
    "__version__",
    "_native",
    "bench_env",
    "bench_physics",
    "ceiling",
    "config_toml",
    "language",
    "load_policy",
    "load_run",
    "load_sweep",
    "preset",
    "presets",
    "register_envs",
    "reproduce",
    "resolve_config",
    "run_sweep",
    "train",
]
