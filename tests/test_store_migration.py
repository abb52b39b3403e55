"""An experiments.db written by commit 20a4250 (one samples row per tick) is converted in place, resumably."""

from __future__ import annotations

import contextlib
import json
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from softpneu.server import chunks
from softpneu.server.migrate import migrate_samples
from softpneu.server.store import Store, StoreError

FIXTURE = Path(__file__).parent / "data" / "store_20a4250.db"  # tests/data/make_store_20a4250.py


def _plain(path: Path) -> dict:
    """Everything in the file, read with the sqlite3 module alone (no softpneu)."""
    with contextlib.closing(sqlite3.connect(path)) as conn:
        conn.row_factory = sqlite3.Row
        runs = {r["id"]: dict(r) for r in conn.execute("SELECT * FROM runs ORDER BY id")}
        events = [dict(r) for r in conn.execute("SELECT * FROM events ORDER BY id")]
        experiments = [dict(r) for r in conn.execute("SELECT * FROM experiments ORDER BY id")]
        samples = {}
        for rid, run in runs.items():
            chans = json.loads(run["channels"])
            rows = conn.execute(f"SELECT {', '.join(chans)} FROM samples WHERE run_id = ? ORDER BY rowid",
                                [rid]).fetchall()
            samples[rid] = (chans, np.array([tuple(r) for r in rows], dtype=float).reshape(-1, len(chans)))
    return dict(runs=runs, events=events, experiments=experiments, samples=samples)


def _check_same(path: Path, before: dict) -> None:
    after = _plain_new(path)
    for rid, run in before["runs"].items():
        got = after["runs"][rid]
        if run["status"] == "running":  # left running by the old server: interrupted on the first start
            assert got["status"] == "interrupted" and got["error"]
            run = {**run, "status": got["status"], "ended": got["ended"], "error": got["error"]}
        assert {k: got[k] for k in run} == run
    assert after["events"] == before["events"] and after["experiments"] == before["experiments"]
    store = Store.open_direct(str(path))
    for rid, (chans, want) in before["samples"].items():
        got = store.samples(rid, chans)
        assert got.shape == want.shape and store.sample_count(rid) == want.shape[0]
        np.testing.assert_array_equal(got, want)  # every value; NULL (a non-finite value then) as NaN
        assert store.get_run(rid)["samples"] == want.shape[0]
        if want.shape[0]:
            np.testing.assert_array_equal(store.samples(rid, chans, 7, start=3), want[3::7])


def _plain_new(path: Path) -> dict:
    with contextlib.closing(sqlite3.connect(path)) as conn:
        conn.row_factory = sqlite3.Row
        return dict(runs={r["id"]: dict(r) for r in conn.execute("SELECT * FROM runs ORDER BY id")},
                    events=[dict(r) for r in conn.execute("SELECT * FROM events ORDER BY id")],
                    experiments=[dict(r) for r in conn.execute("SELECT * FROM experiments ORDER BY id")])


def test_a_file_of_commit_20a4250_is_converted_without_loss(tmp_path, monkeypatch):
    path = tmp_path / "experiments.db"
    shutil.copy(FIXTURE, path)
    before = _plain(path)
    assert sum(a.shape[0] for _, a in before["samples"].values()) > 2000
    assert np.isnan(before["samples"][1][1]).any()  # the fixture's non-finite values (NULL in that layout)
    with pytest.raises(StoreError, match="older server"):
        Store.open_direct(str(path))
    monkeypatch.setattr(chunks, "BLOCK_ROWS", 256)  # runs of several blocks
    store = Store(str(path))
    store.start()
    try:
        assert store.interrupted == [4]
    finally:
        store.stop()
    with contextlib.closing(sqlite3.connect(path)) as conn:
        kinds = dict(conn.execute("SELECT name, type FROM sqlite_master WHERE name LIKE 'samples%'"))
        assert kinds == {"samples": "view", "samples_every100": "table"}
        assert conn.execute("SELECT COUNT(*) FROM sample_blocks WHERE run_id = 1").fetchone()[0] == 5  # 1200 / 256
        # any SQLite client reads every 100th sample
        theta = [r[0] for r in conn.execute("SELECT theta FROM samples WHERE run_id = 2 ORDER BY k")]
        np.testing.assert_array_equal(theta, before["samples"][2][1][::100, 1])
    _check_same(path, before)


def test_the_conversion_resumes_after_an_interruption(tmp_path):
    path = tmp_path / "experiments.db"
    shutil.copy(FIXTURE, path)
    before = _plain(path)
    with contextlib.closing(sqlite3.connect(path)) as conn:  # as if killed after two runs
        assert migrate_samples(conn, limit=2) == 2
        left = {r[0] for r in conn.execute("SELECT DISTINCT run_id FROM samples_v1")}
        assert len(left) == 3 and not left & {r[0] for r in conn.execute("SELECT DISTINCT run_id FROM sample_blocks")}
    with pytest.raises(StoreError, match="older server"):
        Store.open_direct(str(path))  # not done yet: the command line says so
    store = Store(str(path))
    store.start()
    store.stop()
    with contextlib.closing(sqlite3.connect(path)) as conn:
        assert conn.execute("SELECT 1 FROM sqlite_master WHERE name = 'samples_v1'").fetchone() is None
    _check_same(path, before)
    store = Store(str(path))  # a converted file opens as it is
    store.start()
    try:
        store.add_samples(2, before["samples"][2][0], before["samples"][2][1][:3])  # runs go on after their rows
        store.barrier()
        assert store.sample_count(2) == before["samples"][2][1].shape[0] + 3
    finally:
        store.stop()
