"""The run store's sample tables in SQLite: blocks of a run's samples, and every 100th sample as plain rows.

See :mod:`softpneu.server.store` for the tables (``sample_blocks``, ``samples_every100``, the view
``samples``) and :mod:`softpneu.server.chunks` for the codec of a block. These functions take an open
``sqlite3`` connection; the store's writer thread calls the writing ones, any reader the others.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import re
import sqlite3
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from . import chunks
from .contracts import BASE_CHANNELS

__all__ = ["StoreError", "float_list", "sample_rowid", "ensure_sample_tables", "stored_count", "write_blocks",
           "read_blocks", "compact_blocks", "COMPACT_BELOW", "DECIMATE", "DECIMATED_COLUMNS", "SAMPLE_ROWID_BITS",
           "MAX_RUN_ID"]

log = logging.getLogger("softpneu.store")

#: A run's samples have the rowids ``run_id << SAMPLE_ROWID_BITS`` + 0, 1, 2, ... (at most 2**32 per run).
SAMPLE_ROWID_BITS = 32
_RUN_SPAN = 1 << SAMPLE_ROWID_BITS
#: The largest run id whose samples fit the layout (rowids are signed 64-bit).
MAX_RUN_ID = (1 << (63 - SAMPLE_ROWID_BITS)) - 1
#: A run's blocks are rewritten as full ones when it ends only if they hold fewer samples than this on average:
#: a real-time run's 0.25 s batches (250 samples at 1 kHz) are, a scripted run's batches (thousands of samples each)
#: are not. Blocks of 4096 samples store within 5 % of full ones (bench/README.md), and rewriting them would cost
#: a decode and an encode of the whole run (a quarter of the writer's work on a scripted run).
COMPACT_BELOW = 4096
#: ``samples_every100`` keeps the samples k = 0, DECIMATE, 2 * DECIMATE, ... of each run.
DECIMATE = 100
#: The ``samples_every100`` columns besides ``run_id, k`` and ``extra``: the base channels.
DECIMATED_COLUMNS = tuple(BASE_CHANNELS)
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")



class StoreError(RuntimeError):
    """The store is not running, or a write failed."""


def float_list(values: Any) -> list:
    """A float array as a JSON-ready list: non-finite values become None (fast for large arrays)."""
    a = np.asarray(values, dtype=float)
    out = a.tolist()
    bad = ~np.isfinite(a)
    if bad.any():
        if a.ndim == 1:
            for i in np.flatnonzero(bad).tolist():
                out[i] = None
        else:
            for i, j in zip(*np.nonzero(bad), strict=True):
                out[int(i)][int(j)] = None
    return out


def sample_rowid(run_id: int, k: int = 0) -> int:
    """The rowid of sample ``k`` (from 0) of run ``run_id`` in ``samples_every100``."""
    if not 0 <= int(run_id) <= MAX_RUN_ID:
        raise StoreError(f"run id {run_id} is outside 0..{MAX_RUN_ID}")
    return (int(run_id) << SAMPLE_ROWID_BITS) + int(k)


def _q(name: str) -> str:
    if not _IDENT.match(name):
        raise StoreError(f"invalid channel name {name!r}")
    return f'"{name}"'

_BLOCK_INSERT = ("INSERT INTO sample_blocks (run_id, k0, n, t0, t1, codec, channels, sizes, data) "
                 "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)")
_DECIMATED_INSERT = (f"INSERT OR REPLACE INTO samples_every100 (rowid, run_id, k, "
                     f"{', '.join(_q(c) for c in DECIMATED_COLUMNS)}, extra) "
                     f"VALUES ({', '.join('?' * (len(DECIMATED_COLUMNS) + 4))})")


def ensure_sample_tables(conn: sqlite3.Connection) -> None:
    """The sample tables and the ``samples`` view (a no-op when they exist)."""
    with conn:
        conn.execute("CREATE TABLE IF NOT EXISTS sample_blocks (id INTEGER PRIMARY KEY, "
                     "run_id INTEGER NOT NULL REFERENCES runs(id), k0 INTEGER NOT NULL, n INTEGER NOT NULL, "
                     "t0 REAL, t1 REAL, codec TEXT NOT NULL, channels TEXT NOT NULL, sizes TEXT NOT NULL, "
                     "data BLOB NOT NULL)")
        conn.execute("CREATE UNIQUE INDEX IF NOT EXISTS idx_sample_blocks_run_id_k0 ON sample_blocks (run_id, k0)")
        cols = ", ".join(f"{_q(c)} REAL" for c in DECIMATED_COLUMNS)
        conn.execute(f"CREATE TABLE IF NOT EXISTS samples_every100 (run_id INTEGER NOT NULL REFERENCES runs(id), "
                     f"k INTEGER NOT NULL, {cols}, extra TEXT)")
        conn.execute("CREATE INDEX IF NOT EXISTS idx_samples_every100_run_id_t ON samples_every100 (run_id, t)")
        have = conn.execute("SELECT type FROM sqlite_master WHERE name = 'samples'").fetchone()
        if have is None:
            conn.execute(f"CREATE VIEW samples AS SELECT run_id, k, "
                         f"{', '.join(_q(c) for c in DECIMATED_COLUMNS)} FROM samples_every100")


def stored_count(conn: sqlite3.Connection, run_id: int) -> int:
    row = conn.execute("SELECT k0 + n FROM sample_blocks WHERE run_id = ? ORDER BY k0 DESC LIMIT 1",
                       [run_id]).fetchone()
    return 0 if row is None else int(row[0])


def write_blocks(conn: sqlite3.Connection, run_id: int, k: int, cols: Sequence[str], data: np.ndarray) -> None:
    """Insert samples ``k, k + 1, ...`` of a run as blocks and their every-100th rows (no commit)."""
    cols = list(cols)
    names = json.dumps(cols)
    it = cols.index("t") if "t" in cols else None
    n = data.shape[0]
    rows = []
    for lo in range(0, n, chunks.BLOCK_ROWS):
        part = data[lo:lo + chunks.BLOCK_ROWS]
        blob, sizes = chunks.encode_block(part)
        t0 = t1 = None
        if it is not None:
            t0, t1 = float(part[0, it]), float(part[-1, it])
            t0, t1 = (t0 if math.isfinite(t0) else None), (t1 if math.isfinite(t1) else None)
        rows.append((run_id, k + lo, part.shape[0], t0, t1, chunks.CODEC, names, json.dumps(sizes), blob))
    conn.executemany(_BLOCK_INSERT, rows)
    first = (-k) % DECIMATE
    if first >= n:
        return
    dec = np.array(data[first::DECIMATE], dtype=float)
    dec[~np.isfinite(dec)] = np.nan  # NaN binds as NULL
    ks = range(k + first, k + n, DECIMATE)
    base = [dec[:, cols.index(c)].tolist() if c in cols else [None] * dec.shape[0] for c in DECIMATED_COLUMNS]
    others = [c for c in cols if c not in DECIMATED_COLUMNS]
    if others:
        idx = [cols.index(c) for c in others]
        vals = dec[:, idx]
        fmt = "{" + ", ".join(f'"{c}": %r' for c in others) + "}"  # a finite float's repr is JSON
        extra = [fmt % tuple(r) for r in vals.tolist()]
        for i in np.flatnonzero(np.isnan(vals).any(axis=1)).tolist():  # NaN: null
            extra[i] = json.dumps(dict(zip(others, float_list(vals[i]), strict=True)))
    else:
        extra = [None] * dec.shape[0]
    lo = sample_rowid(run_id)
    conn.executemany(_DECIMATED_INSERT, zip((lo + kk for kk in ks), itertools.repeat(run_id), ks, *base, extra,
                                           strict=False))


def read_blocks(conn: sqlite3.Connection, run_id: int, channels: Sequence[str], every: int, start: int,
                stop: int) -> np.ndarray:
    """Samples ``start, start + every, ...`` below ``stop`` of a run from its blocks (see Store.samples).

    One read transaction: the blocks' list and their bytes come from one snapshot of the file, so a run's blocks
    compacted (deleted and written again) by the writer meanwhile are read as they were, never as missing."""
    own = not conn.in_transaction
    if own:
        conn.execute("BEGIN")
    try:
        return _read_blocks(conn, run_id, channels, every, start, stop)
    finally:
        if own:
            conn.rollback()  # a read: nothing to keep, the snapshot released


def _read_blocks(conn: sqlite3.Connection, run_id: int, channels: Sequence[str], every: int, start: int,
                 stop: int) -> np.ndarray:
    want = list(channels)
    blocks = conn.execute("SELECT k0, n, codec, channels, sizes, id FROM sample_blocks "
                          "WHERE run_id = ? AND k0 + n > ? AND k0 < ? ORDER BY k0", [run_id, start, stop]).fetchall()
    if not blocks:
        return np.zeros((0, len(want)))
    end = min(stop, blocks[-1][0] + blocks[-1][1])
    count = max(0, -(-(end - start) // every))
    # NaN first only where something may be left unwritten: a gap between blocks, a channel a block lacks
    # (filling 60 000 x 12 values that the blocks then overwrite was a fifth of a full read)
    names_of = {b[5]: json.loads(b[3]) for b in blocks}  # each block's channels, by its id
    whole = blocks[0][0] <= start and all(b[0] == a[0] + a[1] for a, b in zip(blocks, blocks[1:], strict=False)) \
        and all(set(want) <= set(have) for have in names_of.values())
    shape = (count, len(want))
    out = np.empty(shape, order="F") if whole else np.full(shape, np.nan, order="F")
    tmp: np.ndarray | None = None
    for k0, n, codec, _names, sizes, rowid in blocks:
        have = names_of[rowid]
        # the samples of this block that are read: k = start + m * every within [k0, k0 + n) and below end
        lo = max(k0, start)
        first = lo + (-(lo - start)) % every
        last = min(k0 + n, end)
        if first >= last:
            continue
        m0 = (first - start) // every
        cnt = -(-(last - first) // every)
        cols = [(j, have.index(c)) for j, c in enumerate(want) if c in have]
        for j, part in _block_parts(conn, rowid, json.loads(sizes), cols):
            try:
                if isinstance(part, chunks.BlockError):
                    raise part
                if every == 1 and first == k0 and last == k0 + n:  # the whole block's channel: decoded in place
                    chunks.decode_part(part, n, out[m0:m0 + cnt, j], codec)
                    continue
                if tmp is None or tmp.size < n:
                    tmp = np.empty(max(n, chunks.BLOCK_ROWS))
                out[m0:m0 + cnt, j] = chunks.decode_part(part, n, tmp[:n], codec)[first - k0:last - k0:every]
            except chunks.BlockError as exc:
                log.error("run %s: the block at sample %s does not decode (%s): read as NaN", run_id, k0, exc)
                out[m0:m0 + cnt, j] = np.nan
    return out


def _block_parts(conn: sqlite3.Connection, rowid: int, sizes: list[int], cols: list[tuple[int, int]]
                 ) -> Iterator[tuple[int, bytes | chunks.BlockError]]:
    """``(j, the encoded part of channel i)`` for each ``(j, i)`` of ``cols``, read one after the other through
    SQLite's incremental blob I/O: only the bytes of the channels read (a comparison's 3 of 12), and each part
    dropped once decoded, so that a read touches a few hundred kB of new memory, not the run's encoded bytes (a
    fresh page costs more than its decoding on this machine: bench/README.md). A blob whose length is not the sum
    of ``sizes`` (or that is no blob) gives a BlockError for every channel."""
    offsets = list(itertools.accumulate(sizes, initial=0))
    done = 0
    try:
        with conn.blobopen("sample_blocks", "data", rowid, readonly=True) as b:
            if len(b) != offsets[-1]:
                raise chunks.BlockError(f"block sizes {sizes} do not match its {len(b)} bytes")
            for j, i in cols:
                b.seek(offsets[i])
                part = b.read(sizes[i])
                done += 1
                yield j, part
    except sqlite3.Error as exc:  # a NULL or non-blob value in data
        bad = chunks.BlockError(f"the block's data does not read as a blob: {exc}")
        yield from ((j, bad) for j, _ in cols[done:])
    except chunks.BlockError as exc:
        yield from ((j, exc) for j, _ in cols[done:])


def compact_blocks(conn: sqlite3.Connection, run_id: int) -> int:
    """Rewrite a run's blocks as full ones when they are many small ones (:data:`COMPACT_BELOW` on average;
    one transaction); blocks written."""
    stat = conn.execute("SELECT COUNT(*), COALESCE(SUM(n), 0), COUNT(DISTINCT channels) FROM sample_blocks "
                        "WHERE run_id = ?", [run_id]).fetchone()
    nblocks, total, kinds = int(stat[0]), int(stat[1]), int(stat[2])
    if kinds != 1 or nblocks <= 2 * (-(-total // chunks.BLOCK_ROWS)) or total >= COMPACT_BELOW * nblocks:
        return 0
    cols = json.loads(conn.execute("SELECT channels FROM sample_blocks WHERE run_id = ? LIMIT 1",
                                   [run_id]).fetchone()[0])
    if stored_count(conn, run_id) != total:
        return 0  # a gap (a batch lost to a write error): leave the blocks as they are
    data = read_blocks(conn, run_id, cols, 1, 0, total)
    with conn:
        conn.execute("DELETE FROM sample_blocks WHERE run_id = ?", [run_id])
        names, it = json.dumps(cols), cols.index("t") if "t" in cols else None
        rows = []
        for lo in range(0, total, chunks.BLOCK_ROWS):
            part = data[lo:lo + chunks.BLOCK_ROWS]
            blob, sizes = chunks.encode_block(part)
            t0 = t1 = None
            if it is not None and math.isfinite(part[0, it]) and math.isfinite(part[-1, it]):
                t0, t1 = float(part[0, it]), float(part[-1, it])
            rows.append((run_id, lo, part.shape[0], t0, t1, chunks.CODEC, names, json.dumps(sizes), blob))
        conn.executemany(_BLOCK_INSERT, rows)
    return len(rows)
