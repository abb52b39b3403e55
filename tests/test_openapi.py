"""The OpenAPI document tells the truth: every status a route answers is documented, the bounds the schema can
express are in it, a 405 names every method of its resource, and schemathesis' checks find nothing.

The schemathesis run is bounded: a few examples per operation (derandomized: repeatable), no deadline. It also
holds what the separate fuzz test (tests/test_server_fuzz.py, merged here) held: no 5xx, and every 4xx body
is ``{"detail": [{"loc", "msg"}]}``.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
import schemathesis
from conftest import app_config
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, Phase, settings
from schemathesis import checks as st_checks
from schemathesis.config import SchemathesisConfig
from schemathesis_hooks import refused_only_for_a_rule_beyond_the_schema

from softpneu.server.api.app import create_app
from softpneu.server.api.bodyschemas import BEYOND_SCHEMA, beyond_schema
from softpneu.server.api.openapi import CONFLICTS
from softpneu.server.rigkinds import RigKinds
from softpneu.server.rigs import SIM

_DIR = Path(tempfile.mkdtemp(prefix="softpneu-openapi-"))
#: One app for the fuzz: the simulated rig only (no emulator child, no hardware); real-time starts are made
#: scripted (below), so nothing runs on the wall clock, and every case's runs are stopped after it.
app = create_app(app_config(_DIR / "openapi.db"), rigs=RigKinds([SIM]))
# the defaults, not the checkout's schemathesis.toml (that is for the command line: it loads the hooks file, whose
# check this run imports itself, below)
schema = schemathesis.openapi.from_asgi("/openapi.json", app, config=SchemathesisConfig())

#: Every check schemathesis has for a single response ("--checks all").
CHECKS = [st_checks.not_a_server_error, st_checks.status_code_conformance, st_checks.content_type_conformance,
          st_checks.response_headers_conformance, st_checks.response_schema_conformance,
          st_checks.negative_data_rejection, st_checks.positive_data_acceptance, st_checks.missing_required_header,
          st_checks.unsupported_method, st_checks.ignored_auth, st_checks.use_after_free,
          st_checks.ensure_resource_availability,
          # schemathesis.toml lets positive_data_acceptance take a 422 on the four bodies with rules beyond the
          # schema; this check (tests/schemathesis_hooks.py) holds that 422 to a rule BEYOND_SCHEMA lists
          refused_only_for_a_rule_beyond_the_schema]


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
    arms = schemas["ExperimentIn"]["anyOf"][0]["properties"]["controllers"]["items"]["anyOf"]
    assert {tuple(a["required"]) for a in arms} == {("controller",), ("name",)}  # an arm names its law once


@pytest.mark.parametrize("path, allow", [("/api/sessions", "GET, POST"), ("/api/runs/1", "DELETE, GET, PATCH"),
                                         ("/api/sessions/1", "GET, PATCH"), ("/api/view3d", "GET, PUT")])
def test_a_405_lists_every_method_of_the_resource(client, path, allow):
    r = client.options(path)
    assert r.status_code == 405 and r.headers["allow"] == allow
    assert r.json()["detail"][0]["loc"] == ["method"]


def test_the_bodies_are_exact_and_come_from_the_registries(client):
    doc = create_app(app_config(_DIR / "full.db")).openapi()  # the default rig kinds, no rig configuration
    schemas = doc["components"]["schemas"]
    session = schemas["SessionIn"]
    branches = session["anyOf"]
    assert {b["properties"]["controller"]["const"] for b in branches} >= {"idapbc", "pid", "smc"}
    assert all(b["properties"]["rig"]["enum"] == ["sim", "emulator"] for b in branches)  # serial: no config
    assert session["if"]["properties"]["rig"]["enum"] == ["emulator"] and session["then"]["properties"][
        "realtime"] == {"const": True}
    pid = schemas["Gains_pid_planar"]
    assert pid["additionalProperties"] is False and set(pid["properties"]) == {"Kp", "Ki", "Kd"}
    assert schemas["Setpoint_planar"]["properties"]["gamma"] == {"const": 0}
    assert schemas["ParamsIn"]["properties"]["n"] == {"type": "integer", "minimum": 1, "maximum": 20}
    steps = schemas["Plan_planar"]["properties"]["steps"]["items"]["anyOf"]
    assert [sorted(s["required"]) for s in steps] == [["at", "setpoint"], ["at", "sine"], ["at", "disturbances"]]
    r = client.post("/api/sessions", json={"controller": "pid", "gains": {"nope": 1}, "setpoint": {"theta": 0.5}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["body", "gains"]


def test_a_stored_preset_joins_the_enum(client):
    from softpneu.params import PRESETS, preset

    before = client.get("/openapi.json").json()["components"]["schemas"]["CheckIn"]["anyOf"][0]
    assert "openapi-test" not in before["properties"]["preset"]["anyOf"][0]["enum"]
    PRESETS["openapi-test"] = preset("paper-sim")
    try:
        after = client.get("/openapi.json").json()["components"]["schemas"]["CheckIn"]["anyOf"][0]
        assert "openapi-test" in after["properties"]["preset"]["anyOf"][0]["enum"]
    finally:
        del PRESETS["openapi-test"]
        client.get("/openapi.json")


#: The schemathesis run: every check on every operation. A schema-valid body that breaks one of the rules JSON
#: Schema cannot state (BEYOND_SCHEMA: between fields, or the model's) must be refused with a 422 naming the
#: field; every other response goes through every check.
NOT_YET: tuple[str, ...] = ()
ALL_BUT_ACCEPTANCE = [c for c in CHECKS if c is not st_checks.positive_data_acceptance]
BEYOND: list[tuple[str, list]] = []


def _scripted(case) -> None:
    """A fuzzed run must not last: ``wait`` off, real time off (both stay schema-valid: booleans for booleans)."""
    if isinstance(case.body, dict):
        for key, value in (("wait", False), ("realtime", False)):
            if case.body.get(key) is True:
                case.body[key] = value


def _stop_everything(client) -> None:
    client.post("/api/stop")
    app.state.experiments.stop_all()
    procs = app.state.sweep_procs
    for sid in list(procs.procs):
        procs.stop(sid, timeout=5.0)


@schema.exclude(path=list(NOT_YET), method="POST").parametrize()
@settings(max_examples=3, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck),
          phases=[Phase.generate])
def test_schemathesis_finds_nothing(case, client):
    _scripted(case)
    response = case.call()
    try:
        body = response.json() if response.status_code == 422 else None
        detail = (body or {}).get("detail") or [{}]
        first = detail[0] if isinstance(detail, list) and detail else {}
        if body is not None and beyond_schema(first.get("loc", []), str(first.get("msg", ""))):
            BEYOND.append((case.operation.label, first["loc"]))  # refused for a rule BEYOND_SCHEMA lists
            case.validate_response(response, checks=ALL_BUT_ACCEPTANCE)
        else:
            case.validate_response(response, checks=CHECKS)
        if 400 <= response.status_code < 500:  # every refusal has the one error shape the panel and clients read
            detail = response.json()["detail"]
            assert isinstance(detail, list) and all("loc" in d and "msg" in d for d in detail), response.text
    finally:
        if case.method.upper() == "POST" and response.status_code < 300:
            _stop_everything(client)


def test_beyond_schema_lists_each_rule_once():
    prefixes = [p for p, _, _ in BEYOND_SCHEMA]
    assert len(prefixes) == len(set(prefixes)) and all(p[0] == "body" for p in prefixes)
