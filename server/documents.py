"""A run as a stream of documents: ``start``, ``rows``, ``event`` and ``stop`` (bluesky's model).

A session's loop emits them in order; everything that consumes a run (the store, the live
stream, the 3D view, the end-of-run metrics) subscribes to them (:class:`softpneu.server.session.Session`).
The thread loop hands them over as objects; the process loop sends the same documents as frames
(:func:`encode` / :class:`FrameReader`) through a pipe. One protocol for both.
"""

from __future__ import annotations

import json
import struct
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = ["Start", "Rows", "Event", "Stop", "Document", "encode", "FrameReader"]


@dataclass
class Start:
    """The loop is about to run its first tick."""

    t0_wall: float  # time.time() at tick 0
    rig_info: dict[str, Any] | None
    scheduling: str = "normal"


@dataclass
class Rows:
    """A block of sample rows in tick order, with each tick's lateness behind the wall clock (s; NaN
    where not measured: scripted runs, or the ticks of a virtual-time chunk after its first)."""

    rows: np.ndarray
    late: np.ndarray


@dataclass
class Event:
    """Something that happened at run time ``t`` (s): setpoint, stop, overrun, fault, rig..."""

    t: float | None
    kind: str
    data: Any = None


@dataclass
class Stop:
    """The loop has ended: its status and counters."""

    status: str
    error: str | None
    ticks: int
    skipped: int
    overruns: int


Document = Start | Rows | Event | Stop

_HDR = struct.Struct("<cI")
_TAGS = {Start: b"S", Rows: b"R", Event: b"E", Stop: b"D"}
_TYPES = {tag: cls for cls, tag in _TAGS.items()}


def encode(doc: Document) -> bytes:
    """One frame: a tag byte, the payload length (u32) and the payload (JSON, or float64 rows)."""
    if isinstance(doc, Rows):
        payload = np.column_stack([doc.rows, doc.late]).astype(np.float64).tobytes()
    else:
        payload = json.dumps(asdict(doc)).encode()
    return _HDR.pack(_TAGS[type(doc)], len(payload)) + payload


class FrameReader:
    """Reassembles documents from a byte stream (pipe reads may split frames)."""

    def __init__(self, ncol: int) -> None:
        self.ncol = ncol
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[Document]:
        self._buf += data
        out: list[Document] = []
        pos = 0
        while len(self._buf) - pos >= _HDR.size:
            tag, n = _HDR.unpack_from(self._buf, pos)
            if len(self._buf) - pos - _HDR.size < n:
                break
            start = pos + _HDR.size
            payload = bytes(self._buf[start:start + n])
            pos = start + n
            cls = _TYPES[tag]
            if cls is Rows:
                a = np.frombuffer(payload, dtype=np.float64).reshape(-1, self.ncol + 1)
                out.append(Rows(a[:, :self.ncol].copy(), a[:, self.ncol].copy()))
            else:
                out.append(cls(**json.loads(payload)))
        del self._buf[:pos]
        return out
