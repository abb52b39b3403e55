"""Open loop: a constant command per chamber, in the actuator's own unit.

No feedback and no setpoint: ``u1`` (and ``u2`` on the spatial plant, whose two
chambers are the pressurised ones, ``P3 = Patm``) is handed to the actuator as it is
(``ControllerSpec.command == "native"``): a servo position in [0, 1] on the servo needle
valve (``u1 = 1`` is the fully open valve; the servo's slew and dead band still apply),
a flow on the ideal actuator (clipped to ``[u_min, u_max]``), an absolute pressure on
the regulator (clipped to ``[Patm, P0]``). For step responses, identification and
residual policies (the ``u_offset`` of :class:`softpneu.simulate.Stepper`).
"""

from __future__ import annotations

from numba import njit

from .. import _layout as L

U1, U2 = range(2)


@njit(cache=True, error_model="numpy")
def init(y, g, par, cs):
    pass


@njit(cache=True, error_model="numpy")
def step(y, sp, g, par, cs, dt, u, est):
    """``u_i = const`` per chamber; the setpoint ``sp`` is not read."""
    u[0] = g[U1]
    u[1] = g[U2] if par[L.SPATIAL] > 0.5 else 0.0
