"""Tune the gains of law (16) over the environment by the cross-entropy method (numpy only).

The task: theta* = 0.5 rad against the tip force f0 = 2 of Fig. 2, on ``paper-sim-clipped`` (the
valve's flow limited to 0.01). One episode of ``softpneu/Planar-v0`` with ``residual="idapbc"``
and a zero residual is one closed loop of law (16) with the candidate gains; its cost is

    settling time (2 % band, s; 2 x the episode if it never settles) + 100 x mean (u / u_max)^2

(the second term is the env's ``effort`` reward term: a valve held fully open for the whole episode
costs 100). The cross-entropy method samples (kp, km, ki) log-normally around its mean, keeps the
best quarter and refits. Prints the cost before (the paper's gains) and after.

    python examples/03_learning/01_tune_gains.py            # 12 iterations of 16, about 2 minutes
    python examples/03_learning/01_tune_gains.py --quick    # the smoke test's budget
"""

from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np

import softpneu.envs  # noqa: F401 - registers the ids
from softpneu.metrics import axis_metrics

GAINS = ("kp", "km", "ki")
BOUNDS = {"kp": (1e-3, 100.0), "km": (1e-2, 1e3), "ki": (1e-2, 1e4)}  # the laws' admissible ranges
SETPOINT, DURATION, EFFORT = 0.5, 10.0, 100.0


def cost(gains: dict[str, float]) -> tuple[float, float, float]:
    """``(cost, settling time, mean squared normalised command)`` of one episode with ``gains``."""
    env = gym.make("softpneu/Planar-v0", preset="paper-sim-clipped", params={"f0": 2.0}, residual="idapbc",
                   gains=gains, setpoint=SETPOINT, ticks_per_step=10, max_seconds=DURATION,
                   reward=dict(error=0.0, effort=1.0, pressure=0.0))
    env.reset(seed=0)
    t, theta, effort = [0.0], [0.0], []
    while True:
        _, r, term, trunc, info = env.step(np.zeros(1))
        t.append(info["t"])
        theta.append(info["theta"])
        effort.append(-r)
        if term or trunc:
            break
    if term:  # the loop blew up with these gains
        return math.inf, math.inf, math.inf
    ts = axis_metrics(np.array(t), np.array(theta), ref=SETPOINT, x0=0.0)["settling_time"]
    ts = ts if math.isfinite(ts) else 2 * DURATION
    w = float(np.mean(effort))
    return ts + EFFORT * w, ts, w


def main() -> None:
    ap = argparse.ArgumentParser(description="cross-entropy tuning of law (16)")
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--population", type=int, default=16)
    ap.add_argument("--quick", action="store_true", help="2 iterations of 6 (the smoke test)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.quick:
        args.iterations, args.population = 2, 6
    rng = np.random.default_rng(args.seed)
    lo = np.log([BOUNDS[g][0] for g in GAINS])
    hi = np.log([BOUNDS[g][1] for g in GAINS])
    paper = {"kp": 0.5, "km": 2.5, "ki": 30.0}
    mean, std = np.log([paper[g] for g in GAINS]), np.full(len(GAINS), 0.7)
    before = cost(paper)
    print(f"before (paper gains {paper}): cost {before[0]:.3f} = settling {before[1]:.3f} s "
          f"+ {EFFORT:g} x effort {before[2]:.5f}")
    best = (before[0], paper, before)
    n_elite = max(2, args.population // 4)
    for it in range(args.iterations):
        z = np.clip(mean + std * rng.standard_normal((args.population, len(GAINS))), lo, hi)
        cands = [dict(zip(GAINS, map(float, np.exp(row)), strict=True)) for row in z]
        costs = np.array([cost(c)[0] for c in cands])
        elite = np.argsort(costs)[:n_elite]
        mean = z[elite].mean(axis=0)
        std = 0.8 * z[elite].std(axis=0) + 0.2 * std  # smoothed, so the search does not collapse at once
        if costs[elite[0]] < best[0]:
            best = (float(costs[elite[0]]), cands[elite[0]], None)
        print(f"  iteration {it + 1:2d}: best {costs[elite[0]]:.3f}, elite mean cost {costs[elite].mean():.3f}")
    after = cost(best[1])
    shown = {k: round(v, 4) for k, v in best[1].items()}
    print(f"after  (tuned gains {shown}): cost {after[0]:.3f} = settling {after[1]:.3f} s "
          f"+ {EFFORT:g} x effort {after[2]:.5f}")
    print(f"cost lowered by {100 * (1 - after[0] / before[0]):.1f} %")


if __name__ == "__main__":
    main()
