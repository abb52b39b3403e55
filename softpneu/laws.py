"""The open set of control laws: :class:`Law` and :class:`Gain`, the registry and its loaders.

A law is two numba kernels with the signatures of the paper's laws (``docs/laws.md``)::

    init(y, g, par, cs)                    # the law's state slots from the first measurement
    step(y, sp, g, par, cs, dt, u, est)    # one control period: the command u, the estimates est

and what the loop needs to know about them: the plants they run on, their gains (defaults and
bounds), the names of the estimates they log, how many state slots they keep, and what their
command is (``"flow"``, ``"pressure"`` or ``"native"``). The paper's seven laws are defined this
way (:mod:`softpneu.controllers`); a researcher's law comes from a file (:func:`load_file`, the
CLI's ``--law-file``, the server's ``SOFTPNEU_LAW_FILES``) or from an installed package (the entry
point group ``softpneu.laws``, :func:`load_entry_points`). Every law is checked when it is
registered (:func:`register`); a bad one raises :class:`LawError` naming the file and the field.

The loop that runs a law is compiled for that law and the plant's shape on first use
(:mod:`softpneu.specialise`): there is no dispatch over the laws, and an unknown name is an error.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import math
import os
import re
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import layout as L
from .errors import InputError

__all__ = ["Gain", "Law", "LawError", "ControllerSpec", "ControllerError", "GainError", "PLANTS", "COMMANDS",
           "CONTROLLERS", "ENTRY_POINT_GROUP", "ENV_VAR", "register", "get", "law_names", "load_file",
           "load_files", "load_entry_points", "load_env", "loaded_files", "law_provenance", "carried", "ensure",
           "env_paths", "PAPER_MODULES"]

PLANTS = ("planar", "spatial")
#: What a law's ``u`` is: a flow (kg/s) to each chamber, an absolute pressure (the digital
#: regulator: the loop switches the actuator to it) or the actuator's own unit (``openloop``).
COMMANDS = ("flow", "pressure", "native")
ENTRY_POINT_GROUP = "softpneu.laws"
ENV_VAR = "SOFTPNEU_LAW_FILES"
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,39}$")


class ControllerError(InputError):
    """Unknown controller or one that does not fit the plant (``.field``: controller or plant)."""

    def __init__(self, message: str, field: str = "controller") -> None:
        super().__init__(field, message, text=message)


class GainError(InputError):
    """A gain that is unknown, malformed or out of its bounds; ``.gain`` (= ``.field``) names it."""

    def __init__(self, gain: str, message: str) -> None:
        super().__init__(gain, message, text=f"gain {gain}: {message}")
        self.gain = gain


class LawError(InputError):
    """A law that cannot be registered; ``.origin`` is its file (or package), ``.field`` the law's field.

    ``str()`` is one line: ``<origin>: law <name>: <field>: <why>``.
    """

    def __init__(self, origin: str, law: str, field: str, message: str) -> None:
        where = f"law {law!r}: " if law else ""
        super().__init__(field, message, text=f"{origin}: {where}{field}: {message}")
        self.origin = origin
        self.law = law


@dataclass(frozen=True)
class Gain:
    """One tuning parameter of a law: its default, admissible range and meaning.

    ``lo_open``: the lower bound itself is excluded (gains that must be > 0).
    """

    name: str
    default: float
    lo: float = 0.0
    hi: float = 1e6
    doc: str = ""
    lo_open: bool = False

    @property
    def description(self) -> str:
        return self.doc

    def check(self, value: Any) -> float:
        """``value`` as a float if it is a number within the bounds, else :class:`GainError`."""
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise GainError(self.name, f"must be a number, got {value!r}")
        v = float(value)
        if math.isnan(v) or math.isinf(v):
            raise GainError(self.name, f"must be finite, got {v}")
        low_ok = v > self.lo if self.lo_open else v >= self.lo
        if not low_ok or v > self.hi:
            left = "(" if self.lo_open else "["
            raise GainError(self.name, f"{v:g} is outside {left}{self.lo:g}, {self.hi:g}]")
        return v

    def as_dict(self) -> dict[str, Any]:
        return dict(name=self.name, default=self.default, min=self.lo, max=self.hi,
                    exclusive_min=self.lo_open, description=self.doc)


#: The name the gains had before :class:`Gain` (same class).
GainSpec = Gain


@dataclass(frozen=True, eq=False)
class Law:
    """A control law: its kernels and what the loop needs to know about them.

    Parameters
    ----------
    name : str
        What ``--controller`` and the API's ``controller`` call it (lower case, ``[a-z][a-z0-9_]*``).
    plants : tuple of {'planar', 'spatial'}
        The plants it runs on. Two laws may share a name on different plants (the paper's ``idapbc``).
    gains : tuple of Gain
        Its gains, in the order of the ``g`` array its kernels receive.
    estimates : tuple of str
        The names of the ``est`` slots it fills each tick (logged as channels), at most ``layout.NEST``.
    state : int
        How many ``cs`` slots it keeps between ticks (zeroed before ``init``), at most ``layout.NCS``.
    command : {'flow', 'pressure', 'native'}
        What ``u`` is (:data:`COMMANDS`).
    init, step : numba dispatchers
        ``init(y, g, par, cs)`` and ``step(y, sp, g, par, cs, dt, u, est)`` (``docs/laws.md``).
    doc : str
        One line for the API and the panel.
    equation : str
        The paper's equation (``"(16)"``), or ``"-"``.
    uses_setpoint : bool
        False for a law that ignores the setpoint (nothing to check against the equilibrium).
    """

    name: str
    plants: tuple[str, ...]
    gains: tuple[Gain, ...] = ()
    estimates: tuple[str, ...] = ()
    state: int = 0
    command: str = "flow"
    init: Any = None
    step: Any = None
    doc: str = ""
    equation: str = "-"
    uses_setpoint: bool = True
    #: Where it came from (:func:`law_provenance`): set when it is registered.
    origin: dict[str, Any] = field(default_factory=dict, compare=False)

    def defaults(self) -> dict[str, float]:
        return {g.name: g.default for g in self.gains}

    def __reduce__(self) -> tuple:
        # by name and origin: the receiving process (a loop process, a Dask worker) uses its own
        # registered copy, loading the law file (carried along) if it has not loaded it yet
        source = None
        if "file" in self.origin:
            try:
                source = Path(self.origin["file"]).read_bytes()
            except OSError:
                source = None
        return (_law_from, (self.name, self.plants[0], dict(self.origin), source))

    def spec(self, plant: str) -> ControllerSpec:
        """The law on one of its plants (what :class:`~softpneu.controllers.Controller` holds)."""
        return ControllerSpec(self.name, plant, self.equation, self.doc, tuple(self.gains), tuple(self.estimates),
                              self.command, self.uses_setpoint, self)


@dataclass(frozen=True)
class ControllerSpec:
    """A control law on one plant: what it is, its gains and what it logs (a view of its :class:`Law`)."""

    name: str
    plant: str
    equation: str
    description: str
    gains: tuple[Gain, ...]
    estimates: tuple[str, ...]
    command: str = "flow"  # or "pressure" (the regulator), "native" (the actuator's own unit: openloop)
    uses_setpoint: bool = True  # False: the law ignores the setpoint (openloop), nothing to check
    law: Law | None = field(default=None, compare=False, repr=False)

    def defaults(self) -> dict[str, float]:
        return {g.name: g.default for g in self.gains}

    def as_dict(self) -> dict[str, Any]:
        out = dict(name=self.name, plant=self.plant, equation=self.equation,
                   description=self.description, command=self.command, uses_setpoint=self.uses_setpoint,
                   gains=[g.as_dict() for g in self.gains], estimates=list(self.estimates))
        if self.law is not None and self.law.origin:
            out["source"] = dict(self.law.origin)
        return out


#: Every registered law on each of its plants: ``(name, plant) -> ControllerSpec``.
CONTROLLERS: dict[tuple[str, str], ControllerSpec] = {}
_LAWS: dict[tuple[str, str], Law] = {}
_FILES: dict[str, str] = {}  # resolved path -> sha256 of the law files loaded


def _origin_text(origin: Mapping[str, Any]) -> str:
    if "file" in origin:
        return str(origin["file"])
    if "package" in origin:
        return f"package {origin['package']} {origin.get('version', '')}".strip()
    return str(origin.get("module", "softpneu"))


def _kernel_params(fn: Any) -> list[str] | None:
    py = getattr(fn, "py_func", None)
    if py is None:
        return None
    try:
        return list(inspect.signature(py).parameters)
    except (TypeError, ValueError):
        return None


def _validate(law: Any, origin: str) -> None:
    """Everything about ``law`` that can be checked without compiling it; :class:`LawError` if wrong."""
    name = getattr(law, "name", "")
    if not isinstance(law, Law):
        raise LawError(origin, "", "law", f"is not a softpneu.laws.Law: {type(law).__name__}")

    def bad(fieldname: str, message: str) -> LawError:
        return LawError(origin, name, fieldname, message)

    if not isinstance(name, str) or not _NAME.match(name):
        raise bad("name", f"{name!r} must be lower case letters, digits and _, starting with a letter (<= 40)")
    plants = law.plants
    if isinstance(plants, str) or not plants or any(p not in PLANTS for p in plants):
        raise bad("plants", f"must be a non-empty tuple of {', '.join(PLANTS)}, got {plants!r}")
    if law.command not in COMMANDS:
        raise bad("command", f"{law.command!r} is not a command an actuator takes (known: {', '.join(COMMANDS)})")
    if isinstance(law.state, bool) or not isinstance(law.state, int) or not 0 <= law.state <= L.NCS:
        raise bad("state", f"{law.state!r} state slots; the loop holds 0 .. {L.NCS}")
    est = law.estimates
    if isinstance(est, str) or not all(isinstance(e, str) and e for e in est):
        raise bad("estimates", f"must be a tuple of names, got {est!r}")
    if len(est) > L.NEST:
        raise bad("estimates", f"{len(est)} estimates; the loop holds at most {L.NEST}")
    if len(set(est)) != len(est):
        raise bad("estimates", f"names repeat: {list(est)}")
    seen: set[str] = set()
    for i, g in enumerate(law.gains):
        if not isinstance(g, Gain):
            raise bad(f"gains[{i}]", f"is not a softpneu.laws.Gain: {g!r}")
        if not isinstance(g.name, str) or not g.name.isidentifier():
            raise bad(f"gains[{i}].name", f"{g.name!r} is not a name")
        if g.name in seen:
            raise bad(f"gains.{g.name}", "appears twice")
        seen.add(g.name)
        nums = (g.default, g.lo, g.hi)
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in nums):
            raise bad(f"gains.{g.name}", f"default and bounds must be finite numbers, got {nums}")
        if g.lo > g.hi:
            raise bad(f"gains.{g.name}.lo", f"lower bound {g.lo:g} is above the upper bound {g.hi:g}")
        try:
            g.check(g.default)
        except GainError as exc:
            raise bad(f"gains.{g.name}.default", exc.message) from None
    for kname, want in (("init", ["y", "g", "par", "cs"]), ("step", ["y", "sp", "g", "par", "cs", "dt", "u", "est"])):
        fn = getattr(law, kname)
        params = _kernel_params(fn)
        if params is None:
            raise bad(kname, f"must be a numba @njit function, got {type(fn).__name__}")
        if len(params) != len(want):
            raise bad(kname, f"takes ({', '.join(params)}); a law's {kname} takes ({', '.join(want)})")


def _clash(law: Law) -> Law | None:
    for plant in law.plants:
        other = _LAWS.get((law.name, plant))
        if other is not None and other is not law:
            return other
    return None


def register(law: Law, origin: Mapping[str, Any] | None = None, *, compile_check: bool = True) -> Law:
    """Check ``law`` and add it to the registry (every process that runs it must register it too).

    Parameters
    ----------
    law : Law
        The law.
    origin : mapping, optional
        Where it came from: ``{"file": path, "sha256": ...}``, ``{"package": ..., "version": ...}``
        or ``{"module": ...}`` (the paper's laws). Stored with every run it makes.
    compile_check : bool
        Compile its kernels for the loop's argument types now, so that a kernel numba cannot compile
        is refused here (numba's message and line), not in the first session.

    Returns
    -------
    Law
        The registered law (``law`` itself, its ``origin`` set).

    Raises
    ------
    LawError
        Naming the origin and the field: the name, plants, command, state, estimates, a gain, a
        kernel's signature or its compilation, or a name another law has on the same plant.
    """
    origin = dict(origin or {"module": getattr(getattr(law, "step", None), "__module__", "") or "unknown"})
    where = _origin_text(origin)
    _validate(law, where)
    other = _clash(law)
    if other is not None:
        raise LawError(where, law.name, "name", f"clashes with the law {law.name!r} of {_origin_text(other.origin)} "
                       f"on the {', '.join(p for p in law.plants if (law.name, p) in _LAWS)} plant")
    if compile_check:
        _compile_check(law, where)
    object.__setattr__(law, "origin", origin)
    for plant in law.plants:
        _LAWS[(law.name, plant)] = law
        CONTROLLERS[(law.name, plant)] = law.spec(plant)
    return law


def _compile_check(law: Law, where: str) -> None:
    """Compile ``init`` and ``step`` for the loop's types: numba's error, with its line, as a LawError."""
    from numba import types

    arr = types.float64[::1]
    sigs = {"init": (arr, arr, arr, arr), "step": (arr, arr, arr, arr, arr, types.float64, arr, arr)}
    for kname, sig in sigs.items():
        fn = getattr(law, kname)
        try:
            fn.compile(sig)
        except Exception as exc:  # noqa: BLE001 - numba's errors have many classes; all refuse the law
            raise LawError(where, law.name, kname, _numba_message(exc)) from None


def _numba_message(exc: BaseException) -> str:
    """Numba's message in one line: the first line of its reason and the file:line it points at."""
    text = str(exc)
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    head = next((ln for ln in lines if not ln.startswith(("Failed in", "During:", "File", "^", ">", "<"))),
                type(exc).__name__)
    loc = re.findall(r'File "([^"]+)", line (\d+)', text)
    where = f" (at {Path(loc[-1][0]).name}:{loc[-1][1]})" if loc else ""
    return f"numba cannot compile it: {head}{where}"


def get(name: str, plant: str) -> Law:
    """The law ``name`` on ``plant``; :class:`ControllerError` naming the known ones if there is none.

    Parameters
    ----------
    name : str
        The law's name.
    plant : {'planar', 'spatial'}
        The plant.

    Returns
    -------
    Law
    """
    _paper()
    if plant not in PLANTS:
        raise ControllerError(f"unknown plant {plant!r} (known: {', '.join(PLANTS)})", field="plant")
    law = _LAWS.get((name, plant))
    if law is not None:
        return law
    if name not in law_names():
        raise ControllerError(f"unknown controller {name!r} (known: {', '.join(law_names())})")
    plants = [p for (n, p) in _LAWS if n == name]
    raise ControllerError(f"controller {name!r} runs on the {', '.join(plants)} plant only, not {plant}")


def law_names() -> list[str]:
    """The registered laws' names, sorted."""
    _paper()
    return sorted({n for n, _ in _LAWS})


#: The modules of the paper's seven laws: loaded by name, as any law module (their module-level laws).
PAPER_MODULES = tuple(f"softpneu.controllers.{m}" for m in
                      ("idapbc", "idapbc3d", "backstepping", "pid", "smc", "regulator", "openloop"))
_PAPER_DONE: list[bool] = []


def _paper() -> None:
    """Register the paper's laws (once; before any other law, so that a clash is the other law's)."""
    if _PAPER_DONE:
        return
    _PAPER_DONE.append(True)
    for modname in PAPER_MODULES:
        mod = importlib.import_module(modname)
        for law in [v for v in vars(mod).values() if isinstance(v, Law)]:
            if not law.origin:
                register(law, {"module": modname}, compile_check=False)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _module_name(path: Path, digest: str) -> str:
    stem = re.sub(r"\W", "_", path.stem)
    return f"softpneu_lawfile_{stem}_{digest[:12]}"


def load_file(path: str | os.PathLike[str], *, compile_check: bool = True) -> list[Law]:
    """Register every module-level :class:`Law` of the Python file ``path``.

    The file is imported as its own module (named after it and its sha256), so that a process
    that loads the same file (a loop process, a Dask worker) gets the same kernels. Loading a
    file twice is a no-op; two different files may not define the same law on the same plant.

    Parameters
    ----------
    path : path-like
        The law file.
    compile_check : bool
        As for :func:`register`.

    Returns
    -------
    list of Law
        Its laws.

    Raises
    ------
    LawError
        Naming the file and the field (``file`` if it cannot be read or imported).
    """
    _paper()
    p = Path(path).expanduser()
    where = str(p)
    if not p.is_file():
        raise LawError(where, "", "file", "no such file")
    p = p.resolve()
    where = str(p)
    try:
        digest = _sha256(p)
    except OSError as exc:
        raise LawError(where, "", "file", f"cannot be read ({exc.strerror})") from None
    modname = _module_name(p, digest)
    mod = sys.modules.get(modname)
    if mod is None:
        spec = importlib.util.spec_from_file_location(modname, p)
        if spec is None or spec.loader is None:
            raise LawError(where, "", "file", "is not a Python file")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[modname] = mod
        try:
            spec.loader.exec_module(mod)
        except Exception as exc:  # noqa: BLE001 - whatever the file raises, it is refused with its line
            del sys.modules[modname]
            tb = exc.__traceback__
            line = ""
            while tb is not None:
                if tb.tb_frame.f_code.co_filename == str(p):
                    line = f" (line {tb.tb_lineno})"
                tb = tb.tb_next
            raise LawError(where, "", "file", f"importing it raised {type(exc).__name__}: {exc}{line}") from None
    laws = [v for v in vars(mod).values() if isinstance(v, Law)]
    if not laws:
        raise LawError(where, "", "file", "defines no module-level softpneu.laws.Law")
    origin = {"file": where, "sha256": digest}
    done = []
    for law in laws:
        if law.origin == origin and all(_LAWS.get((law.name, pl)) is law for pl in law.plants):
            done.append(law)
            continue
        done.append(register(law, origin, compile_check=compile_check))
    _FILES[where] = digest
    return done


def load_files(paths: Iterable[str | os.PathLike[str]], **kw: Any) -> list[Law]:
    """:func:`load_file` for each path, in order.

    Parameters
    ----------
    paths : iterable of path-like
        The law files.
    **kw
        As for :func:`load_file`.

    Returns
    -------
    list of Law
    """
    out: list[Law] = []
    for p in paths:
        out += load_file(p, **kw)
    return out


def env_paths(value: str | None = None) -> list[str]:
    """The paths of ``SOFTPNEU_LAW_FILES`` (``:``-separated; empty entries ignored).

    Parameters
    ----------
    value : str, optional
        The variable's value (default: the environment's).

    Returns
    -------
    list of str
    """
    value = os.environ.get(ENV_VAR, "") if value is None else value
    return [p for p in value.split(":") if p.strip()]


def load_env(**kw: Any) -> list[Law]:
    """Register the laws of the files named by ``SOFTPNEU_LAW_FILES``."""
    return load_files(env_paths(), **kw)


def load_entry_points(*, compile_check: bool = True) -> list[Law]:
    """Register the laws that installed packages provide through the entry point group ``softpneu.laws``.

    An entry point names a :class:`Law`, a module (its module-level laws are registered) or a
    callable returning laws. Its origin is the providing distribution and its version.

    Parameters
    ----------
    compile_check : bool
        As for :func:`register`.

    Returns
    -------
    list of Law
    """
    from importlib.metadata import entry_points

    _paper()
    out: list[Law] = []
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        dist = getattr(ep, "dist", None)
        origin = {"package": dist.name if dist else ep.module, "version": dist.version if dist else "",
                  "entry_point": ep.name}
        where = _origin_text(origin)
        try:
            obj = ep.load()
        except Exception as exc:  # noqa: BLE001 - a broken package is refused, naming it
            raise LawError(where, "", "entry_point", f"{ep.value} cannot be loaded: {type(exc).__name__}: {exc}") \
                from None
        if isinstance(obj, Law):
            laws = [obj]
        elif inspect.ismodule(obj):
            laws = [v for v in vars(obj).values() if isinstance(v, Law)]
        elif callable(obj):
            laws = list(obj())
        else:
            raise LawError(where, "", "entry_point", f"{ep.value} is not a Law, a module or a callable")
        for law in laws:
            if law.origin == origin:
                out.append(law)
                continue
            out.append(register(law, origin, compile_check=compile_check))
    return out


def _law_from(name: str, plant: str, origin: dict[str, Any], source: bytes | None) -> Law:
    """The registered law ``name`` on ``plant`` of this process; its file is loaded first if needed.

    A law file travels with the law (``source``): if this process has not loaded it, the file at
    the same path with the same sha256 is loaded, else the carried text is written to a temporary
    file and loaded. A package's law must be installed here: the error says which.
    """
    _paper()
    law = _LAWS.get((name, plant))
    if law is not None and (law.origin.get("sha256") == origin.get("sha256") or "file" not in origin):
        return law
    if "file" in origin:
        path = Path(origin["file"])
        if path.is_file() and _sha256(path) == origin.get("sha256"):
            load_file(path, compile_check=False)
        elif source is not None and hashlib.sha256(source).hexdigest() == origin.get("sha256"):
            import tempfile

            d = Path(tempfile.gettempdir()) / "softpneu-law-files" / str(origin["sha256"])[:16]
            d.mkdir(parents=True, exist_ok=True)
            copy = d / path.name
            if not copy.is_file():
                copy.write_bytes(source)
            load_file(copy, compile_check=False)
        else:
            raise LawError(str(path), name, "file", f"this process has no copy of the law file (sha256 "
                           f"{origin.get('sha256')}): make it available at that path")
        return get(name, plant)
    if "package" in origin and (name, plant) not in _LAWS:
        load_entry_points(compile_check=False)
        if (name, plant) not in _LAWS:
            raise LawError(_origin_text(origin), name, "package", f"install {origin['package']} "
                           f"{origin.get('version', '')} in this environment (it provides the law through the "
                           f"{ENTRY_POINT_GROUP!r} entry points)")
    return get(name, plant)


def carried() -> dict[str, Any]:
    """What another process needs to register this one's laws: each law file's path, sha256 and text,
    and the packages that provided laws (for :func:`ensure`, e.g. on a Dask worker)."""
    files = []
    for path, digest in _FILES.items():
        try:
            files.append((path, digest, Path(path).read_bytes()))
        except OSError:
            files.append((path, digest, None))
    packages = sorted({(law.origin["package"], law.origin.get("version", "")) for law in _LAWS.values()
                       if "package" in law.origin})
    return dict(files=files, packages=packages)


def ensure(blob: Mapping[str, Any]) -> None:
    """Register the laws of :func:`carried` in this process: each file from its path if it holds the same
    sha256, else from the carried text; a package's laws from its entry points, or a LawError saying
    which package (and version) to install here.

    Parameters
    ----------
    blob : mapping
        What :func:`carried` returned in the other process.
    """
    _paper()
    for path, digest, source in blob.get("files", ()):
        if path in _FILES and _FILES[path] == digest:
            continue
        p = Path(path)
        if p.is_file() and _sha256(p) == digest:
            load_file(p, compile_check=False)
            continue
        name = next((n for (n, _), law in _LAWS.items() if law.origin.get("sha256") == digest), None)
        if name is not None:
            continue
        if source is None or hashlib.sha256(source).hexdigest() != digest:
            raise LawError(path, "", "file", f"this process has no copy of the law file (sha256 {digest}): make it "
                           "available at that path")
        import tempfile

        d = Path(tempfile.gettempdir()) / "softpneu-law-files" / digest[:16]
        d.mkdir(parents=True, exist_ok=True)
        copy = d / p.name
        if not copy.is_file():
            copy.write_bytes(source)
        load_file(copy, compile_check=False)
    have = {(law.origin.get("package"), law.origin.get("version", "")) for law in _LAWS.values()}
    missing = [pv for pv in blob.get("packages", ()) if tuple(pv) not in have]
    if missing:
        load_entry_points(compile_check=False)
        have = {(law.origin.get("package"), law.origin.get("version", "")) for law in _LAWS.values()}
        missing = [pv for pv in missing if tuple(pv) not in have]
    if missing:
        pkgs = ", ".join(f"{n}=={v}" if v else n for n, v in missing)
        raise LawError(pkgs, "", "package", f"install {pkgs} in this environment (it provides laws through the "
                       f"{ENTRY_POINT_GROUP!r} entry points)")


def loaded_files() -> dict[str, str]:
    """The law files this process loaded: ``{resolved path: sha256}``."""
    return dict(_FILES)


def law_provenance(name: str, plant: str) -> dict[str, Any]:
    """Which code made a run of ``name`` on ``plant``.

    Parameters
    ----------
    name : str
        The law.
    plant : {'planar', 'spatial'}
        The plant.

    Returns
    -------
    dict
        ``{"law", "file", "sha256"}``, ``{"law", "package", "version"}`` or ``{"law", "module"}`` (the paper's).
    """
    law = get(name, plant)
    return {"law": name, **law.origin}
