"""An experiment plan: two setpoints (the second ramped), then a tip force, three laws compared per step.

The Section 5.1 manipulator with the valve's flow limit (``paper-sim-clipped``), theta* 0.3 rad,
then 0.5 rad ramped over 2 s from 10 s, a 2 N tip force from 22 s; a suspender pauses the run
while P1 is above 14 bar. Prints each step's metrics per law and the suspender's events.
Run: ``python examples/01_core/04_plan.py``; see docs/plans.md.
"""

from softpneu.controllers import Controller
from softpneu.metrics import plan_step_metrics
from softpneu.params import preset
from softpneu.plan import parse_plan
from softpneu.simulate import simulate

plan = parse_plan({
    "duration": 35,
    "steps": [{"at": 0, "setpoint": {"theta": 0.3}},
              {"at": 10, "setpoint": {"theta": 0.5}, "ramp": 2.0},
              {"at": 22, "disturbances": {"f0": 2.0}}],
    "suspenders": [{"channel": "P1", "above": 14.0, "action": "pause", "resume_after": 0.5}]})

COLUMNS = ("theta_settling_time", "theta_overshoot", "theta_steady_state_error", "theta_peak_deviation",
           "theta_recovery_time")
for name in ("idapbc", "backstepping", "pid"):
    res = simulate(preset("paper-sim-clipped"), Controller(name, "planar"), plan=plan)
    print(f"{name}: {res.status}, {res.t.size} samples, theta at the end {res['theta'][-1]:.4f} rad")
    for m in plan_step_metrics(res, plan, times=res.meta["step_times"]):
        values = "  ".join(f"{k.removeprefix('theta_')} {m[k]:.4g}" for k in COLUMNS if k in m)
        print(f"  step {m['step']} ({m['kind']} at {m['at']:g} s): {values}")
    for e in res.meta["events"]:
        print(f"  event {e['kind']} at {e['t']:.3f} s: {e['data'].get('channel')} = {e['data'].get('value'):.4g}")
