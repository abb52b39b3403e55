"""The sample channels of a run: the one place their names are written.

:data:`BASE_CHANNELS` are the columns of every stored run (``samples`` table, CSV export) and of
:func:`softpneu.simulate.simulate`'s result, in this order, followed by the controller's estimates.
The server serves them at ``GET /api/meta`` and the panel reads them from there.
"""

from __future__ import annotations

__all__ = ["BASE_CHANNELS", "EXTRA_CHANNELS"]

#: Sample channels of every run (time s, angles rad, pressures absolute bar, commands), in order.
BASE_CHANNELS = ("t", "theta", "gamma", "theta_ref", "gamma_ref", "P1", "P2", "u1", "u2")
#: Further channels kept in memory, not stored: rates and the actuator input (servo position or flow).
EXTRA_CHANNELS = ("theta_dot", "gamma_dot", "act1", "act2")
