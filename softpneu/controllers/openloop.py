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

from .. import layout as L
from ..jit import kernel
from ..laws import Law
from . import gains as G

U1, U2 = range(2)


@kernel
def init(y, g, par, cs):
    """Set the law's state slots from the first measurement, before its first step (none here).

    Parameters
    ----------
    y : ndarray
        The measurement of this tick (``softpneu.layout`` ``Y_*`` slots: ``t, theta, gamma, theta', gamma', P1,
        P2, P3``, pressures absolute).
    g : ndarray
        The law's gains, in its spec's order (its ``Law``'s ``gains``).
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    cs : ndarray
        Out: the law's state slots, set from the first measurement (zeroed before).
    """
    pass


@kernel
def step(y, sp, g, par, cs, dt, u, est):
    """``u_i = const`` per chamber; the setpoint ``sp`` is not read.

    Parameters
    ----------
    y : ndarray
        The measurement of this tick (``softpneu.layout`` ``Y_*`` slots: ``t, theta, gamma, theta', gamma', P1,
        P2, P3``, pressures absolute).
    sp : ndarray (2,)
        The setpoint ``theta*, gamma*`` (rad).
    g : ndarray
        The law's gains, in its spec's order (its ``Law``'s ``gains``).
    par : ndarray
        Packed parameters (:meth:`softpneu.params.Params.to_array`).
    cs : ndarray
        The law's state slots (observer estimates, integrators), kept between ticks.
    dt : float
        Control period (s).
    u : ndarray (2,)
        Out: the command (flows, or the regulator's pressure; ``u[1]`` unused on the planar plant).
    est : ndarray
        Out: the law's estimate channels (its spec's ``estimates``), logged each tick.
    """
    u[0] = g[U1]
    u[1] = g[U2] if par[L.SPATIAL] > 0.5 else 0.0


_OPEN = ("constant command of chamber {i} in the actuator's own unit: servo position 0..1 (servo needle valve), "
         "flow (ideal actuator, clipped to [u_min, u_max]) or absolute pressure (regulator, within [Patm, P0])")
_DOC = "open loop: a constant command per chamber in the actuator's own unit; ignores the setpoint"
LAW = Law("openloop", plants=("planar",), init=init, step=step, command="native", uses_setpoint=False, doc=_DOC,
          gains=(G.g("u1", 0.0, _OPEN.format(i=1), hi=1e6, lo_open=False),))
LAW_SPATIAL = Law("openloop", plants=("spatial",), init=init, step=step, command="native", uses_setpoint=False,
                  doc=_DOC, gains=tuple(G.g(f"u{i}", 0.0, _OPEN.format(i=i), hi=1e6, lo_open=False) for i in (1, 2)))
