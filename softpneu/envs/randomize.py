"""Domain randomisation at ``reset``: parameter ranges in the sweeps' uncertainty syntax.

``PARAM=FRACTION`` (``softpneu sweep --uncertainty k=0.2``) or a mapping ``{"k": 0.2}``: the
parameter is drawn uniformly in ``nominal * (1 +- FRACTION)`` at every reset, from the reset's
seed (the environment's ``np_random``), as the sweeps' Monte Carlo method draws it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import fields
from typing import Any

import numpy as np

from ..params import Params

__all__ = ["parse_uncertainty", "draw"]


def _numeric_params() -> set[str]:
    return {f.name for f in fields(Params) if str(f.type) == "float"}


def parse_uncertainty(spec: Mapping[str, Any] | Iterable[str] | str | None, base: Params,
                      option: str = "randomize") -> dict[str, tuple[float, float]]:
    """``{param: (lo, hi)}`` from ``{param: fraction}`` or ``["param=fraction", ...]``.

    Parameters
    ----------
    spec : mapping, iterable of str, str or None
        The ranges; a single string may hold several ``PARAM=FRACTION`` separated by commas.
    base : Params
        The nominal model.
    option : str
        The option's name, for the error messages.

    Returns
    -------
    dict
        The range of each parameter. :class:`ValueError` naming ``option`` and the parameter for an
        unknown or non-numeric parameter, a fraction outside (0, 1) or NaN, or an empty range.
    """
    if spec is None:
        return {}
    if isinstance(spec, str):
        spec = [s for s in spec.split(",") if s.strip()]
    pairs: dict[str, Any] = {}
    if isinstance(spec, Mapping):
        pairs = dict(spec)
    else:
        for item in spec:
            if not isinstance(item, str):
                raise ValueError(f"{option}: expected PARAM=FRACTION strings, got {item!r}")
            name, sep, value = item.partition("=")
            if not sep or not name.strip() or not value.strip():
                raise ValueError(f"{option}: expected PARAM=FRACTION, got {item!r}")
            pairs[name.strip()] = value.strip()
    numeric = _numeric_params()
    out: dict[str, tuple[float, float]] = {}
    for name, frac in pairs.items():
        if name not in numeric:
            raise ValueError(f"{option}.{name}: must name a numeric model parameter (k, D0, V0, delta_e, ...)")
        try:
            x = float(frac)
        except (TypeError, ValueError):
            raise ValueError(f"{option}.{name}: the fraction must be a number, got {frac!r}") from None
        if math.isnan(x) or not 0 < x < 1:
            raise ValueError(f"{option}.{name}: must be a fraction in (0, 1), e.g. 0.2 for +-20 %, got {frac!r}")
        nominal = float(getattr(base, name))
        if nominal == 0 or not math.isfinite(nominal):
            raise ValueError(f"{option}.{name}: the nominal {name} is {nominal:g}: the range is empty")
        lo, hi = sorted((nominal * (1 - x), nominal * (1 + x)))
        for v in (lo, hi):  # the ends must be valid models themselves
            try:
                base.replace(**{name: v})
            except ValueError as e:
                raise ValueError(f"{option}.{name}: the range [{lo:g}, {hi:g}] leaves the valid models ({e})") from None
        out[name] = (lo, hi)
    return out


def draw(ranges: Mapping[str, tuple[float, float]], base: Params, rng: np.random.Generator) -> tuple[Params, dict]:
    """One model with every ranged parameter uniform in its range; also the drawn values.

    Parameters
    ----------
    ranges : mapping
        ``{param: (lo, hi)}``, as :func:`parse_uncertainty` returns.
    base : Params
        The nominal model; the parameters without a range keep its values.
    rng : numpy.random.Generator
        The source of the draws (the environment's ``np_random``).

    Returns
    -------
    tuple
        ``(params, values)``: the drawn model (``base`` itself when ``ranges`` is empty) and
        ``{param: value}`` drawn.
    """
    values = {name: float(rng.uniform(lo, hi)) for name, (lo, hi) in ranges.items()}
    return (base.replace(**values) if values else base), values
