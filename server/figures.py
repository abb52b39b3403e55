"""``softpneu reproduce``: the paper's simulation figures as PNG plus a metrics table."""

from __future__ import annotations

import csv
import math
import os
from collections import defaultdict
from collections.abc import Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from softpneu.scenarios import SCENARIOS, Case, run_case, scenario  # noqa: E402
from softpneu.simulate import SimResult  # noqa: E402

__all__ = ["reproduce", "FIGURES"]

FIGURES = tuple(SCENARIOS)
TABLE_METRICS = ("theta_settling_time", "theta_rise_time", "theta_overshoot", "theta_steady_state_error",
                 "theta_vibration", "gamma_settling_time", "gamma_overshoot", "gamma_steady_state_error",
                 "u_peak", "u_variation", "P_peak")


def _plot(fig_name: str, runs: list[tuple[Case, SimResult]], path: str) -> None:
    panels: dict[str, list[tuple[Case, SimResult]]] = defaultdict(list)
    for case, res in runs:
        if case.plotted:
            panels[case.panel].append((case, res))
    names = sorted(panels)
    spatial = any(c.plant == "spatial" for c, _ in runs)
    rows = 3 if spatial else 2
    fig, axes = plt.subplots(rows, len(names), figsize=(4.2 * len(names), 2.6 * rows), squeeze=False,
                             constrained_layout=True)
    for j, name in enumerate(names):
        ax_th, ax_u = axes[0, j], axes[1, j]
        for case, res in panels[name]:
            line, = ax_th.plot(res.t, res["theta"], label=f"theta {case.label}")
            if spatial:
                ax_th.plot(res.t, res["gamma"], "--", color=line.get_color(), label=f"gamma {case.label}")
                axes[2, j].plot(res.t, res["P1"], color=line.get_color(), label=f"P1 {case.label}")
                axes[2, j].plot(res.t, res["P2"], ":", color=line.get_color(), label=f"P2 {case.label}")
            ax_u.plot(res.t, res["u1"], color=line.get_color(), label=f"u1 {case.label}")
            if spatial:
                ax_u.plot(res.t, res["u2"], ":", color=line.get_color(), label=f"u2 {case.label}")
        ref = panels[name][0][1]
        ax_th.plot(ref.t, ref["theta_ref"], "k:", lw=0.8, label="theta*")
        if spatial:
            ax_th.plot(ref.t, ref["gamma_ref"], "k-.", lw=0.8, label="gamma*")
        ax_th.set_title(f"{fig_name} {name}")
        ax_th.set_ylabel("rad")
        ax_u.set_ylabel("flow u")
        ax_u.set_xlabel("t (s)")
        ax_th.legend(fontsize=6)
        ax_u.legend(fontsize=6)
        if spatial:
            axes[2, j].set_ylabel("P (bar, abs)")
            axes[2, j].set_xlabel("t (s)")
            axes[2, j].legend(fontsize=6)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(v: float) -> str:
    if isinstance(v, float) and (math.isnan(v) or math.isinf(v)):
        return str(v)
    return f"{v:.4g}"


def reproduce(figures: list[str], out_dir: str, progress: Callable[[int], None] | None = None,
              total: Callable[[int], None] | None = None) -> dict[str, str]:
    """Run every case of ``figures``; write ``<fig>.png``, ``metrics.csv`` and ``metrics.md``.

    Returns the paths written.
    """
    os.makedirs(out_dir, exist_ok=True)
    plan = {f: scenario(f) for f in figures}
    if total:
        total(sum(len(c) for c in plan.values()))
    rows = []
    written = {}
    for fig_name, cases in plan.items():
        runs = []
        for case in cases:
            res = run_case(case)
            runs.append((case, res))
            m = res.metrics()
            rows.append(dict(figure=fig_name, panel=case.panel, case=case.label, controller=case.controller,
                             plant=case.plant, status=res.status,
                             **{k: m.get(k, math.nan) for k in TABLE_METRICS}))
            if progress:
                progress(1)
        path = os.path.join(out_dir, f"{fig_name}.png")
        _plot(fig_name, runs, path)
        written[fig_name] = path
    cols = list(rows[0]) if rows else []
    with open(os.path.join(out_dir, "metrics.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    with open(os.path.join(out_dir, "metrics.md"), "w") as fh:
        fh.write("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols) + "\n")
        for r in rows:
            fh.write("| " + " | ".join(_fmt(v) if isinstance(v, float) else str(v) for v in r.values()) + " |\n")
    written["metrics.csv"] = os.path.join(out_dir, "metrics.csv")
    written["metrics.md"] = os.path.join(out_dir, "metrics.md")
    return written
