"""The simulation scenarios of Section 5.1 (Figs. 2-5) as named, runnable presets.

The paper gives no setpoints (reading note 12). We use theta* = 0.5 rad on the
planar plant and (theta*, gamma*) = (0.5, 0.3) rad on the spatial one, a step at
t = 0 from rest, 20 s at 1 kHz, with the tip force f0 = 2 of Section 5.1 (f0 = 10 in
the second half of Fig. 5). The PID and SMC flows are clipped to the valve's maximum
(``paper-sim-clipped``, u_max = 0.01); the same laws with unclipped flows are run too
(``... unclipped``) because the clipping decides those comparisons (reading note 10).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .controllers import Controller
from .params import Params, preset
from .simulate import SimResult, simulate

__all__ = ["Case", "SCENARIOS", "scenario", "run_case"]

THETA_STAR = 0.5
GAMMA_STAR = 0.3
DURATION = 20.0


@dataclass(frozen=True)
class Case:
    """One closed-loop run of a figure: which panel it belongs to and its label there."""

    label: str
    panel: str
    controller: str
    plant: str
    params: Params
    gains: dict[str, float] = field(default_factory=dict)
    setpoint: tuple[float, float] = (THETA_STAR, 0.0)
    duration: float = DURATION
    plotted: bool = True

    def make_controller(self) -> Controller:
        return Controller(self.controller, self.plant, self.gains)


def run_case(case: Case, rate: float = 1000.0) -> SimResult:
    """Simulate one case of the paper's scenarios.

    Parameters
    ----------
    case : Case
        One of :func:`scenario`'s cases.
    rate : float
        Control rate (Hz).

    Returns
    -------
    SimResult
        The case simulated (:func:`softpneu.simulate.simulate`).
    """
    return simulate(case.params, case.make_controller(), case.setpoint, case.duration, plant=case.plant, rate=rate)


_CLIPPED = preset("paper-sim-clipped").replace(f0=2.0)
_IDEAL = preset("paper-sim").replace(f0=2.0)


def _fig2() -> list[Case]:
    cases = []
    for D0 in (0.03, 0.01):
        p = _CLIPPED.replace(D0=D0)
        cases += [
            Case(f"D0={D0}", "a: law (16)", "idapbc", "planar", p),
            Case(f"D0={D0}", "b: law (40)", "backstepping", "planar", p),
            Case(f"D0={D0}", "c: PID (44)", "pid", "planar", p),
            Case(f"D0={D0} unclipped", "c: PID (44)", "pid", "planar", _IDEAL.replace(D0=D0), plotted=False),
        ]
    return cases


def _fig3() -> list[Case]:
    base = dict(kp=0.5, km=2.5, ki=20.0, alpha=4.0, alpha_p=2.5)
    var = {
        "a: kp, km": [("kp=0.5 km=2.5", {}), ("kp=1.0", {"kp": 1.0}), ("km=5", {"km": 5.0})],
        "b: ki": [("ki=20", {}), ("ki=10", {"ki": 10.0}), ("ki=40", {"ki": 40.0})],
        "c: alpha, alpha'": [("alpha=4 alpha'=2.5", {}), ("alpha=8", {"alpha": 8.0}), ("alpha'=5", {"alpha_p": 5.0})],
    }
    return [Case(label, panel, "idapbc", "planar", _CLIPPED, {**base, **g})
            for panel, rows in var.items() for label, g in rows]


def _fig4() -> list[Case]:
    sp = (THETA_STAR, GAMMA_STAR)
    g63 = dict(kp=0.5, km=2.5, ki=20.0, kI=20.0, alpha=4.0, alpha_p=2.5)
    return [
        Case("law (63)", "a: law (63)", "idapbc", "spatial", _CLIPPED, g63, sp),
        Case("PID", "b: PID (44)", "pid", "spatial", _CLIPPED, {}, sp),
        Case("PID unclipped", "b: PID (44)", "pid", "spatial", _IDEAL, {}, sp, plotted=False),
    ]


def _fig5() -> list[Case]:
    sp = (THETA_STAR, GAMMA_STAR)
    g63 = dict(kp=0.5, km=2.5, ki=20.0, kI=20.0, alpha=4.0, alpha_p=2.5)
    cases = []
    for f0 in (2.0, 10.0):
        p = _CLIPPED.replace(f0=f0)
        cases += [
            Case(f"f0={f0:g}", "a: law (63)", "idapbc", "spatial", p, g63, sp),
            Case(f"f0={f0:g}", "b: SMC", "smc", "spatial", p, {}, sp),
            Case(f"f0={f0:g}", "c: PID (44)", "pid", "spatial", p, {}, sp),
        ]
    return cases


SCENARIOS = {"fig2": _fig2, "fig3": _fig3, "fig4": _fig4, "fig5": _fig5}


def scenario(name: str) -> list[Case]:
    """The cases of figure ``name`` (``fig2`` .. ``fig5``).

    Parameters
    ----------
    name : str
        ``fig2``, ``fig3``, ``fig4`` or ``fig5``.

    Returns
    -------
    list of Case
        The figure's panels' runs.
    """
    try:
        return SCENARIOS[name]()
    except KeyError:
        raise KeyError(f"unknown scenario {name!r} (known: {', '.join(SCENARIOS)})") from None
