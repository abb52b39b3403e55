"""Run the experiment server with uvicorn (``softpneu serve`` calls :func:`serve`)."""

from __future__ import annotations

import ipaddress
import logging
import threading
import time
from dataclasses import replace

import uvicorn

from softpneu.server.api.app import create_app
from softpneu.server.config import ServerConfig

__all__ = ["serve", "make_server", "warm_kernels", "is_loopback", "TOKEN_ENV", "InsecureBindError"]

#: Environment variable holding the API token (required on a non-loopback address).
TOKEN_ENV = "SOFTPNEU_TOKEN"
#: The websocket implementation (websockets' Sans-I/O core, no deprecated legacy API).
WS_IMPL = "websockets-sansio"


class InsecureBindError(RuntimeError):
    """Refusing to listen on a non-loopback address without a token."""


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def make_server(host: str = "127.0.0.1", port: int = 8000, db: str = "experiments.db", *,
                token: str | None = None, log_level: str = "info", config: ServerConfig | None = None,
                **settings: object) -> uvicorn.Server:
    """A configured uvicorn server (not started): ``server.run()`` blocks; ``should_exit`` stops it.

    The app's settings are ``config`` if given, else :meth:`ServerConfig.from_env` with ``settings``
    (``loop=``, ``rig_config=``, ``max_realtime=``...). A non-loopback ``host`` needs a token.
    """
    if config is None:
        config = ServerConfig.from_env(db=db, token=token, host=host, port=port, **settings)
    else:
        config = replace(config, host=host, port=port)
    if not is_loopback(host) and not config.token:
        raise InsecureBindError(f"refusing to listen on {host}: a non-loopback address needs a token "
                                f"(set {TOKEN_ENV}); use 127.0.0.1 for local use")
    app = create_app(config)
    uv = uvicorn.Config(app, host=host, port=port, ws=WS_IMPL, log_level=log_level, lifespan="on")
    return uvicorn.Server(uv)


log = logging.getLogger("softpneu.server")


def warm_kernels() -> None:
    """Run the loop of a first session once (law (16) on the planar plant, a few ticks) and log how long it took.

    On a fresh install numba compiles the kernels on their first call (about 15 s of CPU on a small
    machine) and caches them; started in the background when the server starts, that wait overlaps
    the user's first look at the panel instead of delaying the first session. With a warm cache it
    takes milliseconds. Only that loop: a process compiles per law and shape (softpneu.specialise),
    and warming others too would hold numba's compiler lock while the first session waits for it.
    Errors are logged, never raised: a session compiles what it needs anyway.
    """
    from softpneu.controllers import Controller
    from softpneu.params import preset
    from softpneu.simulate import simulate

    t0 = time.perf_counter()
    try:
        p = preset("paper-sim")
        simulate(p, Controller("idapbc", "planar"), (0.3, 0.0), 0.003)
    except Exception as exc:  # noqa: BLE001 - a warm-up must not take the server down
        log.warning("kernel warm-up failed: %s", exc)
        return
    took = time.perf_counter() - t0
    if took > 2.0:
        log.info("simulator kernels compiled and cached in %.0f s (once per installation)", took)


def serve(host: str = "127.0.0.1", port: int = 8000, db: str = "experiments.db", *, token: str | None = None,
          log_level: str = "info", **settings: object) -> None:
    """Serve the API and the panel until interrupted.

    Bound to 127.0.0.1 by default. Any other address needs a token (``token`` or the
    environment variable ``SOFTPNEU_TOKEN``); without one this raises :class:`InsecureBindError`.
    The simulator's kernels are loaded (or, on a fresh install, compiled) in the background meanwhile
    (:func:`warm_kernels`).
    """
    server = make_server(host, port, db, token=token, log_level=log_level, **settings)
    threading.Thread(target=warm_kernels, name="softpneu-warm-up", daemon=True).start()
    server.run()


