"""Coverage of identify's 95 % interval: 20 seeded step tests on the sim rig with the emulator's sensor models."""

from __future__ import annotations

import inspect
import math

from test_identify_sensors import TRUTH, openloop_runs

from softpneu.hardware.emulator import Emulator
from softpneu.server.identify_run import identify_stored_run

SEEDS = 20


def emulator_sensors(seed: int) -> dict[str, float]:
    """The emulator's tracker (rate, angular noise) and pressure-sensor noise, as the sim rig's sensor model."""
    d = {k: v.default for k, v in inspect.signature(Emulator.__init__).parameters.items()}
    return dict(tracker_rate=float(d["tracker_rate"]), tracker_noise=math.radians(d["tracker_noise_deg"]),
                pressure_noise=float(d["pressure_noise_bar"]), seed=seed)


def test_the_95_percent_interval_covers_the_truth_in_17_of_20_step_tests(tmp_path, capsys):
    db = str(tmp_path / "coverage.db")
    # short step tests on virtual time: u1 = 0.6 for 6 s at 200 Hz (the fill carries the valve, the level the ratio)
    ids = openloop_runs(db, [emulator_sensors(seed) for seed in range(SEEDS)], duration=6.0, rate=200.0)
    inside = {n: 0 for n in TRUTH}
    rows = []
    for seed, rid in enumerate(ids):
        # start guesses 60 % above and 40 % below the truth, alternating which parameter is which
        hi, lo = (1.6, 0.6) if seed % 2 == 0 else (0.6, 1.6)
        start = dict(valve_C0=TRUTH["valve_C0"] * hi, exhaust_C=TRUTH["exhaust_C"] * lo)
        rep = identify_stored_run(db, rid, list(TRUTH), initial=start, compare=False)
        assert rep["status"] == "identified", rep["message"]
        assert rep["coverage"]["applies"], rep["coverage"]
        cells = []
        for e in rep["estimates"]:
            a, b = e["interval"]
            hit = a <= TRUTH[e["name"]] <= b
            inside[e["name"]] += hit
            cells.append(f"{e['name']} {100 * (e['estimate'] / TRUTH[e['name']] - 1):+.3f} % "
                         f"+- {100 * 1.96 * e['rel_std']:.3f} % {'in' if hit else 'OUT'}")
        rows.append(f"seed {seed:2d}  " + "  ".join(cells))
    with capsys.disabled():
        print("\n" + "\n".join(rows) + f"\ninside the 95 % interval: {inside} of {SEEDS}")
    for name, k in inside.items():
        assert k >= 17, (name, k, rows)
