"""Scripted starts beyond the running cap wait in a bounded FIFO queue; a 409 only when it is full."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from conftest import app_config
from fastapi.testclient import TestClient
from livesupport import wait_for

from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.server.api.app import create_app
from softpneu.server.loop import make_sim_rig
from softpneu.server.rigkinds import RigKind
from softpneu.server.rigs import SIM
from softpneu.server.store import Store
from softpneu.simulate import simulate


class Gated:
    """The sim rig, whose first reading waits for the test's gate: the session holds its place meanwhile."""

    def __init__(self, rig, gate: threading.Event) -> None:
        self.rig, self.gate = rig, gate

    def read(self):
        assert self.gate.wait(120), "the gate was never opened"
        return self.rig.read()

    def __getattr__(self, name):
        return getattr(self.rig, name)


def test_scripted_starts_queue_in_order_and_a_full_queue_is_a_409(tmp_path):
    gate = threading.Event()
    with TestClient(create_app(app_config(tmp_path / "x.db", max_scripted=2, queue_size=3))) as c:
        c.app.state.rigs.register(RigKind("gated", make=lambda spec: Gated(make_sim_rig(spec), gate),
                                          defaults=SIM.defaults, virtual_time=True))
        body = {"rig": "gated", "setpoint": {"theta": 0.3}, "duration": 0.5, "realtime": False}
        try:
            ids = []
            for _ in range(5):
                r = c.post("/api/sessions", json=body)
                assert r.status_code == 201, r.text
                ids.append(r.json()["id"])
            assert [c.get(f"/api/sessions/{i}").json()["status"] for i in ids[2:]] == ["queued"] * 3
            listing = c.get("/api/sessions").json()
            assert listing["queued"] == ids[2:] and listing["queue_size"] == 3 and listing["max_scripted"] == 2
            assert {s["id"]: s["status"] for s in listing["sessions"]}[ids[3]] == "queued"
            assert c.get(f"/api/runs/{ids[3]}").json()["status"] == "queued"  # its run exists from the start
            r = c.post("/api/sessions", json=body)  # the queue is full
            assert r.status_code == 409
            msg = r.json()["detail"][0]["msg"]
            assert "2 sessions are running (2 scripted, at most 2 at once: max_scripted)" in msg, msg
            assert "0 being admitted and 3 queued (queue_size 3)" in msg, msg
            r = c.post(f"/api/sessions/{ids[4]}/stop")  # a queued session stops at once, without running
            assert r.status_code == 200 and r.json()["status"] == "stopped"
            assert c.get("/api/sessions").json()["queued"] == ids[2:4]
        finally:
            gate.set()
        assert wait_for(lambda: all(c.get(f"/api/sessions/{i}").json()["status"] in ("completed", "stopped")
                                    for i in ids), 120.0)
        runs = [c.get(f"/api/runs/{i}").json() for i in ids]
        assert [r["status"] for r in runs] == ["completed"] * 4 + ["stopped"]
        assert [r["samples"] for r in runs] == [500] * 4 + [0]
        assert max(runs[0]["started"], runs[1]["started"]) <= min(runs[2]["started"], runs[3]["started"])
        assert runs[2]["started"] <= runs[3]["started"]  # first in, first out
        assert c.get("/api/sessions").json()["queued"] == []


@pytest.mark.slow
def test_forty_60s_scripted_runs_posted_at_once_all_complete_and_equal_simulate(tmp_path):
    db = tmp_path / "x.db"
    thetas = [0.2 + 0.01 * k for k in range(40)]
    answers: list = [None] * 40
    checked: list = [None] * 40

    def check(k: int, run_id: int) -> str:
        """Run k's stored samples against ``simulate`` for its settings ('' when every sample is equal)."""
        ref = simulate(preset("paper-sim"), Controller("idapbc"), (thetas[k], 0.0), 60.0)
        got = Store.open_direct(str(db)).samples(run_id, list(ref.channels))
        if got.shape != ref.data.shape:
            return f"run {k}: {got.shape} samples, simulate {ref.data.shape}"
        for i, ch in enumerate(ref.channels):  # every stored sample equals simulate's
            if ch == "t":  # the rig's clock sums dt, simulate computes k*dt
                if not np.allclose(got[:, i], ref.data[:, i], rtol=0, atol=1e-9):
                    return f"run {k}: t differs from simulate's"
            elif not np.array_equal(got[:, i], ref.data[:, i], equal_nan=True):
                return f"run {k}: {ch} differs from simulate's at {np.flatnonzero(got[:, i] != ref.data[:, i])[:5]}"
        return ""

    with TestClient(create_app(app_config(db))) as c:

        def post(k: int) -> None:
            answers[k] = c.post("/api/sessions", json={"controller": "idapbc", "setpoint": {"theta": thetas[k]},
                                                       "duration": 60.0, "realtime": False, "wait": True})
            if answers[k].status_code == 201 and answers[k].json()["status"] == "completed":
                # checked as soon as it is stored, while the server runs the others (simulate's kernel
                # releases the GIL): the forty references cost no time of their own
                try:
                    checked[k] = check(k, answers[k].json()["id"])
                except Exception as exc:  # noqa: BLE001 - reported by the assertion below, not lost with the thread
                    checked[k] = f"run {k}: {type(exc).__name__}: {exc}"

        threads = [threading.Thread(target=post, args=(k,)) for k in range(40)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(1200)
        assert [a.status_code for a in answers] == [201] * 40, [a.text for a in answers if a.status_code != 201]
        assert [a.json()["status"] for a in answers] == ["completed"] * 40
        assert len({a.json()["id"] for a in answers}) == 40
    assert checked == [""] * 40, [m for m in checked if m != ""]
