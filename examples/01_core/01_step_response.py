"""Step response of the IDA-PBC law (16) on the planar manipulator of Section 5.1.

Runs one closed loop (theta* = 0.5 rad, tip force f0 = 2) and prints the step metrics and a
coarse trace. Run: ``python examples/01_core/01_step_response.py``.
"""

from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.simulate import simulate

params = preset("paper-sim").replace(f0=2.0)
res = simulate(params, Controller("idapbc", "planar"), (0.5, 0.0), duration=20.0)

print(f"{res.controller} ({res.status}), gains {res.gains}")
for t in (0.5, 1, 2, 5, 10, 20):
    k = min(int(t * res.rate), len(res.t) - 1)
    print(f"  t = {res.t[k]:5.2f} s  theta = {res['theta'][k]:.4f} rad  P1 = {res['P1'][k]:.2f} bar  "
          f"delta0_hat = {res['delta0_hat'][k]:.4f}")
for name, value in res.metrics().items():
    print(f"  {name:26s} {value:.4g}")
