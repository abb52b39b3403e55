"""The conversion of an older ``experiments.db`` (one ``samples`` row per tick) to sample blocks, in place.

A file of an older server has a table ``samples`` with ``run_id, t`` and one REAL column per channel
(NULL for a value that was not finite). On the first start of a newer server
(:meth:`softpneu.server.store.Store.start`):

1. the table is renamed ``samples_v1`` (one statement);
2. run by run, its rows are read in order (their rowids ``run_id * 2**32 + k``, or ``t`` for a file of
   the first layout), written as blocks and every-100th rows, and deleted from ``samples_v1``, in one
   transaction per run: a crash or a kill at any point leaves every run either converted or not, and the
   next start goes on with the runs that are left (resumable);
3. ``samples_v1`` is dropped and the file vacuumed (its pages given back).

NULL reads as NaN, as it did. ``runs``, ``events`` and ``experiments`` are not touched.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import time

import numpy as np

from . import chunks
from .sampleblocks import _RUN_SPAN, _q, ensure_sample_tables, stored_count, write_blocks

__all__ = ["migrate_samples"]

log = logging.getLogger("softpneu.store")


def _old_table(conn: sqlite3.Connection) -> bool:
    """Rename an older ``samples`` table to ``samples_v1``; whether a ``samples_v1`` is there to convert."""
    kinds = dict(conn.execute("SELECT name, type FROM sqlite_master WHERE name IN ('samples', 'samples_v1')"))
    if kinds.get("samples") == "table" and "samples_v1" not in kinds:
        with conn:
            conn.execute("ALTER TABLE samples RENAME TO samples_v1")
        return True
    return kinds.get("samples_v1") == "table"


def migrate_samples(conn: sqlite3.Connection, limit: int | None = None, vacuum: bool = True) -> int:
    """Convert the runs of an older ``samples`` table to blocks (see the module); the runs converted.

    ``limit``: stop after that many runs (the rest are converted by the next call).
    """
    if not _old_table(conn):
        return 0
    ensure_sample_tables(conn)
    have = [r[1] for r in conn.execute("PRAGMA table_info(samples_v1)")]
    first_layout = conn.execute("SELECT 1 FROM samples_v1 WHERE rowid < ? LIMIT 1", [_RUN_SPAN]).fetchone()
    order = "t, rowid" if first_layout else "rowid"
    t0, done, rows = time.perf_counter(), 0, 0
    while limit is None or done < limit:
        row = conn.execute("SELECT run_id FROM samples_v1 LIMIT 1").fetchone()
        if row is None:
            break
        rid = int(row[0])
        listed = conn.execute("SELECT channels FROM runs WHERE id = ?", [rid]).fetchone()
        chans = [c for c in json.loads(listed[0])] if listed and listed[0] else []
        chans = [c for c in chans if c in have] or [c for c in have if c != "run_id"]
        if stored_count(conn, rid):  # blocks of this run already there (another tool): keep them, append after
            log.warning("run %s has sample blocks and older rows: the older rows are appended after them", rid)
        cur = conn.execute(f"SELECT {', '.join(_q(c) for c in chans)} FROM samples_v1 WHERE run_id = ? "
                           f"ORDER BY {order}", [rid])
        k = stored_count(conn, rid)
        while True:
            part = cur.fetchmany(chunks.BLOCK_ROWS)
            if not part:
                break
            data = np.array(part, dtype=float)  # NULL -> NaN
            write_blocks(conn, rid, k, chans, data)
            k += data.shape[0]
            rows += data.shape[0]
        conn.execute("DELETE FROM samples_v1 WHERE run_id = ?", [rid])
        conn.commit()
        done += 1
    if conn.execute("SELECT 1 FROM samples_v1 LIMIT 1").fetchone() is None:
        with conn:
            conn.execute("DROP TABLE samples_v1")
        if vacuum:
            conn.execute("VACUUM")
        log.warning("converted the samples of %d run(s) (%d rows) to sample blocks in %.1f s", done, rows,
                    time.perf_counter() - t0)
    return done
