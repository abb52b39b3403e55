"""The process loop's transport: a session's loop in its own Python process, documents over a pipe.

The server starts ``python -c`` with two pipes; the loop's settings (the spec, pickled, with the
server's ``sys.path`` so that a rig kind's module imports as in the server) come on its stdin.
The child runs :func:`softpneu.server.loop.run_session` with :class:`ChildEmitter` (documents framed by
:func:`softpneu.server.documents.encode`, sent at least every :data:`PUBLISH_INTERVAL` through a
non-blocking pipe) and :class:`ChildControl` (stop and setpoint commands on the other pipe, which
the loop waits on until each deadline). End of file on the command pipe, or a failed write, means
the server has gone: the loop stops and disarms the rig by itself.
"""

from __future__ import annotations

import os
import pickle
import select
import struct
import subprocess
import sys
import time
from typing import Any

import softpneu

from .documents import Document, Rows, encode
from .loop import run_session
from .spec import SessionSpec

__all__ = ["spawn", "send_command", "ChildControl", "ChildEmitter", "PUBLISH_INTERVAL", "CMD_STOP", "CMD_SETPOINT",
           "CMD_PAUSE", "CMD_RESUME"]

#: The loop's process sends its newest documents at least this often (s).
PUBLISH_INTERVAL = 0.002
_HDR = struct.Struct("<cI")
CMD_STOP, CMD_SETPOINT, CMD_PAUSE, CMD_RESUME = b"X", b"P", b"H", b"R"

#: The directory that holds the ``softpneu`` package (a checkout, or site-packages): a child's path starts there.
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(softpneu.__file__)))


def child_env() -> dict[str, str]:
    """The environment of a child Python process of the server: :data:`ROOT` first on its path."""
    return dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")])))


def command(kind: bytes, payload: bytes = b"") -> bytes:
    return _HDR.pack(kind, len(payload)) + payload


def send_command(fd: int | None, kind: bytes, payload: bytes = b"") -> None:
    """A command to a loop process; nothing if it has gone (its end comes through the data pipe)."""
    if fd is None:
        return
    try:
        os.write(fd, command(kind, payload))
    except OSError:
        pass


def spawn(spec: SessionSpec, rt_priority: int | None) -> tuple[subprocess.Popen, int, int]:
    """Start a loop process for ``spec``; returns ``(process, data fd to read, command fd to write)``."""
    try:
        settings = pickle.dumps((spec, rt_priority))
    except (pickle.PicklingError, AttributeError, TypeError) as exc:
        raise RuntimeError(f"the {spec.rig!r} rig kind cannot be sent to a loop process: its functions must be "
                           f"module-level functions ({exc})") from None
    data_r, data_w = os.pipe()
    cmd_r, cmd_w = os.pipe()
    code = f"from softpneu.server.loopproc import child_main as m; m({data_w}, {cmd_r})"
    proc = subprocess.Popen([sys.executable, "-c", code], pass_fds=(data_w, cmd_r), env=child_env(),
                            stdin=subprocess.PIPE, close_fds=True)
    os.close(data_w)
    os.close(cmd_r)
    assert proc.stdin is not None
    with proc.stdin:  # the loop's settings, then end of file
        proc.stdin.write(pickle.dumps((list(sys.path), settings)))
    return proc, data_r, cmd_w


class ChildControl:
    """The loop's commands in its process: read from the command pipe, never blocking the loop."""

    def __init__(self, cmd_fd: int) -> None:
        self.fd = cmd_fd
        os.set_blocking(cmd_fd, False)
        self._buf = bytearray()
        self.stop: str | None = None
        self.setpoint: tuple[float, float] | None = None
        self.commands: list[str] = []
        self.gone = False

    def read(self) -> None:
        while True:
            try:
                data = os.read(self.fd, 65536)
            except BlockingIOError:
                return
            except OSError:
                data = b""
            if not data:
                self.server_gone()
                return
            self._buf += data
            while len(self._buf) >= _HDR.size:
                kind, n = _HDR.unpack_from(self._buf, 0)
                if len(self._buf) < _HDR.size + n:
                    break
                payload = bytes(self._buf[_HDR.size:_HDR.size + n])
                del self._buf[:_HDR.size + n]
                if kind == CMD_STOP:
                    self.stop = self.stop or payload.decode(errors="replace")
                elif kind == CMD_SETPOINT:
                    self.setpoint = struct.unpack("<dd", payload)
                elif kind in (CMD_PAUSE, CMD_RESUME):
                    self.commands.append("pause" if kind == CMD_PAUSE else "resume")

    def server_gone(self) -> None:
        self.gone = True
        self.stop = self.stop or "the server went away"

    def stop_reason(self) -> str | None:
        return self.stop

    def take_setpoint(self) -> tuple[float, float] | None:
        sp, self.setpoint = self.setpoint, None
        return sp

    def take_commands(self) -> list[str]:
        out, self.commands = self.commands, []
        return out

    def wait(self, timeout: float) -> bool:
        ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout))
        if ready:
            self.read()
            return True
        return False


class ChildEmitter:
    """Documents out of the loop's process: framed, buffered, written without blocking the loop.

    Rows are gathered and sent every PUBLISH_INTERVAL (what the pipe cannot take now waits for the
    next try); every other document flushes what is pending."""

    def __init__(self, out_fd: int, control: ChildControl) -> None:
        self.fd = out_fd
        self.control = control
        os.set_blocking(out_fd, False)
        self.pending = bytearray()
        self.rows: list[Rows] = []
        self.last = time.perf_counter()

    def __call__(self, doc: Document) -> None:
        if isinstance(doc, Rows):
            self.rows.append(doc)
            if time.perf_counter() - self.last >= PUBLISH_INTERVAL:
                self.publish()
            return
        self._pack()
        self.pending += encode(doc)
        self.publish()

    def _pack(self) -> None:
        if self.rows:
            import numpy as np

            rows = self.rows[0] if len(self.rows) == 1 else Rows(np.vstack([r.rows for r in self.rows]),
                                                                 np.concatenate([r.late for r in self.rows]))
            self.pending += encode(rows)
            self.rows = []

    def publish(self) -> None:
        self._pack()
        self.last = time.perf_counter()
        if self.pending and not self.control.gone:
            try:
                n = os.write(self.fd, self.pending)
                del self.pending[:n]
            except BlockingIOError:
                pass
            except OSError:  # broken pipe: the server has gone
                self.control.server_gone()
        self.control.read()  # also when the loop is too late to wait

    def finish(self) -> None:
        """Everything left, blocking (the loop has ended)."""
        self._pack()
        if self.control.gone:
            return
        try:
            os.set_blocking(self.fd, True)
            view = memoryview(self.pending)
            while view:
                n = os.write(self.fd, view)
                view = view[n:]
        except OSError:
            pass


def child_main(out_fd: int, cmd_fd: int) -> None:
    """``python -c`` entry of a loop process: its settings come pickled on stdin, then it runs."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl+C reaches the whole process group: the server stops us
    blob = sys.stdin.buffer.read()
    if not blob:
        return  # the server went away before we started
    path, settings = pickle.loads(blob)
    sys.path[:] = list(dict.fromkeys([*path, *sys.path]))  # the server's: a rig kind's module imports as there
    spec, rt_priority = pickle.loads(settings)
    control = ChildControl(cmd_fd)
    control.read()  # a stop or a setpoint sent while the process started
    emit = ChildEmitter(out_fd, control)

    def on_term(signum: int, frame: Any) -> None:
        control.stop = control.stop or "terminated"

    signal.signal(signal.SIGTERM, on_term)
    try:
        run_session(spec, control, emit, rt_priority, own_process=True)
    finally:
        emit.finish()
