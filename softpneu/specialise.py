"""The closed loop's kernels specialised per law and plant shape, generated on first use and cached on disk.

The loop's compiled functions (the tick of :mod:`softpneu.tick`, the batch drivers of
:mod:`softpneu.batch`, :mod:`softpneu.batch_stepper` and :mod:`softpneu.envs.kernel`) are
*templates*: each module lists them in ``__specialised__``, and they call the law through the
names ``law_init`` and ``law_step`` and the plant's integrator through ``advance``, which are
bound here, per (law, shape, integrator). :func:`clone` writes the templates' source into a
module of its own in :func:`kernel_dir` (its name carries a fingerprint of the package's
kernels and of the law's file), binds those names, and imports it; numba compiles its
functions on their first call and caches them next to that file (or under ``NUMBA_CACHE_DIR``).

So a process compiles only the laws and shapes it runs: no dispatch over laws (an unknown law
never reaches here: :func:`softpneu.laws.get` refuses it), and for the shapes of
:data:`softpneu.kernelgen.SHAPES` only that shape's straight-line step of
:mod:`softpneu.fixed_kernels`. The fingerprint changes when any kernel of the package or the
law's file changes, so a stale compiled copy is never loaded (numba's own cache does not
follow changes in the functions a kernel calls).
"""

from __future__ import annotations

import hashlib
import inspect
import os
import sys
import tempfile
import threading
import types
from pathlib import Path
from typing import Any

from .laws import Law

__all__ = ["kernel_dir", "fingerprint", "clone", "kernels", "advance_for", "for_shape", "shape_of"]

_LOCK = threading.RLock()
_CLONES: dict[tuple, types.ModuleType] = {}
_PKG_DIGEST: list[str] = []
#: The names a template may call that are bound per law and shape.
LAW_NAMES = ("law_init", "law_step")
#: The names the tick's specialised copy hands to the other templates.
TICK_NAMES = ("ctrl_init", "tick", "run_chunk", "advance")
_METHODS = ("ros2", "rk4")
_NOT_SCIENCE = {"server", "hardware", "web", "cli"}  # the installed wheel nests these in softpneu/


def kernel_dir() -> Path:
    """Where the generated modules go: ``SOFTPNEU_KERNEL_DIR``, else ``$NUMBA_CACHE_DIR/softpneu_kernels``,
    else ``$XDG_CACHE_HOME/softpneu/kernels`` (``~/.cache/softpneu/kernels``)."""
    env = os.environ.get("SOFTPNEU_KERNEL_DIR")
    if env:
        return Path(env)
    nb = os.environ.get("NUMBA_CACHE_DIR")
    if nb:
        return Path(nb) / "softpneu_kernels"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "softpneu" / "kernels"


def _package_digest() -> str:
    if not _PKG_DIGEST:
        root = Path(__file__).resolve().parent
        h = hashlib.sha256()
        for p in sorted(root.rglob("*.py")):
            rel = p.relative_to(root)
            if rel.parts[0] in _NOT_SCIENCE or "__pycache__" in rel.parts:
                continue
            h.update(str(rel).encode())
            h.update(p.read_bytes())
        _PKG_DIGEST.append(h.hexdigest())
    return _PKG_DIGEST[0]


def _law_files(law: Law) -> list[str]:
    files = set()
    for fn in (law.init, law.step):
        try:
            files.add(inspect.getsourcefile(fn.py_func) or "")
        except TypeError:
            pass
    return sorted(f for f in files if f)


def fingerprint(law: Law) -> str:
    """sha256 of the package's kernels and of the files that define ``law``'s kernels.

    Parameters
    ----------
    law : Law
        The law.

    Returns
    -------
    str
        Hex digest.
    """
    h = hashlib.sha256(_package_digest().encode())
    h.update(law.name.encode())
    for f in _law_files(law):  # the files' text, not their paths: a copy elsewhere shares the compiled loop
        try:
            h.update(Path(f).read_bytes())
        except OSError:
            pass
    return h.hexdigest()


def shape_of(par: Any) -> tuple[bool, int]:
    """The shape the loop is specialised for.

    Parameters
    ----------
    par : numpy.ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`; :func:`softpneu.plant.plant_sizes` gives
        the sizes ``K, nch`` from them).

    Returns
    -------
    tuple of (bool, int)
        ``(spatial, n)``.
    """
    from . import layout as L

    return bool(par[L.SPATIAL] > 0.5), int(par[L.N])


def _advance_source(spatial: bool, n: int, method: int) -> tuple[str, dict[str, Any]]:
    """The integrator of one period for the shape and method, and the names it needs."""
    from . import fixed_kernels, kernelgen, plant

    shape = f"{'spatial' if spatial else 'planar'} n = {n}"
    body = ""
    if method == 0 and (spatial, n) in kernelgen.SHAPES:
        fname = f"ros2_{'spatial' if spatial else 'planar'}{n}"
        call = f"{fname}(t, x, uin, par, h, nsub)"
        # a copy of the straight-line step whose helpers are called, not inlined by numba: numba's inlining
        # into a function of a thousand lines took a third of its compile; LLVM still inlines them
        body = "\n\n" + inspect.getsource(getattr(fixed_kernels, fname).py_func)
        names = {k: v if k in _INLINED else _called(v)
                 for k, v in vars(fixed_kernels).items() if not k.startswith("__")}
    elif method == 0:
        call, names = "ros2_advance(t, x, uin, par, h, nsub, sc)", {"ros2_advance": plant.ros2_advance}
    else:
        call, names = "rk4_advance(t, x, uin, par, h, nsub, sc)", {"rk4_advance": plant.rk4_advance}
    # inlined into the tick: a compiled function of its own costs about half a second to compile
    src = (f'"""Generated by softpneu.specialise: one control period of the {shape} plant by {_METHODS[method]}."""\n'
           f"{body}\n\n@kernel(inline=\"always\")\ndef advance(t, x, uin, par, h, nsub, sc, method):\n"
           f'    """:func:`softpneu.plant.advance` for the {shape} plant, {_METHODS[method]} (``method`` fixed)."""\n'
           f"    {call}\n")
    return src, names


_CALLED: dict[int, Any] = {}
#: Helpers of the generated steps that stay inlined: called with literal joint indices, numba would
#: compile a copy per index.
_INLINED = ("joint_disturbance",)


def _called(fn: Any) -> Any:
    """``fn`` as a compiled function of its own if it is a kernel numba inlines (``inline="always"``), else ``fn``."""
    opts = getattr(fn, "targetoptions", None)
    if not opts or opts.get("inline") != "always":
        return fn
    out = _CALLED.get(id(fn))
    if out is None:
        from numba import njit

        kw = {k: v for k, v in opts.items() if k not in ("inline", "nopython")}
        out = _CALLED[id(fn)] = njit(cache=True, **kw)(fn.py_func)
    return out


def _load(stem: str, text: str, namespace: dict[str, Any]) -> types.ModuleType:
    path = _target_dir() / f"{stem}.py"
    _write(path, text)
    modname = f"_softpneu_kernel_{stem}"
    mod = types.ModuleType(modname)
    mod.__dict__.update(namespace)
    mod.__file__ = str(path)
    sys.modules[modname] = mod
    exec(compile(text, str(path), "exec"), mod.__dict__)  # noqa: S102 - our own generated source
    return mod


def advance_for(spatial: bool, n: int, method: int = 0) -> Any:
    """:func:`softpneu.plant.advance` compiled for one shape and integrator only (a numba dispatcher).

    For the shapes of :data:`softpneu.kernelgen.SHAPES` and ROS2 it calls that shape's straight-line
    step of :mod:`softpneu.fixed_kernels`, else the loops of :mod:`softpneu.plant`: the same arithmetic
    as :func:`softpneu.plant.advance`, which compiles every generated shape.

    Parameters
    ----------
    spatial, n : bool, int
        The plant's shape.
    method : int
        0 ROS2, 1 RK4.

    Returns
    -------
    numba dispatcher
        ``advance(t, x, uin, par, h, nsub, sc, method)`` (``method`` is ignored: fixed here).
    """
    from .jit import kernel

    key = ("advance", bool(spatial), int(n), int(method))
    with _LOCK:
        mod = _CLONES.get(key)
        if mod is None:
            src, names = _advance_source(bool(spatial), int(n), int(method))
            stem = f"advance_{'spatial' if spatial else 'planar'}{n}_{_METHODS[method]}_{_package_digest()[:16]}"
            mod = _CLONES[key] = _load(stem, src, {"kernel": kernel, **names})
        return mod.advance


def _write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` unless it is there already (an unchanged file keeps numba's cache valid)."""
    try:
        if path.read_text() == text:
            return
    except OSError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def _target_dir() -> Path:
    d = kernel_dir()
    try:
        d.mkdir(parents=True, exist_ok=True)
        if os.access(d, os.W_OK):
            return d
    except OSError:
        pass
    d = Path(tempfile.gettempdir()) / f"softpneu-kernels-{os.getuid() if hasattr(os, 'getuid') else 'u'}"
    d.mkdir(parents=True, exist_ok=True)
    return d


def clone(template: types.ModuleType, law: Law, spatial: bool, n: int, method: int = 0) -> types.ModuleType:
    """The functions of ``template.__specialised__`` compiled for ``law`` on the shape, with ``method``.

    Parameters
    ----------
    template : module
        :mod:`softpneu.tick`, :mod:`softpneu.batch`, :mod:`softpneu.batch_stepper` or
        :mod:`softpneu.envs.kernel` (any module with ``__specialised__``).
    law : Law
        A registered law.
    spatial, n : bool, int
        The plant's shape (:func:`shape_of`).
    method : int
        The integrator: 0 ROS2, 1 RK4.

    Returns
    -------
    module
        The specialised copies (numba dispatchers, compiled on their first call), under the
        templates' names.
    """
    from . import tick as tick_template

    key = (template.__name__, id(law), bool(spatial), int(n), int(method))
    with _LOCK:
        mod = _CLONES.get(key)
        if mod is not None:
            return mod
        fp = fingerprint(law)
        plant = f"{'spatial' if spatial else 'planar'}{n}"
        short = template.__name__.rsplit(".", 1)[-1] if template.__name__ != "softpneu.envs.kernel" else "envkernel"
        stem = f"{short}_{law.name}_{plant}_{_METHODS[method]}_{fp[:16]}"
        doc = (f'"""Generated by softpneu.specialise: {template.__name__} for the law {law.name!r} '
               f'on the {plant} plant, {_METHODS[method]}; fingerprint {fp}."""\n')
        if template is tick_template:
            names = dict(law_init=law.init, law_step=law.step, advance=advance_for(spatial, n, method))
        else:
            base = clone(tick_template, law, spatial, n, method)
            names = {k: getattr(base, k) for k in TICK_NAMES}
        mod = _CLONES[key] = _copy(template, stem, doc, names)
        return mod


def _copy(template: types.ModuleType, stem: str, doc: str, names: dict[str, Any]) -> types.ModuleType:
    """A module ``stem`` of ``template.__specialised__``'s source, in the template's namespace with ``names`` bound."""
    parts = [doc]
    for fname in template.__specialised__:
        fn = getattr(template, fname)
        parts.append("\n\n" + inspect.getsource(getattr(fn, "py_func", fn)))
    namespace = {k: v for k, v in vars(template).items() if not k.startswith("__")}
    return _load(stem, "".join(parts), {**namespace, **names})


def for_shape(template: types.ModuleType, spatial: bool, n: int, method: int = 0) -> types.ModuleType:
    """The functions of ``template.__specialised__`` with ``advance`` bound to the shape's integrator only.

    For the loops without a law (:mod:`softpneu.identify`'s replay): they call ``advance`` as
    :func:`softpneu.plant.advance`, which would compile every generated shape.

    Parameters
    ----------
    template : module
        A module with ``__specialised__``.
    spatial, n, method : bool, int, int
        As :func:`advance_for`.

    Returns
    -------
    module
    """
    key = (template.__name__, bool(spatial), int(n), int(method))
    with _LOCK:
        mod = _CLONES.get(key)
        if mod is None:
            plant = f"{'spatial' if spatial else 'planar'}{n}"
            stem = f"{template.__name__.rsplit('.', 1)[-1]}_{plant}_{_METHODS[method]}_{_package_digest()[:16]}"
            doc = (f'"""Generated by softpneu.specialise: {template.__name__} on the {plant} plant, '
                   f'{_METHODS[method]}."""\n')
            mod = _CLONES[key] = _copy(template, stem, doc, {"advance": advance_for(spatial, n, method)})
        return mod


def kernels(law: Law, spatial: bool, n: int, method: int = 0) -> types.ModuleType:
    """The tick's specialised copy (:mod:`softpneu.tick`: ``ctrl_init``, ``tick``, ``run_chunk``, ``advance``).

    Parameters
    ----------
    law, spatial, n, method
        As for :func:`clone`, whose copy of :mod:`softpneu.tick` this is.

    Returns
    -------
    types.ModuleType
        The generated module.
    """
    from . import tick as tick_template

    return clone(tick_template, law, spatial, n, method)


def _register() -> None:
    from . import plant

    plant.use_advance_for(advance_for)  # Plant.write steps by its shape's copy (plant cannot import this module)


_register()
