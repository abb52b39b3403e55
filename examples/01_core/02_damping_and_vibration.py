"""Fig. 2 in numbers: law (16) stays smooth at low damping, backstepping (40) vibrates.

Runs both laws at D0 = 0.03 and D0 = 0.01 and prints the vibration index (RMS of the rate's
oscillation over the second half of the run). Run: ``python examples/01_core/02_damping_and_vibration.py``.
"""

from softpneu.controllers import Controller
from softpneu.params import preset
from softpneu.simulate import simulate

base = preset("paper-sim-clipped").replace(f0=2.0)
print(f"{'law':14s} {'D0':>5s} {'vibration (rad/s)':>18s} {'overshoot %':>12s}")
for law in ("idapbc", "backstepping"):
    for D0 in (0.03, 0.01):
        m = simulate(base.replace(D0=D0), Controller(law), (0.5, 0.0), 20.0).metrics()
        print(f"{law:14s} {D0:5.2f} {m['theta_vibration']:18.3g} {m['theta_overshoot']:12.3g}")
