"""The rig interface: what a live session needs from a simulated or a real manipulator.

A session drives one rig through its life cycle::

    rig.open()            # connect (serial port, tracker) or build the simulated plant
    rig.arm()             # allow commands to reach the valves
    y = rig.read()        # measurement vector t, theta, gamma, theta', gamma', P1, P2, P3
    rig.write(u, dt)      # apply the command u until the next tick, dt seconds away
    rig.hold(dt, n)       # the loop missed n ticks: time passed with the last command held
    rig.disarm()          # close the valves
    rig.close()           # release the hardware

``read`` and ``write`` are exactly the ``io`` of :class:`softpneu.simulate.ClosedLoop`, so the
same controller objects run offline, on the simulated rig and on hardware. A rig that detects
a fault of its own (lost connection, firmware fault flags, watchdog) raises :class:`RigError`;
the session then ends as ``aborted``. Any other exception ends it as ``failed``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

__all__ = ["Rig", "RigError", "RIG_STATES"]

#: Life-cycle states reported by :meth:`Rig.describe`.
RIG_STATES = ("new", "open", "armed", "disarmed", "closed")


class RigError(RuntimeError):
    """A fault reported by the rig itself (the session ends as ``aborted``)."""


class Rig(ABC):
    """Base class of every rig. Subclasses implement the ``_do_*`` hooks and ``read``/``write``.

    The base class keeps the life-cycle state and refuses out-of-order calls with
    :class:`RigError` (a command before ``arm``, a read before ``open``).
    """

    #: Short name used in the run store (``runs.rig``) and by the API (``"rig": "sim"``).
    kind: str = "rig"

    def __init__(self) -> None:
        self.state = "new"

    # -- life cycle ----------------------------------------------------------------------
    def open(self) -> None:
        if self.state != "new":
            raise RigError(f"open: rig is {self.state}, not new")
        self._do_open()
        self.state = "open"

    def arm(self) -> None:
        if self.state not in ("open", "disarmed"):
            raise RigError(f"arm: rig is {self.state}")
        self._do_arm()
        self.state = "armed"

    def disarm(self) -> None:
        """Close the valves. Safe to call in any state after ``open`` (idempotent)."""
        if self.state in ("armed", "open"):
            self._do_disarm()
            self.state = "disarmed"

    def close(self) -> None:
        """Disarm if needed and release the rig (idempotent)."""
        if self.state == "closed":
            return
        try:
            self.disarm()
        finally:
            if self.state != "new":
                self._do_close()
            self.state = "closed"

    def _check_readable(self) -> None:
        if self.state not in ("open", "armed", "disarmed"):
            raise RigError(f"read: rig is {self.state}")

    def _check_armed(self) -> None:
        if self.state != "armed":
            raise RigError(f"write: rig is {self.state}, not armed")

    # -- hooks -----------------------------------------------------------------------------
    def _do_open(self) -> None:  # noqa: B027 - optional hook
        pass

    def _do_arm(self) -> None:  # noqa: B027 - optional hook
        pass

    def _do_disarm(self) -> None:  # noqa: B027 - optional hook
        pass

    def _do_close(self) -> None:  # noqa: B027 - optional hook
        pass

    # -- the closed loop's io ------------------------------------------------------------------
    @abstractmethod
    def read(self) -> np.ndarray:
        """The newest measurement (``softpneu.layout`` order, pressures absolute)."""

    @abstractmethod
    def write(self, u: np.ndarray, dt: float) -> None:
        """Apply chamber command ``u`` (flows, or pressures for the regulator) for ``dt`` seconds."""

    def hold(self, dt: float, n: int) -> None:  # noqa: B027 - real rigs need nothing
        """``n`` ticks of ``dt`` were skipped (loop overrun): time passed with the last command.

        A real rig needs nothing (physical time passed by itself); a simulated rig on
        virtual time integrates that interval so that its clock keeps matching the wall clock.
        """

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """What the rig is, as plain JSON-able data (stored with the run)."""
