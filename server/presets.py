"""Stored parameter presets (``presets`` table of ``experiments.db``): fitted models next to the built-in ones.

``softpneu.params.PRESETS`` holds the paper's presets; :func:`save_preset` stores a new one (for
example the result of ``softpneu identify``) and :func:`load_presets` registers every stored preset
there, so that ``preset="fit-run-7"`` works wherever a preset name does (sessions, sweeps, checks).
A stored preset never replaces a built-in one.
"""

from __future__ import annotations

import json
import math
import os
import re
import sqlite3
from typing import Any

import sqlite_utils

from softpneu.params import PRESETS, Params

from .errors import FieldError
from .store import jsonsafe, now_iso

__all__ = ["BUILTIN_PRESETS", "save_preset", "load_presets", "stored_presets", "params_from_json"]

BUILTIN_PRESETS = tuple(PRESETS)
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
SCHEMA: dict[str, Any] = {"name": str, "params": str, "source": str, "notes": str, "created": str}


def params_from_json(d: dict[str, Any]) -> Params:
    """A :class:`Params` from its stored JSON form (``"inf"`` strings back to floats)."""
    fixed = {k: (math.inf if v == "inf" else -math.inf if v == "-inf" else v) for k, v in d.items()
             if k in Params.names()}
    return Params(**fixed)


def _db(path: str) -> sqlite_utils.Database:
    conn = sqlite3.connect(path, timeout=30)
    conn.execute("PRAGMA busy_timeout = 30000")
    db = sqlite_utils.Database(conn)
    if not db["presets"].exists():
        db["presets"].create(SCHEMA, pk="name")
    return db


def save_preset(path: str, name: str, params: Params, *, source: str = "", notes: str = "",
                replace: bool = True) -> None:
    """Store preset ``name`` and register it in ``PRESETS``; :class:`FieldError` on a bad or built-in name."""
    if not NAME.match(name or ""):
        raise FieldError(("body", "preset"), f"a preset name is 1-64 letters, digits, '_', '.', '-'; got {name!r}")
    if name in BUILTIN_PRESETS:
        raise FieldError(("body", "preset"), f"{name!r} is a built-in preset")
    db = _db(path)
    try:
        with db.conn:
            if not replace and db.execute("SELECT 1 FROM presets WHERE name = ?", [name]).fetchone():
                raise FieldError(("body", "preset"), f"a preset {name!r} exists")
            db["presets"].upsert(dict(name=name, params=json.dumps(jsonsafe(params.as_dict())), source=source,
                                      notes=notes, created=now_iso()), pk="name")
    finally:
        db.conn.close()
    PRESETS[name] = params


def stored_presets(path: str) -> list[dict[str, Any]]:
    if not os.path.isfile(path):
        return []
    db = _db(path)
    try:
        rows = db.execute("SELECT name, params, source, notes, created FROM presets ORDER BY name").fetchall()
    finally:
        db.conn.close()
    return [dict(name=n, params=json.loads(p), source=s, notes=no, created=c) for n, p, s, no, c in rows]


def load_presets(path: str) -> list[str]:
    """Register every stored preset of the file in ``PRESETS``; return their names (invalid ones are skipped)."""
    names = []
    for row in stored_presets(path):
        if row["name"] in BUILTIN_PRESETS:
            continue
        try:
            PRESETS[row["name"]] = params_from_json(row["params"])
        except (ValueError, TypeError):
            continue
        names.append(row["name"])
    return names
