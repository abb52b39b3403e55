"""Trials of an experiment: the order they run in, and when the manipulator has rested between them.

An experiment runs one plan for several controllers (each with its gains: an *arm*), ``trials``
times each. :func:`trial_schedule` gives the order; :func:`rested` says when the rest between two
trials is over (valves closed until the chambers are back near atmospheric pressure and the
manipulator has stopped moving). Pure functions; the server and ``softpneu experiment`` run them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .errors import InputError

__all__ = ["ORDERS", "trial_schedule", "rested", "MAX_TRIALS"]

#: ``sequential``: each arm's trials in turn, arms in the order given; ``random``: round by round
#: (every arm runs trial k before any runs trial k + 1), the arms of each round in a seeded
#: random order, so slow drift of a rig (temperature, tube fatigue) is spread over the arms.
ORDERS = ("sequential", "random")
MAX_TRIALS = 1000


def trial_schedule(arms: int, trials: int, order: str = "sequential", seed: int | None = None) -> list[tuple[int, int]]:
    """The ``(arm, trial)`` pairs of an experiment in the order they run.

    Parameters
    ----------
    arms : int
        Number of controllers (with their gains).
    trials : int
        Trials per arm.
    order : {"sequential", "random"}
    seed : int, optional
        Seed of the ``random`` order (``numpy.random.default_rng``); the same seed, the same order.

    Returns
    -------
    list of (int, int)
        ``arms * trials`` pairs, each once.

    Raises
    ------
    InputError
        ``field`` is ``arms``, ``trials``, ``order`` or ``seed``.
    """
    for name, v, hi in (("arms", arms, 100), ("trials", trials, MAX_TRIALS)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= hi:
            raise InputError(name, f"must be an integer from 1 to {hi}, got {v!r}")
    if order not in ORDERS:
        raise InputError("order", f"must be one of {', '.join(ORDERS)}, got {order!r}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise InputError("seed", f"must be a non-negative integer, got {seed!r}")
    if order == "sequential":
        return [(a, k) for a in range(arms) for k in range(trials)]
    rng = np.random.default_rng(seed)
    return [(int(a), k) for k in range(trials) for a in rng.permutation(arms)]


def rested(t: np.ndarray, theta: np.ndarray, pressures: Sequence[np.ndarray], Patm: float, window: float = 0.5,
           p_tol: float = 0.02, theta_tol: float = 2e-3, drift: bool = False) -> bool:
    """Whether the last ``window`` seconds of a rest are at rest.

    Parameters
    ----------
    t, theta : ndarray
        Times and tip angle of the rest so far (its rows, valves closed).
    pressures : sequence of ndarray
        The chambers' absolute pressures (bar) at the same times.
    Patm : float
        Atmospheric pressure (bar).
    window : float
        How long (s) the criteria must have held.
    p_tol : float
        Every chamber within ``p_tol`` bar of ``Patm`` (the exhaust fades out there: reading note 9).
    theta_tol : float
        theta's range over the window (rad): the manipulator has stopped moving (noise of the
        paper's tracker: 0.2 deg RMS, about 3.5e-3 rad; default tighter, for the simulator).
    drift : bool
        Judge theta by how far the mean of the window's second half is from the mean of its first
        half (at most ``theta_tol``) instead of by its range: for a noisy tracker, whose samples at
        rest span several times its RMS noise (20 samples of 3.5e-3 rad RMS span about 0.013 rad)
        while the means of halves differ by about 1.6e-3 rad RMS (10 tracker samples a half).

    Returns
    -------
    bool
        False while the rest has lasted less than ``window``.
    """
    t = np.asarray(t, dtype=float)
    if t.size == 0 or t[-1] - t[0] < window - 1e-9:
        return False
    w = t >= t[-1] - window + 1e-9
    th = np.asarray(theta, dtype=float)[w]
    if not np.all(np.isfinite(th)):
        return False
    if drift:
        half = t[w] >= t[-1] - window / 2
        if not half.any() or half.all() or abs(float(np.mean(th[half]) - np.mean(th[~half]))) > theta_tol:
            return False
    elif float(np.max(th) - np.min(th)) > theta_tol:
        return False
    for P in pressures:
        gauge = np.asarray(P, dtype=float)[w] - Patm
        if not np.all(np.isfinite(gauge)) or float(np.max(np.abs(gauge))) > p_tol:
            return False
    return bool(math.isfinite(Patm))
