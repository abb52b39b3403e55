"""Run the experiment server with uvicorn (``softpneu serve`` calls :func:`serve`)."""

from __future__ import annotations

import ipaddress
from dataclasses import replace

import uvicorn

from .app import create_app
from .config import ServerConfig

__all__ = ["serve", "make_server", "is_loopback", "TOKEN_ENV", "InsecureBindError"]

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


def serve(host: str = "127.0.0.1", port: int = 8000, db: str = "experiments.db", *, token: str | None = None,
          log_level: str = "info", **settings: object) -> None:
    """Serve the API and the panel until interrupted.

    Bound to 127.0.0.1 by default. Any other address needs a token (``token`` or the
    environment variable ``SOFTPNEU_TOKEN``); without one this raises :class:`InsecureBindError`.
    """
    make_server(host, port, db, token=token, log_level=log_level, **settings).run()


