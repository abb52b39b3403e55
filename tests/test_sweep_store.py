"""Sweeps in experiments.db: tables, failed points, resume without redoing, the CLI."""

from __future__ import annotations

import json
import os
import sqlite3

import numpy as np
import pytest

import softpneu.server.sweeps as sweeps_mod
from softpneu.cli import main
from softpneu.server.store import Store
from softpneu.server.sweeps import SweepBusy, SweepDB, create_sweep, run_sweep

SPEC = dict(controller="idapbc", preset="paper-sim-clipped", params={"f0": 2.0}, duration=0.5,
            axes=[{"name": "D0", "lo": 0.01, "hi": 0.05, "num": 3}, {"name": "theta", "values": [0.5, 2.0]}],
            metrics=["theta_vibration", "theta_iae"])


def test_sweep_tables_and_failed_points(tmp_path):
    db = str(tmp_path / "experiments.db")
    sid = create_sweep(db, SPEC, name="first", samples_every=50)
    seen = []
    row = run_sweep(db, sid, progress=lambda r: seen.append((r["done"], r["total"])))
    assert row["status"] == "completed" and row["total"] == 6 and row["done"] == 6 and row["failed"] == 3
    assert row["progress"] == 1.0 and row["sim_seconds"] == pytest.approx(1.5) and row["sim_per_wall"] > 0
    assert seen[0] == (0, 6) and seen[-1] == (6, 6)
    with SweepDB(db) as sdb:
        pts = sdb.points(sid)
        assert [p["inputs"] for p in pts[:2]] == [{"D0": 0.01, "theta": 0.5}, {"D0": 0.01, "theta": 2.0}]
        ok = [p for p in pts if p["status"] == "completed"]
        bad = [p for p in pts if p["status"] == "failed"]
        assert len(ok) == 3 and set(ok[0]["metrics"]) == {"theta_vibration", "theta_iae"}
        assert all("setpoint theta" in p["error"] and p["inputs"]["theta"] == 2.0 for p in bad)
        chans, every, data = sdb.samples(sid, ok[0]["index"])
        assert every == 50 and chans[1] == "theta" and data.shape == (10, len(chans))
        assert sdb.samples(sid, bad[0]["index"]) is None
    conn = sqlite3.connect(db)  # plain SQLite for any client
    assert conn.execute("SELECT COUNT(*) FROM sweep_points WHERE sweep_id = ? AND status = 'failed'",
                        [sid]).fetchone()[0] == 3
    spec = json.loads(conn.execute("SELECT spec FROM sweeps WHERE id = ?", [sid]).fetchone()[0])
    assert spec["axes"][0]["name"] == "D0"
    conn.close()


def test_interrupted_sweep_resumes_without_redoing_points(tmp_path, monkeypatch):
    db = str(tmp_path / "experiments.db")
    spec = dict(SPEC, axes=[{"name": "D0", "lo": 0.01, "hi": 0.05, "num": 6}])
    sid = create_sweep(db, spec)
    evaluated: list[int] = []
    real = sweeps_mod.evaluate

    def counting(design, points, **kw):
        evaluated.extend(i for i, _ in points)
        return real(design, points, **kw)

    monkeypatch.setattr(sweeps_mod, "evaluate", counting)

    def interrupt(row):
        if row["done"] >= 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(db, sid, chunk=2, progress=interrupt)
    with SweepDB(db) as sdb:
        row = sdb.get(sid)
        assert row["status"] == "interrupted" and row["done"] == 2 and row["pending"] == 4
        first = {p["index"]: p["metrics"] for p in sdb.points(sid, status="completed")}
    assert evaluated == [0, 1]
    row = run_sweep(db, sid, chunk=2)
    assert row["status"] == "completed" and row["done"] == 6
    assert evaluated == [0, 1, 2, 3, 4, 5]  # nothing ran twice
    with SweepDB(db) as sdb:
        again = {p["index"]: p["metrics"] for p in sdb.points(sid) if p["index"] in first}
        assert again == first
        assert all(p["attempts"] == 1 for p in sdb.points(sid))


def test_retry_failed_and_busy(tmp_path):
    db = str(tmp_path / "experiments.db")
    sid = create_sweep(db, SPEC)
    run_sweep(db, sid)
    row = run_sweep(db, sid, retry_failed=True)
    assert row["failed"] == 3
    with SweepDB(db) as sdb:
        assert {p["attempts"] for p in sdb.points(sid, status="failed")} == {2}
        assert {p["attempts"] for p in sdb.points(sid, status="completed")} == {1}
        # a live process holds the sweep: refused; a dead one: taken over
        sdb.db.execute("UPDATE sweeps SET status = 'running', pid = 1, host = ? WHERE id = ?",
                       [os.uname().nodename, sid])
        sdb.db.conn.commit()
    with pytest.raises(SweepBusy):
        run_sweep(db, sid)
    with SweepDB(db) as sdb:
        sdb.db.execute("UPDATE sweeps SET pid = 999999999 WHERE id = ?", [sid])
        sdb.db.conn.commit()
        assert sdb.mark_dead_running() == [sid]
        assert sdb.get(sid)["status"] == "interrupted"


def test_sweeps_share_the_file_with_a_running_store(tmp_path):
    db = str(tmp_path / "experiments.db")
    store = Store(db)
    store.start()
    try:
        rid = store.create_run(controller="idapbc", plant="planar", status="running")
        store.add_samples(rid, ["t", "theta"], np.zeros((5000, 2)))
        sid = create_sweep(db, SPEC)
        assert run_sweep(db, sid)["status"] == "completed"
        store.finish_run(rid, "completed")
        store.barrier()
        assert store.sample_count(rid) == 5000
    finally:
        store.stop()


def test_cli_sweep_resume_and_plots(tmp_path, capsys):
    db = str(tmp_path / "experiments.db")
    heat, dist = tmp_path / "heat.png", tmp_path / "dist.png"
    rc = main(["sweep", "--db", db, "--controller", "idapbc,backstepping", "--preset", "paper-sim-clipped",
               "--tip-force", "2", "--duration", "0.5", "--axis", "D0=0.005:0.05:3:log", "--axis", "alpha=2,8",
               "--metric", "theta_vibration", "--heatmap", str(heat), "--x", "D0", "--y", "alpha",
               "--distribution", str(dist), "--quiet", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["sweep"]["status"] == "completed" and out["sweep"]["done"] == 12
    assert set(out["stats"]) == {"idapbc", "backstepping"}
    assert heat.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and dist.read_bytes()[:4] == b"\x89PNG"
    sid = out["sweep"]["id"]
    rc = main(["sweep", "--db", db, "--resume", str(sid), "--quiet"])
    text = capsys.readouterr().out
    assert rc == 0 and f"sweep {sid}: completed, 12/12 points, 0 failed" in text and "backstepping" in text


def test_cli_lhs_and_montecarlo(tmp_path, capsys):
    db = str(tmp_path / "experiments.db")
    rc = main(["sweep", "--db", db, "--design", "montecarlo", "--samples", "4", "--duration", "0.3",
               "--uncertainty", "k=0.2", "--uncertainty", "D0=0.2", "--uncertainty", "V0=0.2",
               "--uncertainty", "delta_e=0.2", "--metric", "theta_iae", "--quiet", "--seed", "3"])
    assert rc == 0 and "4/4 points" in capsys.readouterr().out
    rc = main(["sweep", "--db", db, "--design", "lhs", "--samples", "3", "--duration", "0.3",
               "--axis", "kp=0.2:2", "--gain", "km=3", "--set", "D1=0.02", "--threads", "1", "--chunk", "2", "--quiet"])
    assert rc == 0 and "3/3 points" in capsys.readouterr().out


@pytest.mark.parametrize("argv, flag", [
    (["--axis", "D0=0.05:0.01:3"], "--axis: axes.0.hi: reversed bounds"),
    (["--axis", "D0=nan:0.05:3"], "--axis: axes.0.lo: must be a number, got NaN"),
    (["--axis", "Dx=0.01:0.05:3"], "--axis: axes.0.name: unknown parameter or gain 'Dx'"),
    (["--axis", "D0"], "--axis: expected NAME=LO:HI"),
    (["--axis", "D0=a:b"], "--axis: D0: LO and HI must be numbers"),
    ([], "--axis: axes: is empty"),
    (["--axis", "D0=0.01:0.05", "--design", "lhs"], "--samples: n: lhs needs n"),
    (["--axis", "D0=1,2", "--controller", "nope"], "--controller: controller: unknown controller"),
    (["--axis", "D0=1,2", "--gain", "kp=500"], "--gain: gains.kp: idapbc: 500 is outside"),
    (["--axis", "D0=1,2", "--set", "k=-1"], "--set: params.k: must be positive"),
    (["--axis", "D0=1,2", "--threads", "0"], "--threads: must be at least 1"),
    (["--axis", "D0=1,2", "--scheduler", "localhost"], "--scheduler: must be an address"),
    (["--axis", "D0=1,2", "--heatmap", "x.png"], "--heatmap: needs --x AXIS and --y AXIS"),
    (["--resume", "42"], "--db: no such file"),
])
def test_cli_bad_input_exits_2_naming_the_flag(tmp_path, capsys, argv, flag):
    rc = main(["sweep", "--db", str(tmp_path / "none.db"), "--quiet", *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("softpneu sweep: error: " + flag), err


def test_cli_bad_plot_axis(tmp_path, capsys):
    db = str(tmp_path / "experiments.db")
    rc = main(["sweep", "--db", db, "--duration", "0.2", "--axis", "D0=0.01,0.02", "--quiet",
               "--heatmap", str(tmp_path / "h.png"), "--x", "D0", "--y", "kp"])
    assert rc == 2 and "--y: 'kp' is not a numeric axis" in capsys.readouterr().err
    rc = main(["sweep", "--db", db, "--resume", "99", "--quiet"])
    assert rc == 2 and "--resume: no sweep 99" in capsys.readouterr().err
