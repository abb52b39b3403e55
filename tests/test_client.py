"""softpneu.client.Client against a real server: sessions and experiments as Run objects, exports."""

from __future__ import annotations

import io
import sys

import numpy as np
import pytest
from livesupport import running_server

from softpneu.client import Client, ClientError
from softpneu.server.exports import read_npz
from softpneu.server.store import Store

PLAN = {"duration": 0.6, "steps": [{"at": 0.0, "setpoint": {"theta": 0.3}}]}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    db = str(tmp_path_factory.mktemp("client") / "experiments.db")
    with running_server(db, token="s3cret") as port:
        yield f"http://127.0.0.1:{port}", db


def _same_bits(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]).view(np.uint64), np.asarray(b[k]).view(np.uint64), err_msg=k)


def test_a_session_and_an_experiment_come_back_as_runs_equal_to_the_store(server):
    url, db = server
    with Client(url, token="s3cret") as c:
        run = c.run_session({"controller": "idapbc", "setpoint": {"theta": 0.4}, "duration": 1.0,
                             "realtime": False})
        assert run.status == "completed" and run.row["samples"] == 1000 and run.metrics["theta_iae"] > 0
        trials = c.experiment({"plan": PLAN, "controllers": [{"name": "pid"}, {"name": "idapbc"}], "trials": 1})
        assert [(r.row["trial"], r.row["controller"]) for r in trials] == [(0, "pid"), (0, "idapbc")]
        store = Store.open_direct(db)
        for remote in [run, *trials]:
            local = store.run(remote.id)
            assert local.row == remote.row and local.events == remote.events and local.metrics == remote.metrics
            arrays = remote.arrays()
            assert list(arrays) == remote.channels and arrays["t"].shape == (remote.row["samples"],)
            _same_bits(arrays, local.arrays())  # bit for bit, over HTTP
            _same_bits(remote.arrays(["theta"], every=7), local.arrays(["theta"], every=7))
        frame = run.frame(["theta", "u1"])
        assert list(frame.columns) == ["t", "theta", "u1"] and frame.shape == (1000, 3)
        ax = run.plot()
        assert len(ax.lines) == 2
        with pytest.raises(KeyError, match="no channel 'nope'"):
            run.arrays(["nope"])
        with pytest.raises(ClientError) as err:
            c.run(10**9)
        assert err.value.status == 404
    with Client(url) as anonymous, pytest.raises(ClientError) as err:  # no token: refused
        anonymous.run_session({"setpoint": {"theta": 0.3}, "duration": 0.1, "realtime": False})
    assert err.value.status == 401


def test_samples_as_npz_and_parquet_carry_the_run(server, monkeypatch):
    import pyarrow.parquet as pq

    url, db = server
    with Client(url, token="s3cret") as c:
        run = c.run_session({"controller": "pid", "setpoint": {"theta": 0.2}, "duration": 0.5, "realtime": False})
        local = Store.open_direct(db).run(run.id).arrays()
        r = c.http.get(f"/api/runs/{run.id}/samples", params={"format": "parquet"})
        assert r.status_code == 200 and r.headers["content-type"] == "application/vnd.apache.parquet"
        table = pq.read_table(io.BytesIO(r.content))
        _same_bits({k: table.column(k).to_numpy() for k in table.column_names}, local)
        import json

        meta = table.schema.metadata
        assert json.loads(meta[b"softpneu.run"])["id"] == run.id
        assert [e["kind"] for e in json.loads(meta[b"softpneu.events"])] == [e["kind"] for e in run.events]
        r = c.http.get(f"/api/runs/{run.id}/samples", params={"format": "npz", "channels": "theta"})
        arrays, row, events = read_npz(r.content)
        assert list(arrays) == ["t", "theta"] and row["id"] == run.id and events == run.events
        r = c.http.get(f"/api/runs/{run.id}/samples", params={"format": "hdf5"})  # no such format
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "format"]
        monkeypatch.setitem(sys.modules, "pyarrow", None)  # a server without the parquet extra
        r = c.http.get(f"/api/runs/{run.id}/samples", params={"format": "parquet"})
        assert r.status_code == 422 and "pip install 'softpneu[parquet]'" in r.json()["detail"][0]["msg"]
