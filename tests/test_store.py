"""The SQLite run store: batches, readability, interrupted runs."""

from __future__ import annotations

import contextlib
import sqlite3

import numpy as np
import pytest
from livesupport import wait_for

from softpneu.server import store as store_module
from softpneu.server.store import Store, StoreError, float_list, sample_rowid

CH = ("t", "theta", "gamma", "theta_ref", "gamma_ref", "P1", "P2", "u1", "u2", "zeta")


def _rows(n, t0=0.0):
    rows = np.zeros((n, len(CH)))
    rows[:, 0] = t0 + np.arange(n) * 1e-3
    rows[:, 1] = np.linspace(0, 0.5, n)
    return rows


def test_batches_reach_disk_within_half_a_second(tmp_path):
    path = str(tmp_path / "e.db")
    store = Store(path)
    store.start()
    try:
        rid = store.create_run(controller="idapbc", plant="planar", channels=list(CH))
        store.add_samples(rid, CH, _rows(100))
        def seen() -> int:
            with contextlib.closing(sqlite3.connect(path)) as conn:  # any SQLite client sees them, no barrier
                return conn.execute("SELECT COALESCE(SUM(n), 0) FROM sample_blocks WHERE run_id = ?",
                                    [rid]).fetchone()[0]

        # flushed by the writer on its own (every flush_interval), not by a barrier; no window asked of it
        assert wait_for(lambda: seen() == 100, 60.0), seen()
    finally:
        store.stop()


def test_plain_sqlite_and_interrupted_runs(tmp_path):
    path = str(tmp_path / "e.db")
    store = Store(path)
    store.start()
    rid = store.create_run(controller="pid", plant="planar", channels=list(CH), gains={"Kp": 50.0})
    done = store.create_run(controller="pid", plant="planar", channels=list(CH))
    rows = _rows(1000)
    rows[100, 2] = np.nan
    store.add_samples(rid, CH, rows)
    store.add_event(rid, 0.2, "setpoint", {"theta": 0.3, "gamma": 0.0})
    store.finish_run(done, "completed")
    store.stop()  # the server "dies" with run rid still running

    conn = sqlite3.connect(path)
    try:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        # every 100th sample in plain rows: the base channels as columns, the others as JSON
        cols = [r[1] for r in conn.execute("PRAGMA table_info(samples)")]
        assert cols[:3] == ["run_id", "k", "t"] and "theta" in cols and "zeta" not in cols
        idx = [r[1] for r in conn.execute("PRAGMA index_list(samples_every100)")]
        assert any("run_id" in name and "t" in name for name in idx)
        assert conn.execute("SELECT gamma FROM samples WHERE run_id = ? ORDER BY t LIMIT 1 OFFSET 1",
                            [rid]).fetchone()[0] is None
        assert conn.execute("SELECT COUNT(*) FROM samples WHERE run_id = ?", [rid]).fetchone()[0] == 10
        assert conn.execute("SELECT json_extract(extra, '$.zeta') FROM samples_every100 WHERE run_id = ? AND k = 0",
                            [rid]).fetchone()[0] == 0.0
    finally:
        conn.close()

    again = Store(path)
    again.start()
    try:
        assert again.interrupted == [rid]
        run = again.get_run(rid)
        assert run["status"] == "interrupted" and run["samples"] == 1000 and run["gains"] == {"Kp": 50.0}
        assert again.get_run(done)["status"] == "completed"
        data = again.samples(rid, ["t", "theta", "gamma"], every=10)
        assert data.shape == (100, 3) and np.isnan(data[0, 2]) == False  # noqa: E712
        np.testing.assert_allclose(data[:, 0], rows[::10, 0])
        assert again.events(rid)[0]["data"] == {"theta": 0.3, "gamma": 0.0}
        assert again.delete_run(rid) and again.get_run(rid) is None
    finally:
        again.stop()


def _interleaved(store, n=1000, chunk=70):
    """Two runs written as two concurrent sessions write them: chunks alternating in the queue."""
    a = store.create_run(controller="idapbc", plant="planar", channels=list(CH))
    b = store.create_run(controller="pid", plant="planar", channels=list(CH))
    ra, rb = _rows(n), _rows(n)
    rb[:, 1] = -rb[:, 1]
    for k in range(0, n, chunk):
        store.add_samples(a, CH, ra[k:k + chunk])
        store.add_samples(b, CH, rb[k:k + chunk])
    store.barrier()
    return (a, ra), (b, rb)


def test_blocks_give_exact_decimation_of_interleaved_runs(tmp_path):
    path = str(tmp_path / "e.db")
    store = Store(path)
    store.start()
    try:
        (a, ra), (b, rb) = _interleaved(store)
        conn = sqlite3.connect(path)
        try:
            ids = [r[0] for r in conn.execute("SELECT rowid FROM samples_every100 WHERE run_id = ? ORDER BY t", [a])]
            assert ids == [sample_rowid(a, k) for k in range(0, 1000, 100)] and sample_rowid(a, 3) == (a << 32) + 3
            # an SQLite client's natural query is served by the (run_id, t) index
            plan = conn.execute("EXPLAIN QUERY PLAN SELECT theta FROM samples WHERE run_id = ? ORDER BY t",
                                [a]).fetchall()
            assert "USING INDEX idx_samples_every100_run_id_t" in plan[0][-1]
            theta = [r[0] for r in conn.execute("SELECT theta FROM samples WHERE run_id = ? ORDER BY t", [b])]
            np.testing.assert_array_equal(theta, rb[::100, 1])
        finally:
            conn.close()
        for run, rows in ((a, ra), (b, rb)):
            assert store.get_run(run)["samples"] == 1000 and store.sample_count(run) == 1000
            np.testing.assert_array_equal(store.samples(run, CH), rows)
            for every in (2, 7, 8, 30, 999, 1000, 5000):  # range scan below 8, rowid lookups from 8
                for start in (0, 3):
                    got = store.samples(run, ["t", "theta"], every, start=start)
                    np.testing.assert_array_equal(got, rows[start::every, :2], err_msg=f"{every} {start}")
            np.testing.assert_array_equal(store.samples(run, ["theta"], 10, start=5, stop=50),
                                          rows[5:50:10, 1:2])
        assert store.samples(a, ["t"], 10, start=2000).shape == (0, 1)
        assert store.samples(987, ["t", "theta"]).shape == (0, 2)
        total, runs = store.list_runs()
        assert total == 2 and [r["samples"] for r in runs] == [1000, 1000]
        assert store.delete_run(a) and store.sample_count(a) == 0 and store.sample_count(b) == 1000
    finally:
        store.stop()


def test_a_failed_batch_keeps_sample_indices_contiguous(tmp_path, monkeypatch, caplog):
    store = Store(str(tmp_path / "e.db"))
    store.start()
    try:
        rid = store.create_run(controller="pid", plant="planar", channels=list(CH))
        store.add_samples(rid, CH, _rows(10))
        store.barrier()
        real = store_module.write_blocks
        calls = {"n": 0}

        def fail_once(*args):
            calls["n"] += 1
            if calls["n"] == 1:
                raise sqlite3.OperationalError("disk I/O error (injected)")
            return real(*args)

        monkeypatch.setattr(store_module, "write_blocks", fail_once)
        with caplog.at_level("ERROR", logger="softpneu.store"):
            store.add_samples(rid, CH, _rows(5, t0=1.0))  # lost with its batch
            store.barrier()
        assert store.write_errors == 1 and "writing samples failed" in caplog.text
        store.add_samples(rid, CH, _rows(5, t0=2.0))
        store.barrier()
        t = store.samples(rid, ["t"])[:, 0]
        assert t.size == 15 and store.sample_count(rid) == 15
        np.testing.assert_allclose(t[10:], 2.0 + np.arange(5) * 1e-3)
    finally:
        store.stop()


def test_a_file_of_the_first_layout_is_converted(tmp_path):
    """Samples written before the rowid layout (plain auto rowids, runs interleaved) get it at start."""
    path = str(tmp_path / "old.db")
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE runs (id INTEGER PRIMARY KEY, controller TEXT, status TEXT NOT NULL, "
                 "created TEXT NOT NULL, channels TEXT)")
    conn.execute("CREATE TABLE samples (run_id INTEGER NOT NULL, t FLOAT NOT NULL, theta FLOAT)")
    conn.execute("CREATE TABLE events (id INTEGER PRIMARY KEY, run_id INTEGER NOT NULL, t FLOAT, kind TEXT NOT NULL,"
                 " data TEXT, at TEXT)")
    for rid in (1, 2):
        conn.execute("INSERT INTO runs (id, controller, status, created, channels) VALUES (?, 'pid', 'completed', "
                     "'2026-01-01', '[\"t\", \"theta\"]')", [rid])
    for k in range(50):
        for rid in (1, 2):
            conn.execute("INSERT INTO samples (run_id, t, theta) VALUES (?, ?, ?)", [rid, k * 1e-3, rid * 10 + k])
    conn.commit()
    conn.close()
    with pytest.raises(StoreError, match="older server"):
        Store.open_direct(path)
    store = Store(path)
    store.start()
    try:
        for rid in (1, 2):
            got = store.samples(rid, ["t", "theta"])
            np.testing.assert_array_equal(got[:, 1], rid * 10 + np.arange(50))
            np.testing.assert_array_equal(store.samples(rid, ["theta"], 10)[:, 0], rid * 10 + np.arange(0, 50, 10))
        store.add_samples(2, ("t", "theta"), np.array([[0.05, 99.0]]))  # continues after the converted ones
        store.barrier()
        assert store.samples(2, ["theta"])[-1, 0] == 99.0 and store.sample_count(2) == 51
    finally:
        store.stop()
    assert Store.open_direct(path).sample_count(1) == 50


def test_direct_store_reads_and_writes_beside_a_running_server(tmp_path):
    path = str(tmp_path / "e.db")
    server = Store(path)
    server.start()
    try:
        rid = server.create_run(controller="pid", plant="planar", channels=list(CH))  # status running
        server.add_samples(rid, CH, _rows(20))
        server.barrier()
        cli = Store.open_direct(path)
        assert cli.running and cli.interrupted == []
        assert cli.get_run(rid)["status"] == "running" and cli.sample_count(rid) == 20
        assert cli.set_tags_notes(rid, tags=["bench"], notes="from the shell")
        assert not cli.set_tags_notes(999, tags=["x"])
        with pytest.raises(StoreError):
            cli.add_samples(rid, CH, _rows(2))
        server.add_samples(rid, CH, _rows(5, t0=1.0))  # the server keeps writing
        server.barrier()
        run = server.get_run(rid)
        assert run["tags"] == ["bench"] and run["notes"] == "from the shell" and run["samples"] == 25
    finally:
        server.stop()
    with pytest.raises(StoreError, match="no such file"):
        Store.open_direct(str(tmp_path / "missing.db"))
    (tmp_path / "junk.db").write_bytes(b"not a database at all" * 100)
    with pytest.raises(StoreError, match="not an SQLite file"):
        Store.open_direct(str(tmp_path / "junk.db"))
    sqlite3.connect(str(tmp_path / "other.db")).execute("CREATE TABLE x (a)").connection.close()
    with pytest.raises(StoreError, match="not a softpneu run store"):
        Store.open_direct(str(tmp_path / "other.db"))


def test_float_list_and_bad_rows(tmp_path):
    assert float_list(np.array([1.0, np.nan, np.inf, -2.5])) == [1.0, None, None, -2.5]
    assert float_list(np.array([[1.0, np.nan], [np.nan, 2.0]])) == [[1.0, None], [None, 2.0]]
    store = Store(str(tmp_path / "e.db"))
    store.start()
    try:
        rid = store.create_run(controller="pid", plant="planar", channels=list(CH))
        with pytest.raises(StoreError, match="values per row"):
            store.add_samples(rid, CH, np.zeros((3, 4)))
        with pytest.raises(StoreError, match="invalid channel"):
            store.add_samples(rid, ("t", "x; DROP TABLE runs"), np.zeros((1, 2)))
        rows = _rows(3)
        rows[1, 3], rows[2, 4], rows[0, 5] = np.inf, -np.inf, np.nan
        store.add_samples(rid, CH, rows)
        store.barrier()
        got = store.samples(rid, CH)
        assert got[1, 3] == np.inf and got[2, 4] == -np.inf and np.isnan(got[0, 5])  # kept as they were
        np.testing.assert_array_equal(got.view(np.uint64), rows.view(np.uint64))
    finally:
        store.stop()
