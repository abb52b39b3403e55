"""The layout: imports go downwards only, no module imports itself back through others (type-only imports
included), and HTTP (fastapi, starlette, uvicorn, the viser server) is imported in the server's face only."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: The repository's folders and the import package each one is (pyproject.toml's package-dir).
FOLDERS = {"softpneu": "softpneu", "hardware": "softpneu.hardware", "server": "softpneu.server", "cli": "softpneu.cli"}
#: The floors, lowest first: a module may import its own floor and the ones below it only.
FLOORS = ("science", "hardware", "lab", "api", "cli", "client")
#: The HTTP face's own libraries: only modules of ``softpneu.server.api`` import them.
HTTP = ("fastapi", "starlette", "uvicorn", "viser")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([FOLDERS[parts[0]], *parts[1:]])


def floor(module: str) -> str:
    for prefix, name in (("softpneu.client", "client"),  # the REST client: a top floor like the command line
                         ("softpneu.server.api", "api"), ("softpneu.server", "lab"), ("softpneu.hardware", "hardware"),
                         ("softpneu.cli", "cli"), ("softpneu.web", "web")):
        if module == prefix or module.startswith(prefix + "."):
            return name
    return "science"


def imported(path: Path, name: str, modules: set[str]) -> set[str]:
    """Every module ``path`` imports, at any depth in the file: lazy imports count, and so do the type-only
    ones under ``if TYPE_CHECKING:`` (a circle of annotations is a circle all the same).

    ``from pkg import sub`` imports the module ``pkg.sub``; a module inside ``pkg`` importing from ``pkg``
    is not a cycle (the package is initialised before its modules)."""
    tree = ast.parse(path.read_text())
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            subs = {f"{mod}.{a.name}" for a in node.names} & modules
            out.update(subs)
            if not (name.startswith(mod + ".") or len(subs) == len(node.names)):
                out.add(mod)
    return out


def imports_of(path: Path, name: str, modules: set[str]) -> set[str]:
    """The project modules among :func:`imported`."""
    return {m for m in imported(path, name, modules) if m.split(".")[0] == "softpneu"}


def files() -> dict[str, Path]:
    return {module_name(p): p for folder in FOLDERS for p in (ROOT / folder).rglob("*.py")}


def graph() -> dict[str, set[str]]:
    found = files()
    mods = set(found)
    return {name: {m for m in imports_of(p, name, mods) if m in found and m != name} for name, p in found.items()}


def test_no_import_cycles():
    g = graph()
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for m in sorted(g[n]):
            if state.get(m) == 1:
                cycles.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(g):
        if n not in state:
            visit(n)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_imports_go_downwards():
    g = graph()
    bad = [(a, b) for a, deps in g.items() for b in deps
           if b != "softpneu" and FLOORS.index(floor(b)) > FLOORS.index(floor(a))]
    assert not bad, bad


def test_http_is_imported_in_the_api_only():
    """The lab (and the science, the hardware, the CLI) imports no fastapi, starlette, uvicorn or viser: every
    module that does is in ``softpneu.server.api``."""
    found = files()
    mods = set(found)
    bad = sorted((name, m) for name, p in found.items() for m in imported(p, name, mods)
                 if m.split(".")[0] in HTTP and floor(name) != "api")
    assert not bad, bad


def test_the_lab_library_needs_no_api():
    """No module below the API (the lab, the hardware, the science) imports ``softpneu.server.api``; the CLI
    reaches it from ``softpneu serve`` only."""
    g = graph()
    bad = sorted((a, b) for a, deps in g.items() for b in deps if floor(b) == "api" and floor(a) not in ("api", "cli"))
    assert not bad, bad
    cli = sorted(a for a, deps in g.items() for b in deps if floor(b) == "api" and floor(a) == "cli")
    assert cli == ["softpneu.cli.serve"], cli


def test_the_import_rules_see_type_only_imports(tmp_path):
    """A circle made of ``if TYPE_CHECKING:`` imports is found like any other."""
    src = tmp_path / "m.py"
    src.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from softpneu.spec import X\n")
    assert imports_of(src, "softpneu.m", {"softpneu.spec"}) == {"softpneu.spec"}
