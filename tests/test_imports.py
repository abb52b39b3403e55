"""The layout: imports go downwards only, and no module imports itself back through others."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: The repository's folders and the import package each one is (pyproject.toml's package-dir).
FOLDERS = {"softpneu": "softpneu", "hardware": "softpneu.hardware", "server": "softpneu.server", "cli": "softpneu.cli"}
#: The floors, lowest first: a module may import its own floor and the ones below it only.
FLOORS = ("science", "hardware", "lab", "api", "cli", "client")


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


def _runtime_nodes(tree: ast.AST):
    """Every node but those under ``if TYPE_CHECKING:`` (annotations only: not imported at run time)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                todo.extend(child.orelse)
            else:
                todo.append(child)


def imports_of(path: Path, name: str, modules: set[str]) -> set[str]:
    """Every project module ``path`` imports at run time (at any depth in the file: lazy imports count too).

    ``from pkg import sub`` imports the module ``pkg.sub``; a module inside ``pkg`` importing from ``pkg``
    is not a cycle (the package is initialised before its modules)."""
    tree = ast.parse(path.read_text())
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in _runtime_nodes(tree):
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
    return {m for m in out if m.split(".")[0] == "softpneu"}


def graph() -> dict[str, set[str]]:
    files = {module_name(p): p for folder in FOLDERS for p in (ROOT / folder).rglob("*.py")}
    mods = set(files)
    return {name: {m for m in imports_of(p, name, mods) if m in files and m != name} for name, p in files.items()}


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
