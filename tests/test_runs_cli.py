"""``softpneu runs``: list, show, export, compare, delete, tag, note on the store file itself.

Driven through a small argparse parser built from ``add_runs_parser``, handled the way the
``softpneu`` command line handles it: ``CliError`` -> one line on stderr, exit code 2.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys

import numpy as np
import pytest

from softpneu.cli.errors import CliError
from softpneu.cli.runs import add_runs_parser
from softpneu.server.store import Store

CH = ("t", "theta", "gamma", "theta_ref", "gamma_ref", "P1", "P2", "u1", "u2", "zeta")


def make_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="softpneu runs")
    sub = ap.add_subparsers(dest="runs_command", required=True)
    assert add_runs_parser(sub) is None
    return ap


def runs(capsys, *argv: str) -> tuple[int, str, str]:
    args = make_parser().parse_args(list(argv))
    try:
        code = args.func(args)
    except CliError as exc:
        print(f"softpneu runs {args.runs_command}: error: {exc}", file=sys.stderr)
        code = 2
    out, err = capsys.readouterr()
    return code, out, err


def _rows(n: int, scale: float) -> np.ndarray:
    rows = np.zeros((n, len(CH)))
    rows[:, 0] = np.arange(n) * 1e-3
    rows[:, 1] = scale * (1 - np.exp(-rows[:, 0] / 0.05)) + 1e-7 * np.arange(n)
    rows[:, 3] = 0.5
    rows[:, 5] = 1.01325 + rows[:, 1]
    return rows


@pytest.fixture
def db(tmp_path):
    """Three finished runs and one left running (a server that is still writing it)."""
    path = str(tmp_path / "experiments.db")
    store = Store(path)
    store.start()
    ids = {}
    for name, ctrl, kp, d0, status, tags in [("a", "idapbc", 0.5, 0.03, "completed", ["sweep"]),
                                             ("b", "idapbc", 1.0, 0.01, "completed", ["sweep", "low-damping"]),
                                             ("c", "pid", None, 0.03, "failed", [])]:
        gains = {"kp": kp, "kd": 2.0} if kp is not None else {"Kp": 50.0}
        rid = store.create_run(rig="sim", plant="planar", controller=ctrl, gains=gains,
                               setpoint={"theta": 0.5, "gamma": 0.0}, parameters={"D0": d0, "k": 1.2},
                               rate=1000.0, duration=0.2, realtime=False, channels=list(CH), tags=tags)
        store.add_samples(rid, CH, _rows(200, 0.5 if name != "b" else 0.45))
        store.add_event(rid, 0.0, "start", {"setpoint": {"theta": 0.5, "gamma": 0.0}})
        store.add_event(rid, 0.2, "end", {"status": status})
        store.finish_run(rid, status, "NaN at t = 0.2 s" if status == "failed" else None,
                         metrics={"theta_iae": 0.1 * len(ids) + 0.05, "theta_overshoot": 0.0,
                                  "theta_settling_time": float("inf")}, ticks=200)
        ids[name] = rid
    ids["live"] = store.create_run(rig="sim", plant="planar", controller="backstepping", channels=list(CH))
    store.add_samples(ids["live"], CH, _rows(30, 0.5))
    store.stop()  # the live run stays 'running': nothing marks it interrupted outside a server start
    return path, ids


def test_list_with_filters(capsys, db):
    path, ids = db
    code, out, err = runs(capsys, "list", "--db", path)
    assert code == 0 and err == ""
    lines = out.strip().splitlines()
    assert lines[0].split()[:3] == ["id", "created", "(UTC)"] and lines[-1] == "4 of 4 run(s)"
    assert [int(line.split()[0]) for line in lines[1:-1]] == [ids["live"], ids["c"], ids["b"], ids["a"]]
    assert "running" in lines[1] and "sweep,low-damping" in lines[3]
    code, out, _ = runs(capsys, "list", "--db", path, "--controller", "idapbc", "--json")
    got = json.loads(out)
    assert code == 0 and got["total"] == 2 and [r["id"] for r in got["runs"]] == [ids["b"], ids["a"]]
    assert got["runs"][0]["samples"] == 200 and got["runs"][0]["metrics"]["theta_settling_time"] == "inf"
    code, out, _ = runs(capsys, "list", "--db", path, "--tag", "low-damping", "--json")
    assert [r["id"] for r in json.loads(out)["runs"]] == [ids["b"]]
    code, out, _ = runs(capsys, "list", "--db", path, "--status", "failed", "--json")
    assert [r["id"] for r in json.loads(out)["runs"]] == [ids["c"]]
    code, out, _ = runs(capsys, "list", "--db", path, "--limit", "1")
    assert code == 0 and out.strip().splitlines()[-1] == "1 of 4 run(s) (--limit 1)"
    assert runs(capsys, "list", "--db", path, "--status", "crashed")[2].startswith(
        "softpneu runs list: error: --status: unknown status 'crashed'")
    code, _, err = runs(capsys, "list", "--db", path, "--limit", "0")
    assert code == 2 and "--limit" in err and len(err.strip().splitlines()) == 1


def test_bad_db_names_the_flag(capsys, db, tmp_path):
    path, _ = db
    code, _, err = runs(capsys, "list", "--db", str(tmp_path / "nope.db"))
    assert code == 2 and "--db: no such file" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "junk.db").write_text("hello")
    code, _, err = runs(capsys, "show", "1", "--db", str(tmp_path / "junk.db"))
    assert code == 2 and "--db:" in err and not (tmp_path / "nope.db").exists()


def test_show(capsys, db):
    path, ids = db
    code, out, _ = runs(capsys, "show", str(ids["c"]), "--db", path)
    assert code == 0
    assert out.startswith(f"run {ids['c']}: pid on the planar plant, rig sim: failed (NaN at t = 0.2 s)")
    assert "Kp=50" in out and "theta_iae" in out and "samples    200" in out
    assert "theta_settling_time          inf" in out
    ev = out.split("events\n", 1)[1].splitlines()
    assert [line.split()[2] for line in ev] == ["start", "end"]
    code, out, _ = runs(capsys, "show", str(ids["a"]), "--db", path, "--json")
    run = json.loads(out)
    assert run["id"] == ids["a"] and run["gains"] == {"kp": 0.5, "kd": 2.0} and run["samples"] == 200
    assert [e["kind"] for e in run["events"]] == ["start", "end"] and run["tags"] == ["sweep"]
    code, _, err = runs(capsys, "show", "987", "--db", path)
    assert code == 2 and err.strip() == f"softpneu runs show: error: ID: no run 987 in {path}"
    for bad in ("abc", "0", "-1", "1.5"):
        code, _, err = runs(capsys, "show", bad, "--db", path)
        assert code == 2 and f"ID: {bad!r} is not a run id" in err, bad


def test_export_csv_and_json(capsys, db, tmp_path):
    path, ids = db
    rows = _rows(200, 0.5)
    out_csv = tmp_path / "a.csv"
    code, out, err = runs(capsys, "export", str(ids["a"]), "--db", path, "--out", str(out_csv))
    assert code == 0 and out == "" and f"-> {out_csv}" in err
    got = list(csv.reader(out_csv.read_text().splitlines()))
    assert tuple(got[0]) == CH and len(got) == 201
    np.testing.assert_allclose(np.array(got[1:], dtype=float), rows, rtol=1e-8, atol=1e-12)
    code, out, _ = runs(capsys, "export", str(ids["a"]), "--db", path, "--channels", "theta,P1", "--every", "50")
    got = list(csv.reader(io.StringIO(out)))
    assert code == 0 and got[0] == ["t", "theta", "P1"] and len(got) == 5
    np.testing.assert_allclose([float(r[0]) for r in got[1:]], [0.0, 0.05, 0.1, 0.15])
    out_json = tmp_path / "a.json"
    code, _, _ = runs(capsys, "export", str(ids["a"]), "--db", path, "--out", str(out_json))  # format from suffix
    doc = json.loads(out_json.read_text())
    assert code == 0 and doc["channels"] == list(CH) and doc["count"] == 200 and doc["status"] == "completed"
    np.testing.assert_array_equal(np.array(doc["samples"]), rows)  # JSON keeps every digit
    assert doc["metrics"]["theta_settling_time"] == "inf"
    code, out, _ = runs(capsys, "export", str(ids["a"]), "--db", path, "--format", "json", "--channels", "theta",
                        "--every", "100")
    assert json.loads(out)["samples"] == [[0.0, rows[0, 1]], [0.1, rows[100, 1]]]
    for argv, flag in [(("--format", "xml"), "--format"), (("--channels", "theta,warp"), "--channels"),
                       (("--every", "0"), "--every"), (("--out", str(tmp_path / "no" / "dir.csv")), "--out")]:
        code, _, err = runs(capsys, "export", str(ids["a"]), "--db", path, *argv)
        assert code == 2 and f"error: {flag}:" in err and len(err.strip().splitlines()) == 1, argv
    assert runs(capsys, "export", "55", "--db", path)[2].strip().endswith(f"ID: no run 55 in {path}")


def test_compare(capsys, db):
    path, ids = db
    code, out, _ = runs(capsys, "compare", str(ids["a"]), str(ids["b"]), str(ids["c"]), "--db", path)
    assert code == 0
    differ, metrics = out.split("\nmetrics\n")
    lines = {line.split()[0]: line.split()[1:] for line in differ.splitlines()[2:]}
    assert lines["gains.kp"] == ["0.5", "1", "-"] and lines["params.D0"] == ["0.03", "0.01", "0.03"]
    assert lines["controller"] == ["idapbc", "idapbc", "pid"] and "params.k" not in lines
    assert "setpoint.theta" not in lines
    mlines = {line.split()[0]: line.split()[1:] for line in metrics.splitlines()[1:]}
    assert mlines["theta_iae"] == ["0.05", "0.15", "0.25"] and mlines["status"] == ["completed", "completed",
                                                                                     "failed"]
    code, out, _ = runs(capsys, "compare", str(ids["a"]), str(ids["b"]), "--db", path, "--json")
    doc = json.loads(out)
    assert doc["differ"] == {"gains.kp": {str(ids["a"]): 0.5, str(ids["b"]): 1.0},
                             "params.D0": {str(ids["a"]): 0.03, str(ids["b"]): 0.01}}
    assert doc["metrics"]["theta_iae"] == {str(ids["a"]): 0.05, str(ids["b"]): pytest.approx(0.15)}
    code, _, err = runs(capsys, "compare", str(ids["a"]), "--db", path)
    assert code == 2 and "ID: give at least two" in err
    code, _, err = runs(capsys, "compare", str(ids["a"]), "77", "--db", path)
    assert code == 2 and "ID: no run 77" in err


def test_tag_note_delete(capsys, db):
    path, ids = db
    a = str(ids["a"])
    code, out, _ = runs(capsys, "tag", a, "best", "sweep", " paper ", "--db", path)
    assert code == 0 and out.strip() == f"run {a}: tags sweep, best, paper"
    code, out, _ = runs(capsys, "tag", a, "sweep", "--remove", "--db", path)
    assert Store.open_direct(path).get_run(ids["a"])["tags"] == ["best", "paper"]
    code, _, err = runs(capsys, "tag", a, "  ", "--db", path)
    assert code == 2 and "TAG: a tag must not be empty" in err
    code, _, _ = runs(capsys, "note", a, "first try", "--db", path)
    code, _, _ = runs(capsys, "note", a, "kp too low", "--append", "--db", path)
    assert code == 0 and Store.open_direct(path).get_run(ids["a"])["notes"] == "first try\nkp too low"
    code, _, _ = runs(capsys, "list", "--db", path, "--tag", "best")
    assert runs(capsys, "note", "404", "x", "--db", path)[0] == 2

    code, _, err = runs(capsys, "delete", str(ids["live"]), "--db", path)
    assert code == 2 and f"ID: run {ids['live']} is running" in err and "--force" in err
    code, out, _ = runs(capsys, "delete", a, "--db", path)
    assert code == 0 and out.strip() == f"deleted run {a} (200 samples)"
    store = Store.open_direct(path)
    assert store.get_run(ids["a"]) is None and store.sample_count(ids["a"]) == 0 and store.events(ids["a"]) == []
    assert store.sample_count(ids["b"]) == 200
    code, _, err = runs(capsys, "delete", a, "--db", path)
    assert code == 2 and f"ID: no run {a}" in err
    code, _, _ = runs(capsys, "delete", str(ids["live"]), "--force", "--db", path)
    assert code == 0 and store.get_run(ids["live"]) is None


def test_beside_a_running_server_store(capsys, db):
    """The command line never marks the server's running runs interrupted, and its writes coexist."""
    path, ids = db
    server = Store(path)
    server.start()  # marks the 'live' run of the dead "server" of the fixture interrupted, as a restart does
    try:
        assert server.interrupted == [ids["live"]]
        rid = server.create_run(controller="idapbc", plant="planar", channels=list(CH))
        server.add_samples(rid, CH, _rows(10, 0.5))
        server.barrier()
        code, out, _ = runs(capsys, "tag", str(rid), "live", "--db", path)
        assert code == 0
        code, out, _ = runs(capsys, "list", "--db", path, "--status", "running", "--json")
        assert [r["id"] for r in json.loads(out)["runs"]] == [rid]
        server.add_samples(rid, CH, _rows(10, 0.5))
        server.barrier()
        assert server.get_run(rid)["tags"] == ["live"] and server.sample_count(rid) == 20
    finally:
        server.stop()


def test_the_parser_builds_without_the_store_and_knows_its_statuses():
    import softpneu.cli.runs as runs_mod
    from softpneu.server.store import RUN_STATUSES

    assert runs_mod.RUN_STATUSES == RUN_STATUSES
    sub = next(a for a in make_parser()._actions if a.dest == "runs_command")
    assert set(sub.choices) == {"list", "show", "export", "compare", "delete", "tag", "note"}
    for name, p in sub.choices.items():
        assert "--db" in [o for a in p._actions for o in a.option_strings], name
        assert p.get_default("func").__name__ == f"cmd_{name}"
