"""Docs as tests: the README's set-up commands, CI and the CLI reference stay in step."""

import re
from pathlib import Path

from softpneu.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def _setup_commands() -> list[str]:
    section = README.split("## Set up", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```sh\n(.+?)\n```", section, flags=re.S)


def test_readme_has_exactly_two_setup_commands():
    cmds = _setup_commands()
    assert len(cmds) == 2
    assert all("\n" not in c for c in cmds)
    assert cmds[1].endswith("pytest")


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    assert _setup_commands()[1] in ci.splitlines()


def test_every_cli_command_and_flag_is_documented():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        assert f"softpneu {name}" in README, name
        for action in p._actions:
            for opt in action.option_strings:
                if opt in ("-h", "--help"):
                    continue
                assert opt in README, f"{name} {opt} is not in the README"


def test_every_paper_reading_note_is_in_docs_model():
    text = (ROOT / "docs" / "model.md").read_text()
    for note in range(1, 14):
        if note == 13:
            continue  # the stability matrix: docs/stability.md
        assert f"note {note}" in text or f"notes {note}" in text or f", {note})" in text, note


# -- docs/api.md against the app's routes ---------------------------------------------------------------------
_ROUTE_IN_DOCS = re.compile(r"\b(GET|POST|PUT|PATCH|DELETE|WS) (/[^\s`?,)]*)")


def _app(tmp_path):
    from softpneu.server.api.app import create_app
    from softpneu.server.config import ServerConfig

    return create_app(ServerConfig(db=str(tmp_path / "experiments.db")))


def _every_route(routes, prefix: str = ""):
    """``(path, route)`` of every route, through included routers (FastAPI may keep them nested)."""
    for r in routes:
        inner = getattr(r, "original_router", None)
        if inner is not None:
            yield from _every_route(inner.routes, prefix + (getattr(r.include_context, "prefix", "") or ""))
        elif getattr(r, "path", None) is not None:
            yield prefix + r.path, r


def test_docs_api_documents_every_route_of_the_app(tmp_path):
    from fastapi.routing import APIRoute
    from starlette.routing import WebSocketRoute

    app = _app(tmp_path)
    documented = set(_ROUTE_IN_DOCS.findall((ROOT / "docs" / "api.md").read_text()))
    routes = {(method.upper(), path) for path, ops in app.openapi()["paths"].items() for method in ops}
    every = list(_every_route(app.routes))
    routes |= {("WS", path) for path, r in every if isinstance(r, WebSocketRoute)}
    assert ("POST", "/api/sessions") in routes and ("WS", "/api/sessions/{id}/stream") in routes  # the walk works
    missing = sorted(f"{m} {p}" for m, p in routes - documented)
    assert not missing, f"routes missing from docs/api.md: {missing}"

    # and nothing documented that the app does not answer (routes outside the schema count: /viser/)
    def answered(method: str, path: str) -> bool:
        for _, r in every:
            ws = isinstance(r, WebSocketRoute)
            if (method == "WS") == ws and (ws or isinstance(r, APIRoute) and method in r.methods):
                if r.path_regex.match(path):
                    return True
        return False

    stale = sorted(f"{m} {p}" for m, p in documented if (m, p) not in routes and not answered(m, p))
    assert not stale, f"docs/api.md documents routes the app does not have: {stale}"
