"""PNG plots of a sweep: a heat map of a metric over two axes, and the distribution of a metric per controller."""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402
from matplotlib.ticker import NullFormatter  # noqa: E402

from .sweeps import point_table  # noqa: E402

__all__ = ["heatmap_png", "distribution_png", "axis_names", "check_axes", "PlotError"]


class PlotError(ValueError):
    """A plot that cannot be drawn from these points; ``.field`` is the query field (x, y, metric)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


def axis_names(sweep: Mapping[str, Any]) -> list[str]:
    return [a["name"] for a in (sweep.get("design") or {}).get("axes", [])]


def _log_axis(sweep: Mapping[str, Any], name: str) -> bool:
    return any(a["name"] == name and a.get("log") for a in (sweep.get("design") or {}).get("axes", []))


def _check_metric(points: Sequence[Mapping[str, Any]], metric: str) -> None:
    have = {k for p in points for k in p["metrics"]}
    if have and metric not in have:
        raise PlotError("metric", f"the sweep has no metric {metric!r} (kept: {', '.join(sorted(have))})")


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def _norm(values: np.ndarray) -> Any:
    ok = values[np.isfinite(values)]
    if ok.size and ok.min() > 0 and ok.max() / ok.min() > 100:
        return LogNorm(vmin=ok.min(), vmax=ok.max())
    if ok.size:
        return matplotlib.colors.Normalize(vmin=ok.min(), vmax=ok.max() if ok.max() > ok.min() else ok.min() + 1)
    return None


def check_axes(sweep: Mapping[str, Any], x: str, y: str) -> None:
    """:class:`PlotError` unless ``x`` and ``y`` are two numeric axes of the sweep (its row alone: no points read)."""
    names = axis_names(sweep)
    for key, name in (("x", x), ("y", y)):
        if name not in names or name == "controller":
            raise PlotError(key, f"{name!r} is not a numeric axis of sweep {sweep['id']} "
                                 f"(axes: {', '.join(n for n in names if n != 'controller')})")
    if x == y:
        raise PlotError("y", "must differ from x")


def heatmap_png(sweep: Mapping[str, Any], points: Sequence[Mapping[str, Any]], x: str, y: str, metric: str) -> bytes:
    """``metric`` over axes ``x`` and ``y``: one panel per controller; other axes averaged.

    A grid is drawn as cells (grey: failed or undefined), sampled designs as coloured points.
    Infinite values (a settling time never reached) are drawn at the top of the scale.
    """
    check_axes(sweep, x, y)
    names = axis_names(sweep)
    _check_metric(points, metric)
    tab = point_table(points, metric)
    vals = tab[metric].copy()
    finite = vals[np.isfinite(vals)]
    if finite.size:
        vals[np.isposinf(vals)] = finite.max()
    ctrls = list(dict.fromkeys(tab["controller"].tolist()))
    others = [n for n in names if n not in (x, y, "controller")]
    grid = (sweep.get("design") or {}).get("method") == "grid"
    norm = _norm(vals)
    fig, axes = plt.subplots(1, len(ctrls), figsize=(4.6 * len(ctrls) + 0.8, 4.0), squeeze=False,
                             constrained_layout=True)
    im = None
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.8")
    for ax, c in zip(axes[0], ctrls, strict=True):
        sel = tab["controller"] == c
        xs, ys, zs = tab[x][sel].astype(float), tab[y][sel].astype(float), vals[sel]
        if grid:
            ux, uy = np.unique(xs), np.unique(ys)
            z = np.full((uy.size, ux.size), np.nan)
            for i, yv in enumerate(uy):
                for j, xv in enumerate(ux):
                    cell = zs[(xs == xv) & (ys == yv)]
                    cell = cell[np.isfinite(cell)]
                    if cell.size:
                        z[i, j] = cell.mean()
            im = ax.pcolormesh(_edges(ux, _log_axis(sweep, x)), _edges(uy, _log_axis(sweep, y)),
                               np.ma.masked_invalid(z), cmap=cmap, norm=norm, shading="flat")
        else:
            bad = ~np.isfinite(zs)
            ax.scatter(xs[bad], ys[bad], c="0.7", marker="x", s=14)
            im = ax.scatter(xs[~bad], ys[~bad], c=zs[~bad], cmap=cmap, norm=norm, s=18)
        if _log_axis(sweep, x):
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())  # the minor labels of a short decade overlap
        if _log_axis(sweep, y):
            ax.set_yscale("log")
            ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        ax.set_title(f"{c}" + (f" (mean over {', '.join(others)})" if others else ""), fontsize=9)
    if im is not None:
        fig.colorbar(im, ax=axes[0].tolist(), label=metric)
    fig.suptitle(f"sweep {sweep['id']}: {metric}", fontsize=10)
    return _png(fig)


def _edges(u: np.ndarray, log: bool) -> np.ndarray:
    if u.size == 1:
        return np.array([u[0] * 0.9, u[0] * 1.1]) if log else np.array([u[0] - 0.5, u[0] + 0.5])
    v = np.log(u) if log else u
    mid = (v[1:] + v[:-1]) / 2
    e = np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
    return np.exp(e) if log else e


def distribution_png(sweep: Mapping[str, Any], points: Sequence[Mapping[str, Any]], metric: str) -> bytes:
    """Histogram and box plot of ``metric`` per controller (failed and undefined points counted, not drawn)."""
    _check_metric(points, metric)
    tab = point_table(points, metric)
    ctrls = list(dict.fromkeys(tab["controller"].tolist()))
    fig, (ax_h, ax_b) = plt.subplots(1, 2, figsize=(9.5, 3.8), constrained_layout=True)
    data = []
    for c in ctrls:
        v = tab[metric][tab["controller"] == c]
        ok = v[np.isfinite(v)]
        data.append(ok)
        n_bad = int(v.size - ok.size)
        if ok.size:
            ax_h.hist(ok, bins=min(40, max(5, int(math.sqrt(ok.size)))), histtype="step", linewidth=1.5,
                      label=f"{c} (n={ok.size}" + (f", {n_bad} failed/undefined)" if n_bad else ")"))
    ax_h.set_xlabel(metric)
    ax_h.set_ylabel("points")
    if any(d.size for d in data):  # no finite value yet (a sweep just started): no histogram, no legend
        ax_h.legend(fontsize=8)
    ax_b.boxplot([d if d.size else [np.nan] for d in data], tick_labels=ctrls, showfliers=True)
    ax_b.set_ylabel(metric)
    fig.suptitle(f"sweep {sweep['id']}: distribution of {metric}", fontsize=10)
    return _png(fig)
