"""MCAP export for Foxglove: ``softpneu runs export --format mcap`` and ``GET /api/runs/{id}/samples?format=mcap``,
read back with the mcap reader: JSON-schema'd sample messages equal to the store's arrays, the run's row and
events as metadata, attachments and an events topic; refused naming the extra when mcap is missing."""

from __future__ import annotations

import io
import json
import sys

import numpy as np
from conftest import app_config
from fastapi.testclient import TestClient
from mcap.reader import make_reader
from test_runs_cli import runs
from test_runs_export import two  # noqa: F401 - the fixture: two stored runs with NaN and +-inf

from softpneu.server.api.app import create_app
from softpneu.server.store import Store


def _read(data: bytes) -> tuple[dict[str, np.ndarray], list[int], dict, dict, list[dict]]:
    """``(arrays, log times, metadata, attachments, events)`` of an MCAP file's bytes."""
    reader = make_reader(io.BytesIO(data))
    rows, times, events = [], [], []
    for schema, channel, message in reader.iter_messages():
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        body = json.loads(message.data)
        if channel.topic == "/softpneu/samples":
            names = list(json.loads(schema.data)["properties"])
            rows.append([np.nan if body[c] is None else body[c] for c in names])
            times.append(message.log_time)
        else:
            assert channel.topic == "/softpneu/events"
            events.append(body)
    arrays = {c: np.array([r[i] for r in rows], dtype=float) for i, c in enumerate(names)}
    meta = {m.name: m.metadata for m in reader.iter_metadata()}
    files = {a.name: a.data for a in reader.iter_attachments()}
    return arrays, times, meta, files, events


def _same(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert list(got) == list(want)
    for c, values in want.items():
        finite = np.isfinite(values)
        np.testing.assert_array_equal(np.isnan(got[c]), ~finite, err_msg=c)  # a non-finite value is null
        assert np.array_equal(got[c][finite].view(np.uint64), values[finite].view(np.uint64)), c  # bit for bit


def test_an_mcap_export_reads_back_equal_to_the_store(two, tmp_path, capsys):  # noqa: F811
    path, ids = two
    code, _, err = runs(capsys, "export", *map(str, ids), "--db", path, "--format", "mcap", "--out", str(tmp_path))
    assert code == 0 and err.count(".mcap") == 2, err
    store = Store.open_direct(path)
    for rid in ids:
        want = store.run(rid)
        arrays, times, meta, files, events = _read((tmp_path / f"run-{rid}.mcap").read_bytes())
        _same(arrays, want.arrays())
        assert json.loads(meta["softpneu.run"]["run"]) == want.row
        assert json.loads(files["run.json"]) == want.row and json.loads(files["events.json"]) == want.events
        assert [e["kind"] for e in events] == [e["kind"] for e in want.events]
        dt = np.diff(np.array(times, dtype=np.int64))  # logged on the run's time line: Foxglove plots against it
        t = want.arrays()["t"]
        np.testing.assert_allclose(dt, np.diff(t) * 1e9, atol=1.0)


def test_the_samples_route_serves_mcap_and_refuses_it_naming_the_extra(two, monkeypatch):  # noqa: F811
    path, ids = two
    with TestClient(create_app(app_config(path))) as c:
        r = c.get(f"/api/runs/{ids[1]}/samples", params={"format": "mcap", "channels": "theta,P1", "every": 7})
        assert r.status_code == 200 and r.headers["content-disposition"].endswith(f'run-{ids[1]}.mcap"')
        arrays, _, _, _, _ = _read(r.content)
        _same(arrays, Store.open_direct(path).run(ids[1]).arrays(["t", "theta", "P1"], 7))
        monkeypatch.setitem(sys.modules, "mcap.writer", None)  # an installation without the mcap extra
        r = c.get(f"/api/runs/{ids[1]}/samples", params={"format": "mcap"})
        assert r.status_code == 422
        assert r.json()["detail"][0]["loc"] == ["query", "format"]
        assert "pip install 'softpneu[mcap]'" in r.json()["detail"][0]["msg"]


def test_the_command_line_refuses_mcap_without_the_extra_writing_nothing(two, tmp_path, capsys, monkeypatch):  # noqa: F811
    path, ids = two
    monkeypatch.setitem(sys.modules, "mcap.writer", None)
    code, _, err = runs(capsys, "export", str(ids[0]), "--db", path, "--format", "mcap", "--out", str(tmp_path))
    assert code == 2 and "--format" in err and "pip install 'softpneu[mcap]'" in err
    assert not list(tmp_path.glob("*.mcap"))
