"""Experiments: a plan for one or more controllers over N trials (docs/api.md, docs/plans.md)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path, Query, Request

from softpneu.server.api.routes.deps import Auth, RigsDep, StoreDep
from softpneu.server.compare import MAX_ID
from softpneu.server.errors import NotFound
from softpneu.server.experiments import ExperimentIn, Experiments, build_experiment
from softpneu.server.store import jsonsafe

__all__ = ["router"]

router = APIRouter(tags=["experiments"])
ExperimentId = Annotated[int, Path(ge=1, le=MAX_ID, description="experiment id")]


def get_experiments(request: Request) -> Experiments:
    return request.app.state.experiments


ExperimentsDep = Annotated[Experiments, Depends(get_experiments)]


def _found(store: Any, experiments: Experiments, eid: int) -> dict[str, Any]:
    exp = store.experiment(eid)
    if exp is None:
        raise NotFound(("path", "id"), f"no experiment {eid}")
    live = experiments.get(eid)
    exp["live"] = None if live is None else live.snapshot()
    return exp


@router.post("/api/experiments", status_code=202, dependencies=Auth)
def start_experiment(body: ExperimentIn, rigs: RigsDep, experiments: ExperimentsDep,
                     store: StoreDep) -> dict[str, Any]:
    """Validate every trial, then run them one after the other (answers at once; poll ``GET``)."""
    exp = experiments.start(build_experiment(body, rigs))
    return jsonsafe(_found(store, experiments, exp.id))


@router.get("/api/experiments")
def list_experiments(store: StoreDep, limit: Annotated[int, Query(ge=1, le=1000)] = 50,
                     offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0) -> dict[str, Any]:
    """Experiments, newest first, each with how many of its runs are stored."""
    total, rows = store.list_experiments(limit=limit, offset=offset)
    return jsonsafe(dict(total=total, limit=limit, offset=offset, experiments=rows))


@router.get("/api/experiments/{id}")
def get_experiment(id: ExperimentId, store: StoreDep, experiments: ExperimentsDep) -> dict[str, Any]:
    """An experiment: each trial's run and metrics and, per controller, mean, sd, min and max of each
    metric over its completed trials; ``live``: the trial running now."""
    return jsonsafe(_found(store, experiments, id))


@router.post("/api/experiments/{id}/stop", dependencies=Auth)
def stop_experiment(id: ExperimentId, store: StoreDep, experiments: ExperimentsDep) -> dict[str, Any]:
    """Stop the running trial; no further trial runs (status ``stopped``)."""
    exp = experiments.get(id)
    if exp is None:
        _found(store, experiments, id)  # 404 for an unknown one
    else:
        exp.stop()
        exp.wait(30.0)
    return jsonsafe(_found(store, experiments, id))
