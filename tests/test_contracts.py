"""The names the API serves and the panel reads are written once (server/contracts.py, softpneu/channels.py)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import sqlite_utils
from conftest import app_config
from fastapi import FastAPI
from fastapi.testclient import TestClient

from softpneu.channels import BASE_CHANNELS
from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.server.api.app import create_app
from softpneu.server.api.routes.meta import router
from softpneu.server.contracts import FINAL_STATUSES, RUN_STATUSES
from softpneu.server.store import Store
from softpneu.simulate import simulate

WEB = Path(__file__).resolve().parents[1] / "web"


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with TestClient(create_app(app_config(tmp_path_factory.mktemp("meta") / "experiments.db"))) as c:
        yield c


def test_api_meta_serves_the_channels_and_statuses(client):
    r = client.get("/api/meta")
    assert r.status_code == 200
    assert r.json() == {"channels": list(BASE_CHANNELS), "statuses": list(RUN_STATUSES),
                        "final_statuses": list(FINAL_STATUSES)}
    assert "/api/meta" in client.get("/openapi.json").json()["paths"]


def test_the_meta_router_stands_alone():
    with TestClient(FastAPI()) as c:
        c.app.include_router(router)
        assert c.get("/api/meta").json()["statuses"][0] == "running"


def test_the_simulator_and_the_store_use_the_served_channels(tmp_path):
    res = simulate(preset("paper-sim"), Controller("idapbc"), (0.5, 0.0), 0.01)
    assert tuple(res.channels[:len(BASE_CHANNELS)]) == BASE_CHANNELS
    path = str(tmp_path / "x.db")
    store = Store(path)
    store.start()
    try:
        rid = store.create_run(controller="idapbc", plant="planar", channels=list(res.channels), rate=1000.0,
                               duration=0.01, realtime=0, status="running")
        store.add_samples(rid, res.channels, res.data)
        store.finish_run(rid, "completed")
    finally:
        store.stop()
    cols = [c.name for c in sqlite_utils.Database(path)["samples"].columns]
    assert [c for c in cols if c in BASE_CHANNELS] == list(BASE_CHANNELS)


def test_finished_runs_take_only_final_statuses(tmp_path):
    store = Store(str(tmp_path / "x.db"))
    store.start()
    try:
        rid = store.create_run(controller="idapbc", plant="planar", channels=list(BASE_CHANNELS), rate=1000.0,
                               duration=1.0, realtime=0, status="running")
        assert store.get_run(rid)["status"] == RUN_STATUSES[0]
        with pytest.raises(ValueError, match="status must be one of"):
            store.finish_run(rid, "running")
        for status in FINAL_STATUSES:
            store.finish_run(rid, status)
            assert store.get_run(rid)["status"] == status
    finally:
        store.stop()


def test_the_page_spells_out_no_contract_and_has_one_way_to_the_api():
    scripts = {p.name: p.read_text() for p in WEB.glob("*.js")}
    assert "api.js" in scripts
    index = (WEB / "index.html").read_text()
    order = re.findall(r'<script src="/web/(\w+\.js)"', index)
    assert order[0] == "api.js" and {"app.js", "sweeps.js"} <= set(order)
    for name, text in scripts.items():
        if name == "api.js":
            continue
        assert "fetch(" not in text or name == "sweeps.js" and text.count("fetch(") == 1, name  # PNG blobs
        assert "X-Softpneu-Token" not in text and 'get("token")' not in text, name
        for status in RUN_STATUSES[1:]:
            assert f'"{status}"' not in text, (name, status)
        assert '"theta_ref", "gamma_ref"' not in text, name
