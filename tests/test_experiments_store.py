"""Experiments in the run store: trials grouped under an experiment, per-controller statistics, migration."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from softpneu.server.store import Store, metric_summary

PLAN = {"duration": 6, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}, {"at": 3, "setpoint": {"theta": 0.4}}]}
ARMS = [{"controller": "idapbc", "gains": {"kp": 0.5}}, {"controller": "pid", "gains": {"Kp": 50.0}}]


@pytest.fixture
def store(tmp_path):
    s = Store(str(tmp_path / "experiments.db"))
    s.start()
    yield s
    s.stop()


def _trials(store: Store, eid: int, settling: dict[str, list[float]], status=None) -> list[int]:
    ids = []
    for trial in range(3):
        for arm in ARMS:
            c = arm["controller"]
            rid = store.create_run(controller=c, gains=arm["gains"], plant="planar", rig="sim", plan=PLAN,
                                   experiment_id=eid, trial=trial, provenance={"git": None, "host": "h"})
            st = (status or {}).get((c, trial), "completed")
            store.finish_run(rid, st, metrics={"theta_settling_time": settling[c][trial],
                                               "theta_overshoot": 0.0 if c == "idapbc" else float(trial),
                                               "steps": [{"step": 1, "theta_settling_time": settling[c][trial] / 2}]})
            ids.append(rid)
    return ids


def test_an_experiment_groups_its_trials_with_per_controller_statistics(store):
    eid = store.create_experiment(name="two laws", plan=PLAN, controllers=ARMS, rig="sim", trials=3,
                                  order="random", seed=7, rest=1.5)
    settling = {"idapbc": [2.0, 2.2, 2.4], "pid": [3.0, 3.5, 5.0]}
    ids = _trials(store, eid, settling)
    store.finish_experiment(eid, "completed")
    exp = store.experiment(eid)
    assert exp["id"] == eid and exp["status"] == "completed" and exp["ended"]
    assert exp["plan"] == PLAN and exp["controllers"] == ARMS
    assert (exp["rig"], exp["trials"], exp["order"], exp["seed"], exp["rest"]) == ("sim", 3, "random", 7, 1.5)
    assert [r["id"] for r in exp["runs"]] == ids  # trial order
    assert [r["trial"] for r in exp["runs"]] == [0, 0, 1, 1, 2, 2]
    assert exp["runs"][0]["metrics"]["theta_settling_time"] == 2.0
    per = {g["controller"]: g for g in exp["per_controller"]}
    assert list(per) == ["idapbc", "pid"]
    for c, values in settling.items():
        g = per[c]
        assert g["trials"] == 3 and g["completed"] == 3 and g["gains"] == ARMS[[a["controller"] for a in ARMS]
                                                                                .index(c)]["gains"]
        m = g["metrics"]["theta_settling_time"]
        assert m["n"] == 3
        assert m["mean"] == pytest.approx(np.mean(values))
        assert m["sd"] == pytest.approx(np.std(values, ddof=1))
        assert (m["min"], m["max"]) == (min(values), max(values))
        assert g["metrics"]["steps[0].theta_settling_time"]["mean"] == pytest.approx(np.mean(values) / 2)
    assert per["idapbc"]["metrics"]["theta_overshoot"]["sd"] == 0.0
    # a run knows its experiment and trial
    run = store.get_run(ids[3])
    assert (run["experiment_id"], run["trial"], run["controller"]) == (eid, 1, "pid")
    assert run["plan"] == PLAN and run["provenance"] == {"git": None, "host": "h"}
    total, listed = store.list_experiments()
    assert total == 1 and listed[0]["id"] == eid and listed[0]["runs"] == 6
    lone = store.create_run(controller="pid", plant="planar")
    total, runs = store.list_runs(experiment_id=eid)
    assert total == 6 and {r["id"] for r in runs} == set(ids) and lone not in {r["id"] for r in runs}


def test_aborted_trials_are_counted_but_left_out_of_the_statistics(store):
    eid = store.create_experiment(plan=PLAN, controllers=ARMS, rig="sim", trials=3)
    settling = {"idapbc": [2.0, 9.0, 2.4], "pid": [3.0, float("inf"), 5.0]}
    _trials(store, eid, settling, status={("idapbc", 1): "aborted"})
    per = {g["controller"]: g for g in store.experiment(eid)["per_controller"]}
    assert per["idapbc"]["trials"] == 3 and per["idapbc"]["completed"] == 2
    assert per["idapbc"]["metrics"]["theta_settling_time"]["mean"] == pytest.approx(2.2)
    # a settling time never reached is reported as such, not averaged in
    pid = per["pid"]["metrics"]["theta_settling_time"]
    assert pid["n"] == 2 and pid["nonfinite"] == 1 and pid["mean"] == pytest.approx(4.0)
    assert store.experiment(eid + 1) is None and store.experiment(-1) is None


def test_the_same_controller_with_other_gains_is_another_arm(store):
    eid = store.create_experiment(plan=PLAN, controllers=[{"controller": "idapbc", "gains": {"kp": 0.5}},
                                                          {"controller": "idapbc", "gains": {"kp": 1.0}}],
                                  rig="sim", trials=1)
    for kp, st in ((0.5, 2.0), (1.0, 1.0)):
        rid = store.create_run(controller="idapbc", gains={"kp": kp}, experiment_id=eid, trial=0)
        store.finish_run(rid, "completed", metrics={"theta_settling_time": st})
    per = store.experiment(eid)["per_controller"]
    assert [(g["gains"]["kp"], g["metrics"]["theta_settling_time"]["mean"]) for g in per] == [(0.5, 2.0), (1.0, 1.0)]
    assert per[0]["metrics"]["theta_settling_time"]["sd"] is None  # one trial


def test_an_existing_store_without_experiments_is_migrated(tmp_path):
    path = str(tmp_path / "old.db")
    conn = sqlite3.connect(path)  # the run store as the previous server wrote it
    conn.executescript("""
        CREATE TABLE runs (id INTEGER PRIMARY KEY, rig TEXT, plant TEXT, controller TEXT, gains TEXT,
            setpoint TEXT, parameters TEXT, preset TEXT, sensors TEXT, rig_info TEXT, scenario TEXT, rate FLOAT,
            duration FLOAT, realtime INTEGER, status TEXT NOT NULL, error TEXT, metrics TEXT, tags TEXT DEFAULT '[]',
            notes TEXT DEFAULT '', channels TEXT, ticks INTEGER DEFAULT 0, skipped INTEGER DEFAULT 0,
            overruns INTEGER DEFAULT 0, created TEXT NOT NULL, started TEXT, ended TEXT);
        CREATE TABLE samples (run_id INTEGER NOT NULL REFERENCES runs(id), t FLOAT NOT NULL, theta FLOAT,
            gamma FLOAT, theta_ref FLOAT, gamma_ref FLOAT, P1 FLOAT, P2 FLOAT, u1 FLOAT, u2 FLOAT);
        CREATE TABLE events (id INTEGER PRIMARY KEY, run_id INTEGER NOT NULL REFERENCES runs(id), t FLOAT,
            kind TEXT NOT NULL, data TEXT, at TEXT);
        INSERT INTO runs (id, controller, plant, status, metrics, created)
            VALUES (1, 'pid', 'planar', 'completed', '{"theta_settling_time": 4.0}', '2026-01-01T00:00:00');
    """)
    conn.commit()
    conn.close()
    direct = Store.open_direct(path)  # the command line on a file no new server has opened yet
    assert direct.experiment(1) is None and direct.list_experiments() == (0, [])
    store = Store(path)
    store.start()
    try:
        old = store.get_run(1)
        assert old["controller"] == "pid" and old["experiment_id"] is None and old["trial"] is None
        eid = store.create_experiment(plan=PLAN, controllers=ARMS[:1], rig="sim", trials=1)
        rid = store.create_run(controller="idapbc", gains={"kp": 0.5}, experiment_id=eid, trial=0)
        store.finish_run(rid, "completed", metrics={"theta_settling_time": 2.0})
        exp = store.experiment(eid)
        assert [r["id"] for r in exp["runs"]] == [rid]
    finally:
        store.stop()
    with sqlite3.connect(path) as conn:
        cols = {r[1] for r in conn.execute("PRAGMA table_info(runs)")}
        idx = {r[1] for r in conn.execute("PRAGMA index_list(runs)")}
    conn.close()
    assert {"experiment_id", "trial", "plan", "provenance"} <= cols
    assert any("experiment_id" in name for name in idx)


def test_an_experiment_left_running_is_interrupted_at_the_next_start(tmp_path):
    path = str(tmp_path / "e.db")
    store = Store(path)
    store.start()
    eid = store.create_experiment(plan=PLAN, controllers=ARMS, rig="sim", trials=2)
    store.stop()  # the server died mid-experiment
    store = Store(path)
    store.start()
    try:
        exp = store.experiment(eid)
        assert exp["status"] == "interrupted" and "server stopped" in exp["error"]
        with pytest.raises(ValueError):
            store.finish_experiment(eid, "running")
    finally:
        store.stop()


def test_metric_summary_flattens_and_skips_non_numbers():
    s = metric_summary([{"a": 1.0, "b": "inf", "c": True, "d": None, "steps": [{"x": 2.0}]},
                        {"a": 3.0, "b": 1.0, "steps": [{"x": 4.0}]}])
    assert s["a"] == {"n": 2, "mean": 2.0, "sd": pytest.approx(np.sqrt(2.0)), "min": 1.0, "max": 3.0}
    assert s["b"]["n"] == 1 and s["b"]["nonfinite"] == 1
    assert "c" not in s and "d" not in s
    assert s["steps[0].x"]["mean"] == 3.0
