"""The gains the paper's laws share: (12)'s k_p and k_m, the observers' rates of (17) and (22)."""

from __future__ import annotations

from ..laws import Gain

__all__ = ["g", "KP", "KM", "ALPHA", "ALPHA_P"]


def g(name: str, default: float, doc: str, hi: float = 1e4, lo: float = 0.0, lo_open: bool = True) -> Gain:
    """A paper gain: bounds ``(lo, hi]`` unless ``lo_open`` is False.

    Parameters
    ----------
    name : str
        Its name.
    default : float
        The paper's value.
    doc : str
        What it does.
    hi, lo : float
        Bounds.
    lo_open : bool
        ``lo`` itself excluded.

    Returns
    -------
    Gain
    """
    return Gain(name, default, lo=lo, hi=hi, doc=doc, lo_open=lo_open)


KP = g("kp", 0.5, "proportional gain shaping the closed-loop potential energy (12)", hi=100)
KM = g("km", 2.5, "scales the closed-loop inertia M_d = k_m M; acts as a derivative gain", hi=1e3)
ALPHA = g("alpha", 4.0, "rate of the disturbance observer (17)")
ALPHA_P = g("alpha_p", 2.5, "rate of the exhaust-outflow observer (22), alpha'")
