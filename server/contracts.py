"""Names the API serves and the panel reads: run statuses (and the channels, from the core).

One place for each, imported by the store, ``softpneu runs`` and ``GET /api/meta``
(:mod:`softpneu.server.api.routes.meta`); the panel (``web/app.js``) reads them from that route instead of
spelling them out. The module imports nothing heavy, so building the CLI's parser stays cheap.
"""

from __future__ import annotations

from softpneu.channels import BASE_CHANNELS

__all__ = ["RUN_STATUSES", "FINAL_STATUSES", "BASE_CHANNELS"]

#: ``runs.status`` values. ``running`` while a session runs; ``queued`` while a scripted session waits in
#: the server's queue; the others are final.
RUN_STATUSES = ("running", "completed", "stopped", "aborted", "failed", "interrupted", "queued")
#: The statuses a run ends with (``Store.finish_run``).
FINAL_STATUSES = RUN_STATUSES[1:6]
