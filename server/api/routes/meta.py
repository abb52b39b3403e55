"""``GET /api/meta``: the names the panel reads instead of spelling them out (server/contracts.py)."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel

from softpneu.server.contracts import BASE_CHANNELS, FINAL_STATUSES, RUN_STATUSES

__all__ = ["router", "Meta"]


class Meta(BaseModel):
    """The API's contracts: sample channels and run statuses, in their order."""

    channels: list[str]
    statuses: list[str]
    final_statuses: list[str]


router = APIRouter(tags=["meta"])


@router.get("/api/meta")
def meta() -> Meta:
    """The base sample channels of every run and the run statuses (``final_statuses`` end a run)."""
    return Meta(channels=list(BASE_CHANNELS), statuses=list(RUN_STATUSES), final_statuses=list(FINAL_STATUSES))
