"""Stored runs: list, read, tag and annotate, delete, samples as JSON or CSV, comparison."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from fastapi.responses import Response, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field, StringConstraints

from softpneu.server.api.routes.deps import Auth, RunId, SessionsDep, StoreDep, run_or_404
from softpneu.server.compare import MAX_ID, comparison_json
from softpneu.server.errors import Conflict, FieldError, NotFound
from softpneu.server.exports import MEDIA_TYPES, export_channels, samples_csv_text, samples_json
from softpneu.server.spec import Tag
from softpneu.server.store import RUN_STATUSES, jsonsafe

__all__ = ["router"]

router = APIRouter(tags=["runs"])


class RunPatch(BaseModel):
    model_config = ConfigDict(extra="forbid")
    tags: list[Tag] | None = Field(None, max_length=50)
    notes: Annotated[str, StringConstraints(max_length=20_000)] | None = None


def _parse_channels(run: dict[str, Any], text: str | None, loc: tuple) -> list[str]:
    try:
        return export_channels(run, text)
    except ValueError as exc:
        raise FieldError(loc, str(exc)) from None


#: What ``since``/``until`` look like (a date, or a date and a time): the schema's bound, exact to the day (a
#: month's length, the 29th of February in leap years only, year 0001 and on: what ``datetime`` parses).
_YEAR = r"([1-9][0-9]{3}|0[1-9][0-9]{2}|00[1-9][0-9]|000[1-9])"
_LEAP = r"([0-9]{2}(0[48]|[2468][048]|[13579][26])|(0[48]|[2468][048]|[13579][26])00)"
_DATE = (rf"({_YEAR}-((0[13578]|1[02])-(0[1-9]|[12][0-9]|3[01])|(0[469]|11)-(0[1-9]|[12][0-9]|30)"
         rf"|02-(0[1-9]|1[0-9]|2[0-8]))|{_LEAP}-02-29)")
_ISO = (rf"^{_DATE}"
        r"([T ]([01][0-9]|2[0-3])(:[0-5][0-9](:[0-5][0-9](\.[0-9]{1,6})?)?)?(Z|[+-]([01][0-9]|2[0-3]):[0-5][0-9])?)?$")


def _parse_time(text: str | None, loc: tuple) -> str | None:
    if text is None:
        return None
    try:
        dt = datetime.fromisoformat(text)
    except ValueError:
        raise FieldError(loc, f"must be an ISO 8601 date or time, got {text!r}") from None
    if dt.tzinfo is not None:
        dt = dt.astimezone(UTC).replace(tzinfo=None)
    return dt.isoformat(timespec="milliseconds")


@router.get("/api/runs")
def list_runs(
    store: StoreDep,
    controller: str | None = None,
    status: Literal[RUN_STATUSES] | None = None,  # type: ignore[valid-type]
    tag: str | None = None,
    plant: str | None = None,
    since: Annotated[str | None, Query(description="created at or after (ISO 8601, UTC)", pattern=_ISO)] = None,
    until: Annotated[str | None, Query(description="created before (ISO 8601, UTC)", pattern=_ISO)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
) -> dict[str, Any]:
    """Runs, newest first, with filters and pagination."""
    total, runs = store.list_runs(
        controller=controller, status=status, tag=tag, plant=plant,
        since=_parse_time(since, ("query", "since")), until=_parse_time(until, ("query", "until")),
        limit=limit, offset=offset)
    return jsonsafe(dict(total=total, limit=limit, offset=offset, runs=runs))


@router.get("/api/runs/{id}")
def get_run(id: RunId, store: StoreDep, sessions: SessionsDep) -> dict[str, Any]:
    """One run with its settings, status, metrics, tags, notes and events."""
    run = run_or_404(store, id)
    run["events"] = store.events(id)
    s = sessions.get(id)
    run["live"] = s is not None and s.active
    return jsonsafe(run)


@router.patch("/api/runs/{id}", dependencies=Auth)
def patch_run(id: RunId, body: RunPatch, store: StoreDep) -> dict[str, Any]:
    """Set a run's tags (the whole list) and/or notes."""
    tags = list(dict.fromkeys(body.tags)) if body.tags is not None else None
    if not store.set_tags_notes(id, tags=tags, notes=body.notes):
        raise NotFound(("path", "id"), f"no run {id}")
    return jsonsafe(run_or_404(store, id))


@router.delete("/api/runs/{id}", dependencies=Auth)
def delete_run(id: RunId, store: StoreDep, sessions: SessionsDep) -> dict[str, Any]:
    """Delete a run with its samples and events (not while its session runs)."""
    s = sessions.get(id)
    if s is not None and s.active:
        raise Conflict(("path", "id"), f"run {id} is still running; stop its session first")
    if not store.delete_run(id):
        raise NotFound(("path", "id"), f"no run {id}")
    return dict(deleted=id)


#: What GET /api/runs/{id}/samples answers, per format (JSON as the route's own schema says)
_FILES = sorted(set(MEDIA_TYPES.values()) - {"application/json"})
_SAMPLE_FILES = {200: {"description": "the samples in the format asked for",
                       "content": {mt: {"schema": {"type": "string", "format": "binary"}} for mt in _FILES}}}


@router.get("/api/runs/{id}/samples", responses=_SAMPLE_FILES)
def run_samples(
    id: RunId,
    store: StoreDep,
    format: Literal["json", "csv", "npz", "parquet", "mcap"] = "json",
    channels: Annotated[str | None, Query(description="comma-separated channels; t is always included")] = None,
    every: Annotated[int, Query(ge=1, le=MAX_ID, description="keep every N-th sample")] = 1,
) -> Response:
    """A run's samples as JSON (one array per channel; NaN as null), CSV (the core's format), or NumPy
    ``.npz`` / Parquet (float64 bit for bit, with the run's row and events: :mod:`softpneu.server.exports`;
    Parquet needs pyarrow on the server, ``softpneu[parquet]``), or MCAP for Foxglove (JSON messages, the
    row and events as metadata and attachments; ``softpneu[mcap]``)."""
    run = run_or_404(store, id)
    chans = _parse_channels(run, channels, ("query", "channels"))
    if format in ("npz", "parquet", "mcap"):
        from softpneu.server.exports import MEDIA_TYPES, ExportError, export_bytes

        obj = store.run(id)
        if obj is None:
            raise NotFound(("path", "id"), f"no run {id}")
        try:
            body = export_bytes(obj, format, chans, min(every, 2**32))
        except ExportError as exc:
            raise FieldError(("query", "format"), str(exc)) from None
        return Response(body, media_type=MEDIA_TYPES[format],
                        headers={"Content-Disposition": f'attachment; filename="run-{id}.{format}"'})
    # streamed a window at a time: a long run's samples are gigabytes of text
    if format == "csv":
        return StreamingResponse(samples_csv_text(store, id, chans, min(every, 2**32)), media_type="text/csv",
                                 headers={"Content-Disposition": f'attachment; filename="run-{id}.csv"'})
    return StreamingResponse(samples_json(store, id, chans, every), media_type="application/json")


@router.get("/api/compare")
def compare(
    store: StoreDep,
    runs: Annotated[str, Query(description="comma-separated run ids, e.g. 1,2,3",
                               pattern=r"^[ ,]*[1-9][0-9]{0,17}[ ]*(,[ ,]*[1-9][0-9]{0,17}[ ]*){0,19}[ ,]*$")],
    channels: Annotated[str | None, Query(description="default: theta, theta_ref (+ gamma, gamma_ref)")] = None,
    align: Literal["start", "setpoint", "step"] = "start",
    dt: Annotated[float | None, Query(gt=0, le=3600, allow_inf_nan=False,
                                      description="time step of the common base (s)")] = None,
    step: Annotated[int, Query(ge=0, le=10_000, description="the step to align on (align=step): a plan's step, "
                                                           "or for a run without a plan its n-th setpoint change")] = 1,
) -> dict[str, Any]:
    """Several runs on a common time base (since start, the first setpoint change or a chosen plan step),
    their metrics side by side and the settings that differ between them."""
    # checked before the first byte goes out (a 422 or 404 as ever); then sent a run at a time, each read as the
    # one before it is on its way
    return StreamingResponse(comparison_json(store, runs, channels, align, dt, step), media_type="application/json")
