"""A real uvicorn server on a free loopback port, real HTTP and websocket clients."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from livesupport import free_port, wait_for
from websockets.sync.client import connect


@pytest.fixture(scope="module")
def live(live_server):
    srv = live_server()
    return srv.http, srv.ws


class Viewer(threading.Thread):
    """Reads one session's stream: the header, every binary frame, the final status."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.header: dict | None = None
        self.frames: list[np.ndarray] = []
        self.end: dict | None = None
        self.error: BaseException | None = None
        self.connected = threading.Event()

    def run(self) -> None:
        try:
            with connect(self.url, open_timeout=10) as ws:
                self.header = json.loads(ws.recv(timeout=10))
                self.connected.set()
                while True:
                    msg = ws.recv(timeout=20)
                    if isinstance(msg, str):
                        self.end = json.loads(msg)
                        return
                    self.frames.append(np.frombuffer(msg, dtype="<f4"))
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc
            self.connected.set()

    def data(self) -> np.ndarray:
        return np.array(self.frames)

    def col(self, name: str) -> np.ndarray:
        assert self.header is not None
        return self.data()[:, self.header["channels"].index(name)]


def _start(http, **body) -> int:
    r = http.post("/api/sessions", json={"controller": "backstepping", "setpoint": {"theta": 0.5},
                                         "realtime": True, **body})
    assert r.status_code == 201, r.text
    return r.json()["id"]


@pytest.mark.realtime
def test_realtime_session_streams_to_the_setpoint(live):
    http, ws = live
    sid = _start(http, duration=2.5)
    v = Viewer(f"{ws}/api/sessions/{sid}/stream?rate=30")
    t0 = time.monotonic()
    v.start()
    v.join(15)
    wall = time.monotonic() - t0
    assert v.error is None and v.end is not None
    assert v.header["type"] == "channels" and v.header["channels"][:3] == ["t", "theta", "gamma"]
    data = v.data()
    assert data.shape[1] == len(v.header["channels"])
    assert 40 <= len(data) <= 90  # ~30 Hz for 2.5 s
    assert np.all(np.diff(v.col("t")) > 0)  # newest samples, in order
    assert wall >= 2.3  # paced by the wall clock
    assert abs(v.col("theta")[-1] - 0.5) < 0.05 and v.col("theta")[0] < 0.25
    assert v.end["type"] == "end" and v.end["status"] == "completed"
    run = http.get(f"/api/runs/{sid}").json()
    assert run["status"] == "completed" and run["ticks"] + run["skipped"] == 2500
    assert run["samples"] == run["ticks"]


@pytest.mark.realtime
def test_concurrent_sessions_viewers_setpoint_stop_and_stop_all(live):
    http, ws = live
    a, b, c = (_start(http, duration=30.0) for _ in range(3))
    viewers = [Viewer(f"{ws}/api/sessions/{sid}/stream?rate=20") for sid in (a, a, b)]
    for v in viewers:
        v.start()
    for v in viewers:
        assert v.connected.wait(30) and v.error is None
    # conditions, not windows: every viewer has its first frames, then a's viewers see the new setpoint
    assert wait_for(lambda: all(len(v.frames) >= 10 for v in viewers), 60.0), [len(v.frames) for v in viewers]
    r = http.patch(f"/api/sessions/{a}", json={"setpoint": {"theta": 0.3}})
    assert r.status_code == 200
    assert wait_for(lambda: all(v.col("theta_ref")[-1] == pytest.approx(0.3) for v in viewers[:2]), 60.0)
    r = http.post(f"/api/sessions/{c}/stop")
    assert r.status_code == 200 and r.json()["status"] == "stopped"
    assert {s["id"] for s in http.get("/api/sessions", params={"active": True}).json()["sessions"]} == {a, b}
    r = http.post("/api/stop")
    assert r.status_code == 200 and sorted(r.json()["stopped"]) == sorted([a, b])
    for v in viewers:
        v.join(10)
        assert v.error is None and v.end is not None and v.end["status"] == "stopped"
        assert len(v.frames) >= 10
    assert not http.get("/api/sessions", params={"active": True}).json()["sessions"]
    for v in viewers[:2]:  # both viewers of a saw the setpoint change
        ref = v.col("theta_ref")
        assert ref[0] == pytest.approx(0.5) and ref[-1] == pytest.approx(0.3)
    assert np.all(viewers[2].col("theta_ref") == pytest.approx(0.5))
    for sid in (a, b, c):
        run = http.get(f"/api/runs/{sid}").json()
        assert run["status"] == "stopped"
        kinds = [e["kind"] for e in run["events"]]
        assert kinds[0] == "start" and "stop" in kinds and kinds[-1] == "end"
    assert "setpoint" in [e["kind"] for e in http.get(f"/api/runs/{a}").json()["events"]]


def test_stream_refuses_unknown_session_and_bad_rate(live):
    http, ws = live
    with connect(f"{ws}/api/sessions/424242/stream", open_timeout=10) as conn:
        msg = json.loads(conn.recv(timeout=10))
        assert msg["type"] == "error" and msg["detail"][0]["loc"] == ["path", "id"]
    assert conn.close_code == 4404
    sid = _start(http, duration=0.2, realtime=False, wait=True)
    with connect(f"{ws}/api/sessions/{sid}/stream?rate=-1", open_timeout=10) as conn:
        msg = json.loads(conn.recv(timeout=10))
        assert msg["detail"][0]["loc"] == ["query", "rate"]
    assert conn.close_code == 4422


@pytest.mark.parametrize("loop", ["thread", "process"])
@pytest.mark.realtime
def test_sigkill_mid_run_leaves_an_interrupted_run_with_its_samples(tmp_path, loop):
    import os
    import signal
    import subprocess
    import sys

    from softpneu.server.store import Store

    db = str(tmp_path / "killed.db")
    port = free_port()
    code = f"from softpneu.server.api.main import serve; serve('127.0.0.1', {port}, {db!r}, log_level='warning')"
    proc = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, "SOFTPNEU_LOOP": loop})
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60) as http:
            deadline = time.monotonic() + 120  # a fresh interpreter imports numpy, numba, fastapi: slow when busy
            while True:
                try:
                    http.get("/api")
                    break
                except httpx.TransportError:
                    assert time.monotonic() < deadline and proc.poll() is None, "server did not start"
                    time.sleep(0.05)
            sid = _start(http, duration=60.0)
            deadline = time.monotonic() + 90  # a loop process needs ~1 s to start (more with a cold numba cache)
            while (snap := http.get(f"/api/sessions/{sid}").json())["status"] == "starting":
                assert time.monotonic() < deadline
                time.sleep(0.05)
            assert snap["loop"] == loop and (snap["loop_pid"] is not None) == (loop == "process")
            time.sleep(1.5)
            t_kill = http.get(f"/api/sessions/{sid}").json()["t"]
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    if loop == "process":  # the loop notices that the server has gone, disarms and ends by itself
        pid = snap["loop_pid"]

        def gone() -> bool:
            try:
                return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
            except FileNotFoundError:
                return True

        deadline = time.monotonic() + 30
        while not gone():
            assert time.monotonic() < deadline, "the loop process outlived the server"
            time.sleep(0.02)
    store = Store(db)
    store.start()
    try:
        assert store.interrupted == [sid]
        run = store.get_run(sid)
        assert run["status"] == "interrupted"
        # everything up to the last batch: at most ~0.35 s (0.1 s chunk + 0.25 s flush) lost
        t = store.samples(sid, ["t"])[:, 0]
        assert t.size > 0 and t[-1] >= t_kill - 0.5, (t[-1], t_kill)
        assert np.all(np.diff(t) > 0)
    finally:
        store.stop()
