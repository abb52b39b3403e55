"""Which open choice of the twin decides which claim of Section 5.2: a one-at-a-time sweep and its tornado plot.

Each open parameter of the twin (docs/experiments.md) is set to a low and a high value around the
``prototype`` preset, the others held, and the claims' numbers are re-measured with the batch runner
(:func:`softpneu.batch.simulate_batch`, the sweeps' machinery). The tornado plot shows, per claim,
how far each parameter's range moves the number from the twin's.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass

from .batch import simulate_batch
from .metrics import step_metrics
from .params import Params, preset
from .scenarios import (
    EXP_BAND,
    EXP_DURATION,
    EXP_GAMMA,
    EXP_THETA,
    G12,
    G16,
    G40,
    G63,
    PID_PLANAR,
    TIP_MASS,
)

__all__ = ["Choice", "CHOICES", "sensitivity", "tornado_png"]


@dataclass(frozen=True)
class Choice:
    """An open parameter of the twin and the range swept (low, high)."""

    name: str
    low: float
    high: float
    apply: Callable[[Params, float], Params]
    unit: str = ""


def _scale_valves(p: Params, f: float) -> Params:
    # the conductance scale: valve, exhaust and the law's flow limit together (the 3 bar ceiling kept)
    return p.replace(valve_C0=p.valve_C0 * f, exhaust_C=p.exhaust_C * f, u_max=p.u_max * f)


CHOICES = (
    Choice("conductance scale (exhaust time constant 2 s)", 0.5, 2.0, _scale_valves, "x"),
    Choice("exhaust / valve conductance (full-open 2.9 bar)", 1.42, 1.7,
           lambda p, v: p.replace(exhaust_C=p.valve_C0 * v)),
    Choice("dead volume V0 = 3", 1.5, 6.0, lambda p, v: p.replace(V0=v)),
    Choice("servo 180 deg time 0.7 s", 0.35, 1.4, lambda p, v: p.replace(servo_slew=1.0 / v), "s"),
    Choice("servo dead band 0.5 %", 0.0, 0.02, lambda p, v: p.replace(servo_deadband=v)),
    Choice("regulator lag 1.3 s", 0.65, 2.6, lambda p, v: p.replace(regulator_tau=v), "s"),
    Choice("tip mass 0.02", 0.01, 0.04, lambda p, v: p.replace(tip_mass=v)),
    Choice("valve 2 conductance 0.8", 0.6, 1.0, lambda p, v: p.replace(valve2_scale=v)),
)


def _settle(controller: str, gains: dict, plist: list[Params], plant: str = "planar",
            key: str = "theta_settling_time", setpoint: tuple[float, float] = (EXP_THETA, 0.0)) -> list[float]:
    b = simulate_batch(plist, controller, plant, gains, [setpoint] * len(plist), EXP_DURATION, decimate=10)
    return [step_metrics(b.result(i), band=EXP_BAND)[key] if b.status[i] == "completed" else math.nan
            for i in range(len(plist))]


def _slowdown(free: list[float], loaded: list[float]) -> list[float]:
    return [100.0 * (b / a - 1.0) for a, b in zip(free, loaded, strict=True)]


def _claims(plist: list[Params]) -> dict[str, list[float]]:
    """The claims' numbers for every parameter set (the tip mass of a set is used where a claim has one)."""
    free = [p.replace(tip_mass=0.0) for p in plist]
    mass = [p if p.tip_mass > 0 else p.replace(tip_mass=TIP_MASS) for p in plist]
    s16, s16m = _settle("idapbc", G16, free), _settle("idapbc", G16, mass)
    s40, s40m = _settle("backstepping", G40, free), _settle("backstepping", G40, mass)
    spid, spidm = _settle("pid", PID_PLANAR, free), _settle("pid", PID_PLANAR, mass)
    return {
        "Fig. 9: law (16) settling (s), paper 6.5": s16,
        "Fig. 9: regulator law settling (s), paper 5": _settle("regulator", G12,
                                                                [p.replace(actuator="regulator") for p in free]),
        "Fig. 6: law (40) / law (16) settling (paper: similar, 1)": [b / a for a, b in zip(s16, s40, strict=True)],
        "Fig. 6: the tip mass slows (16) (%)": _slowdown(s16, s16m),
        "Fig. 6: the tip mass slows (40) (%)": _slowdown(s40, s40m),
        "Fig. 6: the tip mass slows the PID (%)": _slowdown(spid, spidm),
        "Fig. 8: gamma overshoot of law (63) (%)": _settle("idapbc", G63, mass, "spatial", "gamma_overshoot",
                                                           (EXP_THETA, EXP_GAMMA)),
    }


def sensitivity(base: Params | None = None) -> dict[str, dict[str, tuple[float, float, float]]]:
    """Per claim, per open choice: ``(value at low, twin's value, value at high)``.

    Parameters
    ----------
    base : Params
        The twin (default ``preset("prototype")``).

    Returns
    -------
    dict
        ``{claim: {choice: (low, nominal, high)}}``.
    """
    base = base or preset("prototype")
    plist = [base]
    for c in CHOICES:
        plist += [c.apply(base, c.low), c.apply(base, c.high)]
    values = _claims(plist)
    out: dict[str, dict[str, tuple[float, float, float]]] = {}
    for claim, v in values.items():
        out[claim] = {c.name: (v[1 + 2 * i], v[0], v[2 + 2 * i]) for i, c in enumerate(CHOICES)}
    return out


def tornado_png(table: dict[str, dict[str, tuple[float, float, float]]], path: str) -> str:
    """One tornado panel per claim: each choice's low and high value against the twin's.

    Parameters
    ----------
    table : dict
        ``{claim: {choice: (low, twin, high)}}``, as :func:`sensitivity` returns it.
    path : str
        The PNG file to write.

    Returns
    -------
    str
        ``path``, written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # the figure only: the analysis itself needs no plotting

    claims = list(table)
    cols = 2
    rows = math.ceil(len(claims) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(13, 2.9 * rows), constrained_layout=True, squeeze=False)
    for ax, claim in zip(axes.flat, claims, strict=False):
        entries = table[claim]
        nominal = next(iter(entries.values()))[1]
        order = sorted(entries, key=lambda k: -_span(entries[k], nominal))
        for y, name in enumerate(reversed(order)):
            lo, _, hi = entries[name]
            for v, color in ((lo, "tab:blue"), (hi, "tab:red")):
                if math.isfinite(v):
                    ax.barh(y, v - nominal, left=nominal, color=color, alpha=0.75)
                else:
                    ax.annotate("no settling", (nominal, y), fontsize=6, color=color, va="center")
        ax.axvline(nominal, color="k", lw=0.8)
        ax.set_yticks(range(len(order)))
        ax.set_yticklabels(list(reversed(order)), fontsize=7)
        ax.set_title(claim, fontsize=8)
    for ax in list(axes.flat)[len(claims):]:
        ax.axis("off")
    fig.suptitle("Twin sensitivity: blue = low end of the range, red = high end (docs/experiments.md)", fontsize=9)
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _span(v: tuple[float, float, float], nominal: float) -> float:
    d = [abs(x - nominal) for x in (v[0], v[2]) if math.isfinite(x)]
    return max(d) if len(d) == 2 else math.inf


def main() -> None:  # pragma: no cover - the docs' figure: python -m softpneu.twin_sensitivity docs/twin_tornado.png
    import sys

    table = sensitivity()
    tornado_png(table, sys.argv[1] if len(sys.argv) > 1 else "docs/twin_tornado.png")
    for claim, entries in table.items():
        print(f"## {claim}")
        for name, (lo, nom, hi) in entries.items():
            print(f"  {name:50s} {lo:8.3g} {nom:8.3g} {hi:8.3g}")


if __name__ == "__main__":
    main()
