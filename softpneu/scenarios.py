"""The scenarios of Section 5.1 (Figs. 2-5) and of Section 5.2 (Figs. 6-9) as named, runnable presets.

The paper gives no setpoints (reading note 12). We use theta* = 0.5 rad on the
planar plant and (theta*, gamma*) = (0.5, 0.3) rad on the spatial one, a step at
t = 0 from rest, 20 s at 1 kHz, with the tip force f0 = 2 of Section 5.1 (f0 = 10 in
the second half of Fig. 5). The PID and SMC flows are clipped to the valve's maximum
(``paper-sim-clipped``, u_max = 0.01); the same laws with unclipped flows are run too
(``... unclipped``) because the clipping decides those comparisons (reading note 10).

Figs. 6-9 are the experiments of Section 5.2, run on the twin of the paper's rig (preset
``prototype``) with the experiments' gains. Their setpoints are ours (reading note 12):
theta* = 0.1 rad (Figs. 6, 8, 9; 2.1 bar absolute), 0.06 rad for the "different setpoint" of
Fig. 7, gamma* = 0.3 rad in 3D. Settling is read within 5 % of the step, not 2 %: 2 % of a
0.1 rad step is 0.11 deg, below the tracker's 0.2 deg RMS, so the paper's settling times can
only be coarser readings. docs/experiments.md states every choice.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .controllers import Controller
from .params import TWIN_C0, Params, preset
from .simulate import SimResult, simulate

__all__ = ["Case", "SCENARIOS", "EXPERIMENTS", "scenario", "run_case", "servo_pid"]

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
    band: float = 0.02  # settling band, fraction of the step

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


# --- Section 5.2: the experiments, on the twin ---------------------------------------------------
EXP_THETA = 0.1
EXP_THETA_OTHER = 0.06
EXP_GAMMA = 0.3
EXP_DURATION = 20.0
EXP_BAND = 0.05
#: The 3.5 g tip mass in the twin's units: its weight costs 0.13 bar at theta* = 0.1
#: (docs/experiments.md: 3.5 in the unit where m_T = 1.5 g would outweigh any 3-bar chamber).
TIP_MASS = 0.02
_TWIN = preset("prototype")
#: Full-open flow of the twin's valve, C0 P0 rho0: the PID of the experiments outputs the servo
#: position (0..1), so its gains are run in flow units times this (the same servo position).
FULL_FLOW = TWIN_C0 * _TWIN.P0 * _TWIN.rho0
G16 = dict(kp=0.5, km=2.5, ki=30.0, alpha=4.0, alpha_p=2.5)
G40 = dict(kp=0.5, km=2.5, ki=5.0, alpha=4.0, alpha_p=2.5)
G63 = dict(kp=0.5, km=2.5, ki=30.0, kI=30.0, alpha=4.0, alpha_p=2.5)
G12 = dict(kp=0.3, km=20.0, kv=1.0, alpha=10.0)


def servo_pid(Kp: float, Kd: float, Ki: float) -> dict[str, float]:
    """PID (44) gains given on the servo position (Section 5.2), in the twin's flow units.

    Each gain is multiplied by :data:`FULL_FLOW`, the twin's full-open valve flow, so that a
    servo position of 1 is the flow of the open valve.

    Parameters
    ----------
    Kp : float
        Proportional gain, servo position (0..1) per rad of tracking error.
    Kd : float
        Derivative gain on the rate ``theta'``, servo position per rad/s.
    Ki : float
        Integral gain, servo position per rad s of integrated error.

    Returns
    -------
    dict
        ``{"Kp", "Kd", "Ki"}`` in flow units, the ``pid`` law's gains.
    """
    return dict(Kp=Kp * FULL_FLOW, Kd=Kd * FULL_FLOW, Ki=Ki * FULL_FLOW)


PID_PLANAR = servo_pid(50.0, 5.0, 70.0)
PID_SPATIAL = servo_pid(100.0, 5.0, 100.0)


def _exp(label: str, panel: str, controller: str, plant: str, params: Params, gains: dict[str, float],
         setpoint: tuple[float, float]) -> Case:
    return Case(label, panel, controller, plant, params, gains, setpoint, EXP_DURATION, band=EXP_BAND)


def _planar_experiment(theta: float) -> list[Case]:
    cases = []
    for label, p in (("no tip mass", _TWIN), ("m0 = 3.5 g", _TWIN.replace(tip_mass=TIP_MASS))):
        cases += [
            _exp(label, "a: law (16)", "idapbc", "planar", p, G16, (theta, 0.0)),
            _exp(label, "b: law (40)", "backstepping", "planar", p, G40, (theta, 0.0)),
            _exp(label, "c: PID (44)", "pid", "planar", p, PID_PLANAR, (theta, 0.0)),
        ]
    return cases


def _fig6() -> list[Case]:
    return _planar_experiment(EXP_THETA)


def _fig7() -> list[Case]:
    return _planar_experiment(EXP_THETA_OTHER)


def _fig8() -> list[Case]:
    p = _TWIN.replace(tip_mass=TIP_MASS)
    sp = (EXP_THETA, EXP_GAMMA)
    return [
        _exp("law (63)", "a: law (63)", "idapbc", "spatial", p, G63, sp),
        _exp("PID", "b: PID (44)", "pid", "spatial", p, PID_SPATIAL, sp),
        # the same twin with two identical valves: what the difference between them does
        Case("law (63), equal valves", "a: law (63)", "idapbc", "spatial",
             p.replace(valve2_scale=1.0, servo2_deadband=p.servo_deadband), G63, sp, EXP_DURATION,
             plotted=False, band=EXP_BAND),
    ]


def _fig9() -> list[Case]:
    sp = (EXP_THETA, 0.0)
    return [
        _exp("needle valve", "a: theta", "idapbc", "planar", _TWIN, G16, sp),
        _exp("pressure regulator", "a: theta", "regulator", "planar", _TWIN.replace(actuator="regulator"), G12, sp),
    ]


SCENARIOS = {"fig2": _fig2, "fig3": _fig3, "fig4": _fig4, "fig5": _fig5,
             "fig6": _fig6, "fig7": _fig7, "fig8": _fig8, "fig9": _fig9}
#: The figures of the experiments (Section 5.2), on the twin.
EXPERIMENTS = ("fig6", "fig7", "fig8", "fig9")


def scenario(name: str) -> list[Case]:
    """The cases of figure ``name`` (``fig2`` .. ``fig9``).

    Parameters
    ----------
    name : str
        ``fig2`` .. ``fig5`` (the simulations) or ``fig6`` .. ``fig9`` (the experiments).

    Returns
    -------
    list of Case
        The figure's panels' runs.
    """
    try:
        return SCENARIOS[name]()
    except KeyError:
        raise KeyError(f"unknown scenario {name!r} (known: {', '.join(SCENARIOS)})") from None
