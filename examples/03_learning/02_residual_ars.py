"""Learn a residual policy on top of IDA-PBC (16) by augmented random search (Mania et al. 2018).

The task: track setpoints drawn in [0.3, 0.6] rad with a tip mass under gravity drawn in
0.3 +- 50 % at every episode (domain randomisation, from the reset seed). ``softpneu/Planar-v0``
with ``residual="idapbc"``: the action (a flow, within +-10 % of the valve's range) is added to
the law's command; the observation carries theta, theta', P1, theta* and the law's estimates.
The policy is linear in the normalised observation, ``a = clip(M (s - mu) / sigma)``, trained by
ARS V2-t: per iteration ``N`` random directions, each evaluated at ``M +- nu delta`` on the same
episode (the same seed), the best ``b`` directions' return differences as the update, the state
statistics (mu, sigma) updated from every state seen. The ``2N`` episodes of an iteration run in
one vector env (one compiled call per step for all of them).

Tracking cost = the mean of (theta - theta*)^2 over an episode (rad^2), on 32 test episodes
(seeds not used in training), before (zero residual: law (16) alone) and after.

    python examples/03_learning/02_residual_ars.py           # 40 iterations, a few minutes
    python examples/03_learning/02_residual_ars.py --quick   # the smoke test's budget
"""

from __future__ import annotations

import argparse

import numpy as np

from softpneu.envs import make_vector

OPTIONS = dict(residual="idapbc", params={"tip_mass": 0.3}, randomize={"tip_mass": 0.5}, setpoint_range=(0.3, 0.6),
               ticks_per_step=20, max_seconds=5.0, reward=dict(error=1.0, effort=0.0, pressure=0.0))
TEST_SEEDS = 10_000


class Normaliser:
    """Running mean and variance of the states (ARS V2)."""

    def __init__(self, n: int) -> None:
        self.n, self.mean, self.m2 = 0, np.zeros(n), np.zeros(n)

    def update(self, states: np.ndarray) -> None:
        for s in states:
            self.n += 1
            d = s - self.mean
            self.mean += d / self.n
            self.m2 += d * (s - self.mean)

    @property
    def std(self) -> np.ndarray:
        var = self.m2 / max(1, self.n - 1)
        return np.sqrt(np.where(var > 1e-12, var, 1.0))


def episodes(venv, Ms: np.ndarray, norm: Normaliser, seeds: list[int], learn: bool) -> np.ndarray:
    """Run one episode per copy (policy ``Ms[i]``); the returns. States feed ``norm`` when ``learn``."""
    obs, _ = venv.reset(seed=seeds)
    high = venv.single_action_space.high
    total = np.zeros(venv.num_envs)
    while True:
        if learn:
            norm.update(obs)
        z = (obs - norm.mean) / norm.std
        a = np.clip(np.einsum("kij,kj->ki", Ms, z), -1.0, 1.0) * high
        obs, r, term, trunc, _ = venv.step(a)
        total += r
        if np.all(term | trunc):
            return total


def tracking_cost(M: np.ndarray, norm: Normaliser, n: int = 32) -> float:
    venv = make_vector(n, **OPTIONS)
    steps = int(OPTIONS["max_seconds"] * 1000 / OPTIONS["ticks_per_step"])
    ret = episodes(venv, np.repeat(M[None], n, axis=0), norm, [TEST_SEEDS + i for i in range(n)], learn=False)
    return float(-ret.mean() / steps)


def main() -> None:
    ap = argparse.ArgumentParser(description="augmented random search of a residual policy on law (16)")
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--directions", type=int, default=16, help="N")
    ap.add_argument("--top", type=int, default=8, help="b")
    ap.add_argument("--step", type=float, default=0.05, help="alpha")
    ap.add_argument("--noise", type=float, default=0.1, help="nu")
    ap.add_argument("--quick", action="store_true", help="3 iterations of 4 directions (the smoke test)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.quick:
        args.iterations, args.directions, args.top = 3, 4, 2
    rng = np.random.default_rng(args.seed)
    N, b = args.directions, min(args.top, args.directions)
    venv = make_vector(2 * N, **OPTIONS)
    nobs, nact = venv.single_observation_space.shape[0], venv.single_action_space.shape[0]
    M = np.zeros((nact, nobs))
    norm = Normaliser(nobs)
    episodes(venv, np.zeros((2 * N, nact, nobs)), norm, list(range(2 * N)), learn=True)  # the first statistics
    before = tracking_cost(M, norm)
    print(f"before (law (16) alone): tracking cost {before:.5f} rad^2 on 32 test episodes")
    seed = 1_000
    for it in range(args.iterations):
        delta = rng.standard_normal((N, nact, nobs))
        Ms = np.empty((2 * N, nact, nobs))
        Ms[0::2] = M + args.noise * delta
        Ms[1::2] = M - args.noise * delta
        seeds = [seed + k // 2 for k in range(2 * N)]  # +delta and -delta on the same episode
        seed += N
        ret = episodes(venv, Ms, norm, seeds, learn=True)
        rp, rm = ret[0::2], ret[1::2]
        top = np.argsort(-np.maximum(rp, rm))[:b]
        sigma = np.concatenate([rp[top], rm[top]]).std() + 1e-12
        M = M + args.step / (b * sigma) * np.einsum("k,kij->ij", rp[top] - rm[top], delta[top])
        if (it + 1) % max(1, args.iterations // 8) == 0 or it == args.iterations - 1:
            print(f"  iteration {it + 1:3d}: training return {ret.mean():9.4f}")
    after = tracking_cost(M, norm)
    print(f"after  (law (16) + learned residual): tracking cost {after:.5f} rad^2 on the same 32 test episodes")
    print(f"tracking cost lowered by {100 * (1 - after / before):.1f} %")


if __name__ == "__main__":
    main()
