"""The lab's settings (:class:`LabConfig`) and the server's (:class:`ServerConfig`: the lab's plus HTTP's).

The lab (sessions, experiments, the rig kinds) is configured by a :class:`LabConfig`: no host, port or
token. :class:`ServerConfig`, given to :func:`softpneu.server.api.app.create_app`, is that config plus
the HTTP settings; every lab component takes either.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, fields
from typing import Self

__all__ = ["LabConfig", "ServerConfig", "LOOPS"]


def _hosts(text: str) -> tuple[str, ...]:
    return tuple(h.strip() for h in text.split(",") if h.strip())

#: Where a real-time session's loop runs: ``thread`` (the server's process) or ``process`` (its own).
LOOPS = ("thread", "process")


@dataclass(frozen=True, kw_only=True)
class LabConfig:
    """How the lab runs sessions: the run store, the loops, the rigs.

    Attributes
    ----------
    db : str
        The run store's SQLite file.
    loop : {"thread", "process"}
        Where a real-time sim session's loop runs (hardware rigs always use their own process).
    rt_priority : int | None
        SCHED_FIFO priority 1..99 for real-time loops (best effort); None: normal.
    rig_config : str | None
        The serial rig's TOML file (sessions with ``rig: serial``).
    max_realtime : int
        The most real-time sessions running at once (default: the number of cores). Beyond it: 409.
    max_scripted : int
        The most scripted (``realtime: false``) sessions running at once (default: the number of
        cores). Beyond it a scripted start waits in the queue.
    queue_size : int
        The most scripted sessions waiting to start (FIFO). Beyond it: 409.
    emulator_watchdog_ms : int
        The emulator rig's firmware watchdog (a Python device on a shared machine stalls now and then).
    """

    db: str = "experiments.db"
    loop: str = "thread"
    rt_priority: int | None = None
    rig_config: str | None = None
    max_realtime: int = field(default_factory=lambda: os.cpu_count() or 1)
    max_scripted: int = field(default_factory=lambda: os.cpu_count() or 1)
    queue_size: int = 1000
    emulator_watchdog_ms: int = 250

    @classmethod
    def from_env(cls, **given: object) -> Self:
        """The settings from ``given``, then the environment (``SOFTPNEU_<NAME>``, pydantic-settings'
        way: ``SOFTPNEU_LOOP=process``), then the defaults. A value ``None`` in ``given`` means unset."""
        names = {f.name for f in fields(cls)}
        values: dict[str, object] = {}
        for name, kind in _ENV.items():
            if name not in names:
                continue
            v = given.get(name)
            if v is None:
                text = os.environ.get(f"SOFTPNEU_{name.upper()}")
                if text:
                    try:
                        v = kind(text)
                    except ValueError:
                        raise ValueError(f"SOFTPNEU_{name.upper()}: not a valid {name}: {text!r}") from None
            if v is not None:
                values[name] = v
        for name, v in given.items():
            if name not in _ENV and v is not None:
                values[name] = v
        if values.get("rt_priority") == 0:
            values["rt_priority"] = None  # 0: off
        return cls(**values)  # type: ignore[arg-type]

    @property
    def lab(self) -> LabConfig:
        """The lab's part of these settings (itself for a :class:`LabConfig`)."""
        if type(self) is LabConfig:
            return self
        return LabConfig(**{f.name: getattr(self, f.name) for f in fields(LabConfig)})

    def __post_init__(self) -> None:
        if self.loop not in LOOPS:
            raise ValueError(f"loop: must be one of {', '.join(LOOPS)}, got {self.loop!r}")
        if self.rt_priority is not None and not 1 <= int(self.rt_priority) <= 99:
            raise ValueError(f"rt_priority: must be an integer 1..99, got {self.rt_priority!r}")
        if int(self.max_realtime) < 1:
            raise ValueError(f"max_realtime: must be at least 1, got {self.max_realtime!r}")
        if int(self.max_scripted) < 1:
            raise ValueError(f"max_scripted: must be at least 1, got {self.max_scripted!r}")
        if not 0 <= int(self.queue_size) <= 1_000_000:
            raise ValueError(f"queue_size: must be 0..1000000, got {self.queue_size!r}")
        if not 10 <= int(self.emulator_watchdog_ms) <= 10_000:
            raise ValueError(f"emulator_watchdog_ms: must be 10..10000, got {self.emulator_watchdog_ms!r}")


@dataclass(frozen=True, kw_only=True)
class ServerConfig(LabConfig):
    """The lab's settings (:class:`LabConfig`) plus how the HTTP server was started.

    Attributes
    ----------
    token : str | None
        When set, every mutating request and the live stream must carry it.
    host, port : str, int
        The address the server listens on (the ``Host`` header must name it, ``localhost`` or one of
        ``allowed_hosts``: DNS rebinding protection).
    allowed_hosts : tuple of str
        Further host names the server answers to (e.g. the machine's name on a lab network).
    """

    token: str | None = None
    host: str = "127.0.0.1"
    port: int = 8000
    allowed_hosts: tuple[str, ...] = ()


#: Settings the environment may give, with their parser (``SOFTPNEU_LOOP``, ``SOFTPNEU_RT_PRIORITY``...).
_ENV = {"token": str, "loop": str, "rt_priority": int, "rig_config": str, "max_realtime": int,
        "allowed_hosts": _hosts, "emulator_watchdog_ms": int, "max_scripted": int, "queue_size": int}
