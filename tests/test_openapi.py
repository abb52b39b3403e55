"""The OpenAPI document tells the truth: every status a route answers is documented, the bounds the schema can
express are in it, a 405 names every method of its resource, and schemathesis' checks find nothing.

The schemathesis run is bounded: a few examples per operation (derandomized: repeatable), no deadline.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
import schemathesis
from conftest import app_config
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis import checks as st_checks

from softpneu.server.api.app import create_app
from softpneu.server.api.openapi import CONFLICTS

_DIR = Path(tempfile.mkdtemp(prefix="softpneu-openapi-"))
app = create_app(app_config(_DIR / "openapi.db"))
schema = schemathesis.openapi.from_asgi("/openapi.json", app)

#: Every check schemathesis has for a single response ("--checks all").
CHECKS = [st_checks.not_a_server_error, st_checks.status_code_conformance, st_checks.content_type_conformance,
          st_checks.response_headers_conformance, st_checks.response_schema_conformance,
          st_checks.negative_data_rejection, st_checks.positive_data_acceptance, st_checks.missing_required_header,
          st_checks.unsupported_method, st_checks.ignored_auth, st_checks.use_after_free,
          st_checks.ensure_resource_availability]


@pytest.fixture(scope="module")
def client():
    with TestClient(app) as c:
        yield c
        c.post("/api/stop")
    shutil.rmtree(_DIR, ignore_errors=True)


def test_every_error_status_a_route_answers_is_documented(client):
    doc = client.get("/openapi.json").json()
    for path, item in doc["paths"].items():
        for method, op in item.items():
            codes = set(op["responses"])
            if "requestBody" in op:
                assert "400" in codes, (method, path)
            if any(p["in"] == "path" for p in op.get("parameters", [])):
                assert "404" in codes, (method, path)
            if (method, path) in CONFLICTS:
                assert "409" in codes, (method, path)
    assert client.get("/api/runs/77").status_code == 404  # and a body that is not even text: 400
    assert client.post("/api/sessions", content=b"\xff\xfe{", headers={"content-type": "application/json"}
                       ).status_code == 400


def test_the_bounds_are_in_the_schema(client):
    doc = client.get("/openapi.json").json()
    schemas = doc["components"]["schemas"]
    theta = schemas["CheckSetpointIn"]["properties"]["theta"]
    assert theta["exclusiveMinimum"] == 0 and theta["maximum"] > 1.57
    r = client.post("/api/check", json={"setpoint": {"theta": 0}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "setpoint", "theta"]
    assert set(schemas["SessionIn"]["properties"]["controller"]["enum"]) >= {"idapbc", "pid"}
    assert schemas["ControllerIn"]["oneOf"] == [{"required": ["controller"]}, {"required": ["name"]}]


@pytest.mark.parametrize("path, allow", [("/api/sessions", "GET, POST"), ("/api/runs/1", "DELETE, GET, PATCH"),
                                         ("/api/sessions/1", "GET, PATCH"), ("/api/view3d", "GET, PUT")])
def test_a_405_lists_every_method_of_the_resource(client, path, allow):
    r = client.options(path)
    assert r.status_code == 405 and r.headers["allow"] == allow
    assert r.json()["detail"][0]["loc"] == ["method"]


#: Not yet under every check (docs/api.md, "Not yet"): bodies holding a plan or a sweep design (free-form objects
#: the schema does not describe: softpneu.plan.parse_plan and softpneu.design check them), and the check's body,
#: whose preset and gains name things known only at run time (the store's presets, each law's gains). Their
#: server errors, statuses and error shapes are tests/test_server_fuzz.py's. Every other operation: every check.
NOT_YET = ("/api/sessions", "/api/experiments", "/api/sweeps", "/api/check")


@schema.exclude(path=list(NOT_YET), method="POST").parametrize()
@settings(max_examples=6, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck))
def test_schemathesis_finds_nothing(case, client):
    if isinstance(case.body, dict) and case.body.get("wait"):
        case.body["wait"] = False  # a fuzzed real-time run could last hours
    case.call_and_validate(checks=CHECKS)
