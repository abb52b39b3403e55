"""Docs as tests: every public function of ``softpneu`` documents every parameter, numpydoc style.

Python-control's way: walk the package's public functions (each module's ``__all__``, or its names
without a leading underscore; the compiled kernels through their ``py_func``), read the docstring's
``Parameters`` section and fail on a parameter it does not name, or on a name that is no parameter.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re

import pytest

import softpneu

_SECTION = re.compile(r"^Parameters\n-{3,}\n(.*?)(?=^\w[\w ]*\n-{3,}\n|\Z)", re.S | re.M)
_ENTRY = re.compile(r"^(\*{0,2}[A-Za-z_][\w, *]*?)\s*(?::|$)")


def _public_functions() -> list[tuple[str, object]]:
    found = []
    for info in pkgutil.walk_packages(softpneu.__path__, "softpneu."):
        if any(part.startswith("_") for part in info.name.split(".")[1:]):
            continue
        mod = importlib.import_module(info.name)
        names = getattr(mod, "__all__", None) or [n for n in vars(mod) if not n.startswith("_")]
        for name in names:
            fn = getattr(mod, name)
            fn = getattr(fn, "py_func", fn)  # a numba kernel: the Python function it compiles
            if inspect.isfunction(fn) and fn.__module__ == mod.__name__:
                found.append((f"{mod.__name__}.{name}", fn))
    return found


FUNCTIONS = _public_functions()


def documented_parameters(doc: str) -> set[str] | None:
    """The names the ``Parameters`` section of a numpydoc docstring lists (``a, b : float`` names two)."""
    section = _SECTION.search(doc)
    if section is None:
        return None
    names: set[str] = set()
    for line in section.group(1).splitlines():
        m = _ENTRY.match(line)
        if m and not line.startswith(" "):
            names |= {n.strip().lstrip("*") for n in m.group(1).split(",")}
    return names


def test_the_walk_finds_the_public_functions():
    names = {n for n, _ in FUNCTIONS}
    assert {"softpneu.simulate.simulate", "softpneu.stability.check", "softpneu.model.chain_terms",
            "softpneu.controllers.idapbc.step", "softpneu.pairs.parse_pairs"} <= names
    assert len(FUNCTIONS) > 60


def test_the_reader_of_a_parameters_section():
    doc = ("Summary.\n\nParameters\n----------\nq, qd : ndarray\n    Angles.\n*args\n    More.\n\n"
           "Returns\n-------\nx : int\n")
    assert documented_parameters(doc) == {"q", "qd", "args"}
    assert documented_parameters("Summary only.") is None


@pytest.mark.parametrize(("name", "fn"), FUNCTIONS, ids=[n for n, _ in FUNCTIONS])
def test_every_parameter_is_documented(name, fn):
    doc = inspect.getdoc(fn)
    assert doc, f"{name} has no docstring"
    params = [p.name for p in inspect.signature(fn).parameters.values()
              if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    if not params:
        return
    listed = documented_parameters(doc)
    assert listed is not None, f"{name}: no numpydoc Parameters section"
    missing = [p for p in params if p not in listed]
    assert not missing, f"{name}: parameters not documented: {missing}"
    every = {p.name for p in inspect.signature(fn).parameters.values()}
    stale = sorted(listed - every)
    assert not stale, f"{name}: documents parameters it does not have: {stale}"
