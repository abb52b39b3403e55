"""Fuzz every operation of the OpenAPI schema: no request may produce a server error.

Every 4xx body has the shape ``{"detail": [{"loc": [...], "msg": ...}, ...]}``.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
import schemathesis  # noqa: E402  (a test dependency: pyproject [test])
from conftest import app_config  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

from softpneu.server.api.app import create_app  # noqa: E402

_DIR = Path(tempfile.mkdtemp(prefix="softpneu-fuzz-"))
app = create_app(app_config(_DIR / "fuzz.db"))
schema = schemathesis.openapi.from_asgi("/openapi.json", app)


@pytest.fixture(scope="module", autouse=True)
def _lifespan():
    with TestClient(app) as client:
        yield
        client.post("/api/stop")
    shutil.rmtree(_DIR, ignore_errors=True)


@schema.parametrize()
@settings(max_examples=30, deadline=None, database=None, derandomize=True,  # CI must be repeatable
          suppress_health_check=list(HealthCheck))
def test_no_server_errors(case):
    if isinstance(case.body, dict):  # a fuzzed run could last hours: no waiting on it, not on the wall clock
        for key in ("wait", "realtime"):
            if case.body.get(key) is True:
                case.body[key] = False
    r = case.call()
    if case.method.upper() == "POST" and r.status_code < 300:  # the exact bodies start runs: none outlives its case
        TestClient(app).post("/api/stop")
        app.state.experiments.stop_all()
        for sid in list(app.state.sweep_procs.procs):
            app.state.sweep_procs.stop(sid, timeout=5.0)
    assert r.status_code < 500, (r.status_code, r.text[:300], case.as_curl_command())
    if 400 <= r.status_code < 500:
        body = r.json()["detail"]
        assert isinstance(body, list) and all("loc" in d and "msg" in d for d in body), r.text
