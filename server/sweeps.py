"""Sweeps: designs of closed-loop runs stored in ``experiments.db``, run on this machine or a Dask cluster.

Tables (plain SQLite beside the run store's, written through this module's own connection; WAL
mode and a busy timeout let it share the file with the server's store writer):

``sweeps``
    ``id, name, status, spec`` (the design as given, JSON), ``design`` (as expanded: controllers,
    axes, method, ...), ``total, done, failed`` (points), ``scheduler`` (``local`` or the Dask
    address), ``threads, samples_every, sim_seconds, wall_seconds, error, pid, host, created,
    started, ended``. ``status``: ``pending``, ``running``, ``completed``, ``interrupted``
    (stopped half way: resume it), ``cancelled``, ``failed`` (the sweep itself, not a point).
``sweep_points``
    ``sweep_id, idx`` (unique), ``controller``, ``inputs`` (JSON ``{axis: value}``), ``status``
    (``pending``, ``completed``, ``failed``), ``error`` (why a point failed), ``metrics`` (JSON),
    ``sim_seconds, attempts, ended``.
``sweep_samples``
    only when asked (``samples_every``): ``sweep_id, idx, channels`` (JSON), ``every, rows``,
    ``data`` (little-endian float32, ``rows x len(channels)``, row-major).

Every point is written when its chunk ends, so an interrupted sweep loses at most the chunks in
flight; :func:`run_sweep` on it again evaluates only the points not yet ``completed`` (and, with
``retry_failed``, the failed ones).

Execution: ``scheduler=None`` runs chunks of points with :func:`softpneu.design.evaluate` (the
batch mode: numba threads on all cores, or ``threads=1`` for one core) in this process; a
``tcp://host:port`` address sends chunks to that Dask scheduler (``pip install 'softpneu[dask]'``;
each worker needs softpneu installed; one thread per worker process, since the compiled loop holds
the GIL). A chunk whose worker died is rescheduled by Dask; when Dask gives up (``KilledWorker``) it is
submitted again, up to ``MAX_LOST`` times, before its points are recorded as failed.

``python -m softpneu.server.sweeps --db PATH --id N`` runs (or resumes) one sweep: what the server starts
for ``POST /api/sweeps``, in its own process so that the compiled loops never hold the server's GIL.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import socket
import sqlite3
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import sqlite_utils

from softpneu import laws
from softpneu.design import Design, DesignError, design_from_spec, evaluate

from .store import jsonsafe, now_iso

__all__ = ["SweepDB", "SweepBusy", "create_sweep", "run_sweep", "SWEEP_STATUSES", "POINT_STATUSES", "MAX_LOST",
           "point_table", "design_summary"]

log = logging.getLogger("softpneu.sweeps")

SWEEP_STATUSES = ("pending", "running", "completed", "interrupted", "cancelled", "failed")
POINT_STATUSES = ("pending", "completed", "failed")
#: Times a chunk is submitted again after Dask gave up on it because its workers died.
MAX_LOST = 2
BUSY_TIMEOUT_MS = 30_000

SWEEPS_SCHEMA: dict[str, Any] = {
    "id": int, "name": str, "status": str, "spec": str, "design": str, "total": int, "done": int, "failed": int,
    "scheduler": str, "threads": int, "samples_every": int, "sim_seconds": float, "wall_seconds": float,
    "error": str, "pid": int, "host": str, "created": str, "started": str, "ended": str,
}
POINTS_SCHEMA: dict[str, Any] = {
    "sweep_id": int, "idx": int, "controller": str, "inputs": str, "status": str, "error": str, "metrics": str,
    "sim_seconds": float, "attempts": int, "ended": str,
}
SAMPLES_SCHEMA: dict[str, Any] = {"sweep_id": int, "idx": int, "channels": str, "every": int, "rows": int,
                                  "data": bytes}


class SweepBusy(RuntimeError):
    """The sweep is being run by a live process."""


def _dumps(obj: Any) -> str:
    return json.dumps(jsonsafe(obj), allow_nan=False)


def _loads_metrics(text: str | None) -> dict[str, Any]:
    if not text:
        return {}
    d = json.loads(text)
    return {k: (math.inf if v == "inf" else -math.inf if v == "-inf" else math.nan if v is None else v)
            for k, v in d.items()}


def design_summary(design: Design) -> dict[str, Any]:
    """The expanded design as JSON data (what ``sweeps.design`` holds)."""
    return jsonsafe(dict(controllers=list(design.controllers), plant=design.plant, method=design.method,
                         n=design.n, seed=design.seed, duration=design.duration, rate=design.rate,
                         setpoint=dict(theta=design.setpoint[0], gamma=design.setpoint[1]), gains=dict(design.gains),
                         axes=[a.as_dict() for a in design.axes], uncertainty=dict(design.uncertainty),
                         metrics=list(design.metrics), params=design.params.as_dict(),
                         plan=design.plan.as_dict() if design.plan is not None else None))


class SweepDB:
    """The sweep tables of one SQLite file, through a connection of its own (WAL, busy timeout)."""

    def __init__(self, path: str) -> None:
        self.path = str(path)
        conn = sqlite3.connect(self.path, timeout=BUSY_TIMEOUT_MS / 1000, check_same_thread=False)
        conn.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
        self.db = sqlite_utils.Database(conn)
        # the store's writer may be creating its own tables in the same file right now (a server's
        # start-up): a journal-mode change is refused at once rather than waited for, so try again
        deadline = time.monotonic() + 120.0
        while True:
            try:
                if self.db.execute("PRAGMA journal_mode").fetchone()[0] != "wal":
                    self.db.enable_wal()
                self._ensure_schema()
                break
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) or time.monotonic() > deadline:
                    raise
                time.sleep(0.2)

    def close(self) -> None:
        self.db.conn.close()

    def __enter__(self) -> SweepDB:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @contextmanager
    def _tx(self):
        conn = self.db.conn
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
        except BaseException:
            conn.rollback()
            raise
        else:
            conn.commit()

    def _ensure_schema(self) -> None:
        db = self.db
        if not db["sweeps"].exists():
            db["sweeps"].create(SWEEPS_SCHEMA, pk="id", not_null=["status", "created"],
                                defaults={"done": 0, "failed": 0, "sim_seconds": 0.0, "wall_seconds": 0.0})
        if not db["sweep_points"].exists():
            db["sweep_points"].create(POINTS_SCHEMA, pk=("sweep_id", "idx"), not_null=["status"],
                                      defaults={"attempts": 0}, foreign_keys=[("sweep_id", "sweeps", "id")])
            db["sweep_points"].create_index(["sweep_id", "status"], if_not_exists=True)
        if not db["sweep_samples"].exists():
            db["sweep_samples"].create(SAMPLES_SCHEMA, pk=("sweep_id", "idx"),
                                       foreign_keys=[("sweep_id", "sweeps", "id")])

    # -- writes ------------------------------------------------------------------------------------
    def create(self, spec: Mapping[str, Any], design: Design, *, name: str = "", scheduler: str | None = None,
               threads: int | None = None, samples_every: int | None = None) -> int:
        """Insert a sweep (status ``pending``) and all its points; return its id."""
        points = design.points()
        ctrl0 = design.controllers[0]
        with self._tx() as conn:
            cur = conn.execute(
                "INSERT INTO sweeps (name, status, spec, design, total, done, failed, scheduler, threads, "
                "samples_every, sim_seconds, wall_seconds, created) "
                "VALUES (?, 'pending', ?, ?, ?, 0, 0, ?, ?, ?, 0, 0, ?)",
                [name, _dumps(spec), _dumps(design_summary(design)), len(points), scheduler or "local", threads,
                 samples_every, now_iso()])
            sid = int(cur.lastrowid)
            conn.executemany(
                "INSERT INTO sweep_points (sweep_id, idx, controller, inputs, status, attempts) "
                "VALUES (?, ?, ?, ?, 'pending', 0)",
                ((sid, i, p.get("controller", ctrl0), _dumps(p)) for i, p in enumerate(points)))
        return sid

    def claim(self, sweep_id: int, *, scheduler: str | None, threads: int | None) -> dict[str, Any]:
        """Mark the sweep ``running`` by this process; :class:`SweepBusy` if a live process runs it."""
        with self._tx() as conn:
            row = conn.execute("SELECT status, pid, host FROM sweeps WHERE id = ?", [sweep_id]).fetchone()
            if row is None:
                raise KeyError(sweep_id)
            status, pid, host = row
            if status == "running" and pid and host == socket.gethostname() and _alive(pid) and pid != os.getpid():
                raise SweepBusy(f"sweep {sweep_id} is being run by process {pid}")
            conn.execute("UPDATE sweeps SET status = 'running', pid = ?, host = ?, scheduler = ?, threads = ?, "
                         "started = COALESCE(started, ?), ended = NULL, error = NULL WHERE id = ?",
                         [os.getpid(), socket.gethostname(), scheduler or "local", threads, now_iso(), sweep_id])
        return self.get(sweep_id) or {}

    def set_status(self, sweep_id: int, status: str, error: str | None = None, *, only_if: str | None = None) -> None:
        assert status in SWEEP_STATUSES
        ended = now_iso() if status != "running" else None
        sql = "UPDATE sweeps SET status = ?, error = ?, ended = ?"
        args: list[Any] = [status, error, ended]
        if status != "running":
            sql += ", pid = NULL"
        sql += " WHERE id = ?"
        args.append(sweep_id)
        if only_if:
            sql += " AND status = ?"
            args.append(only_if)
        with self._tx() as conn:
            conn.execute(sql, args)

    def record(self, sweep_id: int, results: Sequence[Mapping[str, Any]], wall: float = 0.0) -> None:
        """Write the results of finished points and the sweep's counters, in one transaction."""
        at = now_iso()
        idx = [int(r["index"]) for r in results]
        with self._tx() as conn:
            before = self._tally(conn, sweep_id, idx)
            conn.executemany(
                "UPDATE sweep_points SET status = ?, error = ?, metrics = ?, sim_seconds = ?, "
                "attempts = attempts + ?, ended = ? WHERE sweep_id = ? AND idx = ?",
                [(r["status"], r.get("error"), _dumps(r.get("metrics") or {}), float(r.get("sim_seconds") or 0.0),
                  int(r.get("attempts", 1)), at, sweep_id, int(r["index"])) for r in results])
            rows = [r for r in results if r.get("samples") is not None]
            if rows:
                conn.executemany(
                    "INSERT OR REPLACE INTO sweep_samples (sweep_id, idx, channels, every, rows, data) "
                    "VALUES (?, ?, ?, ?, ?, ?)",
                    [(sweep_id, int(r["index"]), json.dumps(r["samples"]["channels"]), int(r["samples"]["every"]),
                      int(r["samples"]["data"].shape[0]),
                      np.ascontiguousarray(r["samples"]["data"], dtype="<f4").tobytes()) for r in rows])
            # the counters move by what these points changed: a recount of the whole sweep's points held the file's
            # write lock for 10 ms and more a chunk on a sweep of 10^5 points, and starved the store's writer
            after = self._tally(conn, sweep_id, idx)
            conn.execute("UPDATE sweeps SET done = done + ?, failed = failed + ?, sim_seconds = sim_seconds + ?, "
                         "wall_seconds = wall_seconds + ? WHERE id = ?",
                         [after[0] - before[0], after[1] - before[1],
                          sum(float(r.get("sim_seconds") or 0.0) for r in results), wall, sweep_id])

    @staticmethod
    def _tally(conn: sqlite3.Connection, sweep_id: int, idx: Sequence[int]) -> tuple[int, int]:
        """Of the points ``idx`` of a sweep: how many are done (not pending), how many failed."""
        done = failed = 0
        for lo in range(0, len(idx), 500):
            part = idx[lo:lo + 500]
            d, f = conn.execute(f"SELECT COALESCE(SUM(status != 'pending'), 0), COALESCE(SUM(status = 'failed'), 0) "
                                f"FROM sweep_points WHERE sweep_id = ? AND idx IN ({','.join('?' * len(part))})",
                                [sweep_id, *part]).fetchone()
            done, failed = done + int(d), failed + int(f)
        return done, failed

    @staticmethod
    def _recount(conn: sqlite3.Connection, sweep_id: int) -> None:
        conn.execute(
            "UPDATE sweeps SET done = (SELECT COUNT(*) FROM sweep_points WHERE sweep_id = ? AND status != 'pending'), "
            "failed = (SELECT COUNT(*) FROM sweep_points WHERE sweep_id = ? AND status = 'failed') WHERE id = ?",
            [sweep_id, sweep_id, sweep_id])

    def reset_failed(self, sweep_id: int) -> int:
        with self._tx() as conn:
            cur = conn.execute("UPDATE sweep_points SET status = 'pending', error = NULL WHERE sweep_id = ? "
                               "AND status = 'failed'", [sweep_id])
            self._recount(conn, sweep_id)
        return cur.rowcount

    def mark_dead_running(self) -> list[int]:
        """Sweeps left ``running`` by a process of this host that no longer lives become ``interrupted``."""
        host = socket.gethostname()
        rows = self.db.execute("SELECT id, pid, host FROM sweeps WHERE status = 'running'").fetchall()
        dead = [sid for sid, pid, h in rows if h == host and not (pid and _alive(pid))]
        for sid in dead:
            self.set_status(sid, "interrupted", "the process running the sweep ended", only_if="running")
        return dead

    # -- reads -----------------------------------------------------------------------------------------
    def get(self, sweep_id: int) -> dict[str, Any] | None:
        row = self.db.execute("SELECT * FROM sweeps WHERE id = ?", [sweep_id]).fetchone()
        if row is None:
            return None
        cols = [d[0] for d in self.db.execute("SELECT * FROM sweeps LIMIT 0").description]
        return self._decode(dict(zip(cols, row, strict=True)))

    @staticmethod
    def _decode(d: dict[str, Any]) -> dict[str, Any]:
        for k in ("spec", "design"):
            if isinstance(d.get(k), str):
                d[k] = json.loads(d[k])
        total = d.get("total") or 0
        d["progress"] = (d.get("done") or 0) / total if total else 0.0
        d["pending"] = total - (d.get("done") or 0)
        d["completed"] = (d.get("done") or 0) - (d.get("failed") or 0)
        wall = d.get("wall_seconds") or 0.0
        d["sim_per_wall"] = (d.get("sim_seconds") or 0.0) / wall if wall > 0 else None
        return d

    def list(self, limit: int = 50, offset: int = 0) -> tuple[int, list[dict[str, Any]]]:
        total = self.db.execute("SELECT COUNT(*) FROM sweeps").fetchone()[0]
        cur = self.db.execute("SELECT * FROM sweeps ORDER BY id DESC LIMIT ? OFFSET ?", [limit, offset])
        cols = [d[0] for d in cur.description]
        return total, [self._decode(dict(zip(cols, r, strict=True))) for r in cur.fetchall()]

    def points(self, sweep_id: int, *, status: str | None = None, limit: int | None = None,
               offset: int = 0) -> list[dict[str, Any]]:
        sql = "SELECT idx, controller, inputs, status, error, metrics, sim_seconds, attempts FROM sweep_points " \
              "WHERE sweep_id = ?"
        args: list[Any] = [sweep_id]
        if status:
            sql += " AND status = ?"
            args.append(status)
        sql += " ORDER BY idx"
        if limit is not None:
            sql += " LIMIT ? OFFSET ?"
            args += [limit, offset]
        out = []
        for idx, ctrl, inputs, st, err, metrics, sim_s, attempts in self.db.execute(sql, args).fetchall():
            out.append(dict(index=idx, controller=ctrl, inputs=json.loads(inputs), status=st, error=err,
                            metrics=_loads_metrics(metrics), sim_seconds=sim_s, attempts=attempts))
        return out

    def samples(self, sweep_id: int, idx: int) -> tuple[list[str], int, np.ndarray] | None:
        row = self.db.execute("SELECT channels, every, rows, data FROM sweep_samples WHERE sweep_id = ? AND idx = ?",
                              [sweep_id, idx]).fetchone()
        if row is None:
            return None
        channels = json.loads(row[0])
        data = np.frombuffer(row[3], dtype="<f4").reshape(int(row[2]), len(channels))
        return channels, int(row[1]), data


def _alive(pid: int) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie (a finished child not yet reaped) is not alive
        with open(f"/proc/{int(pid)}/stat") as fh:
            return fh.read().split(") ", 1)[1][:1] != "Z"
    except (OSError, IndexError):
        return True


def point_table(points: Iterable[Mapping[str, Any]], metric: str) -> dict[str, np.ndarray]:
    """Inputs and one metric of points as arrays by name (``controller`` as an object array)."""
    pts = list(points)
    names = list(dict.fromkeys(k for p in pts for k in p["inputs"]))
    out: dict[str, np.ndarray] = {}
    for k in names:
        vals = [p["inputs"].get(k) for p in pts]
        out[k] = np.array(vals, dtype=object if any(isinstance(v, str) for v in vals) else float)
    out["controller"] = np.array([p["controller"] for p in pts], dtype=object)
    out[metric] = np.array([p["metrics"].get(metric, math.nan) if p["status"] == "completed" else math.nan
                            for p in pts], dtype=float)
    return out


# -- creation and execution ---------------------------------------------------------------------------
def create_sweep(db_path: str, spec: Mapping[str, Any], *, name: str = "", scheduler: str | None = None,
                 threads: int | None = None, samples_every: int | None = None) -> int:
    """Validate ``spec`` (:func:`softpneu.design.design_from_spec`) and store the sweep with its points."""
    design = design_from_spec(spec)
    with SweepDB(db_path) as sdb:
        return sdb.create(spec, design, name=name, scheduler=scheduler, threads=threads, samples_every=samples_every)


def _chunks(items: Sequence[Any], size: int) -> list[list[Any]]:
    return [list(items[i:i + size]) for i in range(0, len(items), size)]


class _Stop(Exception):
    pass


def run_sweep(db_path: str, sweep_id: int, *, scheduler: str | None = None, threads: int | None = None,
              chunk: int | None = None, retry_failed: bool = False,
              progress: Callable[[dict[str, Any]], None] | None = None,
              connect_timeout: float = 20.0) -> dict[str, Any]:
    """Run (or resume) sweep ``sweep_id``: every point not yet completed; return the sweep's row.

    Parameters
    ----------
    scheduler : str or None
        None: this machine; ``tcp://host:port``: that Dask scheduler.
    threads : int or None
        Local only: numba threads for the batch kernel (None: all cores; 1: one core, serial kernel).
    chunk : int or None
        Points per batch (local) or per task (Dask). Default: 8 per thread locally, 4 per Dask task.
    retry_failed : bool
        Also run again the points that failed before.
    progress : callable
        Called with the sweep's row after each chunk is written.
    connect_timeout : float
        Seconds to wait for the Dask scheduler.
    """
    with SweepDB(db_path) as sdb:
        row = sdb.get(sweep_id)
        if row is None:
            raise KeyError(sweep_id)
        design = design_from_spec(row["spec"])
        if retry_failed:
            sdb.reset_failed(sweep_id)
        sdb.claim(sweep_id, scheduler=scheduler, threads=threads)
        todo = [(p["index"], p["inputs"]) for p in sdb.points(sweep_id, status="pending")]
        every = row.get("samples_every") or None
        prev = signal.getsignal(signal.SIGTERM)
        in_main = _main_thread()

        def on_term(signum: int, frame: Any) -> None:
            raise _Stop()

        if in_main:
            signal.signal(signal.SIGTERM, on_term)
        try:
            if progress:
                progress(sdb.get(sweep_id) or {})
            if scheduler:
                _run_dask(sdb, design, sweep_id, todo, scheduler, chunk or 4, every, progress, connect_timeout)
            else:
                _run_local(sdb, design, sweep_id, todo, threads, chunk, every, progress)
        except (KeyboardInterrupt, _Stop):
            sdb.set_status(sweep_id, "interrupted", "interrupted; resume to finish the remaining points")
            raise KeyboardInterrupt from None
        except Exception as exc:
            log.exception("sweep %s failed", sweep_id)
            sdb.set_status(sweep_id, "failed", f"{type(exc).__name__}: {exc}")
            raise
        finally:
            if in_main:
                signal.signal(signal.SIGTERM, prev)
        sdb.set_status(sweep_id, "completed")
        return sdb.get(sweep_id) or {}


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _run_local(sdb: SweepDB, design: Design, sweep_id: int, todo: list, threads: int | None, chunk: int | None,
               every: int | None, progress: Callable | None) -> None:
    import numba

    from softpneu.batch import parallel_backend

    parallel = None
    if threads == 1:
        parallel = False
    elif threads is not None:
        if parallel_backend() is not None:
            numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    nthreads = 1 if parallel is False else numba.get_num_threads()
    size = chunk or max(8, 8 * nthreads)
    for part in _chunks(todo, size):
        t0 = time.perf_counter()
        results = evaluate(design, part, parallel=parallel, samples_every=every)
        sdb.record(sweep_id, results, time.perf_counter() - t0)
        if progress:
            progress(sdb.get(sweep_id) or {})


def _evaluate_with_laws(carried: dict, design: Design, part: list, **kw: Any) -> list:
    """:func:`evaluate` on a Dask worker, after registering the laws of the sweep's process there (their
    files travel along: :func:`softpneu.laws.ensure`; a package's law needs the package installed)."""
    laws.ensure(carried)
    return evaluate(design, part, **kw)


def _run_dask(sdb: SweepDB, design: Design, sweep_id: int, todo: list, scheduler: str, chunk: int,
              every: int | None, progress: Callable | None, connect_timeout: float) -> None:
    try:
        from distributed import Client, as_completed
        from distributed.scheduler import KilledWorker
    except ImportError:
        raise RuntimeError("a Dask scheduler needs dask.distributed: pip install 'softpneu[dask]'") from None
    t_start = time.perf_counter()
    with Client(scheduler, timeout=f"{connect_timeout}s") as client:
        parts = _chunks(todo, chunk)
        lost = [0] * len(parts)
        futures = {}
        for j, part in enumerate(parts):
            # pure=False: a resubmitted chunk is a new task, not the lost one's key
            fut = client.submit(_evaluate_with_laws, laws.carried(), design, part, parallel=False,
                                samples_every=every, pure=False)
            futures[fut] = j
        ac = as_completed(list(futures))
        last = time.perf_counter()
        for fut in ac:
            j = futures.pop(fut)
            try:
                results = fut.result()
            except KilledWorker as exc:
                lost[j] += 1
                if lost[j] <= MAX_LOST:
                    log.warning("chunk %d of sweep %s: its workers died (%s); submitting it again", j, sweep_id, exc)
                    new = client.submit(_evaluate_with_laws, laws.carried(), design, parts[j], parallel=False,
                                        samples_every=every, pure=False)
                    futures[new] = j
                    ac.add(new)
                    continue
                results = [dict(index=i, status="failed", error=f"lost with its Dask worker {lost[j]} times ({exc})",
                                metrics={}, sim_seconds=0.0) for i, _ in parts[j]]
            except Exception as exc:  # noqa: BLE001 - a task's error is its points' error, the sweep goes on
                results = [dict(index=i, status="failed", error=f"{type(exc).__name__}: {exc}", metrics={},
                                sim_seconds=0.0) for i, _ in parts[j]]
            for r in results:
                r["attempts"] = 1 + lost[j]
            now = time.perf_counter()
            sdb.record(sweep_id, results, now - last)  # wall time of the sweep, shared out over the chunks
            last = now
            if progress:
                progress(sdb.get(sweep_id) or {})
    log.info("sweep %s on %s: %d points in %.1f s", sweep_id, scheduler, len(todo), time.perf_counter() - t_start)


# -- the process the server starts ---------------------------------------------------------------
def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m softpneu.server.sweeps", description="run or resume one stored sweep")
    ap.add_argument("--db", required=True)
    ap.add_argument("--id", type=int, required=True)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--retry-failed", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from .presets import load_presets

    load_presets(args.db)
    try:
        laws.load_entry_points()
        laws.load_env()  # the server's --law-file and SOFTPNEU_LAW_FILES
    except laws.LawError as exc:
        print(f"sweep {args.id}: {exc}", file=sys.stderr)
        return 2
    try:
        run_sweep(args.db, args.id, scheduler=args.scheduler, threads=args.threads, chunk=args.chunk,
                  retry_failed=args.retry_failed)
    except KeyboardInterrupt:
        return 130
    except (SweepBusy, DesignError) as exc:
        print(f"sweep {args.id}: {exc}", file=sys.stderr)
        return 2
    except Exception:  # noqa: BLE001 - recorded in the sweep's row
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
