"""The reward of one agent step: documented, weighted terms averaged over its control ticks.

.. math::

    r = -\\frac{1}{n} \\sum_{k} \\Big( w_e \\big[(\\theta_k - \\theta^*)^2 + (\\gamma_k - \\gamma^*)^2\\big]
        + w_u \\sum_{ch} (u_{ch,k} / u_{scale})^2
        + w_p \\sum_{ch} \\max(0, P_{ch,k} - P_{limit})^2 \\Big)

over the ``n`` ticks the step ran: tracking error in rad^2 (``gamma`` on the spatial plant only),
command effort normalised by the action's scale (the command limit, so a fully open valve costs
``w_u`` per chamber), and pressure above the limit in bar^2 (zero without a limit).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

__all__ = ["Reward"]


@dataclass(frozen=True)
class Reward:
    """Weights of the reward's terms: ``error`` (rad^-2), ``effort``, ``pressure`` (bar^-2)."""

    error: float = 1.0
    effort: float = 0.0
    pressure: float = 10.0

    @classmethod
    def from_option(cls, value: Reward | Mapping[str, Any] | None) -> Reward:
        """A :class:`Reward` from the env's ``reward`` option; ValueError naming a bad term."""
        if value is None:
            return cls()
        if isinstance(value, Reward):
            return value
        if not isinstance(value, Mapping):
            raise ValueError(f"reward: must be a mapping of term weights, got {value!r}")
        known = [f.name for f in fields(cls)]
        out = {}
        for name, w in value.items():
            if name not in known:
                raise ValueError(f"reward.{name}: unknown term (known: {', '.join(known)})")
            try:
                wf = float(w)
            except (TypeError, ValueError):
                raise ValueError(f"reward.{name}: must be a number, got {w!r}") from None
            if not math.isfinite(wf) or wf < 0:
                raise ValueError(f"reward.{name}: must be a finite weight >= 0, got {w!r}")
            out[name] = wf
        return cls(**out)

    def of(self, acc: np.ndarray) -> np.ndarray:
        """Rewards from the kernel's sums (``[..., (e^2, u^2, over^2, Pmax, ticks)]``)."""
        n = np.maximum(acc[..., 4], 1.0)
        return -(self.error * acc[..., 0] + self.effort * acc[..., 1] + self.pressure * acc[..., 2]) / n
