"""A run's samples as a file: CSV, NumPy ``.npz`` or Parquet, each with the run's row and events.

- ``csv``: a header of channel names, one row per sample (``%.9g``: the format of ``softpneu simulate
  --out``); the row and events go beside it as JSON (``run-ID.json``) when written to a folder.
- ``npz``: one float64 array per channel, bit for bit, and ``__run__``/``__events__`` (JSON text).
- ``parquet``: one float64 column per channel, bit for bit; the run's row and events in the file's
  key-value metadata (``softpneu.run``, ``softpneu.events``), so the file stands on its own. Needs
  pyarrow (``pip install 'softpneu[parquet]'``); without it :class:`ExportError` says so.

The command line (``softpneu runs export``) and ``GET /api/runs/{id}/samples?format=`` use these.
"""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np

from .compare import samples_csv
from .run import Run
from .store import jsonsafe

__all__ = ["FORMATS", "ExportError", "export_bytes", "export_channels", "MEDIA_TYPES", "read_npz", "PARQUET_EXTRA"]

FORMATS = ("csv", "npz", "parquet")
MEDIA_TYPES = {"csv": "text/csv", "npz": "application/octet-stream", "parquet": "application/vnd.apache.parquet",
               "json": "application/json"}
PARQUET_EXTRA = "pip install 'softpneu[parquet]'"


class ExportError(ValueError):
    """A format this installation cannot write (pyarrow missing for Parquet)."""


def export_channels(run: dict[str, Any], text: str | None) -> list[str]:
    """The channels a comma-separated ``text`` asks of a run's row (all of them when empty), ``t`` first unless
    given; ValueError naming a channel the run does not have (the route answers 422, the command line exits 2)."""
    have = list(run.get("channels") or [])
    if not text:
        return have
    want = [c.strip() for c in text.split(",") if c.strip()]
    for c in want:
        if c not in have:
            raise ValueError(f"run {run['id']} has no channel {c!r} (channels: {', '.join(have)})")
    if "t" not in want:
        want.insert(0, "t")
    return list(dict.fromkeys(want))


def metadata(run: Run) -> dict[str, str]:
    return {"softpneu.run": json.dumps(jsonsafe(run.row), allow_nan=False),
            "softpneu.events": json.dumps(jsonsafe(run.events), allow_nan=False)}


def parquet_module() -> Any:
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError:
        raise ExportError(f"parquet needs pyarrow, which is not installed: {PARQUET_EXTRA}") from None
    return pyarrow


def export_bytes(run: Run, fmt: str, channels: list[str] | None = None, every: int = 1) -> bytes:
    """The samples of ``run`` in format ``fmt`` (csv, npz or parquet) as bytes."""
    if fmt not in FORMATS:
        raise ExportError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    pa = parquet_module() if fmt == "parquet" else None  # refused before any work
    arrays = run.arrays(channels, every)
    names = list(arrays)
    if fmt == "csv":
        data = np.column_stack([arrays[c] for c in names]) if names else np.zeros((0, 0))
        return samples_csv(data, names).encode()
    meta = metadata(run)
    buf = io.BytesIO()
    if fmt == "npz":
        np.savez(buf, **arrays, __run__=np.array(meta["softpneu.run"]), __events__=np.array(meta["softpneu.events"]))
        return buf.getvalue()
    table = pa.table({c: pa.array(arrays[c], type=pa.float64()) for c in names})
    table = table.replace_schema_metadata({k.encode(): v.encode() for k, v in meta.items()})
    pa.parquet.write_table(table, buf, compression="zstd")
    return buf.getvalue()


def read_npz(data: bytes) -> tuple[dict[str, np.ndarray], dict[str, Any], list[dict[str, Any]]]:
    """An exported ``.npz``: ``(arrays, run row, events)``."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k not in ("__run__", "__events__")}
        row = json.loads(str(z["__run__"])) if "__run__" in z.files else {}
        events = json.loads(str(z["__events__"])) if "__events__" in z.files else []
    return arrays, row, events
