"""The 3D law (63) brings the tip to (theta*, gamma*) with two chambers (Fig. 4).

Run: ``python examples/01_core/03_spatial.py``.
"""

from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.simulate import simulate

res = simulate(preset("paper-sim").replace(f0=2.0), Controller("idapbc", "spatial"), (0.5, 0.3), 20.0)
m = res.metrics()
print(f"theta -> {res['theta'][-1]:.4f} rad, gamma -> {res['gamma'][-1]:.4f} rad, "
      f"P1 = {res['P1'][-1]:.2f} bar, P2 = {res['P2'][-1]:.2f} bar")
print(f"settling: theta {m['theta_settling_time']:.2f} s, gamma {m['gamma_settling_time']:.2f} s")
