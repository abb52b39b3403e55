"""A run's samples as a file: CSV, NumPy ``.npz``, Parquet or MCAP, each with the run's row and events.

- ``csv``: a header of channel names, one row per sample (``%.9g``: the format of ``softpneu simulate
  --out``); the row and events go beside it as JSON (``run-ID.json``) when written to a folder.
- ``npz``: one float64 array per channel, bit for bit, and ``__run__``/``__events__`` (JSON text).
- ``parquet``: one float64 column per channel, bit for bit; the run's row and events in the file's
  key-value metadata (``softpneu.run``, ``softpneu.events``), so the file stands on its own. Needs
  pyarrow (``pip install 'softpneu[parquet]'``); without it :class:`ExportError` says so.

- ``mcap``: a file Foxglove opens (the ``mcap`` package, ``pip install 'softpneu[mcap]'``): the topic
  ``/softpneu/samples`` has one JSON message a sample (``{"t": ..., "theta": ..., ...}``, a JSON schema
  of numbers; a non-finite value is ``null``), logged at the run's start plus ``t``; the topic
  ``/softpneu/events`` the run's events; the run's row is the metadata record ``softpneu.run`` and the
  attachments ``run.json`` and ``events.json``. JSON numbers are float64's shortest repr: finite values
  come back bit for bit.

The command line (``softpneu runs export``) and ``GET /api/runs/{id}/samples?format=`` use these.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from .compare import json_bytes, samples_csv
from .run import Run
from .store import Store, jsonsafe

__all__ = ["FORMATS", "ExportError", "export_bytes", "export_channels", "MEDIA_TYPES", "read_npz", "PARQUET_EXTRA",
           "MCAP_EXTRA", "mcap_module", "samples_json", "samples_csv_text", "STREAM_VALUES"]

FORMATS = ("csv", "npz", "parquet", "mcap")
MEDIA_TYPES = {"csv": "text/csv", "npz": "application/octet-stream", "parquet": "application/vnd.apache.parquet",
               "json": "application/json", "mcap": "application/octet-stream"}
PARQUET_EXTRA = "pip install 'softpneu[parquet]'"
MCAP_EXTRA = "pip install 'softpneu[mcap]'"


class ExportError(ValueError):
    """A format this installation cannot write (pyarrow missing for Parquet, mcap for MCAP)."""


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


def mcap_module() -> Any:
    try:
        import mcap.writer
    except ImportError:
        raise ExportError(f"mcap needs the mcap package, which is not installed: {MCAP_EXTRA}") from None
    return mcap.writer


def _start_ns(run: Run) -> int:
    """The run's start on the wall clock (ns since the epoch; 0 when it never started)."""
    from datetime import datetime

    when = run.row.get("started") or run.row.get("created")
    try:
        return int(datetime.fromisoformat(str(when)).timestamp() * 1e9) if when else 0
    except ValueError:
        return 0


def _mcap(run: Run, arrays: dict[str, np.ndarray]) -> bytes:
    import orjson

    writer_mod = mcap_module()
    meta = metadata(run)
    buf = io.BytesIO()
    w = writer_mod.Writer(buf)
    w.start(profile="", library="softpneu")
    names = list(arrays)
    schema = {"type": "object", "title": "softpneu.Sample",
              "properties": {c: {"type": ["number", "null"]} for c in names}}
    sid = w.register_schema("softpneu.Sample", "jsonschema", orjson.dumps(schema))
    cid = w.register_channel("/softpneu/samples", "json", sid, metadata={"run": str(run.id)})
    eschema = {"type": "object", "title": "softpneu.Event",
               "properties": {"t": {"type": ["number", "null"]}, "kind": {"type": "string"}, "data": {}}}
    eid = w.register_channel("/softpneu/events", "json",
                             w.register_schema("softpneu.Event", "jsonschema", orjson.dumps(eschema)))
    t0 = _start_ns(run)
    t = arrays.get("t")
    cols = [arrays[c].tolist() for c in names]  # orjson writes NaN and +-inf as null
    for k, row in enumerate(zip(*cols, strict=True)):
        at = t0 + (int(round(t[k] * 1e9)) if t is not None and np.isfinite(t[k]) and t[k] >= 0 else 0)
        data = orjson.dumps(dict(zip(names, row, strict=True)))
        w.add_message(cid, log_time=at, publish_time=at, sequence=k, data=data)
    for k, ev in enumerate(run.events):
        et = ev.get("t")
        at = t0 + (int(round(et * 1e9)) if isinstance(et, (int, float)) and np.isfinite(et) and et >= 0 else 0)
        w.add_message(eid, log_time=at, publish_time=at, sequence=k,
                      data=orjson.dumps(dict(t=et, kind=ev.get("kind"), data=ev.get("data"))))
    w.add_metadata("softpneu.run", {"run": meta["softpneu.run"]})
    w.add_attachment(t0, t0, "run.json", "application/json", meta["softpneu.run"].encode())
    w.add_attachment(t0, t0, "events.json", "application/json", meta["softpneu.events"].encode())
    w.finish()
    return buf.getvalue()


def export_bytes(run: Run, fmt: str, channels: list[str] | None = None, every: int = 1) -> bytes:
    """The samples of ``run`` in format ``fmt`` (csv, npz, parquet or mcap) as bytes."""
    if fmt not in FORMATS:
        raise ExportError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    pa = parquet_module() if fmt == "parquet" else None  # refused before any work
    if fmt == "mcap":
        mcap_module()
    arrays = run.arrays(channels, every)
    if fmt == "mcap":
        return _mcap(run, arrays)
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


#: A streamed answer of a run's samples holds at most about this many values at a time (8 MB): a 5 h run at 1 kHz
#: is 216 M values, 4 GB of JSON, which the server (and the fuzzer) held whole before.
STREAM_VALUES = 1 << 20


def _windows(count: int, every: int, values_per_row: int) -> Iterator[tuple[int, int]]:
    """Ranges ``[a, b)`` of sample indices, each at most :data:`STREAM_VALUES` values read, ``a`` a multiple of
    ``every`` (so that the samples read are ``0, every, 2 * every, ...``)."""
    rows = max(1, STREAM_VALUES // max(1, values_per_row)) * every
    for a in range(0, count, rows):
        yield a, min(count, a + rows)


def samples_json(store: Store, run_id: int, channels: Sequence[str], every: int) -> Iterator[bytes]:
    """``GET /api/runs/{id}/samples`` (JSON) in pieces: ``{"run", "channels", "every", "count", "samples": {channel:
    [values]}}`` (NaN and +-inf as null), the same bytes as :func:`json_bytes` of that document, of the samples
    stored when it starts. A channel is read a window at a time (only its bytes: the store reads a block's
    channels apart), so memory is a window's, not the run's."""
    chans, stored, shown = list(channels), store.sample_count(run_id), every
    every = min(every, 2**32)  # a larger step reads sample 0 only, as this one does
    count = -(-stored // every)
    head = json_bytes(dict(run=run_id, channels=chans, every=shown, count=count))
    yield head[:-1] + b',"samples":{'
    for j, c in enumerate(chans):
        yield (b"," if j else b"") + json_bytes(c) + b":["
        sep = b""
        for a, b in _windows(stored, every, 1):
            part = json_bytes(np.ascontiguousarray(store.samples(run_id, [c], every, start=a, stop=b)[:, 0]))
            if len(part) > 2:
                yield sep + part[1:-1]
                sep = b","
        yield b"]"
    yield b"}}"


def samples_csv_text(store: Store, run_id: int, channels: Sequence[str], every: int) -> Iterator[bytes]:
    """``GET /api/runs/{id}/samples?format=csv`` in pieces, a window of rows at a time: the same bytes as
    :func:`samples_csv` of the samples stored when it starts."""
    chans, stored = list(channels), store.sample_count(run_id)
    yield samples_csv(np.zeros((0, len(chans))), chans).encode()
    for a, b in _windows(stored, every, len(chans)):
        yield samples_csv(store.samples(run_id, chans, every, start=a, stop=b), chans).split("\n", 1)[1].encode()


def read_npz(data: bytes) -> tuple[dict[str, np.ndarray], dict[str, Any], list[dict[str, Any]]]:
    """An exported ``.npz``: ``(arrays, run row, events)``."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k not in ("__run__", "__events__")}
        row = json.loads(str(z["__run__"])) if "__run__" in z.files else {}
        events = json.loads(str(z["__events__"])) if "__events__" in z.files else []
    return arrays, row, events
