"""Sweeps on a Dask cluster on loopback: the same results as on this machine; a lost worker's points are retried."""

from __future__ import annotations

import os
import signal

import pytest

distributed = pytest.importorskip("distributed")

from softpneu.server.sweeps import SweepDB, create_sweep, run_sweep  # noqa: E402

SPEC = dict(controller=["idapbc", "backstepping"], preset="paper-sim-clipped", params={"f0": 2.0}, duration=1.0,
            axes=[{"name": "D0", "lo": 0.01, "hi": 0.05, "num": 3}], metrics=["theta_vibration", "theta_iae"])


def _metrics(db, sid):
    with SweepDB(db) as sdb:
        return {p["index"]: (p["status"], p["metrics"]) for p in sdb.points(sid)}


def test_dask_sweep_equals_local(tmp_path):
    db = str(tmp_path / "experiments.db")
    local = create_sweep(db, SPEC)
    run_sweep(db, local, threads=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        sid = create_sweep(db, SPEC, scheduler=cluster.scheduler_address)
        row = run_sweep(db, sid, scheduler=cluster.scheduler_address, chunk=2)
    assert row["status"] == "completed" and row["done"] == 6 and row["failed"] == 0
    assert row["scheduler"].startswith("tcp://127.0.0.1:")
    assert _metrics(db, sid) == _metrics(db, local)


def test_unreachable_scheduler_fails_the_sweep_not_its_points(tmp_path):
    db = str(tmp_path / "experiments.db")
    sid = create_sweep(db, SPEC)
    with pytest.raises(OSError):
        run_sweep(db, sid, scheduler="tcp://127.0.0.1:9", connect_timeout=1.0)
    with SweepDB(db) as sdb:
        row = sdb.get(sid)
        assert row["status"] == "failed" and "127.0.0.1:9" in row["error"]
        assert {p["status"] for p in sdb.points(sid)} == {"pending"}  # resume later runs them all


def test_lost_worker_points_are_retried(tmp_path):
    """Kill a worker process (SIGKILL) while it holds tasks: every point still completes."""
    db = str(tmp_path / "experiments.db")
    spec = dict(SPEC, duration=4.0, axes=[{"name": "D0", "lo": 0.01, "hi": 0.05, "num": 8}])
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            pids = client.run(os.getpid)
        sid = create_sweep(db, spec)
        killed = []

        def kill_one(row):
            if row.get("done", 0) >= 1 and not killed:  # tasks are in flight on both workers
                addr, pid = sorted(pids.items())[0]
                os.kill(pid, signal.SIGKILL)
                killed.append(addr)

        row = run_sweep(db, sid, scheduler=cluster.scheduler_address, chunk=1, progress=kill_one)
    assert killed, "no worker was killed"
    assert row["status"] == "completed" and row["done"] == 16 and row["failed"] == 0, row
