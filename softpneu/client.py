"""A Python client of a softpneu server's REST API: runs as :class:`~softpneu.server.run.Run` objects.

::

    from softpneu.client import Client

    with Client("http://127.0.0.1:8000", token=None) as c:
        run = c.run_session({"controller": "idapbc", "setpoint": {"theta": 0.5}, "duration": 5,
                             "realtime": False})
        print(run.metrics["theta_iae"], run.arrays()["theta"][-1])
        trials = c.experiment({"controllers": [{"name": "pid"}, {"name": "idapbc"}], "trials": 1,
                               "plan": {...}})

A ``Run`` from here is the same as ``Store.open_direct(path).run(id)`` gives on the server's file: its
samples come from ``GET /api/runs/{id}/samples?format=npz``, float64 bit for bit.

This module is a top floor like the command line (the science under ``softpneu`` does no I/O; this
one talks HTTP), and imports the server's pieces only to share the ``Run`` type.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import httpx
import numpy as np

from softpneu.server.exports import read_npz
from softpneu.server.run import Run

__all__ = ["Client", "ClientError"]

#: Session statuses that are not final: the client waits while a session has one of them.
_WAITING = ("queued", "starting", "running", "venting")


class ClientError(RuntimeError):
    """The server answered with an error: ``status`` (the HTTP code) and ``detail`` (its body)."""

    def __init__(self, status: int, detail: Any) -> None:
        self.status, self.detail = status, detail
        super().__init__(f"HTTP {status}: {detail}")


class Client:
    """The REST API of the server at ``url`` (``token``: the server's API token, when it has one)."""

    def __init__(self, url: str, token: str | None = None, timeout: float = 600.0) -> None:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._settings = dict(base_url=url.rstrip("/"), headers=headers, timeout=timeout)
        self.http = httpx.Client(**self._settings)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    def _json(self, method: str, path: str, **kw: Any) -> Any:
        r = self.http.request(method, path, **kw)
        if r.status_code >= 400:
            try:
                detail = r.json().get("detail", r.text)
            except ValueError:
                detail = r.text
            raise ClientError(r.status_code, detail)
        return r.json()

    # -- runs -------------------------------------------------------------------------------------
    def run(self, run_id: int) -> Run:
        """A stored run: its row and events now, its samples when asked for."""
        row = self._json("GET", f"/api/runs/{int(run_id)}")
        events = row.pop("events", [])
        row.pop("live", None)
        rid = int(row["id"])

        def source(channels: Sequence[str] | None, every: int) -> dict[str, np.ndarray]:
            params: dict[str, Any] = {"format": "npz", "every": every}
            if channels is not None:
                params["channels"] = ",".join(channels)
            if self.http.is_closed:  # a Run outlives the with-block of its client: one request of its own
                with httpx.Client(**self._settings) as http:
                    r = http.get(f"/api/runs/{rid}/samples", params=params)
            else:
                r = self.http.get(f"/api/runs/{rid}/samples", params=params)
            if r.status_code >= 400:
                raise ClientError(r.status_code, r.text)
            arrays, _, _ = read_npz(r.content)
            return arrays

        return Run(row, events, source)

    def runs(self, **filters: Any) -> list[dict[str, Any]]:
        """Rows of ``GET /api/runs`` (filters: controller, status, tag, plant, since, until, limit, offset)."""
        return self._json("GET", "/api/runs", params=filters)["runs"]

    # -- sessions and experiments --------------------------------------------------------------------
    def run_session(self, body: dict[str, Any], poll: float = 0.2) -> Run:
        """Start a session (the body of ``POST /api/sessions``), wait until it has ended; its run."""
        snap = self._json("POST", "/api/sessions", json=dict(body))
        sid = int(snap["id"])
        while snap.get("status") in _WAITING:
            time.sleep(poll)
            snap = self._json("GET", f"/api/sessions/{sid}")
        return self.run(sid)

    def experiment(self, body: dict[str, Any], poll: float = 0.5) -> list[Run]:
        """Run an experiment (the body of ``POST /api/experiments``), wait until it has ended; its trials'
        runs by trial index (each controller's from 0), then in the order they ran (not the rests)."""
        exp = self._json("POST", "/api/experiments", json=dict(body))
        eid = int(exp["id"])
        while exp.get("status") in _WAITING:
            time.sleep(poll)
            exp = self._json("GET", f"/api/experiments/{eid}")
        trials = sorted((r for r in exp.get("runs", []) if r.get("trial") is not None),
                        key=lambda r: (r["trial"], r["id"]))
        return [self.run(r["id"]) for r in trials]
