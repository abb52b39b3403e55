"""The run store: one SQLite file (``experiments.db``) via sqlite-utils, in WAL mode.

Tables (plain SQLite, readable in Datasette or the ``sqlite3`` shell):

``runs``
    one row per run: ``id, rig, plant, controller, gains (JSON), setpoint (JSON {theta, gamma}),
    parameters (JSON), preset, sensors (JSON), scenario, rate, duration, realtime, status, error,
    metrics (JSON), tags (JSON list), notes, channels (JSON list), ticks, skipped, overruns,
    created, started, ended`` (timestamps ISO 8601, UTC), ``plan`` (JSON, the run's experiment
    plan), ``provenance`` (JSON: versions, git commit, host), ``experiment_id`` and ``trial`` (the
    experiment the run is a trial of, and its index from 0; NULL for a lone run).
``experiments``
    one row per experiment: ``id, name, plan (JSON), controllers (JSON list of {controller, gains}),
    rig, trials`` (per controller), ``order`` (``sequential`` or ``random``), ``seed, rest`` (s),
    ``status, error, notes, created, ended``. Its runs are ``runs WHERE experiment_id = id``.
``sample_blocks``
    a run's samples: one row per block of consecutive ticks, ``id, run_id, k0`` (the index of its
    first sample, from 0), ``n`` (its samples), ``t0, t1`` (its first and last ``t``), ``codec``,
    ``channels`` (JSON list: the run's own channels, so a new law's estimates need no schema
    change), ``sizes`` (JSON list: each channel's encoded bytes) and ``data`` (BLOB: the channels'
    encoded arrays one after the other, :mod:`softpneu.server.chunks`: float64 bit for bit, NaN and
    +-inf included). Unique index on ``(run_id, k0)``.
``samples_every100``
    every 100th sample of every run (``k`` = 0, 100, 200, ...) as a plain row any SQLite client
    reads without softpneu: ``run_id, k, t`` and one REAL column per base channel (``theta, gamma,
    theta_ref, gamma_ref, P1, P2, u1, u2``; non-finite values as NULL) and ``extra`` (JSON object of
    the run's other channels, the controllers' estimates). Its rowid is ``run_id * 2**32 + k``
    (:func:`sample_rowid`); index on ``(run_id, t)``.
``samples``
    a view of ``samples_every100`` without ``extra`` (the name a plain client of an older file
    knows; an older file's one-row-per-tick ``samples`` table is converted on first open:
    :mod:`softpneu.server.migrate`).
``events``
    ``id, run_id, t`` (run time, s), ``kind`` (``start, setpoint, overrun, stop, fault, end``),
    ``data`` (JSON), ``at`` (wall time).

Every write goes through one writer thread fed by a queue. Samples are queued in chunks and
written in batches (per run one block or more and its every-100th rows, one transaction per
batch), at the latest ``flush_interval`` (0.25 s) after they were queued, so a crash loses at most
that much; a block is written in the transaction that commits it, so a crash never leaves half a
block. When a run ends, its small blocks (a real-time run writes one every 0.25 s) are rewritten
as blocks of up to :data:`~softpneu.server.chunks.BLOCK_ROWS` samples, in one transaction. Any
other write (create, finish, tag, delete) first flushes the pending samples, so the order of
operations is kept. Reads open their own connection: WAL lets them run while the writer writes.

``Store.open_direct(path)`` opens an existing file without a writer thread (the ``softpneu
runs`` command line): reads as usual, each write in its own short transaction, and no run is
marked interrupted (a server may be running on the same file).
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import sqlite3
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from contextlib import contextmanager
from datetime import UTC, datetime
from typing import Any

import numpy as np
import sqlite_utils

from . import chunks
from .contracts import BASE_CHANNELS, FINAL_STATUSES, RUN_STATUSES
from .migrate import migrate_samples
from .run import Run
from .sampleblocks import (
    _RUN_SPAN,
    DECIMATE,
    MAX_RUN_ID,
    SAMPLE_ROWID_BITS,
    StoreError,
    _q,
    compact_blocks,
    ensure_sample_tables,
    float_list,
    read_blocks,
    sample_rowid,
    stored_count,
    write_blocks,
)

__all__ = ["Store", "StoreError", "now_iso", "jsonsafe", "float_list", "sample_rowid", "metric_summary",
           "BASE_SAMPLE_COLUMNS", "DECIMATE",
           "RUN_STATUSES", "FINAL_STATUSES", "SAMPLE_ROWID_BITS", "MAX_RUN_ID"]

log = logging.getLogger("softpneu.store")

#: Channels every ``samples`` table has from the start (the core's BASE_CHANNELS).
BASE_SAMPLE_COLUMNS = BASE_CHANNELS
JSON_COLUMNS = ("gains", "setpoint", "parameters", "sensors", "metrics", "tags", "channels", "rig_info", "timing",
                "plan", "provenance", "step_metrics")
EXPERIMENT_JSON_COLUMNS = ("plan", "controllers")

#: Readers memory-map up to this much of the file (SQLite's ``mmap_size``).
MMAP_BYTES = 1 << 30

RUNS_SCHEMA: dict[str, Any] = {
    "id": int, "rig": str, "plant": str, "controller": str, "gains": str, "setpoint": str,
    "parameters": str, "preset": str, "sensors": str, "rig_info": str, "scenario": str,
    "rate": float, "duration": float, "realtime": int, "status": str, "error": str, "metrics": str,
    "tags": str, "notes": str, "channels": str, "ticks": int, "skipped": int, "overruns": int,
    "created": str, "started": str, "ended": str, "timing": str, "plan": str, "provenance": str,
    "step_metrics": str, "experiment_id": int, "trial": int,
}
EXPERIMENTS_SCHEMA: dict[str, Any] = {
    "id": int, "name": str, "plan": str, "controllers": str, "rig": str, "trials": int, "order": str,
    "seed": int, "rest": float, "status": str, "error": str, "notes": str, "created": str, "ended": str,
}
EVENTS_SCHEMA: dict[str, Any] = {"id": int, "run_id": int, "t": float, "kind": str, "data": str, "at": str}


def now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def jsonsafe(obj: Any) -> Any:
    """Plain JSON data: NaN becomes null, +-inf the strings "inf"/"-inf", numpy scalars numbers."""
    if isinstance(obj, dict):
        return {str(k): jsonsafe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonsafe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [jsonsafe(v) for v in obj.tolist()]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if math.isnan(v):
            return None
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return v
    return obj


def _flat_numbers(obj: Any, prefix: str = "") -> dict[str, float]:
    """Numeric leaves of stored metrics as ``{"theta_settling_time": v, "steps[1].theta_overshoot": v}``."""
    out: dict[str, float] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(_flat_numbers(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out.update(_flat_numbers(v, f"{prefix}[{i}]"))
    elif isinstance(obj, bool):
        pass
    elif isinstance(obj, (int, float)):
        out[prefix] = float(obj)
    elif obj in ("inf", "-inf"):  # jsonsafe's spelling of infinities
        out[prefix] = float(obj)
    return out


def metric_summary(metrics: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per metric over several runs' stored metrics: ``mean, sd, min, max`` of its finite values and ``n``.

    ``sd`` is the sample standard deviation (``None`` below two values); a metric that is infinite
    in some runs (a settling time never reached) says so in ``nonfinite``, its count.
    Nested metrics (per-step lists) are flattened to ``steps[1].theta_overshoot``.
    """
    values: dict[str, list[float]] = {}
    for m in metrics:
        for k, v in _flat_numbers(m).items():
            values.setdefault(k, []).append(v)
    out: dict[str, dict[str, Any]] = {}
    for k, vs in values.items():
        a = np.asarray(vs, dtype=float)
        fin = a[np.isfinite(a)]
        d: dict[str, Any] = dict(n=int(fin.size))
        if fin.size:
            d.update(mean=float(fin.mean()), sd=float(fin.std(ddof=1)) if fin.size > 1 else None,
                     min=float(fin.min()), max=float(fin.max()))
        else:
            d.update(mean=None, sd=None, min=None, max=None)
        if fin.size < a.size:
            d["nonfinite"] = int(a.size - fin.size)
        out[k] = d
    return out


def _dumps(obj: Any) -> str:
    return json.dumps(jsonsafe(obj), allow_nan=False)


#: How often the store's checkpointer copies the WAL back into the file (s).
CHECKPOINT_S = 0.5


def _columns(arrays: list[np.ndarray]) -> np.ndarray:
    """Consecutive chunks of rows as one column-major array, in one copy: the codec encodes a channel at a
    time, and reading a contiguous column instead of a row-major block's strided one made the encoding
    1.6-3x faster (bench/README.md, ingest)."""
    if len(arrays) == 1:
        return np.asfortranarray(arrays[0])
    out = np.empty((sum(a.shape[0] for a in arrays), arrays[0].shape[1]), order="F")
    at = 0
    for a in arrays:
        out[at:at + a.shape[0]] = a
        at += a.shape[0]
    return out


class Store:
    """The run store of one SQLite file. ``start()`` before use, ``stop()`` to flush and close."""

    def __init__(self, path: str, flush_interval: float = 0.25, max_pending: int = 50_000) -> None:
        self.path = str(path)
        self.flush_interval = float(flush_interval)
        self.max_pending = int(max_pending)
        self._q: queue.Queue = queue.Queue()
        # sample chunks wait here, not in _q: a chunk wakes the writer only when it is the first since the
        # writer last took them (or tops max_pending), not each time (a wake a chunk, at 100 rows a chunk,
        # cost the producer and the writer a thread switch each; bench/README.md, ingest)
        self._samples: list[tuple[int, tuple[str, ...], np.ndarray]] = []
        self._queued_rows = 0
        self._slock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._direct = False
        self._no_blocks = False  # open_direct on an older file with no samples (no sample_blocks table)
        self._next: dict[int, int] = {}  # writer thread only: index of the next sample of each run
        self._checked: set[tuple[str, ...]] = set()  # channel lists add_samples has validated
        self.interrupted: list[int] = []  # runs found 'running' at start-up
        self.rows_written = 0
        self.write_errors = 0

    # -- life cycle --------------------------------------------------------------------------
    def start(self) -> None:
        """Create the schema, mark runs left running as interrupted, start the writer."""
        if self._thread is not None:
            return
        db = sqlite_utils.Database(self.path)
        try:
            db.enable_wal()
            self._ensure_schema(db)
            migrate_samples(db.conn)
            rows = db.execute("SELECT id FROM runs WHERE status IN ('running', 'queued')").fetchall()
            self.interrupted = [r[0] for r in rows]
            if self.interrupted:
                with db.conn:
                    db.execute("UPDATE runs SET status = 'interrupted', ended = COALESCE(ended, ?), "
                               "error = COALESCE(error, CASE status WHEN 'queued' THEN "
                               "'the server stopped while the run was queued' ELSE "
                               "'the server stopped during the run' END) "
                               "WHERE status IN ('running', 'queued')", [now_iso()])
                log.warning("marked %d run(s) interrupted: %s", len(self.interrupted), self.interrupted)
            with db.conn:
                db.execute("UPDATE experiments SET status = 'interrupted', ended = COALESCE(ended, ?), "
                           "error = COALESCE(error, 'the server stopped during the experiment') "
                           "WHERE status = 'running'", [now_iso()])
        finally:
            db.close()
        self._thread = threading.Thread(target=self._writer, name="softpneu-store-writer", daemon=True)
        self._thread.start()

    @classmethod
    def open_direct(cls, path: str) -> Store:
        """An existing store without a writer thread (the command line; a server may run on the same file).

        Reads work as usual; writes run at once, each in its own transaction. Runs left ``running``
        are not touched. :class:`StoreError` if ``path`` is not a run store.
        """
        path = str(path)
        if not os.path.isfile(path):
            raise StoreError(f"no such file: {path}")
        store = cls(path)
        try:
            with store._read() as conn:
                tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{path} is not an SQLite file ({exc})") from None
        if "samples_v1" in tables or "samples" in tables:  # a table, not the view: an older file
            with store._read() as conn:
                rows = any(conn.execute(f"SELECT 1 FROM {t} LIMIT 1").fetchone() is not None
                           for t in ("samples_v1", "samples") if t in tables)
            if rows:
                raise StoreError(f"{path} has the sample layout of an older server: start the server once "
                                 "(softpneu serve) to convert it")
            if "sample_blocks" not in tables:  # an older file without samples: nothing to convert, none to read
                store._no_blocks = True
                tables.add("sample_blocks")
        missing = {"runs", "sample_blocks", "events"} - tables
        if missing:
            raise StoreError(f"{path} is not a softpneu run store (no table {', '.join(sorted(missing))})")
        store._direct = True
        return store

    def stop(self, timeout: float = 10.0) -> None:
        """Write everything queued, then stop the writer thread."""
        if self._thread is None:
            return
        self._q.put(("stop", None, None))
        self._thread.join(timeout)
        self._thread = None

    @property
    def running(self) -> bool:
        return self._direct or (self._thread is not None and self._thread.is_alive())

    @staticmethod
    def _ensure_schema(db: sqlite_utils.Database) -> None:
        runs = db["runs"]
        if not runs.exists():
            runs.create(RUNS_SCHEMA, pk="id", not_null=["status", "created"],
                        defaults={"tags": "[]", "notes": "", "ticks": 0, "skipped": 0, "overruns": 0})
        else:
            have = set(runs.columns_dict)
            for name, kind in RUNS_SCHEMA.items():
                if name not in have:
                    runs.add_column(name, kind)
        runs.create_index(["status"], if_not_exists=True)
        runs.create_index(["controller"], if_not_exists=True)
        runs.create_index(["experiment_id", "trial"], if_not_exists=True)
        experiments = db["experiments"]
        if not experiments.exists():
            experiments.create(EXPERIMENTS_SCHEMA, pk="id", not_null=["status", "created"],
                               defaults={"notes": "", "order": "sequential"})
        else:
            have = set(experiments.columns_dict)
            for name, kind in EXPERIMENTS_SCHEMA.items():
                if name not in have:
                    experiments.add_column(name, kind)
        ensure_sample_tables(db.conn)
        events = db["events"]
        if not events.exists():
            events.create(EVENTS_SCHEMA, pk="id", not_null=["run_id", "kind"],
                          foreign_keys=[("run_id", "runs", "id")])
        events.create_index(["run_id", "t"], if_not_exists=True)

    # -- the writer ---------------------------------------------------------------------------
    def _writer(self) -> None:
        chunks.codec_lib()  # at once, beside the server's start-up, not at the first write (a second or more)
        db = sqlite_utils.Database(self.path)
        db.execute("PRAGMA synchronous = NORMAL")
        # the WAL is copied back into the file by a thread of its own (_checkpointer), not by the commit
        # that crosses 1000 pages: that copy and its fsync took two thirds of a commit of samples
        db.execute("PRAGMA wal_autocheckpoint = 0")
        done = threading.Event()
        ckpt = threading.Thread(target=self._checkpointer, args=(done,), name="softpneu-store-checkpoint",
                                daemon=True)
        ckpt.start()
        pending: list[tuple[int, tuple[str, ...], np.ndarray]] = []
        npending = 0
        oldest = 0.0
        try:
            while True:
                timeout = None
                if pending:
                    timeout = max(0.0, oldest + self.flush_interval - time.monotonic())
                try:
                    kind, a, b = self._q.get(timeout=timeout)
                except queue.Empty:
                    kind = "samples"
                # every chunk queued so far, before the call that came (a thread's samples precede its calls)
                with self._slock:
                    taken, self._samples, self._queued_rows = self._samples, [], 0
                if taken:
                    if not pending:
                        oldest = time.monotonic()
                    pending += taken
                    npending += sum(c[2].shape[0] for c in taken)
                if kind == "samples":
                    if pending and (npending >= self.max_pending or time.monotonic() - oldest >= self.flush_interval):
                        self._flush(db, pending)
                        pending, npending = [], 0
                    continue
                if pending:
                    self._flush(db, pending)
                    pending, npending = [], 0
                if kind == "stop":
                    break
                fn, fut = a, b
                try:
                    result = fn(db)
                except Exception as exc:  # a failed write must not kill the writer
                    self.write_errors += 1
                    log.exception("store write failed")
                    if fut is not None:
                        fut.set_exception(exc)
                else:
                    if fut is not None:
                        fut.set_result(result)
        finally:
            done.set()
            ckpt.join(30)
            db.close()

    def _checkpointer(self, done: threading.Event) -> None:
        """Copy the WAL into the file every :data:`CHECKPOINT_S` s (PASSIVE: it never blocks the writer or a
        reader), beside the writer's commits instead of inside one; the WAL stays as long as that many
        seconds of writes. Closing the last connection checkpoints what is left (SQLite's own)."""
        conn = sqlite3.connect(self.path, timeout=30, check_same_thread=False)
        try:
            while not done.wait(CHECKPOINT_S):
                try:
                    conn.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchall()
                except sqlite3.Error as exc:  # a busy file: the next one copies it
                    log.debug("checkpoint: %s", exc)
        finally:
            conn.close()

    def _next_index(self, conn: sqlite3.Connection, run_id: int) -> int:
        k = self._next.get(run_id)
        if k is None:
            k = stored_count(conn, run_id)
        return k

    def _flush(self, db: sqlite_utils.Database, pending: list) -> None:
        """Write queued sample chunks: per run its consecutive chunks as blocks, one transaction for all."""
        if not pending:
            return
        conn = db.conn
        groups: dict[int, list[tuple[tuple[str, ...], list[np.ndarray]]]] = {}
        for run_id, cols, data in pending:  # a run's chunks in order; a change of channels starts a new block
            runs = groups.setdefault(run_id, [])
            if runs and runs[-1][0] == cols:
                runs[-1][1].append(data)
            else:
                runs.append((cols, [data]))
        written = 0
        try:
            for run_id, parts in groups.items():
                for cols, arrays in parts:
                    data = _columns(arrays)
                    k = self._next_index(conn, run_id)
                    write_blocks(conn, run_id, k, cols, data)
                    self._next[run_id] = k + data.shape[0]
                    written += data.shape[0]
            conn.commit()
            self.rows_written += written
        except Exception:
            self.write_errors += 1
            log.exception("writing samples failed")
            for run_id in groups:  # recount from the file: the indices stay contiguous
                self._next.pop(run_id, None)
            try:
                conn.rollback()
            except sqlite3.Error:
                pass

    def _submit(self, fn: Callable[[sqlite_utils.Database], Any], wait: bool = True) -> Any:
        if self._direct:
            conn = sqlite3.connect(self.path, timeout=30)
            db = sqlite_utils.Database(conn)
            try:
                result = fn(db)
                if conn.in_transaction:
                    conn.commit()
                return result
            finally:
                conn.close()
        if not self.running:
            raise StoreError("the store is not running")
        fut: Future | None = Future() if wait else None
        self._q.put(("call", fn, fut))
        if fut is None:
            return None
        return fut.result(timeout=30)

    def barrier(self) -> None:
        """Return once everything queued before has been written."""
        self._submit(lambda db: None)

    # -- writes -------------------------------------------------------------------------------------
    def create_run(self, **fields: Any) -> int:
        """Insert a run (status ``running`` unless given) and return its id."""
        row = self._encode(fields)
        row.setdefault("status", "running")
        row.setdefault("created", now_iso())
        row.setdefault("tags", "[]")
        row.setdefault("notes", "")

        def op(db: sqlite_utils.Database) -> int:
            with db.conn:
                rid = int(db["runs"].insert(row).last_pk)
                if rid > MAX_RUN_ID:  # only if another client inserted a huge id
                    db.conn.execute("DELETE FROM runs WHERE id = ?", [rid])
                    raise StoreError(f"run ids above {MAX_RUN_ID} cannot hold samples")
            self._next.pop(rid, None)  # an id may be reused after a delete
            return rid

        return self._submit(op)

    def update_run(self, run_id: int, wait: bool = True, **fields: Any) -> None:
        row = self._encode(fields)

        def op(db: sqlite_utils.Database) -> None:
            db["runs"].update(run_id, row)

        self._submit(op, wait)

    def finish_run(self, run_id: int, status: str, error: str | None = None, **fields: Any) -> None:
        """Set the final status (after every sample queued before has been written)."""
        if status not in FINAL_STATUSES:
            raise ValueError(f"status must be one of {FINAL_STATUSES}, got {status!r}")
        fields.setdefault("ended", now_iso())
        self.update_run(run_id, status=status, error=error, **fields)
        if not self._direct:
            self._submit(lambda db: self._ended_run(db, run_id), wait=False)

    def _ended_run(self, db: sqlite_utils.Database, run_id: int) -> None:
        """Writer thread, after a run's last samples: compact its blocks, forget its next index."""
        self._next.pop(run_id, None)
        compact_blocks(db.conn, run_id)

    def add_samples(self, run_id: int, channels: Sequence[str], rows: np.ndarray | list, copy: bool = True) -> None:
        """Queue sample rows (one per tick, columns in ``channels`` order); written in batches.

        Values are stored bit for bit (NaN and +-inf as they are). The rows are copied (the caller may
        reuse its array) unless ``copy=False``: a float64 array nobody writes to any more is then queued as is.
        """
        if self._direct:
            raise StoreError("samples are written by the server's store, not a direct one")
        data = np.array(rows, dtype=float, ndmin=2, copy=True if copy else None)
        if data.size == 0:
            return
        if data.shape[1] != len(channels):
            raise StoreError(f"{data.shape[1]} values per row for {len(channels)} channels")
        cols = tuple(channels)
        if cols not in self._checked:  # a run sends the same channels chunk after chunk: checked once
            for c in cols:
                _q(c)
            self._checked.add(cols)
        if not self.running:
            raise StoreError("the store is not running")
        with self._slock:
            wake = not self._samples or self._queued_rows < self.max_pending <= self._queued_rows + data.shape[0]
            self._samples.append((int(run_id), cols, data))
            self._queued_rows += data.shape[0]
        if wake:
            self._q.put(("samples", None, None))

    def add_event(self, run_id: int, t: float | None, kind: str, data: Any = None, wait: bool = False) -> None:
        row = dict(run_id=int(run_id), t=None if t is None else float(t), kind=kind,
                   data=None if data is None else _dumps(data), at=now_iso())

        def op(db: sqlite_utils.Database) -> None:
            db["events"].insert(row)

        self._submit(op, wait)

    def set_tags_notes(self, run_id: int, tags: list[str] | None = None, notes: str | None = None) -> bool:
        fields: dict[str, Any] = {}
        if tags is not None:
            fields["tags"] = _dumps(list(tags))
        if notes is not None:
            fields["notes"] = notes

        if not 0 <= run_id <= MAX_RUN_ID:
            return False

        def op(db: sqlite_utils.Database) -> bool:
            if db.execute("SELECT 1 FROM runs WHERE id = ?", [run_id]).fetchone() is None:
                return False
            if fields:
                db["runs"].update(run_id, fields)
            return True

        return self._submit(op)

    def delete_run(self, run_id: int) -> bool:
        if not 1 <= run_id <= MAX_RUN_ID:
            return False

        def op(db: sqlite_utils.Database) -> bool:
            lo = sample_rowid(run_id)
            with db.conn:
                db.conn.execute("DELETE FROM sample_blocks WHERE run_id = ?", [run_id])
                db.conn.execute("DELETE FROM samples_every100 WHERE rowid BETWEEN ? AND ?", [lo, lo + _RUN_SPAN - 1])
                db.conn.execute("DELETE FROM events WHERE run_id = ?", [run_id])
                cur = db.conn.execute("DELETE FROM runs WHERE id = ?", [run_id])
            self._next.pop(run_id, None)
            return cur.rowcount > 0

        return self._submit(op)

    # -- experiments ------------------------------------------------------------------------------
    def create_experiment(self, **fields: Any) -> int:
        """Insert an experiment (status ``running`` unless given) and return its id.

        Fields are the ``experiments`` columns: ``plan`` and ``controllers`` as JSON data.
        """
        row = self._encode_experiment(fields)
        row.setdefault("status", "running")
        row.setdefault("created", now_iso())

        def op(db: sqlite_utils.Database) -> int:
            with db.conn:
                return int(db["experiments"].insert(row).last_pk)

        return self._submit(op)

    def update_experiment(self, experiment_id: int, **fields: Any) -> None:
        row = self._encode_experiment(fields)

        def op(db: sqlite_utils.Database) -> None:
            db["experiments"].update(experiment_id, row)

        self._submit(op)

    def finish_experiment(self, experiment_id: int, status: str, error: str | None = None) -> None:
        """Set an experiment's final status (``completed``, ``stopped``, ``aborted``, ``failed``, ...)."""
        if status not in FINAL_STATUSES:
            raise ValueError(f"status must be one of {FINAL_STATUSES}, got {status!r}")
        self.update_experiment(experiment_id, status=status, error=error, ended=now_iso())

    @staticmethod
    def _encode_experiment(fields: dict[str, Any]) -> dict[str, Any]:
        out = {}
        for k, v in fields.items():
            if k not in EXPERIMENTS_SCHEMA:
                raise StoreError(f"experiments has no column {k!r}")
            if k in EXPERIMENT_JSON_COLUMNS and v is not None and not isinstance(v, str):
                v = _dumps(v)
            out[k] = v
        return out

    @staticmethod
    def _encode(fields: dict[str, Any]) -> dict[str, Any]:
        out = {}
        for k, v in fields.items():
            if k not in RUNS_SCHEMA:
                raise StoreError(f"runs has no column {k!r}")
            if k in JSON_COLUMNS and v is not None and not isinstance(v, str):
                v = _dumps(v)
            elif isinstance(v, bool):
                v = int(v)
            elif isinstance(v, (float, np.floating)):
                v = float(v) if math.isfinite(v) else None
            out[k] = v
        return out

    # -- reads ------------------------------------------------------------------------------------
    @contextmanager
    def _read(self):
        conn = sqlite3.connect(self.path, timeout=10)
        conn.row_factory = sqlite3.Row
        conn.execute(f"PRAGMA mmap_size = {MMAP_BYTES}")  # reads map the file: no copy per page
        try:
            yield conn
        finally:
            conn.close()

    @staticmethod
    def _decode(row: sqlite3.Row) -> dict[str, Any]:
        d = dict(row)
        for k in JSON_COLUMNS:
            if k in d and isinstance(d[k], str):
                try:
                    d[k] = json.loads(d[k])
                except ValueError:
                    pass
        if "realtime" in d and d["realtime"] is not None:
            d["realtime"] = bool(d["realtime"])
        return d

    @staticmethod
    def _count(conn: sqlite3.Connection, run_id: int) -> int:
        """Samples stored for a run (one index seek: the end of its last block)."""
        if not 0 <= run_id <= MAX_RUN_ID or not conn.execute(
                "SELECT 1 FROM sqlite_master WHERE name = 'sample_blocks'").fetchone():
            return 0
        return stored_count(conn, run_id)

    def get_run(self, run_id: int) -> dict[str, Any] | None:
        if not 0 <= run_id <= MAX_RUN_ID:
            return None
        with self._read() as conn:
            row = conn.execute("SELECT * FROM runs WHERE id = ?", [run_id]).fetchone()
            if row is None:
                return None
            run = self._decode(row)
            run["samples"] = self._count(conn, run_id)
        return run

    def run(self, run_id: int) -> Run | None:
        """A stored run as a :class:`~softpneu.server.run.Run` (None for an unknown id): the row and events
        now, the samples when asked for."""
        row = self.get_run(run_id)
        if row is None:
            return None

        def source(channels: Sequence[str] | None, every: int) -> dict[str, np.ndarray]:
            chans = list(channels) if channels is not None else list(row.get("channels") or [])
            data = self.samples(run_id, chans, every)
            return {c: data[:, i] for i, c in enumerate(chans)}

        return Run(jsonsafe(row), jsonsafe(self.events(run_id)), source)

    def list_runs(self, *, controller: str | None = None, status: str | None = None, tag: str | None = None,
                  plant: str | None = None, since: str | None = None, until: str | None = None,
                  limit: int = 50, offset: int = 0,
                  experiment_id: int | None = None) -> tuple[int, list[dict[str, Any]]]:
        where, args = [], []
        if experiment_id is not None:
            where.append("experiment_id = ?")
            args.append(int(experiment_id))
        if controller:
            where.append("controller = ?")
            args.append(controller)
        if status:
            where.append("status = ?")
            args.append(status)
        if plant:
            where.append("plant = ?")
            args.append(plant)
        if tag:
            where.append("EXISTS (SELECT 1 FROM json_each(runs.tags) WHERE value = ?)")
            args.append(tag)
        if since:
            where.append("created >= ?")
            args.append(since)
        if until:
            where.append("created < ?")
            args.append(until)
        clause = f"WHERE {' AND '.join(where)}" if where else ""
        with self._read() as conn:
            total = conn.execute(f"SELECT COUNT(*) FROM runs {clause}", args).fetchone()[0]
            rows = conn.execute(f"SELECT * FROM runs {clause} ORDER BY id DESC LIMIT ? OFFSET ?",
                                [*args, limit, offset]).fetchall()
            runs = [self._decode(r) for r in rows]
            for run in runs:
                run["samples"] = self._count(conn, run["id"])
        return total, runs

    def events(self, run_id: int) -> list[dict[str, Any]]:
        with self._read() as conn:
            rows = conn.execute("SELECT t, kind, data, at FROM events WHERE run_id = ? ORDER BY id",
                                [run_id]).fetchall()
        out = []
        for r in rows:
            d = dict(r)
            d["data"] = json.loads(d["data"]) if d["data"] else None
            out.append(d)
        return out

    def samples(self, run_id: int, channels: Sequence[str], every: int = 1, start: int = 0,
                stop: int | None = None) -> np.ndarray:
        """Samples ``start, start + every, ...`` (below ``stop``) of a run as float64 ``(rows, channels)``.

        Values as they were written (bit for bit); a channel a block lacks reads as NaN. Only the
        blocks that overlap the range and only the channels asked for are decoded. The array is in
        column-major (Fortran) order: each channel is one contiguous column.
        """
        every, start = max(1, int(every)), max(0, int(start))
        for c in channels:
            _q(c)
        if not 0 <= run_id <= MAX_RUN_ID or start >= _RUN_SPAN or self._no_blocks:
            return np.zeros((0, len(channels)))
        stop = _RUN_SPAN if stop is None else max(0, min(int(stop), _RUN_SPAN))
        with self._read() as conn:
            conn.row_factory = None
            return read_blocks(conn, run_id, channels, every, start, stop)

    def sample_count(self, run_id: int) -> int:
        with self._read() as conn:
            return self._count(conn, run_id)

    @staticmethod
    def _has_experiments(conn: sqlite3.Connection) -> bool:
        return conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'experiments'").fetchone() \
            is not None  # a file no server has opened since experiments came (open_direct)

    def list_experiments(self, limit: int = 50, offset: int = 0) -> tuple[int, list[dict[str, Any]]]:
        """``(total, experiments newest first)``, each with ``runs``: how many of its runs are stored."""
        with self._read() as conn:
            if not self._has_experiments(conn):
                return 0, []
            total = conn.execute("SELECT COUNT(*) FROM experiments").fetchone()[0]
            rows = conn.execute("SELECT e.*, (SELECT COUNT(*) FROM runs WHERE experiment_id = e.id) AS runs "
                                "FROM experiments e ORDER BY e.id DESC LIMIT ? OFFSET ?", [limit, offset]).fetchall()
        return total, [self._decode_experiment(r) for r in rows]

    def experiment(self, experiment_id: int) -> dict[str, Any] | None:
        """An experiment with its trials and, per controller, statistics of each metric over its trials.

        Returns ``None`` for an unknown id. Else the ``experiments`` row plus ``runs``: its runs in
        trial order (``id, trial, controller, gains, status, metrics, rest``; ``rest``: a rest between
        trials, without a trial number), and ``per_controller``: one entry per controller and gains
        (rests left out), in the order they first ran, with ``trials`` (its runs),
        ``completed`` and ``metrics``: :func:`metric_summary` over its *completed* trials (an
        aborted or failed trial's metrics describe a partial run; its status is in ``runs``).
        """
        if not 0 <= experiment_id <= MAX_RUN_ID:
            return None
        with self._read() as conn:
            if not self._has_experiments(conn):
                return None
            row = conn.execute("SELECT * FROM experiments WHERE id = ?", [experiment_id]).fetchone()
            if row is None:
                return None
            exp = self._decode_experiment(row)
            runs = [self._decode(r) for r in conn.execute(
                "SELECT id, trial, controller, gains, status, metrics FROM runs WHERE experiment_id = ? "
                "ORDER BY trial, id", [experiment_id]).fetchall()]
        groups: dict[tuple[str, str], dict[str, Any]] = {}
        for run in runs:
            run["rest"] = run["trial"] is None  # a rest between trials (no trial number): no controller's trial
            if run["rest"]:
                continue
            key = (run["controller"], json.dumps(run["gains"], sort_keys=True))
            g = groups.setdefault(key, dict(controller=run["controller"], gains=run["gains"], trials=0,
                                            completed=0, runs=[], _metrics=[]))
            g["trials"] += 1
            g["runs"].append(run["id"])
            if run["status"] == "completed":
                g["completed"] += 1
                g["_metrics"].append(run["metrics"] or {})
        exp["runs"] = runs
        exp["per_controller"] = []
        for g in groups.values():
            g["metrics"] = metric_summary(g.pop("_metrics"))
            exp["per_controller"].append(g)
        return exp

    @staticmethod
    def _decode_experiment(row: sqlite3.Row) -> dict[str, Any]:
        d = dict(row)
        for k in EXPERIMENT_JSON_COLUMNS:
            if isinstance(d.get(k), str):
                try:
                    d[k] = json.loads(d[k])
                except ValueError:
                    pass
        return d
