"""schemathesis' hooks for a run from the command line (``schemathesis.toml`` names this file).

Some requests have rules JSON Schema cannot state. The four bodies that run the science have rules between
fields or that need the model (:data:`softpneu.server.api.bodyschemas.BEYOND_SCHEMA`), a PATCHed setpoint must
suit its session's plant, and a sweep's plots name the sweep's own axes and metrics. A request that meets its
schema and breaks one of them is refused with a 422 naming the field, so ``schemathesis.toml`` lets
``positive_data_acceptance`` take a 422 on those operations, and the check below takes its place there: the
422 must name one of those rules at its field. A 422 for anything else is a failure, as everywhere else.
``tests/test_openapi.py`` holds the same rule in the suite.

A run that waits is not a fuzz case: ``wait: true`` on a real-time session, an experiment or a sweep holds the
request for as long as they run (hours, at the bounds), so it is sent as ``false`` (the suite does the same).
Nor is a run of hours: a scripted 5 h run stores 18 M samples in a dozen seconds, and every later fuzz case that
reads its samples downloads gigabytes (the server streams them; the fuzzer parses them for minutes). A body's
durations are sent as at most :data:`MAX_DURATION` seconds.
"""

from __future__ import annotations

import re

import schemathesis

from softpneu.server.api.bodyschemas import beyond_schema

#: The operations whose 422 on a schema-valid body may name a rule beyond the schema (schemathesis.toml).
BEYOND_OPERATIONS = ("POST /api/check", "POST /api/sessions", "POST /api/experiments", "POST /api/sweeps",
                     "PATCH /api/sessions/{id}")
#: Other rules beyond the schema, per operation: a run's or a sweep's own names (its channels, axes and metrics),
#: steps and samples, and a comparison's size (its runs' span over dt).
BEYOND_QUERY = {
    "GET /api/compare": ((("query", "dt"), r"points on the common base"),
                         (("query", "step"), r"has \d+ steps \(0\.\.\d+\), not step"),
                         (("query", "align"), r"has no setpoint change")),
    "GET /api/runs/{id}/samples": ((("query", "channels"), r"has no channel"),),
    "POST /api/runs/{id}/identify": ((("body", "channels"),
                                      r"is not a measured channel|has no channel|fewer than 3 finite samples"),
                                     (("path", "id"), r"needs commands of shape"),
                                     (("body", "initial"), r"cannot be evaluated from this start")),
    "GET /api/sweeps/{id}/heatmap.png": ((("query", "x"), r"is not a numeric axis of sweep"),
                                         (("query", "y"), r"is not a numeric axis of sweep|must differ from x"),
                                         (("query", "metric"), r"the sweep has no metric")),
    "GET /api/sweeps/{id}/distribution.png": ((("query", "metric"), r"the sweep has no metric"),),
}
_WAITING = ("POST /api/sessions", "POST /api/experiments", "POST /api/sweeps")
MAX_DURATION = 60.0


def _short(obj):
    """``obj`` with every number under a key ``duration`` at most :data:`MAX_DURATION`."""
    if isinstance(obj, dict):
        return {k: min(v, MAX_DURATION) if k == "duration" and isinstance(v, int | float) and not isinstance(v, bool)
                else _short(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_short(v) for v in obj]
    return obj


def _names_a_rule(label: str, loc: list, msg: str) -> bool:
    if label in BEYOND_OPERATIONS:
        return beyond_schema(loc, msg)
    return any(tuple(loc[:len(prefix)]) == prefix and re.search(pattern, msg)
               for prefix, pattern in BEYOND_QUERY.get(label, ()))


@schemathesis.check
def refused_only_for_a_rule_beyond_the_schema(ctx, response, case):
    """A schema-valid request refused with a 422 on one of those operations names one of their rules."""
    meta = case.meta
    if meta is None or not meta.generation.mode.is_positive or response.status_code != 422:
        return None
    label = case.operation.label
    if label not in BEYOND_OPERATIONS and label not in BEYOND_QUERY:
        return None  # positive_data_acceptance holds these to the schema alone
    try:
        first = response.json()["detail"][0]
        loc, msg = list(first["loc"]), str(first["msg"])
    except (ValueError, KeyError, IndexError, TypeError):
        raise AssertionError(f"a 422 without the error shape: {response.text[:300]}") from None
    if first.get("type", "value_error") != "value_error":
        return None  # pydantic's own check of a bound the schema states: the request was not schema-valid
    if not _names_a_rule(label, loc, msg):
        raise AssertionError(f"a schema-valid request was refused for a rule the schema does not list as beyond "
                             f"it: {loc}: {msg}")
    return None


@schemathesis.hook
def map_case(ctx, case):
    """``wait: false`` on the requests that would hold the connection while a run lasts; a schema-valid case's
    runs last a minute at most (a case meant to break the schema is sent as it was made)."""
    body = case.body
    if case.operation.label not in _WAITING or not isinstance(body, dict):
        return case
    if body.get("wait") is True:
        body = {**body, "wait": False}
    meta = case.meta
    if meta is not None and meta.generation.mode.is_positive:
        body = _short(body)
    case.body = body
    return case
