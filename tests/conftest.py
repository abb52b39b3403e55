"""Shared fixtures: the paper's parameters, a seeded generator, and the live fixtures the server and browser
tests share (docs/testing.md): one headless Chromium per session, real servers per module.

The markers (pyproject.toml): ``browser`` is put here on every test that asks for the ``browser`` fixture;
``realtime``, ``wheel`` and ``slow`` are written on the tests themselves.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import httpx
import numpy as np
import pytest

from softpneu.params import preset


@pytest.fixture
def sim_params():
    """Section 5.1 parameters with the tip force f0 = 2 and the valve limit."""
    return preset("paper-sim-clipped").replace(f0=2.0)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def app_config(db, **settings):
    """The settings of an app under test: TestClient's requests name the host ``testserver``; tests that
    run several real-time sessions at once get room for 8 (the admission cap is tested on its own); the
    emulator's watchdog is :data:`livesupport.TEST_WATCHDOG_MS`."""
    from livesupport import TEST_WATCHDOG_MS

    from softpneu.server.config import ServerConfig

    settings.setdefault("max_realtime", 8)
    settings.setdefault("emulator_watchdog_ms", TEST_WATCHDOG_MS)
    return ServerConfig(db=str(db), allowed_hosts=("testserver",), **settings)


# -- the live fixtures ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LiveServer:
    """A real uvicorn server on a loopback port (tests/livesupport.py: running_server) and an HTTP client to it."""

    port: int
    http: httpx.Client

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws(self) -> str:
        return f"ws://127.0.0.1:{self.port}"


@pytest.fixture(scope="module")
def live_server(tmp_path_factory) -> Iterator[Callable[..., LiveServer]]:
    """Start real servers for one module: ``live_server(timeout=60, **settings)`` serves a store of its own
    (``settings`` as for :func:`livesupport.running_server`: ``token``, ``allowed_hosts``, ...); each one
    is stopped at the module's end.

    Module scope, not session: a module's tests look at the runs its store holds (the history lists
    them all), so a store is never shared with another module.
    """
    from livesupport import running_server

    with contextlib.ExitStack() as stack:

        def start(timeout: float = 60.0, **settings: object) -> LiveServer:
            db = tmp_path_factory.mktemp("live") / "experiments.db"
            port = stack.enter_context(running_server(str(db), **settings))
            http = stack.enter_context(httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=timeout))
            return LiveServer(port, http)

        yield start


@pytest.fixture(scope="session")
def browser():
    """Headless Chromium (tests/websupport.py), one for the whole session: a launch
    costs 2-10 s on the 2-core machine. Tests stay apart by each opening a context of its own
    (``websupport.panel``): no cookies, storage or pages are shared."""
    from websupport import chromium

    with chromium() as b:
        yield b


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark the browser tests, run their modules last, and give every test a node id of its own.

    - Every test that asks for ``browser`` gets the ``browser`` mark.
    - The modules that hold browser tests run after all the others (the order within a module is
      kept): a live Playwright leaves its event loop marked as running in the main thread between
      calls, so an ``asyncio.run`` in a later module would fail.
    - schemathesis names its cases ``test[GET /api]`` but gives them all the test's node id; pytest-xdist
      schedules by node id, so all but one case would silently not run. Each case gets its name as its id.
    """
    from _pytest.nodeid import coerce_node_id

    for item in items:
        if "[" in item.name and not item.nodeid.endswith("]"):
            item._id = coerce_node_id(f"{item.nodeid.rpartition('::')[0]}::{item.name}")
    browser_modules = set()
    for item in items:
        if "browser" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.browser)
            browser_modules.add(item.path)
    items.sort(key=lambda item: item.path in browser_modules)  # stable: every module stays in one piece
