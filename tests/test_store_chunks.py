"""Sample blocks: lossless float64 columns, per-run channels, block boundaries, compaction, kill -9."""

from __future__ import annotations

import contextlib
import json
import signal
import sqlite3
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest
from livesupport import wait_for

from softpneu.server import chunks
from softpneu.server.sampleblocks import read_blocks
from softpneu.server.store import Store

CH = ("t", "theta", "gamma", "theta_ref", "gamma_ref", "P1", "P2", "u1", "u2", "zeta")


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _special(n: int, ncol: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = np.cumsum(rng.normal(size=(n, ncol)), axis=0)
    d[:, 0] = np.arange(n) * 1e-3
    raw = rng.integers(0, 2**63, size=n // 3, dtype=np.uint64)  # any bit pattern: NaN payloads, denormals
    d[: raw.size, -1] = raw.view(np.float64)
    if n < 9:
        d[:, 1] = [np.nan, -np.inf, np.inf, -0.0, 0.0, 1.0, 2.0, 3.0][:n]
        return d
    d[3, 1], d[4, 1], d[5, 1], d[6, 1] = np.nan, np.inf, -np.inf, -0.0
    d[7, 1] = np.uint64(0x7FF8_0000_DEAD_BEEF).view(np.float64)  # a NaN with a payload
    d[8, 1] = 5e-324  # the smallest denormal
    return d


@pytest.mark.parametrize("n", [1, 2, 257, 5000])
def test_a_block_decodes_bit_for_bit(n):
    d = _special(n, 6, seed=n)
    blob, sizes = chunks.encode_block(d)
    assert len(sizes) == 6 and sum(sizes) == len(blob)
    for j in range(6):
        np.testing.assert_array_equal(_bits(chunks.decode_channel(blob, sizes, j, n)), _bits(d[:, j]))


def test_a_damaged_or_truncated_block_is_an_error_never_data():
    d = _special(1000, 3)
    blob, sizes = chunks.encode_block(d)
    with pytest.raises(chunks.BlockError):
        chunks.decode_channel(blob[:-10], sizes, 0, 1000)  # half written
    with pytest.raises(chunks.BlockError):
        chunks.decode_channel(blob, sizes, 0, 999)  # not the block's length
    with pytest.raises(chunks.BlockError, match="unknown block codec"):
        chunks.decode_channel(blob, sizes, 0, 1000, codec="gzip")
    head = bytearray(blob)
    head[4:8] = (12345).to_bytes(4, "little")  # the header's decoded size
    with pytest.raises(chunks.BlockError):
        chunks.decode_channel(bytes(head), sizes, 0, 1000)


@pytest.fixture
def small_blocks(tmp_path, monkeypatch):
    """A started store whose blocks hold at most 300 rows (so a few hundred rows span several)."""
    monkeypatch.setattr(chunks, "BLOCK_ROWS", 300)
    store = Store(str(tmp_path / "e.db"))
    store.start()
    try:
        yield store
    finally:
        store.stop()


def test_runs_keep_their_own_channels_across_blocks(small_blocks):
    store = small_blocks
    a = store.create_run(controller="pid", plant="planar", channels=list(CH))
    other = ("t", "theta", "my_law_estimate", "another_one")  # a new law: no schema change
    b = store.create_run(controller="mine", plant="planar", channels=list(other))
    da, db_ = _special(1000, len(CH), 1), _special(1000, len(other), 2)
    for k in range(0, 1000, 100):
        store.add_samples(a, CH, da[k:k + 100])
        store.add_samples(b, other, db_[k:k + 100])
        store.barrier()  # a batch each: ten blocks of 100 rows a run (a real-time run's pattern)
    np.testing.assert_array_equal(_bits(store.samples(a, CH)), _bits(da))
    np.testing.assert_array_equal(_bits(store.samples(b, other)), _bits(db_))
    for every, start, stop in ((1, 250, 650), (7, 3, None), (300, 0, None), (1000, 299, None), (13, 599, 601)):
        got = store.samples(b, ["my_law_estimate", "t"], every, start=start, stop=stop)
        want = db_[start:stop:every][:, [2, 0]]
        np.testing.assert_array_equal(_bits(got), _bits(want), err_msg=f"{every} {start} {stop}")
    assert np.isnan(store.samples(a, ["t", "my_law_estimate"])[:, 1]).all()  # a channel run a lacks
    store.finish_run(a, "completed")
    store.barrier()
    with contextlib.closing(sqlite3.connect(store.path)) as conn:
        # the run's small blocks compacted into full ones when it ended
        assert conn.execute("SELECT n FROM sample_blocks WHERE run_id = ? ORDER BY k0", [a]).fetchall() == \
            [(300,), (300,), (300,), (100,)]
        assert conn.execute("SELECT COUNT(*) FROM sample_blocks WHERE run_id = ?", [b]).fetchone()[0] == 10
        cols = [r[1] for r in conn.execute("PRAGMA table_info(sample_blocks)")]
        assert "my_law_estimate" not in cols
    np.testing.assert_array_equal(_bits(store.samples(a, CH)), _bits(da))


def test_a_damaged_block_reads_as_nan_whether_read_whole_or_a_few_channels(small_blocks, caplog):
    store = small_blocks
    rid = store.create_run(controller="pid", plant="planar", channels=list(CH))
    data = _special(900, len(CH), 3)
    store.add_samples(rid, CH, data)
    store.finish_run(rid, "completed")
    store.barrier()
    # every channel, or two of ten (a read takes only the bytes of the channels it decodes)
    few = ["theta", "P1"]
    np.testing.assert_array_equal(_bits(store.samples(rid, few)), _bits(data[:, [1, 5]]))
    with contextlib.closing(sqlite3.connect(store.path)) as conn, conn:
        conn.execute("UPDATE sample_blocks SET data = substr(data, 1, length(data) - 10) "
                     "WHERE run_id = ? AND k0 = 300", [rid])
        # and in the block at 600, theta's part says it holds 12345 bytes (its length is right)
        sizes, blob = conn.execute("SELECT sizes, data FROM sample_blocks WHERE run_id = ? AND k0 = 600",
                                   [rid]).fetchone()
        at = json.loads(sizes)[0] + 1 + 4  # theta's part: its mode byte, then blosc2's header (decoded size at 4)
        blob = bytearray(blob)
        blob[at:at + 4] = (12345).to_bytes(4, "little")
        conn.execute("UPDATE sample_blocks SET data = ? WHERE run_id = ? AND k0 = 600", [bytes(blob), rid])
    for chans, cols in ((list(CH), list(range(len(CH)))), (few, [1, 5])):
        got = store.samples(rid, chans)
        assert np.isnan(got[300:600]).all(), chans  # the damaged block: NaN, never data
        np.testing.assert_array_equal(_bits(got[:300]), _bits(data[:300, cols]))
        theta = chans.index("theta")
        assert np.isnan(got[600:, theta]).all()  # the damaged part: that channel of that block only
        others = [k for k in range(len(chans)) if k != theta]
        np.testing.assert_array_equal(_bits(got[600:, others]), _bits(data[600:, [cols[k] for k in others]]))
    assert "does not decode" in caplog.text


def test_a_read_sees_one_snapshot_while_the_writer_compacts_the_run(small_blocks, monkeypatch):
    from softpneu.server import sampleblocks

    store = small_blocks
    rid = store.create_run(controller="pid", plant="planar", channels=list(CH))
    data = _special(1000, len(CH), 4)
    for k in range(0, 1000, 100):
        store.add_samples(rid, CH, data[k:k + 100])
        store.barrier()  # ten blocks of 100 rows: the run's end compacts them
    real, compacted = sampleblocks._block_parts, []

    def parts_then_compact(*args, **kwargs):  # the writer compacts the run between a read's list and its bytes
        if not compacted and threading.current_thread() is threading.main_thread():  # (the compaction reads too)
            compacted.append(True)
            store.finish_run(rid, "completed")
            store.barrier()
        return real(*args, **kwargs)

    monkeypatch.setattr(sampleblocks, "_block_parts", parts_then_compact)
    for chans, cols in ((["theta", "P1"], [1, 5]), (list(CH), list(range(len(CH))))):  # bytes, then whole
        compacted.clear()
        got = store.samples(rid, chans)
        assert compacted
        np.testing.assert_array_equal(_bits(got), _bits(data[:, cols]))
    with contextlib.closing(sqlite3.connect(store.path)) as conn:
        assert conn.execute("SELECT COUNT(*) FROM sample_blocks WHERE run_id = ?", [rid]).fetchone()[0] == 4


WRITER = textwrap.dedent("""
    import sys, numpy as np
    from softpneu.server.store import Store
    store = Store(sys.argv[1], flush_interval=0.05)
    store.start()
    rid = store.create_run(controller="pid", plant="planar", channels=["t", "theta", "u1"])
    k = 0
    print(rid, flush=True)
    while True:
        rows = np.column_stack([np.arange(k, k + 500) * 1e-3, np.sin(np.arange(k, k + 500)), np.arange(k, k + 500)])
        store.add_samples(rid, ("t", "theta", "u1"), rows)
        k += 500
""")


def test_kill_9_mid_write_leaves_whole_blocks_only(tmp_path):
    path = str(tmp_path / "e.db")
    proc = subprocess.Popen([sys.executable, "-c", WRITER, path], stdout=subprocess.PIPE, text=True)
    try:
        rid = int(proc.stdout.readline())

        def stored() -> int:
            with contextlib.closing(sqlite3.connect(path, timeout=30)) as conn:
                return conn.execute("SELECT COALESCE(SUM(n), 0) FROM sample_blocks WHERE run_id = ?",
                                    [rid]).fetchone()[0]

        assert wait_for(lambda: stored() > 20_000, 120.0)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        proc.stdout.close()
    with contextlib.closing(sqlite3.connect(path)) as conn:
        n = conn.execute("SELECT COALESCE(SUM(n), 0) FROM sample_blocks WHERE run_id = ?", [rid]).fetchone()[0]
        got = read_blocks(conn, rid, ["t", "theta", "u1"], 1, 0, 2**32)
    assert got.shape == (n, 3) and n > 20_000
    k = np.arange(n)
    np.testing.assert_array_equal(got[:, 2], k)  # every stored sample is the writer's, in order, no gap
    np.testing.assert_array_equal(got[:, 1], np.sin(k))
    store = Store(path)
    store.start()  # the next server: the run interrupted, its samples as they were
    try:
        assert store.interrupted == [rid] and store.sample_count(rid) == n
    finally:
        store.stop()
