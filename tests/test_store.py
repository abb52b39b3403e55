"""The SQLite run store: batches, readability, interrupted runs."""

from __future__ import annotations

import sqlite3
import time

import numpy as np

from server.store import Store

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
        deadline = time.monotonic() + 0.5
        seen = 0
        while time.monotonic() < deadline and seen < 100:
            time.sleep(0.02)
            with sqlite3.connect(path) as conn:  # any SQLite client sees them, no barrier
                seen = conn.execute("SELECT COUNT(*) FROM samples WHERE run_id = ?", [rid]).fetchone()[0]
            conn.close()
        assert seen == 100
    finally:
        store.stop()


def test_plain_sqlite_and_interrupted_runs(tmp_path):
    path = str(tmp_path / "e.db")
    store = Store(path)
    store.start()
    rid = store.create_run(controller="pid", plant="planar", channels=list(CH), gains={"Kp": 50.0})
    done = store.create_run(controller="pid", plant="planar", channels=list(CH))
    rows = _rows(1000)
    rows[5, 2] = np.nan
    store.add_samples(rid, CH, rows)
    store.add_event(rid, 0.2, "setpoint", {"theta": 0.3, "gamma": 0.0})
    store.finish_run(done, "completed")
    store.stop()  # the server "dies" with run rid still running

    conn = sqlite3.connect(path)
    try:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        cols = [r[1] for r in conn.execute("PRAGMA table_info(samples)")]
        assert cols[:2] == ["run_id", "t"] and "theta" in cols and "zeta" in cols
        idx = [r[1] for r in conn.execute("PRAGMA index_list(samples)")]
        assert any("run_id" in name and "t" in name for name in idx)
        assert conn.execute("SELECT gamma FROM samples WHERE run_id = ? ORDER BY t LIMIT 1 OFFSET 5",
                            [rid]).fetchone()[0] is None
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
