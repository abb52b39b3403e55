"""Law (16) against an LQR with integral action from a file, 3 trials each on the twin, stored as one experiment.

Designs the LQR (design.py, python-control), then runs ``softpneu experiment`` with
``--law-file lqi.py --controller lqi,idapbc --trials 3 --preset prototype`` (the digital twin
of the prototype: servo needle valve, orifice exhaust) on the sim rig, or ``--rig emulator``
(the device emulator over a pty, in real time). Prints the table of README.md and writes the plot.
Run: ``python examples/04_own_law/run.py [--rig emulator] [--db PATH] [--plot PATH]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from design import lqi_gains  # noqa: E402

from softpneu.cli import main  # noqa: E402
from softpneu.server.store import Store  # noqa: E402

PLAN = {"duration": 6.0, "steps": [{"at": 0, "setpoint": {"theta": 0.15}}]}
COLUMNS = ("theta_settling_time", "theta_overshoot", "theta_steady_state_error", "theta_iae", "u_variation")


def run(rig: str = "sim", db: str | None = None, plot: str | None = None, trials: int = 3) -> dict:
    """The experiment's JSON (``softpneu experiment --json``); its runs are in ``db``."""
    tmp = Path(tempfile.mkdtemp(prefix="own-law-"))
    db = db or str(tmp / "experiments.db")
    plan = tmp / "plan.json"
    plan.write_text(json.dumps(PLAN))
    gains = [f"lqi:{k}={v!r}" for k, v in lqi_gains().items()]
    argv = ["experiment", str(plan), "--law-file", str(HERE / "lqi.py"), "--controller", "lqi,idapbc",
            "--trials", str(trials), "--preset", "prototype", "--rig", rig, "--db", db, "--json", "--quiet"]
    for g in gains:
        argv += ["--gain", g]
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(argv)
    if code != 0:
        raise SystemExit(code)
    out = json.loads(buf.getvalue())
    if plot:
        _plot(out, db, plot)
    return out


def _plot(out: dict, db: str, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    store = Store.open_direct(db)
    fig, ax = plt.subplots(figsize=(7, 3.4))
    colors = {"lqi": "tab:blue", "idapbc": "tab:orange"}
    shown = 0
    for r in out["runs"]:
        run = store.get_run(r["id"])
        if run["controller"] not in colors:  # on a hardware rig: the venting rests between trials (openloop)
            continue
        shown += 1
        t, th = store.samples(r["id"], ["t", "theta"]).T
        ax.plot(t, th, color=colors[run["controller"]], lw=1, label=f"{run['controller']}")
    ax.axhline(PLAN["steps"][0]["setpoint"]["theta"], color="k", lw=0.6, ls=":")
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles, strict=True))
    ax.legend(uniq.values(), ["LQR + integral (lqi.py)" if k == "lqi" else "IDA-PBC (16)" for k in uniq])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("theta (rad)")
    ax.set_title(f"the twin (prototype), {shown // 2} trials each")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def table(out: dict) -> str:
    lines = ["| law | trials | " + " | ".join(c.removeprefix("theta_") for c in COLUMNS) + " |",
             "|---|---|" + "---|" * len(COLUMNS)]
    for g in out["per_controller"]:
        cells = []
        for c in COLUMNS:
            st = g["metrics"].get(c) or {}
            mean, sd = st.get("mean"), st.get("sd")
            cells.append("-" if mean is None else f"{mean:.4g}" + ("" if sd is None else f" ± {sd:.2g}"))
        lines.append(f"| {g['controller']} | {g['trials']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", default="sim")
    ap.add_argument("--db", default=None)
    ap.add_argument("--plot", default=str(HERE / "own_law.png"))
    a = ap.parse_args()
    result = run(a.rig, a.db, a.plot)
    print(table(result))
