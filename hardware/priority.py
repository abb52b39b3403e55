"""Best-effort thread priority for the parts that run on the wall clock (a rig's loop, the device emulator).

Linux nice values are per thread (``setpriority(PRIO_PROCESS, tid, ...)``), and a new thread inherits its
creator's. Raising priority needs root, ``CAP_SYS_NICE`` or an ``RLIMIT_NICE`` that allows it; without it
nothing changes and the caller is told so.
"""

from __future__ import annotations

import contextlib
import os
import threading

#: How much a real-time part lowers its thread's nice value: CFS then gives it about 9x a nice-0 thread's weight.
NICE_STEP = -10


def raise_nice(step: int = NICE_STEP, floor: int | None = None) -> str:
    """Lower the calling thread's nice value by ``-step``, not below ``floor``; best effort.

    Returns ``nice:N`` (the value now) or ``normal`` (not allowed, or already at ``floor``).
    """
    tid = threading.get_native_id()
    try:
        now = os.getpriority(os.PRIO_PROCESS, tid)
        target = now + step if floor is None else max(floor, now + step)
        if target >= now:
            return "normal"
        os.setpriority(os.PRIO_PROCESS, tid, target)
        return f"nice:{target}"
    except (AttributeError, OSError):
        return "normal"


def restore_nice(scheduling: str, step: int = NICE_STEP) -> None:
    """Undo :func:`raise_nice` (``scheduling`` is what it returned) for the calling thread."""
    if scheduling.startswith("nice:"):
        with contextlib.suppress(AttributeError, OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), int(scheduling[5:]) - step)
