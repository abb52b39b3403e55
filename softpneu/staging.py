"""Straight-line code from the flat kernels, by running their Python bodies on symbols.

:mod:`softpneu.kernelgen` specialises the integrator steps for one plant shape (planar or
spatial, ``n`` links): it calls the *Python* functions behind the numba kernels of
:mod:`softpneu.plant` and :mod:`softpneu.model` with :class:`Sym` values in place of floats
and :class:`SymArray` in place of the arrays. Every loop bound and offset is then a Python
int, so the loops run out at generation time and each floating-point operation is written
down once, in the order the loop would do it: the generated code computes the same numbers
as the loops, with every intermediate in a local (no scratch array, no views, nothing numba
must reference-count).

What the tracer cannot follow it keeps as a call: the scalar helpers named in ``opaque``
(the pneumatics with their branches on the actuator and on pressure ratios, ``h(theta)``,
the orientation (1), the disturbance) are emitted as calls to the compiled helper. A branch
on a traced value anywhere else is an error (``TypeError``), so a kernel that grows one
fails at generation, not at run time.

Identities are folded (``x + 0``, ``x * 1``, ``x * 0`` for a finite ``x``); they change at
most the sign of a zero.
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from numba.core.registry import CPUDispatcher

__all__ = ["Tracer", "Sym", "SymArray", "traced"]

Value = Any  # a Sym, a float or an int


class Tracer:
    """Collects the statements of one generated function: loads first, then the body."""

    def __init__(self) -> None:
        self.loads: list[str] = []
        self.body: list[str] = []
        self._k = 0

    def fresh(self) -> str:
        self._k += 1
        return f"v{self._k}"

    def emit(self, expr: str) -> Sym:
        name = self.fresh()
        self.body.append(f"{name} = {expr}")
        return Sym(self, name)

    def binop(self, a: Value, op: str, b: Value) -> Value:
        na, nb = _is_num(a), _is_num(b)
        if na and nb:
            return _OPS[op](a, b)
        if op == "+":
            if na and a == 0:
                return b
            if nb and b == 0:
                return a
        elif op == "-":
            if nb and b == 0:
                return a
            if na and a == 0:
                return self.emit(f"-{fmt(b)}")
        elif op == "*":
            if (na and a == 0) or (nb and b == 0):
                return 0.0
            if na and a == 1:
                return b
            if nb and b == 1:
                return a
        elif op == "/":
            if nb and b == 1:
                return a
        return self.emit(f"{fmt(a)} {op} {fmt(b)}")

    def call(self, name: str, args: Sequence[Value], nout: int) -> Value:
        """A call of the compiled helper ``name`` (``nout`` results)."""
        text = f"{name}({', '.join(fmt(a) for a in args)})"
        if nout == 1:
            return self.emit(text)
        outs = [self.fresh() for _ in range(nout)]
        self.body.append(f"{', '.join(outs)} = {text}")
        return tuple(Sym(self, o) for o in outs)


_OPS: dict[str, Callable[[Any, Any], Any]] = {
    "+": lambda a, b: a + b, "-": lambda a, b: a - b, "*": lambda a, b: a * b, "/": lambda a, b: a / b,
}


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def fmt(v: Value) -> str:
    """Source text of a value: a symbol's name, a float that reads back exactly.

    Parameters
    ----------
    v : Sym, SymArray, float or int
        The value (an array only if it may be passed by name).

    Returns
    -------
    str
        Its text in the generated code.
    """
    if isinstance(v, Sym):
        return v.name
    if isinstance(v, SymArray):
        if not v.passable:
            raise TypeError(f"the array {v.name} cannot be passed to a helper (its elements are traced)")
        return v.name
    if isinstance(v, bool):
        return "True" if v else "False"
    if isinstance(v, int):
        return str(v) if v >= 0 else f"({v})"
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"a non-finite constant {v!r} in traced code")
        r = repr(v)
        return f"({r})" if r.startswith("-") else r
    raise TypeError(f"cannot trace a {type(v).__name__}")


class Sym:
    """A traced float: arithmetic on it writes a statement; a comparison or a branch on it is refused."""

    __slots__ = ("tr", "name")

    def __init__(self, tr: Tracer, name: str) -> None:
        self.tr = tr
        self.name = name

    def __add__(self, o: Value) -> Value:
        return self.tr.binop(self, "+", o)

    def __radd__(self, o: Value) -> Value:
        return self.tr.binop(o, "+", self)

    def __sub__(self, o: Value) -> Value:
        return self.tr.binop(self, "-", o)

    def __rsub__(self, o: Value) -> Value:
        return self.tr.binop(o, "-", self)

    def __mul__(self, o: Value) -> Value:
        return self.tr.binop(self, "*", o)

    def __rmul__(self, o: Value) -> Value:
        return self.tr.binop(o, "*", self)

    def __truediv__(self, o: Value) -> Value:
        return self.tr.binop(self, "/", o)

    def __rtruediv__(self, o: Value) -> Value:
        return self.tr.binop(o, "/", self)

    def __neg__(self) -> Value:
        return self.tr.emit(f"-{self.name}")

    def _refuse(self, *_: Any) -> Any:
        raise TypeError(f"a branch on the traced value {self.name}: keep it in an opaque helper")

    __bool__ = __lt__ = __le__ = __gt__ = __ge__ = __float__ = __int__ = __index__ = _refuse  # type: ignore[assignment]

    def __eq__(self, o: object) -> bool:  # type: ignore[override]
        return self._refuse()

    __hash__ = None  # type: ignore[assignment]


class SymArray:
    """A traced 1-D float array: elements are values; reading one never written loads it (``load``).

    ``const`` pins elements to known floats (the plant's structure: ``n``, planar or spatial),
    so that the code branching on them runs at generation time. ``passable``: the array may be
    handed to a helper by name (its elements are only read, e.g. the parameters).
    """

    def __init__(self, tr: Tracer, name: str, size: int, *, load: bool = False,
                 const: dict[int, float] | None = None, passable: bool = False) -> None:
        self.tr = tr
        self.name = name
        self.shape = (size,)
        self.load = load
        self.const = dict(const or {})
        self.passable = passable
        self.vals: dict[int, Value] = {}
        self.written: set[int] = set()

    def __len__(self) -> int:
        return self.shape[0]

    def _index(self, i: Any) -> int:
        if not isinstance(i, int) or isinstance(i, bool):
            raise TypeError(f"{self.name}[{i!r}]: indices must be known at generation time")
        if not 0 <= i < self.shape[0]:
            raise IndexError(f"{self.name}[{i}] out of range ({self.shape[0]})")
        return i

    def __getitem__(self, i: Any) -> Value:
        i = self._index(i)
        if i in self.vals:
            return self.vals[i]
        if i in self.const:
            return self.const[i]
        if not self.load:
            raise KeyError(f"{self.name}[{i}] is read before it is written")
        name = f"{self.name}_{i}"
        self.tr.loads.append(f"{name} = {self.name}[{i}]")
        self.vals[i] = Sym(self.tr, name)
        return self.vals[i]

    def __setitem__(self, i: Any, v: Value) -> None:
        i = self._index(i)
        if not (isinstance(v, Sym) or _is_num(v)):
            raise TypeError(f"{self.name}[{i}] = {v!r}: not a traced value")
        self.vals[i] = v
        self.written.add(i)

    def stores(self) -> list[str]:
        """Statements writing the traced elements back (those assigned during the trace)."""
        return [f"{self.name}[{i}] = {fmt(self.vals[i])}" for i in sorted(self.written)]


class _MathShim(types.ModuleType):
    """``math`` for traced code: functions of a symbol are emitted, of a number evaluated."""

    def __init__(self, tr: Tracer) -> None:
        super().__init__("math")
        self.pi = math.pi
        self.e = math.e
        for fname in ("sin", "cos", "sqrt", "log", "exp", "tan", "atan", "atan2", "tanh", "hypot"):
            setattr(self, fname, self._fn(tr, fname))

    @staticmethod
    def _fn(tr: Tracer, fname: str) -> Callable[..., Value]:
        real = getattr(math, fname)

        def f(*args: Value) -> Value:
            if all(_is_num(a) for a in args):
                return real(*args)
            return tr.emit(f"math.{fname}({', '.join(fmt(a) for a in args)})")

        return f


def _minmax(tr: Tracer, which: str) -> Callable[..., Value]:
    real = max if which == "max" else min

    def f(a: Value, b: Value) -> Value:
        if _is_num(a) and _is_num(b):
            return real(a, b)
        return tr.emit(f"{which}({fmt(a)}, {fmt(b)})")

    return f


@contextmanager
def traced(tr: Tracer, modules: Sequence[types.ModuleType], opaque: dict[str, int]) -> Iterator[None]:
    """Within the block, the kernels of ``modules`` run as Python on the tracer's values.

    Every numba dispatcher in those modules' globals is replaced by its Python function, or,
    for a name in ``opaque`` (name -> number of results), by a shim that emits a call to it;
    ``math``, ``max`` and ``min`` by shims. All is restored on exit.

    Parameters
    ----------
    tr : Tracer
        Where the statements go.
    modules : sequence of module
        The modules whose kernels are traced.
    opaque : dict
        Helper name -> number of results, for the helpers kept as calls.
    """
    saved: list[tuple[dict[str, Any], str, Any, bool]] = []
    shim_math = _MathShim(tr)
    shims = {"max": _minmax(tr, "max"), "min": _minmax(tr, "min"), "math": shim_math}
    try:
        for mod in modules:
            g = vars(mod)
            for name, obj in list(g.items()):
                if isinstance(obj, CPUDispatcher):
                    saved.append((g, name, obj, True))
                    if name in opaque:
                        g[name] = _opaque(tr, name, opaque[name])
                    else:
                        g[name] = obj.py_func
            for name, shim in shims.items():
                saved.append((g, name, g.get(name), name in g))
                g[name] = shim
        yield
    finally:
        for g, name, obj, present in reversed(saved):
            if present:
                g[name] = obj
            else:
                g.pop(name, None)


def _opaque(tr: Tracer, name: str, nout: int) -> Callable[..., Value]:
    def f(*args: Value) -> Value:
        return tr.call(name, args, nout)

    return f
