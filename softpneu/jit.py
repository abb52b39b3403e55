"""How the simulator's hot kernels are compiled: numba's options in one place.

:func:`kernel` is ``numba.njit`` with the options every function on the closed-loop tick
shares (:mod:`softpneu.tick` and everything it calls): cached on disk, numpy's
floating-point error model, and **no reference counting** (numba's ``_nrt=False`` target
option, the one numba's own string kernels use).

Why the last: each call between compiled functions that takes arrays increments and
decrements their reference counts with atomic instructions, out of line. A tick makes
about twenty such calls; measured on the planar n = 3 plant (2-core VM, best of 5 x 20 000
ticks), the same tick took 713 ns with reference counting and 578 ns without it, with the
same state bit for bit (the arithmetic is untouched).

What it costs: a kernel compiled this way may not allocate (``np.empty`` and friends;
numba refuses to compile it) and must not return an array (nothing would keep it alive).
The functions that allocate (``make_scratch``, ``energy``, the batch drivers) keep plain
``njit``; they can call kernels freely.
"""

from __future__ import annotations

import time
import types
from collections.abc import Callable
from typing import Any

from numba import njit

__all__ = ["kernel", "interpreted", "tiered"]

_OPTIONS: dict[str, Any] = dict(cache=True, error_model="numpy", _nrt=False)


def kernel(signature: Callable | str | None = None, **options: Any) -> Any:
    """``njit`` for a function on the tick: cached, ``error_model="numpy"``, no reference counting.

    Use as ``@kernel``, ``@kernel(inline="always")`` or ``@kernel("void(float64, ...)")``.

    Parameters
    ----------
    signature : callable or str, optional
        The function itself (bare ``@kernel``), or an explicit numba signature (one compiled
        copy instead of one per literal argument type).
    **options
        Further ``njit`` options; they override the shared ones.

    Returns
    -------
    numba dispatcher, or a decorator that makes one
    """
    if callable(signature):  # bare @kernel
        return njit(**_OPTIONS)(signature)
    opts = {**_OPTIONS, **options}
    return njit(signature, **opts) if signature is not None else njit(**opts)


_INTERPRETED: dict[int, Callable] = {}


def interpreted(fn: Any) -> Callable:
    """The plain-Python function behind a compiled one, calling the plain-Python versions of the kernels it calls.

    For what runs once per run from Python (a setpoint's equilibrium, a work array's size): calling
    the dispatcher would compile it, and every compiled function it calls, for a few microseconds of
    work. The same arithmetic, in the interpreter.

    Parameters
    ----------
    fn : numba dispatcher or function
        A function decorated with :func:`kernel` or ``njit`` (a plain function is returned as is).

    Returns
    -------
    callable
        A Python function of the same arguments.
    """
    py = getattr(fn, "py_func", None)
    if py is None:
        return fn
    key = id(fn)
    done = _INTERPRETED.get(key)
    if done is not None:
        return done
    glb = dict(py.__globals__)
    out = types.FunctionType(py.__code__, glb, py.__name__, py.__defaults__, py.__closure__)
    out.__doc__, out.__qualname__ = py.__doc__, py.__qualname__
    _INTERPRETED[key] = out  # before the callees: a kernel that calls itself
    for name in py.__code__.co_names:
        v = glb.get(name)
        if hasattr(v, "py_func"):
            glb[name] = interpreted(v)
    return out


def _cached(fn: Any) -> bool:
    """Whether numba's disk cache holds a compiled ``fn`` (loading it costs milliseconds, compiling seconds)."""
    try:
        return bool(fn._cache._cache_file._load_index())  # numba's own (private) check; stale files read empty
    except Exception:  # noqa: BLE001 - another numba version: assume not cached
        return False


class tiered:  # noqa: N801 - used like a function
    """``fn`` interpreted until the time spent interpreting it reaches ``budget`` seconds, compiled from then on.

    For a computation that a process may run once (a setpoint's equilibrium for one ``simulate``)
    or thousands of times (a sweep's): interpreting costs milliseconds a call, compiling seconds
    once. Paying at most ``budget`` in the interpreter before compiling keeps both cases within
    about twice their best (the ski-rental rule). When numba's cache already holds ``fn``
    compiled, it is used from the first call.

    Parameters
    ----------
    fn : numba dispatcher
        The compiled function.
    budget : float
        Seconds of interpreted calls before switching to the compiled function.
    """

    def __init__(self, fn: Any, budget: float = 0.5) -> None:
        self.fn = fn
        self.budget = budget
        self.spent = None  # decided on the first call: 0.0, or the budget when the cache has fn

    def __call__(self, *args: Any) -> Any:
        if self.spent is None:
            self.spent = self.budget if _cached(self.fn) else 0.0
        if self.spent >= self.budget:
            return self.fn(*args)
        t = time.perf_counter()
        try:
            return interpreted(self.fn)(*args)
        finally:
            self.spent += time.perf_counter() - t
