"""Floating-point operations of one closed-loop tick, counted from the kernels' loops.

An analytic count (additions, subtractions, multiplications, divisions and comparisons
that select a value are not counted; ``sin``, ``cos``, ``log``, ``sqrt``, ``atan2`` are
counted apart as transcendental calls) of ``softpneu/plant.py`` (ROS2 W-method step: two
right-hand sides, one W factorisation, two W solves, stage updates), ``softpneu/model.py``
(``planar_flat``, ``chain_flat``) and the law (16)/(63) with its observers (about 60/120).
For ``bench/bench_sim.py``; the count is what the machine must do at least, so ``flops /
(ns per tick)`` is the rate the tick achieves against the core's scalar limit.
"""

from __future__ import annotations


def _planar_terms(n: int) -> int:
    f = 2 + 2 * n  # link length and mass; cumulative angles
    for i in range(n):
        f += 2  # phi'
        pts = 2 if i == n - 1 else 1
        f += 6 * 1  # the acceleration of the link's end carried to the next link
        for _ in range(pts):
            f += 6  # acceleration of the point
            f += 2 + 3 * i  # Jacobian columns (recurrence)
            f += 5 * (i + 1) * 2  # c and tau
            f += 5 * (i + 1) * (i + 2) // 2  # lower triangle of M
    return f


def _chain_terms(n: int) -> int:
    K = 2 * n
    f = 2
    for i in range(n):
        f += 2 * (12 + 6 + 18)  # w x a, al and w updates, rotation per joint (in-plane, out-of-plane)
        pts = 2 if i == n - 1 else 1
        f += 3 + 3 + 27  # end of the link: r, x, acc
        for _ in range(pts):
            f += 3 + 3 + 27  # r, x, acc = ao + al x r + w x (w x r)
            f += 12 * 2 * (i + 1)  # Jacobian columns of the joints that move the point
            f += 6 * K * 2  # c and tau
            f += 6 * K * (K + 1) // 2  # upper triangle of M
    return f


def _chol(K: int) -> int:
    return K ** 3 // 3 + K ** 2 + K  # factor (K sqrt apart)


def _solve(K: int) -> int:
    return 2 * K * K


def rhs_flops(n: int, spatial: bool) -> int:
    K = 2 * n if spatial else n
    nch = 2 if spatial else 1
    terms = _chain_terms(n) if spatial else _planar_terms(n)
    b = 9 * K + 4  # b = -c - k q - D(q') q' + tau + torque_p
    p = 4 + nch * 12  # pressure dynamics (3) with the exhaust fade
    phi = 12 if spatial else 0  # orientation (1) and its lag
    return terms + b + _chol(K) + _solve(K) + p + phi + 2 * n + 6


def tick_flops(n: int, spatial: bool) -> int:
    """Operations of one ROS2 tick of the law (16) (planar) or (63) (spatial) at ``n`` links."""
    K = 2 * n if spatial else n
    nch = 2 if spatial else 1
    N = 2 * K + nch + (1 if spatial else 0)
    w_factor = 10 + nch * 20 + K * K + 6 * K + _chol(K)
    w_solve = 2 * K * K + 3 * K + 4 * nch + _solve(K) + 2 * K
    stages = 2 * N + N + 3 * N
    law = 120 if spatial else 60
    measure = 2 * K + 6
    return 2 * rhs_flops(n, spatial) + w_factor + 2 * w_solve + stages + law + measure


def tick_transcendentals(n: int, spatial: bool) -> int:
    """``sin``/``cos``/``log``/``sqrt``/``atan2`` calls per tick (two right-hand sides)."""
    K = 2 * n if spatial else n
    per_rhs = 2 * K + 1 + K + (3 if spatial else 0)  # rotations or cumulative angles, log h, Cholesky
    return 2 * per_rhs + K + 4  # W factor's Cholesky, the law's log and sqrt
