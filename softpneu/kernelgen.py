"""The integrator steps specialised per plant shape: the source of :mod:`softpneu.fixed_kernels`.

For each shape (planar or spatial, ``n`` links) in :data:`SHAPES`, the one-step bodies of
:func:`softpneu.plant.ros2_advance` and :func:`softpneu.plant.rk4_advance` are traced
(:mod:`softpneu.staging`) into straight-line functions: the same operations in the same
order as the loops, every intermediate a local. :func:`softpneu.plant.advance` calls them
for these shapes and the loops for any other.

The generated module is committed (it is the compiled kernels' source, and a reader can
see it); ``tests/test_kernelgen.py`` holds it equal to :func:`source` and its results equal
to the loops'. After changing a kernel of :mod:`softpneu.plant` or :mod:`softpneu.model`::

    python -m softpneu.kernelgen softpneu/fixed_kernels.py
"""

from __future__ import annotations

import sys

from . import layout as L
from . import model, plant
from .staging import Sym, SymArray, Tracer, traced

__all__ = ["SHAPES", "OPAQUE", "trace_step", "op_counts", "source"]

#: (spatial, n) of the specialised kernels: the paper's planar and 3D chains (n = 3, Section 5).
#: Each costs its compile time once per installation (about 6 s planar, 20 s 3D on the 2-core
#: VM), and every call of :func:`softpneu.plant.advance` compiles them all: the rest of the shapes
#: run the loops.
SHAPES: tuple[tuple[bool, int], ...] = ((False, 3), (True, 3))

#: The scalar helpers kept as calls (they branch on the actuator or on the values), with
#: the module each comes from and its number of results.
OPAQUE: dict[str, tuple[str, int]] = {
    "pressure_rate": ("softpneu.pneumatics", 1),
    "pressure_partials": ("softpneu.pneumatics", 2),
    "h_of_theta": ("softpneu.model", 1),
    "joint_disturbance": ("softpneu.model", 1),
    "orientation": ("softpneu.model", 3),
}

#: The integrators specialised: the default ROS2 (``rk4``, the accuracy check, runs the loops).
METHODS = ("ros2",)


def _name(method: str, spatial: bool, n: int) -> str:
    return f"{method}_{'spatial' if spatial else 'planar'}{n}"


def trace_step(method: str, spatial: bool, n: int) -> tuple[list[str], list[str], list[str]]:
    """``(loads, body, stores)`` of one step of ``method`` for the shape: straight-line statements.

    ``loads`` read the parameters, the held input and the state (``par_i``, ``uin_i``, ``x_i``),
    ``stores`` write the new state back; the step's start time is ``t``, its size ``h``.

    Parameters
    ----------
    method : {"ros2", "rk4"}
        The integrator (:func:`softpneu.plant.ros2_advance`, :func:`softpneu.plant.rk4_advance`).
    spatial : bool
        The 3D plant (48) (else the planar one (4)).
    n : int
        Links.

    Returns
    -------
    tuple of list of str
        The statements.
    """
    tr = Tracer()
    K, nch = (2 * n, 2) if spatial else (n, 1)
    N = 2 * K + nch + (1 if nch == 2 else 0)
    par = SymArray(tr, "par", L.NPAR, load=True, passable=True,
                   const={L.N: float(n), L.SPATIAL: 1.0 if spatial else 0.0})
    x = SymArray(tr, "x", N, load=True)
    uin = SymArray(tr, "uin", 2, load=True)
    ws = SymArray(tr, "ws", int(plant._offsets.py_func(K, N)[-1]))
    t, h = Sym(tr, "t"), Sym(tr, "h")
    step = plant._ros2.py_func if method == "ros2" else plant.rk4_advance.py_func
    with traced(tr, (plant, model), {k: v[1] for k, v in OPAQUE.items()}):
        if method == "ros2":
            step(t, x, uin, par, h, 1, ws, K, nch)
        else:
            step(t, x, uin, par, h, 1, ws)
    missing = set(range(N)) - x.written
    if missing:
        raise RuntimeError(f"the traced step left x{sorted(missing)} unwritten")
    return tr.loads, tr.body, x.stores()


def op_counts(method: str, spatial: bool, n: int) -> dict[str, int]:
    """Operations of one traced step of ``method`` for any shape (generated or not).

    ``arith``: additions, subtractions, multiplications, divisions, negations (after the
    folding of identities, before the compiler's own common-subexpression elimination);
    ``math``: ``sin``, ``cos``, ``sqrt``, ``log`` calls; ``helpers``: calls of :data:`OPAQUE`
    helpers (pneumatics, ``h(theta)``, the disturbance, the orientation), each a few more.

    Parameters
    ----------
    method, spatial, n
        As for :func:`trace_step`.

    Returns
    -------
    dict
        ``arith``, ``math``, ``helpers``.
    """
    _, body, _ = trace_step(method, spatial, n)
    math_calls = sum("math." in s for s in body)
    helpers = sum(any(f"{name}(" in s for name in OPAQUE) for s in body)
    return dict(arith=len(body) - math_calls - helpers, math=math_calls, helpers=helpers)


def _function(method: str, spatial: bool, n: int) -> list[str]:
    loads, body, stores = trace_step(method, spatial, n)
    par_loads = [s for s in loads if s.startswith("par_")]
    uin_loads = [s for s in loads if s.startswith("uin_")]
    x_loads = [s for s in loads if s.startswith("x_")]
    K = 2 * n if spatial else n
    what = f"{'spatial (48)' if spatial else 'planar (4)'}, n = {n} (K = {K})"
    lines = [
        "",
        "",
        "@kernel",
        f"def {_name(method, spatial, n)}(t0, x, uin, par, h, nsub):",
        f'    """``{"ros2" if method == "ros2" else "rk4"}_advance`` of :mod:`softpneu.plant` for the {what}."""',
    ]
    lines += [f"    {s}" for s in par_loads + uin_loads]
    lines += ["    for s in range(nsub):", "        t = t0 + s * h"]
    lines += [f"        {s}" for s in x_loads + body + stores]
    return lines


def source() -> str:
    """The text of :mod:`softpneu.fixed_kernels`."""
    by_module: dict[str, list[str]] = {}
    for name, (mod, _) in OPAQUE.items():
        by_module.setdefault(mod, []).append(name)
    out = [
        '"""Generated by ``python -m softpneu.kernelgen``: do not edit (see :mod:`softpneu.kernelgen`).',
        "",
        "The integrator steps of :mod:`softpneu.plant` traced into straight-line code for the shapes",
        f"{', '.join(('3D' if s else 'planar') + f' n={n}' for s, n in SHAPES)}.",
        '"""',
        "",
        "# ruff: noqa",
        "import math",
        "",
        '__all__ = ["advance_fixed"]',
        "",
        "from softpneu.jit import kernel",
    ]
    out += [f"from {mod} import {', '.join(sorted(names))}" for mod, names in sorted(by_module.items())]
    for spatial, n in SHAPES:
        for method in METHODS:
            out += _function(method, spatial, n)
    out += ["", "", "@kernel", "def advance_fixed(t, x, uin, par, h, nsub, method):",
            '    """Advance ``x`` by the specialised steps of its shape if there are some; '
            '``False`` if there are none.',
            "",
            "    Parameters",
            "    ----------",
            "    t : float",
            "        Time at the start (s).",
            "    x : ndarray",
            "        Plant state, advanced in place.",
            "    uin : ndarray",
            "        The held actuator input.",
            "    par : ndarray",
            "        Packed parameters (:meth:`softpneu.params.Params.to_array`): the shape is read from them.",
            "    h : float",
            "        Step size (s).",
            "    nsub : int",
            "        Number of steps.",
            "    method : int",
            "        0 ROS2, 1 RK4 (:func:`softpneu.plant.advance`).",
            '    """',
            f"    n = int(par[{L.N}])", f"    spatial = par[{L.SPATIAL}] > 0.5"]
    for mi, method in enumerate(METHODS):
        for spatial, n in SHAPES:
            out += [f"    if method == {mi} and spatial == {spatial} and n == {n}:",
                    f"        {_name(method, spatial, n)}(t, x, uin, par, h, nsub)", "        return True"]
    out += ["    return False", ""]
    return "\n".join(out)


if __name__ == "__main__":  # a developer's tool: writes the file it is given (or prints)
    text = source()
    if len(sys.argv) > 1:
        with open(sys.argv[1], "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
