"""schemathesis' hooks for a run from the command line (``schemathesis.toml`` names this file).

The four bodies that run the science have rules JSON Schema cannot state (rules between fields, or that need
the model: :data:`softpneu.server.api.bodyschemas.BEYOND_SCHEMA`). A body that meets its schema and breaks one
of them is refused with a 422 naming the field, so ``schemathesis.toml`` lets ``positive_data_acceptance``
take a 422 on those four operations, and the check below takes its place there: a 422 on a schema-valid body
must name one of the rules ``BEYOND_SCHEMA`` lists, at its field. A 422 for anything else is a failure, as it
is everywhere else. ``tests/test_openapi.py`` holds the same rule in the suite.
"""

from __future__ import annotations

import schemathesis

from softpneu.server.api.bodyschemas import beyond_schema

#: The operations whose 422 on a schema-valid body may name a rule beyond the schema (schemathesis.toml).
BEYOND_OPERATIONS = ("POST /api/check", "POST /api/sessions", "POST /api/experiments", "POST /api/sweeps")


@schemathesis.check
def refused_only_for_a_rule_beyond_the_schema(ctx, response, case):
    """A schema-valid body refused with a 422 on a BEYOND_OPERATIONS operation names a listed rule."""
    meta = case.meta
    if meta is None or not meta.generation.mode.is_positive or response.status_code != 422:
        return None
    if case.operation.label not in BEYOND_OPERATIONS:
        return None  # positive_data_acceptance holds these to the schema alone
    try:
        detail = response.json()["detail"]
        first = detail[0]
        loc, msg = list(first["loc"]), str(first["msg"])
    except (ValueError, KeyError, IndexError, TypeError):
        raise AssertionError(f"a 422 without the error shape: {response.text[:300]}") from None
    if not beyond_schema(loc, msg):
        raise AssertionError(f"a schema-valid body was refused for a rule the schema does not list as beyond it: "
                             f"{loc}: {msg}")
    return None
