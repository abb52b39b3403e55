"""``softpneu reproduce fig6 .. fig9``: the experiments of Section 5.2 on the twin, simulated and through
the hardware path (the device emulator over a pty, the noisy 40 Hz tracker, real time, stored runs)."""

from __future__ import annotations

import csv

import pytest

from softpneu.cli import main
from softpneu.params import preset
from softpneu.server.identify_run import identify_stored_run
from softpneu.server.reproduce_rig import step_test
from softpneu.server.store import Store

PNG = b"\x89PNG\r\n\x1a\n"


def rows_of(out) -> list[dict[str, str]]:
    return list(csv.DictReader((out / "metrics.csv").read_text().splitlines()))


def test_reproduce_writes_the_experiments_laid_out_like_the_paper(tmp_path):
    assert main(["reproduce", "fig6", "fig7", "fig8", "fig9", "--out", str(tmp_path), "--quiet"]) == 0
    for fig in ("fig6", "fig7", "fig8", "fig9"):
        png = tmp_path / f"{fig}.png"
        assert png.read_bytes()[:8] == PNG and png.stat().st_size > 20_000
    rows = rows_of(tmp_path)
    by = {(r["figure"], r["panel"], r["case"]): r for r in rows}
    assert {r["figure"] for r in rows} == {"fig6", "fig7", "fig8", "fig9"}
    assert {r["controller"] for r in rows if r["figure"] == "fig6"} == {"idapbc", "backstepping", "pid"}
    assert {r["controller"] for r in rows if r["figure"] == "fig9"} == {"idapbc", "regulator"}
    assert all(r["status"] == "completed" and r["rig"] == "sim" and float(r["band"]) == 0.05 for r in rows)
    law16 = by[("fig9", "a: theta", "needle valve")]
    assert 4.9 <= float(law16["theta_settling_time"]) <= 8.1 and float(law16["theta_overshoot"]) < 2.0
    assert 3.75 <= float(by[("fig9", "a: theta", "pressure regulator")]["theta_settling_time"]) <= 6.25
    # the servo position is the control input of the paper's panels: the PID moves it most
    travel = {r["controller"]: float(r["servo_travel"]) for r in rows
              if r["figure"] == "fig6" and r["case"] == "no tip mass"}
    assert travel["pid"] > travel["idapbc"] > 0.0
    # Fig. 8 is 3D: gamma is measured, and the two valves differ from the equal-valve twin
    f8 = {r["case"]: r for r in rows if r["figure"] == "fig8"}
    assert f8["law (63)"]["plant"] == "spatial" and f8["law (63)"]["gamma_overshoot"] != "nan"
    assert float(f8["law (63)"]["P_peak"]) != float(f8["law (63), equal valves"]["P_peak"])
    assert "| fig9 |" in (tmp_path / "metrics.md").read_text()


@pytest.mark.parametrize("argv,flag", [
    (["fig9", "--rig", "hardware"], "--rig"),
    (["fig2", "--rig", "emulator"], "figures"),
    (["fig9", "--db", "x.sqlite"], "--db"),
    (["fig10"], "figures"),
])
def test_bad_reproduce_flags_exit_2_naming_the_flag(argv, flag, tmp_path, capsys):
    assert main(["reproduce", *argv, "--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{flag}:" in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "metrics.csv").exists()


@pytest.mark.realtime
def test_fig9_through_the_hardware_path_settles_within_30_percent_of_the_simulation(tmp_path, monkeypatch):
    # a 1 s device watchdog (the server's emulator setting for tests): a 2-core machine shared with
    # other test suites stalls a process for 250+ ms now and then, which would end the run in its
    # safety path (that path is tested in test_serial_rig.py and test_hardware_sessions.py)
    monkeypatch.setenv("SOFTPNEU_EMULATOR_WATCHDOG_MS", "1000")
    sim, emu = tmp_path / "sim", tmp_path / "emu"
    assert main(["reproduce", "fig9", "--out", str(sim), "--quiet"]) == 0
    assert main(["reproduce", "fig9", "--rig", "emulator", "--out", str(emu), "--quiet"]) == 0
    s = {r["controller"]: r for r in rows_of(sim)}
    e = {r["controller"]: r for r in rows_of(emu)}
    assert e["idapbc"]["rig"] == "emulator" and e["idapbc"]["status"] == "completed"
    ts_sim, ts_emu = float(s["idapbc"]["theta_settling_time"]), float(e["idapbc"]["theta_settling_time"])
    assert abs(ts_emu - ts_sim) <= 0.3 * ts_sim, (ts_emu, ts_sim)
    assert float(e["idapbc"]["theta_overshoot"]) < 5.0
    # the regulator of [12] is not on the needle-valve rig: simulated, and said so
    assert e["regulator"]["rig"] == "sim"
    # every emulator case is a stored run with its samples (the completed one last)
    store = Store.open_direct(str(emu / "runs.sqlite"))
    total, runs = store.list_runs()
    run = runs[0]
    assert run["rig"] == "emulator" and run["controller"] == "idapbc" and run["status"] == "completed"
    assert run["scenario"] == "fig9/a: theta/needle valve" and run["realtime"]
    # every tick recorded, but those a busy machine made it miss (the device held the command)
    # (the shared machine's load reached 19 on 2 cores here: a fifth of the deadlines missed)
    assert run["ticks"] + run["skipped"] == int(round(20.0 * run["rate"])) and run["ticks"] > 0.5 * 20.0 * run["rate"]
    assert store.sample_count(run["id"]) == run["ticks"]
    kinds = [ev["kind"] for ev in store.events(run["id"])]
    assert kinds[0] == "start" and kinds[-1] == "end"


@pytest.mark.realtime
def test_a_step_test_on_the_emulator_identifies_the_valve_and_the_exhaust(tmp_path):
    db = str(tmp_path / "step.sqlite")
    rid = step_test(db)
    run = Store.open_direct(db).get_run(rid)
    assert run["controller"] == "openloop" and run["status"] == "completed"
    twin = preset("prototype")
    start = dict(valve_C0=twin.valve_C0 * 1.6, exhaust_C=twin.exhaust_C * 0.6)  # far from the truth
    rep = identify_stored_run(db, rid, ["valve_C0", "exhaust_C"], channels="P1", initial=start, compare=False)
    assert rep["status"] == "identified", rep["message"]
    est = {e["name"]: e for e in rep["estimates"]}
    for name in ("valve_C0", "exhaust_C"):
        true = getattr(twin, name)
        assert est[name]["estimate"] == pytest.approx(true, rel=0.02)  # from 60 % and 40 % off
        assert 0.0 < est[name]["std"] < 0.01 * true
    # their ratio sets the full-open pressure (the 3 bar ceiling): recovered tighter still
    ratio = est["exhaust_C"]["estimate"] / est["valve_C0"]["estimate"]
    assert ratio == pytest.approx(twin.exhaust_C / twin.valve_C0, rel=0.005)
