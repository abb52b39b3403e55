"""Coverage of ``softpneu identify``'s 95 % interval on the device emulator in real time.

Runs ``N`` seeded step tests (:func:`softpneu.server.reproduce_rig.step_test`: the ``openloop`` law on the
emulator over its pty and tracker stream, 50 Hz, servo at 0.3, 1.0, 0.6, 0.15), identifies ``valve_C0``
and ``exhaust_C`` from P1 with start guesses 60 % above and 40 % below the truth (alternating), and
counts how often the truth is inside the reported interval. Side by side on the same runs: the replay
as it was before issue 20 (servo held for the tick, one integrator step per tick, nominal tick
times, no tare term), to show what the device's own plant changed.

    python bench/bench_identify_coverage.py [--seeds 20] [--hold 3] [--db FILE] [--channels P1] [--reuse]
        [--first-seed 0]

``--reuse`` runs nothing and identifies again every completed step test already in ``--db`` (the
runs of an earlier call: real-time runs are the slow part).

A run the loaded machine stalled (a tick more than 200 ms late) fails and is repeated (``step_test``'s
attempts); a seed whose attempts all failed is reported and left out of the counts.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

TRUTH = {"valve_C0": 1.2e-5, "exhaust_C": 1.8e-5}


def _old_replay_fit(db: str, rid: int, start: dict[str, float], channels: str) -> dict[str, float]:
    """The identification as it was: servo and plant stepped once per tick, at k / rate, no tare term."""
    import numpy as np

    from softpneu.controllers import controller_spec
    from softpneu.identify import fit
    from softpneu.server.identify_run import load_run
    from softpneu.server.presets import params_from_json

    run, s = load_run(db, rid)
    n = s["theta"].size - 1
    u = np.stack([s["u1"][:n], s.get("u2", np.zeros(n + 1))[:n]], axis=1)
    meas = {c: s[c][1:n + 1] for c in channels.split(",") if c.startswith("P")}
    meas.update({c: s[c][:n] for c in channels.split(",") if not c.startswith("P")})
    native = controller_spec(run["controller"], run["plant"]).command == "native"
    res = fit(params_from_json(run["parameters"]), run["plant"], float(run["rate"]), u, meas, list(TRUTH),
              initial=start, native=native)
    return {k: v for k, v in res.estimate.items() if v is not None}


def _completed(db: str) -> list[int]:
    import sqlite3

    with sqlite3.connect(db) as conn:
        rows = conn.execute("SELECT id FROM runs WHERE status = 'completed' AND controller = 'openloop' ORDER BY id")
        return [int(r[0]) for r in rows]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0, help="the first seed (more runs into the same --db)")
    ap.add_argument("--hold", type=float, default=3.0, help="seconds at each servo level")
    ap.add_argument("--db", default=None)
    ap.add_argument("--channels", default="P1")
    ap.add_argument("--reuse", action="store_true", help="identify the completed step tests already in --db")
    args = ap.parse_args()
    from softpneu.server.identify_run import identify_stored_run
    from softpneu.server.reproduce_rig import STEP_LEVELS, step_test
    from softpneu.server.store import Store

    db = args.db or os.path.join(tempfile.mkdtemp(), "coverage.db")
    inside = {n: 0 for n in TRUTH}
    old_err = {n: [] for n in TRUTH}
    new_err = {n: [] for n in TRUTH}
    done = 0
    print(f"{args.seeds} step tests on the emulator, real time, {args.hold:g} s per level, channels {args.channels}")
    print(f"{'seed':>4s} {'valve_C0 (new)':>30s} {'exhaust_C (new)':>30s} {'old replay: valve, exhaust':>30s}")
    t0 = time.monotonic()
    if args.reuse:
        todo = list(enumerate(_completed(db)))
    else:
        todo = [(seed, None) for seed in range(args.first_seed, args.first_seed + args.seeds)]
    for seed, rid in todo:
        if rid is None:
            rid = step_test(db, levels=STEP_LEVELS, hold_s=args.hold, seed=100 + seed)
        run = Store.open_direct(db).get_run(rid)
        if run["status"] != "completed":
            print(f"{seed:4d} run {rid} {run['status']}: {run.get('error')} (left out)", flush=True)
            continue
        hi, lo = (1.6, 0.6) if seed % 2 == 0 else (0.6, 1.6)
        start = {"valve_C0": TRUTH["valve_C0"] * hi, "exhaust_C": TRUTH["exhaust_C"] * lo}
        rep = identify_stored_run(db, rid, list(TRUTH), channels=args.channels, initial=start, compare=False)
        old = _old_replay_fit(db, rid, start, args.channels)
        done += 1
        cells = []
        for e in rep["estimates"]:
            n, truth = e["name"], TRUTH[e["name"]]
            a, b = e["interval"] or (float("nan"), float("nan"))
            hit = a <= truth <= b
            inside[n] += hit
            new_err[n].append(e["estimate"] / truth - 1)
            old_err[n].append(old[n] / truth - 1 if n in old else float("nan"))
            cells.append(f"{100 * (e['estimate'] / truth - 1):+.3f} % +-{100 * (b - a) / 2 / truth:.3f} % "
                         f"{'in ' if hit else 'OUT'}")
        olds = ", ".join(f"{100 * old_err[n][-1]:+.3f} %" for n in TRUTH)
        print(f"{seed:4d} {cells[0]:>30s} {cells[1]:>30s} {olds:>30s}  ({rep['status']}, "
              f"rms {rep['residual_rms']:.2f})", flush=True)
    import numpy as np

    print(f"\ninside the 95 % interval, of {done} completed step tests: "
          + ", ".join(f"{n} {k}/{done}" for n, k in inside.items()))
    for n in TRUTH:
        if new_err[n]:
            print(f"{n}: mean error new {100 * np.mean(new_err[n]):+.3f} % (sd {100 * np.std(new_err[n]):.3f} %), "
                  f"old replay {100 * np.nanmean(old_err[n]):+.3f} % (sd {100 * np.nanstd(old_err[n]):.3f} %)")
    print(f"wall time {time.monotonic() - t0:.0f} s, runs in {db}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
