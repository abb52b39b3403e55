"""``softpneu check --bode FILE.png --margins``: the linearised loop through python-control.

:func:`add_check_flags` adds the flags to the ``check`` parser; :func:`linear_extras` computes what
they ask for (:mod:`softpneu.linear`) and writes the Bode plot; ``cmd_check`` prints the result.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

__all__ = ["add_check_flags", "linear_extras", "format_margins"]


def add_check_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bode", metavar="FILE.png", default=None,
                   help="Bode plot of theta*->theta and f0->theta of the linearised loop (python-control)")
    p.add_argument("--margins", action="store_true",
                   help="gain and phase margins with the loop broken at the command (python-control)")


def linear_extras(args: argparse.Namespace, ctrl: Any, params: Any) -> dict[str, Any]:
    """``{"margins": ..., "bode": path}`` for the flags given (empty without them).

    Raises the CLI's error naming ``--bode`` for a file name that is not a ``.png`` or cannot be
    written, and ``--margins``/``--bode`` when python-control is missing.
    """
    from .errors import CliError

    out: dict[str, Any] = {}
    if not (args.bode or args.margins):
        return out
    try:
        from softpneu import linear
    except ImportError:  # pragma: no cover - the extra is part of the test install
        raise CliError("--margins" if args.margins else "--bode", "needs python-control: pip install "
                       "'softpneu[control]'") from None
    try:
        linear._control()
    except ImportError as e:
        raise CliError("--margins" if args.margins else "--bode", str(e)) from None
    where = dict(controller=ctrl.name, plant=args.plant, setpoint=(args.setpoint, args.setpoint_gamma),
                 gains=ctrl.gains, params=params)
    if args.bode:
        if not args.bode.lower().endswith(".png"):
            raise CliError("--bode", f"must name a .png file, got {args.bode!r}")
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig = linear.bode_figure(**where)
        try:
            fig.savefig(args.bode, dpi=110)
        except OSError as e:
            raise CliError("--bode", f"cannot write {args.bode}: {e.strerror or e}") from None
        finally:
            plt.close(fig)
        out["bode"] = args.bode
    if args.margins:
        out["margins"] = linear.margins(**where)
    return out


def format_margins(extra: dict[str, Any]) -> str:
    """The text lines of ``--margins`` and ``--bode`` for the report."""
    lines = []
    for ch, m in extra.get("margins", {}).items():
        gm = "inf" if math.isinf(m["gain_margin"]) else f"{m['gain_margin']:.4g} ({m['gain_margin_db']:.3g} dB)"
        lines.append(f"margins at {ch} (loop broken at the command): gain margin {gm}, phase margin "
                     f"{m['phase_margin_deg']:.4g} deg at {m['gain_crossover_hz']:.4g} Hz")
    if "bode" in extra:
        lines.append(f"Bode plot (theta*->theta, f0->theta): {extra['bode']}")
    return "\n".join(lines)
