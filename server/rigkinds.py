"""Rig kinds: what a session can run on, declared in one table.

A :class:`RigKind` says how to make the rig for a session, how to check a request against it
(before admission: nothing is started), how to prepare it (after admission: may start a device
emulator; its result goes into the spec's ``rig_options``), its default rate and preset, and
how its loop runs. The table (:class:`RigKinds`) is filled explicitly
(:func:`softpneu.server.rigs.default_rig_kinds`); this module imports nothing from the sessions.

A kind's functions are module-level functions: a loop process receives the kind pickled, by
reference, and imports their module itself.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

from softpneu.hardware.rig import Rig
from softpneu.params import Params

from .errors import FieldError

__all__ = ["RigKind", "RigKinds", "SessionSpecLike"]


class SessionSpecLike(Protocol):
    """What a kind's functions read of a session's spec (:class:`softpneu.server.spec.SessionSpec` is one;
    a Protocol, so that the table imports nothing of the sessions, not even for its annotations)."""

    rig: str
    plant: str
    rate: float
    params: Params
    rig_options: dict[str, Any]

    @property
    def spatial(self) -> bool: ...


@dataclass(frozen=True)
class RigKind:
    """One kind of rig.

    Attributes
    ----------
    name : str
        The request's ``rig`` value.
    make : callable
        ``make(spec) -> Rig``: the (closed) rig of a session, called where the loop runs.
    defaults : callable
        ``defaults() -> (rate Hz, preset name)`` for requests that give neither.
    check : callable or None
        ``check(spec)``: refuse (FieldError) a request this rig cannot serve safely. Starts nothing.
    prepare : callable or None
        ``prepare(spec) -> dict``: after admission, make the rig reachable (e.g. start the emulator);
        returns the ``rig_options`` the loop needs. Raises FieldError when it cannot.
    release : callable or None
        ``release(spec)``: undo ``prepare`` for a session that will not run (a refused start).
    own_process : bool
        Its real-time loop always runs in its own process (hardware: a stalled server thread must
        never stall the valves' commands).
    realtime_only : bool
        Refuse ``realtime: false`` (a real rig cannot run faster than time).
    virtual_time : bool
        The rig is a simulation: the session runs on virtual time and never skips a tick.
    """

    name: str
    make: Callable[[SessionSpecLike], Rig]
    defaults: Callable[[], tuple[float, str]]
    check: Callable[[SessionSpecLike], None] | None = None
    prepare: Callable[[SessionSpecLike], dict[str, Any]] | None = None
    release: Callable[[SessionSpecLike], None] | None = None
    own_process: bool = False
    realtime_only: bool = False
    virtual_time: bool = False
    description: str = ""


class RigKinds:
    """The table of rig kinds a server offers (registration is explicit: :meth:`register`)."""

    def __init__(self, kinds: list[RigKind] | None = None) -> None:
        self._kinds: dict[str, RigKind] = {}
        for kind in kinds or []:
            self.register(kind)

    def register(self, kind: RigKind) -> RigKind:
        """Add (or replace) a kind; returns it."""
        self._kinds[kind.name] = kind
        return kind

    def unregister(self, name: str) -> None:
        self._kinds.pop(name, None)

    def get(self, name: str, loc: tuple = ("body", "rig")) -> RigKind:
        """The kind called ``name``; FieldError at ``loc`` naming the known ones if there is none."""
        kind = self._kinds.get(name)
        if kind is None:
            raise FieldError(loc, f"unknown rig {name!r} (known: {', '.join(self._kinds)})")
        return kind

    def __contains__(self, name: object) -> bool:
        return name in self._kinds

    def __iter__(self) -> Iterator[str]:
        return iter(self._kinds)

    def names(self) -> list[str]:
        return list(self._kinds)
