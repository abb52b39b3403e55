"""Causal rate estimation for rigs that measure angles only (an EM tracker at ~40 Hz).

The laws need theta' and gamma'. A tracker gives angles; :class:`RateEstimator`
differentiates them through a second-order low-pass filter (critically damped,
discretised with the bilinear transform), so noise at the tracker's 0.2 deg RMS
does not become a large rate noise.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["RateEstimator"]


class RateEstimator:
    """Filtered differentiation ``s w^2 / (s + w)^2`` of one or more channels.

    Parameters
    ----------
    cutoff_hz : float
        Corner frequency ``w / 2 pi`` of the double low-pass; about a fifth of the
        sample rate is a good start.
    dt : float
        Sample period (s).
    channels : int
        How many signals are differentiated side by side.
    """

    def __init__(self, cutoff_hz: float, dt: float, channels: int = 2) -> None:
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise ValueError(f"cutoff_hz: must be positive, got {cutoff_hz!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be positive, got {dt!r}")
        if cutoff_hz >= 0.5 / dt:
            raise ValueError(f"cutoff_hz: must be below the Nyquist frequency {0.5 / dt:g} Hz")
        w = 2.0 * math.pi * cutoff_hz
        # prewarped bilinear transform of the state-space filter x' = A x + B u, y = C x
        self._A = np.array([[0.0, 1.0], [-w * w, -2.0 * w]])
        self._B = np.array([0.0, w * w])
        eye = np.eye(2)
        inv = np.linalg.inv(eye - 0.5 * dt * self._A)
        self._Ad = inv @ (eye + 0.5 * dt * self._A)
        self._Bd = inv @ self._B * dt
        self.x = np.zeros((channels, 2))  # per channel: filtered value and its rate
        self._prev = np.zeros(channels)
        self._started = False

    def reset(self, values: np.ndarray) -> None:
        values = np.asarray(values, float)
        self.x[:, 0] = values
        self.x[:, 1] = 0.0
        self._prev = values.copy()
        self._started = True

    def update(self, values: np.ndarray) -> np.ndarray:
        """Feed one sample per channel; returns the rate estimates (units per second)."""
        values = np.asarray(values, float)
        if not self._started:
            self.reset(values)
            return self.x[:, 1].copy()
        u = 0.5 * (values + self._prev)  # bilinear: average of this and the previous input
        self.x = self.x @ self._Ad.T + np.outer(u, self._Bd)
        self._prev = values.copy()
        return self.x[:, 1].copy()
