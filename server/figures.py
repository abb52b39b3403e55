"""``softpneu reproduce``: the paper's figures as PNG plus a metrics table.

Figs. 2-5 are the simulations of Section 5.1; Figs. 6-9 the experiments of Section 5.2 on the
twin of the rig (``prototype``), laid out like the paper's panels: tip angles, the control
input (the servo position, as in the paper; the regulator's pressure command on Fig. 9) and
the chamber pressures relative to atmosphere. With ``rig="emulator"`` the experiments run
through the hardware path instead (:mod:`softpneu.server.reproduce_rig`).
"""

from __future__ import annotations

import csv
import math
import os
from collections import defaultdict
from collections.abc import Callable

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from softpneu.metrics import step_metrics  # noqa: E402
from softpneu.scenarios import EXPERIMENTS, SCENARIOS, Case, run_case, scenario  # noqa: E402
from softpneu.simulate import SimResult  # noqa: E402

__all__ = ["reproduce", "FIGURES", "RIGS", "metrics_row", "write_tables", "plot_experiment"]

FIGURES = tuple(SCENARIOS)
#: Where ``reproduce`` runs the cases: the simulator, or the hardware path on the device emulator.
RIGS = ("sim", "emulator")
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


def _input(res: SimResult, ch: int) -> tuple:
    """The paper's control input: the servo position (0..1), or the regulator's pressure command."""
    if res.params.actuator == "servo":
        return res[f"act{ch}"], "servo position u (0-1)"
    if res.params.actuator == "regulator":
        return res[f"u{ch}"] - res.params.Patm, "regulator command (bar, gauge)"
    return res[f"u{ch}"], "flow u"


def plot_experiment(fig_name: str, runs: list[tuple[Case, SimResult]], path: str, title: str = "") -> None:
    """Figs. 6-9 laid out like the paper: one column per law, rows theta (and gamma), u, P - Patm.

    Fig. 9 is the paper's two panels: theta of both laws, and their control inputs (the servo
    position and the regulator's pressure on a second axis: "not directly comparable").
    """
    shown = [(c, r) for c, r in runs if c.plotted]
    if fig_name == "fig9":
        fig, (ax_th, ax_u) = plt.subplots(1, 2, figsize=(9.5, 3.4), constrained_layout=True)
        ax_p = ax_u.twinx()
        for (case, res), color in zip(shown, ("tab:blue", "tab:orange", "tab:green"), strict=False):
            ax_th.plot(res.t, res["theta"], color=color, label=case.label)
            u, unit = _input(res, 1)
            (ax_p if res.params.actuator == "regulator" else ax_u).plot(res.t, u, color=color, label=case.label)
            if res.params.actuator == "regulator":
                ax_p.set_ylabel(unit)
            else:
                ax_u.set_ylabel(unit)
        ax_th.plot(shown[0][1].t, shown[0][1]["theta_ref"], "k:", lw=0.8, label="theta*")
        ax_th.set_title(f"{fig_name} a: tip rotation theta {title}".strip())
        ax_th.set_ylabel("rad")
        ax_u.set_title(f"{fig_name} b: control input")
        for ax in (ax_th, ax_u):
            ax.set_xlabel("t (s)")
        ax_th.legend(fontsize=7)
        h1, l1 = ax_u.get_legend_handles_labels()
        h2, l2 = ax_p.get_legend_handles_labels()
        ax_u.legend(h1 + h2, l1 + l2, fontsize=7)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return
    panels: dict[str, list[tuple[Case, SimResult]]] = defaultdict(list)
    for case, res in shown:
        panels[case.panel].append((case, res))
    names = sorted(panels)
    spatial = any(c.plant == "spatial" for c, _ in shown)
    fig, axes = plt.subplots(3, len(names), figsize=(4.2 * len(names), 7.2), squeeze=False,
                             constrained_layout=True)
    letters = "abcdefghi"
    for j, name in enumerate(names):
        ax_th, ax_u, ax_p = axes[:, j]
        for (case, res), color in zip(panels[name], ("tab:blue", "tab:red", "tab:green"), strict=False):
            ax_th.plot(res.t, res["theta"], color=color, label=f"theta {case.label}")
            u1, unit = _input(res, 1)
            ax_u.plot(res.t, u1, color=color, label=f"u1 {case.label}")
            ax_p.plot(res.t, res["P1"] - res.params.Patm, color=color, label=f"P1 {case.label}")
            if spatial:
                ax_th.plot(res.t, res["gamma"], "--", color=color, label=f"gamma {case.label}")
                ax_u.plot(res.t, _input(res, 2)[0], "--", color=color, label=f"u2 {case.label}")
                ax_p.plot(res.t, res["P2"] - res.params.Patm, "--", color=color, label=f"P2 {case.label}")
            ax_u.set_ylabel(unit)
        ref = panels[name][0][1]
        ax_th.plot(ref.t, ref["theta_ref"], "k:", lw=0.8, label="theta*")
        if spatial:
            ax_th.plot(ref.t, ref["gamma_ref"], "k-.", lw=0.8, label="gamma*")
        law = name.split(": ", 1)[-1]
        rows = len(names)
        ax_th.set_title(f"{fig_name} {letters[j]}: {law} {title}".strip())
        ax_u.set_title(f"{letters[rows + j]}: control input")
        ax_p.set_title(f"{letters[2 * rows + j]}: pressure relative to atmosphere")
        ax_th.set_ylabel("rad")
        ax_p.set_ylabel("P - Patm (bar)")
        ax_p.set_xlabel("t (s)")
        for ax in (ax_th, ax_u, ax_p):
            ax.legend(fontsize=6)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def metrics_row(fig_name: str, case: Case, res: SimResult, rig: str = "sim") -> dict:
    """One row of ``metrics.csv``: the figure, the case, the law and its step metrics."""
    m = step_metrics(res, band=case.band)
    servo = math.nan
    if res.params.actuator == "servo":  # the paper's control input: total travel of the servo(s), full range = 1
        act = np.stack([res["act1"], res["act2"]], axis=1)
        servo = float(np.nansum(np.abs(np.diff(act, axis=0))))
    return dict(figure=fig_name, panel=case.panel, case=case.label, controller=case.controller,
                plant=case.plant, status=res.status, **{k: m.get(k, math.nan) for k in TABLE_METRICS},
                servo_travel=servo, rig=rig, band=case.band)


def write_tables(rows: list[dict], out_dir: str) -> dict[str, str]:
    """``metrics.csv`` and ``metrics.md`` in ``out_dir``; returns their paths."""
    cols = list(rows[0]) if rows else []
    with open(os.path.join(out_dir, "metrics.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    with open(os.path.join(out_dir, "metrics.md"), "w") as fh:
        fh.write("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols) + "\n")
        for r in rows:
            fh.write("| " + " | ".join(_fmt(v) if isinstance(v, float) else str(v) for v in r.values()) + " |\n")
    return {"metrics.csv": os.path.join(out_dir, "metrics.csv"), "metrics.md": os.path.join(out_dir, "metrics.md")}


def _fmt(v: float) -> str:
    if isinstance(v, float) and (math.isnan(v) or math.isinf(v)):
        return str(v)
    return f"{v:.4g}"


def reproduce(figures: list[str], out_dir: str, progress: Callable[[int], None] | None = None,
              total: Callable[[int], None] | None = None, rig: str = "sim", store_path: str | None = None,
              ) -> dict[str, str]:
    """Run every case of ``figures``; write ``<fig>.png``, ``metrics.csv`` and ``metrics.md``.

    ``rig="emulator"`` runs the experiments (Figs. 6-9) through the hardware path in real time,
    each stored as a run in the store at ``store_path`` (:mod:`softpneu.server.reproduce_rig`).
    Returns the paths written.
    """
    if rig not in RIGS:
        raise ValueError(f"rig: must be one of {', '.join(RIGS)}, got {rig!r}")
    unknown = [f for f in figures if f not in SCENARIOS]
    if unknown:
        raise ValueError(f"figures: unknown figure {unknown[0]!r} (known: {', '.join(FIGURES)})")
    if rig == "emulator":
        off = [f for f in figures if f not in EXPERIMENTS]
        if off:
            raise ValueError(f"figures: {off[0]} is a simulation of Section 5.1; the emulator runs "
                             f"the experiments ({', '.join(EXPERIMENTS)})")
    os.makedirs(out_dir, exist_ok=True)
    plan = {f: scenario(f) for f in figures}
    if total:
        total(sum(len(c) for c in plan.values()))
    rows = []
    written = {}
    runner = None
    if rig == "emulator":
        from .reproduce_rig import EmulatorRunner

        runner = EmulatorRunner(store_path)
    try:
        for fig_name, cases in plan.items():
            runs = []
            for case in cases:
                res = runner.run(fig_name, case) if runner is not None else run_case(case)
                runs.append((case, res))
                rows.append(metrics_row(fig_name, case, res, res.meta.get("rig", rig)))
                if progress:
                    progress(1)
            path = os.path.join(out_dir, f"{fig_name}.png")
            if fig_name in EXPERIMENTS:
                plot_experiment(fig_name, runs, path, "(emulator)" if runner is not None else "")
            else:
                _plot(fig_name, runs, path)
            written[fig_name] = path
    finally:
        if runner is not None:
            runner.close()
    written.update(write_tables(rows, out_dir))
    return written
