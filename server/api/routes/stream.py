"""The live stream of a session: one websocket per viewer (see docs/api.md).

A text message names the channels, then binary frames of little-endian float32 rows, decimated
to the viewer's rate (the newest sample each time: a slow viewer skips samples, it never slows
the loop), then a text message with the end status.
"""

from __future__ import annotations

import asyncio
import logging
import math
import re

import anyio
from fastapi import APIRouter, WebSocket

from softpneu.server.api.auth import token_ok
from softpneu.server.compare import MAX_ID
from softpneu.server.errors import detail
from softpneu.server.store import jsonsafe

__all__ = ["router"]

log = logging.getLogger("softpneu.server")
router = APIRouter()


@router.websocket("/api/sessions/{id}/stream")
async def stream(ws: WebSocket, id: str) -> None:
    """Text header with the channels, binary frames of little-endian float32 rows at ``?rate=`` Hz
    (default 30, the newest sample each time), then a text message with the end status."""
    await ws.accept()

    async def refuse(code: int, loc: tuple, msg: str) -> None:
        await ws.send_json({"type": "error", **detail(loc, msg)})
        await ws.close(code)

    if not token_ok(ws.app.state.config.token, ws.headers, ws.query_params):
        return await refuse(4401, ("query", "token"), "a valid token is required")
    if not re.fullmatch(r"[0-9]{1,20}", id) or not 1 <= int(id) <= MAX_ID:
        return await refuse(4422, ("path", "id"), f"{id!r} is not a session id")
    sid = int(id)
    try:
        rate = float(ws.query_params.get("rate", "30"))
    except ValueError:
        rate = math.nan
    if not (math.isfinite(rate) and 0 < rate <= 1000):
        return await refuse(4422, ("query", "rate"), "must be a number of Hz in (0, 1000]")
    session = ws.app.state.sessions.get(sid)
    if session is None:
        run = await anyio.to_thread.run_sync(ws.app.state.store.get_run, sid)
        if run is None:
            return await refuse(4404, ("path", "id"), f"no session {sid}")
        await ws.send_json(dict(type="channels", session=sid, channels=run.get("channels") or [], rate=rate,
                                dtype="<f4", status=run["status"]))
        await ws.send_json(jsonsafe(dict(type="end", session=sid, status=run["status"], error=run.get("error"),
                                         ticks=run.get("ticks"), metrics=run.get("metrics"))))
        await ws.close()
        return
    try:
        await ws.send_json(jsonsafe(dict(type="channels", session=sid, channels=list(session.channels),
                                         rate=rate, dtype="<f4", status=session.status,
                                         started_wall=session.t0_wall)))
        period = 1.0 / rate
        last_seq = -1
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            done = session.done  # read before the sample, so the last sample is not missed
            seq, row = session.latest()
            if row is not None and seq != last_seq:
                await ws.send_bytes(row.astype("<f4").tobytes())
                last_seq = seq
            if done:
                snap = session.snapshot()
                await ws.send_json(jsonsafe(dict(type="end", session=sid, status=snap["status"],
                                                 error=snap["error"], ticks=snap["ticks"],
                                                 metrics=snap["metrics"])))
                await ws.close()
                return
            next_t += period
            now = loop.time()
            if next_t < now:  # a slow viewer skips, it never catches up in a burst
                next_t = now
            await asyncio.sleep(next_t - now)
    except Exception as exc:  # noqa: BLE001 - the viewer went away; nothing else is affected
        log.debug("stream of session %s ended: %s", sid, exc)
