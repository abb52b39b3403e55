"""What a plan costs over a plain schedule, side by side in one run (interleaved, repeated).

The same 35 s two-step IDA-PBC run (theta* 0.3 at 0 s, 0.5 at 12 s, a 2 N tip force from 20 s,
1 kHz, ``paper-sim``) as

* ``schedule``: ``simulate(schedule=...)`` with the force from the start (one compiled call);
* ``plan``: ``simulate(plan=...)``: the plan compiled to per-tick setpoints, the Stepper advanced
  in chunks of at most 1000 ticks, ``set_params`` at 20 s;
* ``plan+4 suspenders``: the same with four suspenders that never trip (each block watched, a
  Stepper snapshot per block);
* ``compile``: ``compile_plan`` alone (the reachability checks: one equilibrium solve per
  setpoint and disturbance regime).

The cases run in turn, ``--repeats`` rounds; the medians and the ratios to ``schedule`` are
printed (the machine is shared and noisy: read the ratios).

    python bench/bench_plan.py [--repeats 15]
"""

from __future__ import annotations

import argparse
import statistics
import time

from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.plan import compile_plan, parse_plan
from softpneu.simulate import prepare, simulate

PLAN = {"duration": 35, "steps": [{"at": 0, "setpoint": {"theta": 0.3}}, {"at": 12, "setpoint": {"theta": 0.5}},
                                  {"at": 20, "disturbances": {"f0": 2.0}}]}
SUSPENDERS = [{"channel": "P1", "above": 50.0, "action": "abort"},
              {"channel": "theta", "outside": [-1.0, 1.5], "for": 0.05, "action": "pause"},
              {"channel": "lateness_ms", "above": 100.0, "action": "pause"},
              {"channel": "zeta", "below": -1e9, "action": "abort"}]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    params = preset("paper-sim")
    ctrl = Controller("idapbc", "planar")
    plan = parse_plan(PLAN)
    watched = parse_plan({**PLAN, "suspenders": SUSPENDERS})
    cases = {
        "schedule": lambda: simulate(params.replace(f0=2.0), ctrl, schedule=[(0.0, 0.3, 0.0), (12.0, 0.5, 0.0)],
                                     duration=35.0),
        "plan": lambda: simulate(params, ctrl, plan=plan),
        "plan+4 suspenders": lambda: simulate(params, ctrl, plan=watched),
        "compile": lambda: compile_plan(plan, prepare(ctrl, params, "planar"), False, 1000.0),
    }
    for fn in cases.values():  # compile / load the kernels first
        fn()
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.repeats):
        for name, fn in cases.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    base = statistics.median(times["schedule"])
    print(f"{'case':20s} {'median ms':>10s} {'best ms':>9s} {'x schedule':>11s} {'x real time':>12s}")
    for name, ts in times.items():
        med = statistics.median(ts)
        rt = "" if name == "compile" else f"{35.0 / med:12.0f}"
        print(f"{name:20s} {med * 1e3:10.1f} {min(ts) * 1e3:9.1f} {med / base:11.2f} {rt}")


if __name__ == "__main__":
    main()
