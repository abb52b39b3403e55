"""A real uvicorn server on a free loopback port, shared by the live and browser tests."""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Iterator

from softpneu.server.api.main import make_server


def wait_for(pred, timeout: float = 30.0, poll: float = 0.02) -> bool:
    """Poll ``pred`` until it holds or ``timeout`` seconds pass; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll)
    return bool(pred())


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: The watchdog period of the emulators the tests' servers start (the server's default is 250 ms). With a
#: CPU hog on the other core, sessions that test reaching a setpoint or a stop were aborted by a 400 ms one
#: ("no command for 400 ms"): the machine's stall, not the rig's. The watchdog itself is tested with short
#: periods of its own (tests/test_serial_rig.py, test_hardware_sessions' killed loop, test_emulator).
TEST_WATCHDOG_MS = 2000


@contextlib.contextmanager
def running_server(db_path: str, token: str | None = None, **settings: object) -> Iterator[int]:
    """Serve the app on 127.0.0.1 in a thread; yields the port, stops and joins on exit.

    ``token``: the server's API token (default: none, or ``SOFTPNEU_TOKEN`` from the environment).
    ``settings``: further :class:`softpneu.server.config.ServerConfig` settings (default: room for 8 real-time
    sessions at once, the admission cap is tested on its own; the emulator's watchdog at
    :data:`TEST_WATCHDOG_MS`).
    """
    settings.setdefault("max_realtime", 8)
    settings.setdefault("emulator_watchdog_ms", TEST_WATCHDOG_MS)
    port = free_port()
    server = make_server("127.0.0.1", port, db_path, token=token, log_level="warning", **settings)
    # a test's client may sit idle past uvicorn's 5 s keep-alive on a busy machine; the server closing the
    # connection just as the next request goes out is a "disconnected without a response", not a bug
    server.config.timeout_keep_alive = 600
    thread = threading.Thread(target=server.run, name="uvicorn-test", daemon=True)
    thread.start()
    assert wait_for(lambda: server.started or not thread.is_alive(), 60.0) and server.started, "server did not start"
    try:
        yield port
    finally:
        server.should_exit = True
        thread.join(15)
    assert not thread.is_alive()
