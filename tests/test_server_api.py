"""The REST API through FastAPI's TestClient (lifespan on, a temporary SQLite file)."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest
from conftest import app_config
from fastapi.testclient import TestClient

from softpneu.controllers import Controller
from softpneu.hardware.rig import RigError
from softpneu.hardware.simrig import SimRig
from softpneu.params import preset
from softpneu.server.api.app import create_app
from softpneu.server.api.main import InsecureBindError, is_loopback, make_server
from softpneu.server.rigkinds import RigKind
from softpneu.server.rigs import SIM
from softpneu.server.store import jsonsafe
from softpneu.simulate import simulate

SP = {"theta": 0.5, "gamma": 0.0}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(app_config(tmp_path_factory.mktemp("api") / "experiments.db"))
    with TestClient(app) as c:
        yield c


def scripted(client, **body):
    body = {"setpoint": SP, "duration": 1.0, "realtime": False, "wait": True, **body}
    r = client.post("/api/sessions", json=body)
    assert r.status_code == 201, r.text
    return r.json()


def test_catalogue(client):
    r = client.get("/api/controllers")
    assert r.status_code == 200
    specs = {(c["name"], c["plant"]): c for c in r.json()["controllers"]}
    kp = {g["name"]: g for g in specs[("idapbc", "planar")]["gains"]}["kp"]
    assert kp["default"] == 0.5 and kp["max"] == 100 and kp["exclusive_min"] is True
    assert ("idapbc", "spatial") in specs
    r = client.get("/api/presets")
    assert r.status_code == 200
    presets = {p["name"]: p["params"] for p in r.json()["presets"]}
    assert presets["paper-sim"]["u_max"] == "inf" and presets["paper-sim-clipped"]["u_max"] == 0.01
    assert "f0" in r.json()["disturbances"]


def test_scripted_run_matches_simulate(client):
    gains = {"kp": 0.8}
    out = scripted(client, controller="idapbc", gains=gains, duration=2.0, preset="paper-sim-clipped",
                   disturbances={"f0": 2.0})
    assert out["status"] == "completed" and out["error"] is None
    assert out["ticks"] == 2000
    ref = simulate(preset("paper-sim-clipped").replace(f0=2.0), Controller("idapbc", "planar", gains), (0.5, 0.0), 2.0)
    assert out["metrics"] == jsonsafe(ref.metrics())
    run = client.get(f"/api/runs/{out['id']}").json()
    assert run["status"] == "completed" and run["samples"] == 2000
    assert run["metrics"] == out["metrics"]
    assert run["parameters"]["f0"] == 2.0 and run["gains"]["kp"] == 0.8
    assert [e["kind"] for e in run["events"]] == ["start", "end"]
    s = client.get(f"/api/runs/{out['id']}/samples").json()
    assert s["channels"] == list(ref.channels) and s["count"] == 2000
    for i, ch in enumerate(ref.channels):  # the same laws and kernels: the same samples
        got = np.array(s["samples"][ch], dtype=float)
        if ch == "t":  # the rig's clock sums dt, simulate computes k*dt
            np.testing.assert_allclose(got, ref.data[:, i], rtol=0, atol=1e-9)
        else:
            np.testing.assert_array_equal(got, ref.data[:, i], err_msg=ch)


def _raw_post(client, text):
    return client.post("/api/sessions", content=text, headers={"content-type": "application/json"})


BAD = [
    ({"controller": "nope"}, ["body", "controller"]),
    ({"plant": "cubic"}, ["body", "plant"]),
    ({"controller": "regulator", "plant": "spatial"}, ["body", "controller"]),
    ({"gains": {"kp": -1}}, ["body", "gains", "kp"]),
    ({"gains": {"kp": 1e9}}, ["body", "gains", "kp"]),
    ({"gains": {"zz": 1}}, ["body", "gains", "zz"]),
    ({"gains": {"kp": "fast"}}, ["body", "gains", "kp"]),
    ({"duration": -1}, ["body", "duration"]),
    ({"duration": 0}, ["body", "duration"]),
    ({"duration": 1e7}, ["body", "duration"]),
    ({"rate": 0.5}, ["body", "rate"]),
    ({"setpoint": {"theta": 3.0}}, ["body", "setpoint", "theta"]),
    ({"setpoint": {"theta": -0.2}}, ["body", "setpoint", "theta"]),
    ({"setpoint": {"theta": 0.5, "gamma": 0.2}}, ["body", "setpoint", "gamma"]),
    ({"plant": "spatial", "setpoint": {"theta": 0.5, "gamma": 1.3}}, ["body", "setpoint", "gamma"]),
    ({"controller": "regulator"}, ["body", "setpoint", "theta"]),  # 12 bar needed, supply 6
    ({"setpoint": {"gamma": 0.0}}, ["body", "setpoint", "theta"]),
    ({"setpoint": None}, ["body", "setpoint"]),
    ({"params": {"k": -1}}, ["body", "params", "k"]),
    ({"params": {"zz": 1}}, ["body", "params", "zz"]),
    ({"params": {"n": "three"}}, ["body", "params", "n"]),
    ({"params": {"actuator": "jet"}}, ["body", "params", "actuator"]),
    ({"preset": "lunar"}, ["body", "preset"]),
    ({"disturbances": {"k": 1}}, ["body", "disturbances", "k"]),
    ({"disturbances": {"tip_mass": -1}}, ["body", "disturbances", "tip_mass"]),
    ({"rig": "quantum"}, ["body", "rig"]),
    ({"sensors": {"pressure_noise": -0.1}}, ["body", "sensors", "pressure_noise"]),
    ({"bogus": 1}, ["body", "bogus"]),
]


@pytest.mark.parametrize("change, loc", BAD, ids=[".".join(map(str, loc[1:])) + f"-{i}" for i, (_, loc) in
                                                 enumerate(BAD)])
def test_bad_input_names_the_field(client, change, loc):
    before = client.get("/api/runs").json()["total"]
    body = {"setpoint": SP, "duration": 1.0, "realtime": False, "wait": True, **change}
    r = client.post("/api/sessions", json=body)
    assert r.status_code == 422, r.text
    locs = [d["loc"] for d in r.json()["detail"]]
    assert loc in locs, locs
    assert all(d["msg"] for d in r.json()["detail"])
    assert client.get("/api/runs").json()["total"] == before  # nothing was started


@pytest.mark.parametrize("text, loc", [
    ('{"setpoint": {"theta": NaN}}', ["body", "setpoint", "theta"]),
    ('{"setpoint": {"theta": Infinity}}', ["body", "setpoint", "theta"]),
    ('{"setpoint": {"theta": 0.5}, "gains": {"kp": NaN}}', ["body", "gains", "kp"]),
    ('{"setpoint": {"theta": 0.5}, "duration": NaN}', ["body", "duration"]),
    ('{"setpoint": {"theta": 0.5}, "params": {"k": NaN}}', ["body", "params", "k"]),
    ('{"setpoint": {"theta": 0.5}, "params": {"k": NaN}', ["body"]),  # broken JSON: where it breaks
])
def test_nan_and_broken_json(client, text, loc):
    r = _raw_post(client, text)
    assert r.status_code == 422, r.text
    assert loc in [d["loc"][: len(loc)] for d in r.json()["detail"]]


def test_unknown_ids_404(client):
    for method, path in [("get", "/api/runs/987654"), ("delete", "/api/runs/987654"),
                         ("get", "/api/runs/987654/samples"), ("get", "/api/sessions/987654"),
                         ("post", "/api/sessions/987654/stop")]:
        r = client.request(method.upper(), path)
        assert r.status_code == 404, (path, r.text)
        assert r.json()["detail"][0]["loc"] == ["path", "id"]
    r = client.patch("/api/runs/987654", json={"notes": "x"})
    assert r.status_code == 404 and r.json()["detail"][0]["loc"] == ["path", "id"]
    r = client.patch("/api/sessions/987654", json={"setpoint": SP})
    assert r.status_code == 404 and r.json()["detail"][0]["loc"] == ["path", "id"]
    r = client.get("/api/compare", params={"runs": "987654"})
    assert r.status_code == 404 and r.json()["detail"][0]["loc"] == ["query", "runs"]
    for bad in ("abc", "0", "-3", str(2**70)):
        r = client.get(f"/api/runs/{bad}")
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["path", "id"], bad
    r = client.get("/api/compare", params={"runs": "1,x"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "runs"]


def test_tags_notes_and_filters(client):
    a = scripted(client, controller="backstepping")
    b = scripted(client, controller="idapbc", tags=["start-tag"])
    r = client.patch(f"/api/runs/{a['id']}", json={"tags": ["sweep", "kp", "sweep"], "notes": "first try"})
    assert r.status_code == 200
    assert r.json()["tags"] == ["sweep", "kp"] and r.json()["notes"] == "first try"
    assert client.get(f"/api/runs/{b['id']}").json()["tags"] == ["start-tag"]
    ids = [x["id"] for x in client.get("/api/runs", params={"tag": "sweep"}).json()["runs"]]
    assert ids == [a["id"]]
    listed = client.get("/api/runs", params={"controller": "backstepping", "status": "completed"}).json()
    assert a["id"] in [x["id"] for x in listed["runs"]] and b["id"] not in [x["id"] for x in listed["runs"]]
    page = client.get("/api/runs", params={"limit": 1, "offset": 1}).json()
    assert len(page["runs"]) == 1 and page["total"] >= 2
    assert client.get("/api/runs", params={"since": "2000-01-01"}).json()["total"] == page["total"]
    assert client.get("/api/runs", params={"until": "2000-01-01"}).json()["total"] == 0
    for q, loc in [({"status": "happy"}, ["query", "status"]), ({"limit": 0}, ["query", "limit"]),
                   ({"since": "yesterday"}, ["query", "since"])]:
        r = client.get("/api/runs", params=q)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == loc
    r = client.patch(f"/api/runs/{a['id']}", json={"tags": [""]})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["body", "tags"]


def test_delete_run(client):
    run = scripted(client)
    assert client.delete(f"/api/runs/{run['id']}").json() == {"deleted": run["id"]}
    assert client.get(f"/api/runs/{run['id']}").status_code == 404
    assert client.get(f"/api/runs/{run['id']}/samples").status_code == 404
    assert client.delete(f"/api/runs/{run['id']}").status_code == 404


def test_samples_csv_channels_and_decimation(client):
    run = scripted(client, duration=0.5)
    r = client.get(f"/api/runs/{run['id']}/samples", params={"format": "csv", "channels": "theta,P1", "every": 100})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(r.text)))
    assert rows[0] == ["t", "theta", "P1"] and len(rows) == 1 + 5
    js = client.get(f"/api/runs/{run['id']}/samples", params={"channels": "theta,P1", "every": 100}).json()
    assert js["count"] == 5
    np.testing.assert_allclose([float(x[1]) for x in rows[1:]], js["samples"]["theta"], rtol=1e-8)
    np.testing.assert_allclose([float(x[0]) for x in rows[1:]], [0.0, 0.1, 0.2, 0.3, 0.4], atol=1e-9)
    r = client.get(f"/api/runs/{run['id']}/samples", params={"channels": "theta,warp"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "channels"]
    r = client.get(f"/api/runs/{run['id']}/samples", params={"format": "xml"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "format"]


@pytest.mark.parametrize("every", [1, 7, 2**40])
def test_samples_are_streamed_a_window_at_a_time_as_the_same_bytes(client, monkeypatch, every):
    from softpneu.server import exports
    from softpneu.server.compare import json_bytes, samples_csv

    run = scripted(client, duration=0.5)
    store = client.app.state.store
    chans = ["t", "theta", "P1"]
    data = store.samples(run["id"], chans, min(every, 2**32))
    whole_json = json_bytes(dict(run=run["id"], channels=chans, every=every, count=int(data.shape[0]),
                                 samples={c: np.ascontiguousarray(data[:, i]) for i, c in enumerate(chans)}))
    whole_csv = samples_csv(data, chans).encode()
    monkeypatch.setattr(exports, "STREAM_VALUES", 37)  # 500 samples: dozens of windows a channel
    q = {"channels": "theta,P1", "every": every}
    r = client.get(f"/api/runs/{run['id']}/samples", params=q)
    assert r.status_code == 200 and r.content == whole_json
    assert r.json()["count"] == (500 if every == 1 else 72 if every == 7 else 1)
    r = client.get(f"/api/runs/{run['id']}/samples", params={**q, "format": "csv"})
    assert r.status_code == 200 and r.content == whole_csv


def test_compare(client):
    a = scripted(client, gains={"kp": 0.5})
    b = scripted(client, gains={"kp": 1.0}, params={"D0": 0.01})
    r = client.get("/api/compare", params={"runs": f"{a['id']},{b['id']}", "dt": 0.01})
    assert r.status_code == 200, r.text
    c = r.json()
    assert [x["id"] for x in c["runs"]] == [a["id"], b["id"]]
    assert len(c["t"]) == 101 and set(c["series"]) == {str(a["id"]), str(b["id"])}
    assert len(c["series"][str(a["id"])]["theta"]) == 101
    assert c["differ"]["gains.kp"] == {str(a["id"]): 0.5, str(b["id"]): 1.0}
    assert c["differ"]["params.D0"] == {str(a["id"]): 0.03, str(b["id"]): 0.01}
    assert "params.k" not in c["differ"]
    assert set(c["metrics"]["theta_iae"]) == {str(a["id"]), str(b["id"])}
    r = client.get("/api/compare", params={"runs": f"{a['id']}", "align": "setpoint"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "align"]
    r = client.get("/api/compare", params={"runs": f"{a['id']}", "channels": "theta,warp"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "channels"]
    for dt in (5e-324, 1e-9):  # a base of more points than the answer may hold: the smallest dt is no 500
        r = client.get("/api/compare", params={"runs": f"{a['id']}", "dt": dt})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "dt"], r.text
        assert "points on the common base; use a larger dt" in r.json()["detail"][0]["msg"]


def test_compare_series_are_the_stored_samples_on_the_common_base(client):
    a = scripted(client, gains={"kp": 0.5}, duration=2.0)
    b = scripted(client, gains={"kp": 2.0}, duration=1.0, rate=500.0)
    ids = f"{a['id']},{b['id']}"
    c = client.get("/api/compare", params={"runs": ids, "channels": "theta,P1"}).json()
    # default base: the coarsest control period, or span / 2000 -> 2 ms; 1001 points over 2 s
    assert c["dt"] == pytest.approx(0.002) and len(c["t"]) == 1001 and c["channels"] == ["theta", "P1"]
    sa = client.get(f"/api/runs/{a['id']}/samples", params={"channels": "theta,P1"}).json()["samples"]
    sb = client.get(f"/api/runs/{b['id']}/samples", params={"channels": "theta,P1"}).json()["samples"]
    np.testing.assert_allclose(c["series"][str(a["id"])]["theta"][:1000], sa["theta"][::2], rtol=1e-9)
    np.testing.assert_allclose(c["series"][str(a["id"])]["P1"][:1000], sa["P1"][::2], rtol=1e-9)
    theta_b = c["series"][str(b["id"])]["theta"]
    np.testing.assert_allclose(theta_b[:500], sb["theta"], rtol=1e-9)  # 500 Hz: every sample of b
    assert theta_b[500:] == [None] * 501  # b ended at 1 s: null outside it
    assert c["differ"]["rate"] == {str(a["id"]): 1000.0, str(b["id"]): 500.0}
    fine = client.get("/api/compare", params={"runs": ids, "dt": 0.0005}).json()  # finer than the samples
    assert len(fine["t"]) == 4001
    np.testing.assert_allclose(fine["series"][str(a["id"])]["theta"][1:4:2],
                               np.add(sa["theta"][0:2], sa["theta"][1:3]) / 2, rtol=1e-9)  # interpolated


def test_compare_is_sent_a_run_at_a_time_and_is_the_same_json_as_in_one_piece(client):
    from softpneu.server.compare import build_comparison, comparison_json, json_bytes

    a = scripted(client, gains={"kp": 0.5}, duration=2.0)
    b = scripted(client, gains={"kp": 2.0}, duration=1.0, rate=500.0)
    ids = f"{a['id']},{b['id']}"
    store = client.app.state.store
    pieces = list(comparison_json(store, ids, "theta,P1", "start", 0.001))
    assert len(pieces) == 2 + 2  # the header and t, a piece per run, the end
    whole = json_bytes(build_comparison(store, ids, "theta,P1", "start", 0.001, arrays=True))
    assert b"".join(pieces) == whole
    r = client.get("/api/compare", params={"runs": ids, "channels": "theta,P1", "dt": 0.001})
    assert r.status_code == 200 and r.content == whole and r.headers["content-type"] == "application/json"
    assert json.loads(r.content)["series"][str(b["id"])]["theta"][1001:] == [None] * 1000  # b ended at 1 s
    # what is refused is refused before the first byte: a status and the error shape, as ever
    r = client.get("/api/compare", params={"runs": f"{a['id']}", "align": "step", "step": 9})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "step"]


class _FaultyRig(SimRig):
    """Reports a rig fault (or a NaN measurement) after some reads."""

    def __init__(self, spec, after: int, nan: bool) -> None:
        super().__init__(spec.params, spec.spatial)
        self.after, self.nan, self.reads = after, nan, 0

    def read(self):
        self.reads += 1
        y = super().read()
        if self.reads > self.after:
            if not self.nan:
                raise RigError("valve driver lost")
            y[1] = np.nan
        return y


def test_faults_end_runs_and_stay_isolated(client, monkeypatch):
    rigs = client.app.state.rigs
    rigs.register(RigKind("faulty", make=lambda spec: _FaultyRig(spec, 300, nan=False), defaults=SIM.defaults))
    rigs.register(RigKind("nanrig", make=lambda spec: _FaultyRig(spec, 200, nan=True), defaults=SIM.defaults))
    healthy = client.post("/api/sessions", json={"setpoint": SP, "duration": 30.0, "realtime": True}).json()
    aborted = scripted(client, rig="faulty")
    failed = scripted(client, rig="nanrig")
    assert aborted["status"] == "aborted" and "valve driver lost" in aborted["error"]
    assert failed["status"] == "failed" and "non-finite" in failed["error"]
    # every sample up to the fault is stored (the NaN row with its NaN as null)
    assert client.get(f"/api/runs/{aborted['id']}").json()["samples"] == 299
    s = client.get(f"/api/runs/{failed['id']}/samples", params={"channels": "theta"}).json()
    assert s["count"] == 200 and s["samples"]["theta"][-1] is None and s["samples"]["theta"][-2] is not None
    kinds = [e["kind"] for e in client.get(f"/api/runs/{aborted['id']}").json()["events"]]
    assert "fault" in kinds and kinds[-1] == "end"
    # the other session was not affected
    assert client.get(f"/api/sessions/{healthy['id']}").json()["status"] == "running"
    r = client.post(f"/api/sessions/{healthy['id']}/stop")
    assert r.json()["status"] == "stopped"
    assert client.get(f"/api/runs/{healthy['id']}").json()["status"] == "stopped"
    r = client.patch(f"/api/sessions/{healthy['id']}", json={"setpoint": SP})
    assert r.status_code == 409 and r.json()["detail"][0]["loc"] == ["path", "id"]


@pytest.mark.realtime
def test_live_setpoint_change_validated(client):
    s = client.post("/api/sessions", json={"setpoint": SP, "duration": 5.0, "realtime": True}).json()
    try:
        r = client.patch(f"/api/sessions/{s['id']}", json={"setpoint": {"theta": 2.0}})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "setpoint", "theta"]
        r = client.delete(f"/api/runs/{s['id']}")
        assert r.status_code == 409
        r = client.patch(f"/api/sessions/{s['id']}", json={"setpoint": {"theta": 0.3}})
        assert r.status_code == 200 and r.json()["setpoint_pending"] == {"theta": 0.3, "gamma": 0.0}
    finally:
        assert s["id"] in client.post("/api/stop").json()["stopped"]
    events = client.get(f"/api/runs/{s['id']}").json()["events"]
    sp = [e for e in events if e["kind"] == "setpoint"]
    assert len(sp) == 1 and sp[0]["data"] == {"theta": 0.3, "gamma": 0.0}
    stop = [e for e in events if e["kind"] == "stop"]
    assert stop and stop[0]["data"] == {"reason": "stop-all"}
    theta_ref = client.get(f"/api/runs/{s['id']}/samples", params={"channels": "theta_ref"}).json()
    t, ref = np.array(theta_ref["samples"]["t"]), np.array(theta_ref["samples"]["theta_ref"])
    assert np.all(ref[t < sp[0]["t"]] == 0.5) and np.all(ref[t >= sp[0]["t"]] == 0.3) and (t >= sp[0]["t"]).any()
    c = client.get("/api/compare", params={"runs": str(s["id"]), "align": "setpoint", "dt": 0.001,
                                           "channels": "theta_ref"}).json()
    assert c["runs"][0]["t0"] == sp[0]["t"]  # time since the setpoint change
    series = np.array(c["series"][str(s["id"])]["theta_ref"], dtype=float)
    assert series[0] == 0.3 and np.all(series[np.isfinite(series)] == 0.3)


def test_token_protects_mutating_routes(tmp_path):
    app = create_app(app_config(tmp_path / "t.db", token="s3cret"))
    with TestClient(app) as c:
        assert c.get("/api/runs").status_code == 200
        r = c.post("/api/sessions", json={"setpoint": SP, "duration": 0.1, "realtime": False, "wait": True})
        assert r.status_code == 401 and r.json()["detail"][0]["loc"] == ["header", "authorization"]
        r = c.post("/api/stop", headers={"Authorization": "Bearer wrong"})
        assert r.status_code == 401
        r = c.post("/api/sessions", json={"setpoint": SP, "duration": 0.1, "realtime": False, "wait": True},
                   headers={"Authorization": "Bearer s3cret"})
        assert r.status_code == 201 and r.json()["status"] == "completed"


def test_public_address_needs_a_token(tmp_path, monkeypatch):
    monkeypatch.delenv("SOFTPNEU_TOKEN", raising=False)
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.7") and not is_loopback("example.org")
    with pytest.raises(InsecureBindError):
        make_server("0.0.0.0", 8000, str(tmp_path / "x.db"))
    monkeypatch.setenv("SOFTPNEU_TOKEN", "abc")
    server = make_server("0.0.0.0", 8000, str(tmp_path / "x.db"))  # configured, not started
    assert server.config.host == "0.0.0.0"


def test_openapi_lists_the_script_paths(client):
    paths = client.get("/openapi.json").json()["paths"]
    for p in ("/api/controllers", "/api/sessions", "/api/sessions/{id}", "/api/sessions/{id}/stop", "/api/stop",
              "/api/runs", "/api/runs/{id}", "/api/runs/{id}/samples", "/api/compare"):
        assert p in paths
    assert json.dumps(paths)  # plain JSON


def test_stability_check(client):
    r = client.post("/api/check", json={"controller": "pid"})
    assert r.status_code == 200, r.text
    assert r.json()["holds"] is True and r.json()["controller"] == "pid"
    r = client.post("/api/check", json={"controller": "idapbc", "gains": {"alpha": 4.0}})
    assert r.status_code == 200 and isinstance(r.json()["holds"], bool) and r.json()["conditions"]
    for body, loc in [({"gains": {"kp": -1}}, ["body", "gains", "kp"]), ({"sigma0": -1}, ["body", "sigma0"]),
                      ({"controller": "nope"}, ["body", "controller"]),
                      ({"params": {"k": 0}}, ["body", "params", "k"])]:
        r = client.post("/api/check", json=body)
        assert r.status_code == 422 and loc in [d["loc"] for d in r.json()["detail"]], r.text


def test_scenarios_give_runnable_sessions(client):
    r = client.get("/api/scenarios")
    assert r.status_code == 200
    cases = r.json()["scenarios"]["fig2"]
    assert cases and {"label", "panel", "session"} <= set(cases[0])
    body = {**cases[0]["session"], "duration": 0.5, "wait": True}
    out = client.post("/api/sessions", json=body)
    assert out.status_code == 201, out.text
    run = client.get(f"/api/runs/{out.json()['id']}").json()
    assert run["status"] == "completed" and run["scenario"].startswith("fig2/")
    assert run["parameters"]["u_max"] == 0.01 and run["parameters"]["f0"] == 2.0


def test_the_kernel_warm_up_loads_the_loop_and_a_failure_is_only_logged(monkeypatch, caplog):
    import softpneu.server.api.main as main
    import softpneu.simulate as sim
    from softpneu import laws
    from softpneu.specialise import kernels

    main.warm_kernels()  # compiles or loads the planar loop of law (16); raises nothing
    assert kernels(laws.get("idapbc", "planar"), False, 3).run_chunk.signatures, "the compiled loop was not loaded"

    def broken(*args, **kwargs):
        raise RuntimeError("no compiler today")

    monkeypatch.setattr(sim, "simulate", broken)
    with caplog.at_level("WARNING", logger="softpneu.server"):
        main.warm_kernels()
    assert "kernel warm-up failed: no compiler today" in caplog.text
