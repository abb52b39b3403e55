"""Environment steps per second: the vector env over the batch kernel against gymnasium's SyncVectorEnv.

Measures, side by side in one process, for ``M`` = 1, 64 and 1024 copies of ``softpneu/Planar-v0``
(law (16) as a residual, ``ticks_per_step`` 10 of the 1 kHz loop, random actions):

* :class:`softpneu.envs.PneuVectorEnv`: all ``M`` copies stepped by one compiled call per step, on one
  thread (the default) and with ``parallel=True`` (numba threads over the copies, from 64 copies);
* ``gymnasium.vector.SyncVectorEnv`` of ``M`` single ``PneuEnv`` (one compiled call per copy, the
  Python of gymnasium's loop around each).

Environment steps per second = ``M`` x vector steps / wall time. The two are timed in turns
(vector env, then SyncVectorEnv, ``--repeats`` times), so a noisy neighbour slows both alike; the
median of the turns and the ratio of the medians are reported. JIT compilation is excluded (every
env is stepped once before timing).

    python bench/bench_envs.py            # about a minute
    python bench/bench_envs.py --quick    # fewer steps
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import gymnasium as gym
import numpy as np

import softpneu.envs as envs
from softpneu.batch import parallel_backend

OPTIONS = dict(residual="idapbc", ticks_per_step=10, max_seconds=1e4, setpoint=0.5)


def steps_per_second(venv: gym.vector.VectorEnv, steps: int, rng: np.random.Generator) -> float:
    M = venv.num_envs
    actions = rng.uniform(-1e-4, 1e-4, size=(steps, M, 1))
    t0 = time.perf_counter()
    for a in actions:
        venv.step(a)
    return M * steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps per turn")
    ap.add_argument("--repeats", type=int, default=3, help="turns of each side")
    ap.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"python {platform.python_version()}, numpy {np.__version__}, gymnasium {gym.__version__}, "
          f"{os.cpu_count()} cpus, numba threads: {parallel_backend()}, load {os.getloadavg()[0]:.2f}")
    print(f"task: Planar-v0 {OPTIONS}")
    results = []
    print(f"{'envs':>6} {'PneuVectorEnv':>14} {'(threads)':>12} {'SyncVectorEnv':>14} {'ratio':>7}   "
          f"(env steps/s, median of {args.repeats} turns; ratio: PneuVectorEnv / SyncVectorEnv)")
    for M in (1, 64, 1024):
        # about the same wall time per turn for every M: fewer vector steps for many copies
        steps = max(4, int((2000 if not args.quick else 400) / max(1.0, M ** 0.5)))
        sync_steps = max(2, steps // 4)
        fast = envs.make_vector(M, **OPTIONS)
        threads = envs.make_vector(M, parallel=M >= 64, **OPTIONS)
        sync = gym.vector.SyncVectorEnv([lambda: gym.make("softpneu/Planar-v0", **OPTIONS) for _ in range(M)])
        for v in (fast, threads, sync):
            v.reset(seed=0)
            steps_per_second(v, 1, rng)  # compiled kernels loaded before the clock runs
        a, c, b = [], [], []
        for _ in range(args.repeats):
            a.append(steps_per_second(fast, steps, rng))
            c.append(steps_per_second(threads, steps, rng) if M >= 64 else float("nan"))
            b.append(steps_per_second(sync, sync_steps, rng))
        fa, fc, fb = statistics.median(a), statistics.median(c), statistics.median(b)
        print(f"{M:>6} {fa:>14,.0f} {fc:>12,.0f} {fb:>14,.0f} {fa / fb:>6.1f}x")
        results.append(dict(envs=M, vector=fa, vector_threads=fc, sync=fb, ratio=fa / fb, vector_turns=a,
                            thread_turns=c, sync_turns=b, steps=steps, sync_steps=sync_steps))
        for v in (fast, threads, sync):
            v.close()
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(dict(options=OPTIONS, results=results), fh, indent=2)


if __name__ == "__main__":
    main()
