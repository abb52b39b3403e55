"""Benchmark of the run store, this tree's against today's code (commit 20a4250) side by side in one run.

Today's code is a checkout of it (``git worktree add /tmp/store-old 20a4250``, ``--old-tree``): its
``server/store.py`` is loaded in this process under another name for the store figures, and its server
runs in its own process for the HTTP figures. Every figure is measured for both, interleaved (old, new,
old, new, ...) and repeated; the tables give the median.

1. **Codec** (the choice of :mod:`softpneu.server.chunks`): bytes a sample and encode/decode rates
   on the Fig. 2-5 runs of several codecs.
2. **Ingest** through the writer thread: two runs of 12 channels written at once, interleaved, in
   chunks of 100 rows (a real-time session at 1 kHz every 0.1 s) and 4096 rows (a scripted run);
   samples/s from the first chunk queued to ``barrier()``, and the producer's cost a chunk.
3. **Size**: file bytes a sample for the Fig. 2-5 runs, a 60 s run with tracker noise (the sim rig with
   ``sensors.tracker_noise``, scripted: float64 Gaussian noise) and a real 60 s emulator run (the hardware
   path: ADC counts, the tracker's text frames, noise on both), each written through the store as a session
   writes it.
4. **Reads** of 10 runs x 60 s at 1 kHz (12 channels): every sample through the store API, and
   ``GET /api/compare?dt=0.001`` through a real server process.
5. **A scripted 200 s run over REST** (``realtime: false, wait: true``), end to end, stored: x real time.

``python bench/bench_store.py [--quick] [--old-tree /tmp/store-old] [--figs FILE] [--emulator FILE]`` prints
Markdown tables. ``--figs``: an ``.npz`` cache of the Fig. 2-5 runs (made on the first use; they take minutes).
``--emulator``: a real 60 s emulator run's stored samples (``bench/record_emulator_run.py``; recorded on the
first use, a minute of real time): the third size row.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import platform
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.bench_server import free_port  # noqa: E402
from softpneu.server import chunks  # noqa: E402
from softpneu.server.store import Store  # noqa: E402

CHANNELS = ("t", "theta", "gamma", "theta_ref", "gamma_ref", "P1", "P2", "u1", "u2",
            "delta0_hat", "delta_e_hat", "zeta")


def load_old_store(tree: Path):
    """Today's ``server/store.py`` (and the modules it imports) as the package ``oldserver``."""
    spec = importlib.util.spec_from_file_location("oldserver", tree / "server" / "__init__.py",
                                                  submodule_search_locations=[str(tree / "server")])
    pkg = importlib.util.module_from_spec(spec)
    sys.modules["oldserver"] = pkg
    spec.loader.exec_module(pkg)
    return importlib.import_module("oldserver.store").Store


def fake_run(n: int, seed: int, rate: float = 1000.0) -> np.ndarray:
    """A run's samples shaped like a simulator's: smooth channels, a step response, constant references."""
    rng = np.random.default_rng(seed)
    data = np.cumsum(rng.normal(scale=1e-3, size=(n, len(CHANNELS))), axis=0)
    data[:, 0] = np.arange(n) / rate
    data[:, 1] = 0.5 * (1 - np.exp(-data[:, 0] / (2 + seed % 5))) + 1e-4 * np.sin(data[:, 0] * 50)
    data[:, 2] = data[:, 4] = 0.0
    data[:, 3] = 0.5
    return data


def fig_runs(cache: Path | None) -> list[tuple[list[str], np.ndarray]]:
    """The Fig. 2-5 runs (``softpneu.scenarios``) as ``(channels, data)``, from the cache when it exists."""
    if cache is not None and cache.exists():
        z = np.load(cache, allow_pickle=False)

        def names(k: str) -> list[str]:
            if f"{k}_channels" in z.files:
                return [str(c) for c in z[f"{k}_channels"]]
            return list(CHANNELS[:9]) + [f"x{i}" for i in range(z[k].shape[1] - 9)]

        return [(names(k), z[k]) for k in z.files if not k.endswith("_channels")]
    from softpneu.scenarios import SCENARIOS, run_case, scenario

    out = {}
    for fig in ("fig2", "fig3", "fig4", "fig5"):
        if fig in SCENARIOS:
            for i, case in enumerate(scenario(fig)):
                res = run_case(case)
                out[f"{fig}_{i}"] = res.data
                out[f"{fig}_{i}_channels"] = np.array(res.channels)
    if cache is not None:
        np.savez(cache, **out)
    return [(list(out[f"{k}_channels"]), out[k]) for k in out if not k.endswith("_channels")]


def file_bytes(path: str) -> int:
    return sum(os.path.getsize(p) for p in (path, path + "-wal") if os.path.exists(p))


def write_runs(store_cls, path: str, runs: list[tuple[list[str], np.ndarray]], chunk: int = 100) -> list[int]:
    """Write runs through a store as sessions do (two at a time, interleaved, in chunks); close it."""
    store = store_cls(path)
    store.start()
    ids = [store.create_run(controller="idapbc", plant="planar", channels=list(ch), rate=1000.0,
                            duration=d.shape[0] / 1000.0, status="running", gains={"kp": 0.3 + 0.05 * i},
                            metrics={"theta_iae": 1.0 + i}) for i, (ch, d) in enumerate(runs)]
    for pair in range(0, len(runs), 2):
        sel = list(zip(ids[pair:pair + 2], runs[pair:pair + 2], strict=True))
        top = max(d.shape[0] for _, (_, d) in sel)
        for k in range(0, top, chunk):
            for rid, (ch, d) in sel:
                if k < d.shape[0]:
                    store.add_samples(rid, tuple(ch), d[k:k + chunk])
        for rid, _ in sel:
            store.finish_run(rid, "completed")
    store.barrier()
    store.stop()
    conn = sqlite3.connect(path)
    conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    conn.close()
    return ids


def ingest(store_cls, path: str, n: int, chunk: int) -> dict:
    """Two runs of ``n`` rows of 12 channels queued interleaved in chunks; rate until written."""
    store = store_cls(path)
    store.start()
    ids = [store.create_run(controller="idapbc", plant="planar", channels=list(CHANNELS), rate=1000.0,
                            duration=n / 1000.0, status="running") for _ in range(2)]
    data = {rid: fake_run(n, rid) for rid in ids}
    producer, calls = 0.0, 0
    t0 = time.perf_counter()
    for k in range(0, n, chunk):
        for rid in ids:
            c0 = time.perf_counter()
            store.add_samples(rid, CHANNELS, data[rid][k:k + chunk])
            producer += time.perf_counter() - c0
            calls += 1
    store.barrier()
    elapsed = time.perf_counter() - t0
    store.stop()
    return dict(rate=2 * n / elapsed, producer_us=producer / calls * 1e6, errors=store.write_errors)


def codec_table(runs: list[tuple[list[str], np.ndarray]]) -> list[str]:
    import blosc2
    import zstandard

    data = [np.asfortranarray(d) for _, d in runs if d.shape[0] > 1000]
    total = sum(d.shape[0] for d in data)

    def delta(col):
        u = col.view(np.uint64)
        out = np.empty_like(u)
        out[0] = u[0]
        np.subtract(u[1:], u[:-1], out=out[1:])
        return out

    zc, zd = zstandard.ZstdCompressor(level=1), zstandard.ZstdDecompressor()

    def numpy_shuffle(col):
        return delta(col).view(np.uint8).reshape(-1, 8).T.copy()

    def q64_decode(b, n):
        return chunks.decode_channel(b, [len(b)], 0, n, codec=chunks.CODEC)

    cases = {
        "q64-lz4: per channel float / decimal / dictionary mode, LZ4 5 (chosen)": (chunks.encode_channel, q64_decode),
        "delta + blosc2 shuffle + LZ4 5 (d64-shuffle-lz4, 20a4250's successor)": (
            lambda c: blosc2.compress2(delta(c), typesize=8, clevel=5, codec=blosc2.Codec.LZ4,
                                       filters=[blosc2.Filter.SHUFFLE], nthreads=1),
            lambda b, n: np.cumsum(np.frombuffer(blosc2.decompress2(b), np.uint64))),
        "delta + blosc2 shuffle + zstd 1": (
            lambda c: blosc2.compress2(delta(c), typesize=8, clevel=1, codec=blosc2.Codec.ZSTD,
                                       filters=[blosc2.Filter.SHUFFLE], nthreads=1),
            lambda b, n: np.cumsum(np.frombuffer(blosc2.decompress2(b), np.uint64))),
        "blosc2 shuffle + zstd 1 (no delta)": (
            lambda c: blosc2.compress2(c, typesize=8, clevel=1, codec=blosc2.Codec.ZSTD,
                                       filters=[blosc2.Filter.SHUFFLE], nthreads=1),
            lambda b, n: np.frombuffer(blosc2.decompress2(b), np.uint64)),
        "blosc2 DELTA + shuffle + zstd 1 (its XOR delta)": (
            lambda c: blosc2.compress2(c, typesize=8, clevel=1, codec=blosc2.Codec.ZSTD,
                                       filters=[blosc2.Filter.DELTA, blosc2.Filter.SHUFFLE], nthreads=1),
            lambda b, n: np.frombuffer(blosc2.decompress2(b), np.uint64)),
        "delta + numpy shuffle + zstandard 1": (
            lambda c: zc.compress(numpy_shuffle(c).tobytes()),
            lambda b, n: np.cumsum(np.frombuffer(zd.decompress(b), np.uint8).reshape(8, n).T.copy().view(np.uint64))),
    }
    lines = ["| codec | B/sample | encode (M samples/s) | decode (M samples/s) |", "| --- | --- | --- | --- |"]
    for enc, dec in cases.values():  # warm up: the first case measured must not pay for imports and caches
        dec(enc(data[0][:, 1]), data[0].shape[0])
    for name, (enc, dec) in cases.items():
        t0 = time.perf_counter()
        blobs = [[enc(d[:, j]) for j in range(d.shape[1])] for d in data]
        t1 = time.perf_counter()
        for d, bl in zip(data, blobs, strict=True):
            for b in bl:
                dec(b, d.shape[0])
        t2 = time.perf_counter()
        size = sum(len(b) for bl in blobs for b in bl)
        lines.append(f"| {name} | {size / total:.1f} | {total / (t1 - t0) / 1e6:.2f} | {total / (t2 - t1) / 1e6:.2f} |")
    return lines


class Server:
    """A server of this tree or of the old one in its own process, on a free loopback port."""

    def __init__(self, db: str, old_tree: Path | None = None) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        mod = "server.main" if old_tree else "softpneu.server.api.main"
        code = f"from {mod} import serve; serve('127.0.0.1', {self.port}, {db!r}, log_level='warning')"
        env = dict(os.environ)
        if old_tree:
            env["PYTHONPATH"] = str(old_tree)
        self.proc = subprocess.Popen([sys.executable, "-c", code], cwd=str(old_tree or ROOT), env=env)

    def __enter__(self) -> Server:
        deadline = time.monotonic() + 900  # a fresh tree compiles its kernels first
        while True:
            try:
                if httpx.get(self.url + "/api", timeout=5).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.__exit__()
                raise RuntimeError("the server did not start")
            time.sleep(0.1)

    def __exit__(self, *exc: object) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def med(xs) -> float:
    return float(np.median(xs))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="run store benchmark, this tree against today's code")
    ap.add_argument("--quick", action="store_true", help="runs of 10 s instead of 60 s, fewer repetitions")
    ap.add_argument("--old-tree", type=Path, default=Path("/tmp/store-old"), help="a checkout of commit 20a4250")
    ap.add_argument("--figs", type=Path, default=None, help=".npz cache of the Fig. 2-5 runs")
    ap.add_argument("--repeat", type=int, default=None)
    ap.add_argument("--sections", default="1,2,3,4,5", help="which tables (comma-separated numbers)")
    ap.add_argument("--emulator", type=Path, default=None,
                    help=".npz of a real 60 s emulator run (bench/record_emulator_run.py; recorded on first use, "
                         "a minute of real time)")
    args = ap.parse_args(argv)
    seconds = 10.0 if args.quick else 60.0
    n = int(seconds * 1000)
    rep = args.repeat or (2 if args.quick else 3)
    Old = load_old_store(args.old_tree)
    stores = {"today (20a4250)": Old, "new": Store}
    out = Out()
    out.append(f"\n{platform.python_implementation()} {platform.python_version()}, SQLite {sqlite3.sqlite_version}, "
               f"{os.cpu_count()} cores, load average at start {os.getloadavg()[0]:.1f}\n")

    sections = {int(x) for x in args.sections.split(",")}
    figs = fig_runs(args.figs) if sections & {1, 3} else []
    if 1 in sections:
        out += ["\n### 1. Codec on the Fig. 2-5 runs (per channel, blocks of 20 000 samples, one core)\n"]
        out += codec_table(figs)
        out.flush()

    with tempfile.TemporaryDirectory(prefix="softpneu-bench-store-") as tmp:
        # 2. ingest
        res: dict[tuple[str, int], list[dict]] = {}
        for r in range(rep if 2 in sections else 0):
            for chunk in (100, 4096):
                for name, cls in stores.items():
                    res.setdefault((name, chunk), []).append(
                        ingest(cls, str(Path(tmp) / f"ing-{r}-{chunk}-{cls.__module__}.db"), min(n, 60_000), chunk))
        if 2 in sections:
            out += ["\n### 2. Ingest through the writer thread (2 runs x 12 channels at once)\n",
                    "| chunk (rows) | code | samples/s | producer cost a chunk (us) | write errors |",
                    "| --- | --- | --- | --- | --- |"]
        for (name, chunk), rs in res.items():
            out.append(f"| {chunk} | {name} | {med([x['rate'] for x in rs]):,.0f} | "
                       f"{med([x['producer_us'] for x in rs]):.0f} | {sum(x['errors'] for x in rs)} |")
        out.flush()

        # 3. size
        noisy = noisy_run(seconds) if 3 in sections else None
        if 3 in sections:
            out += ["\n### 3. Size (file bytes a sample, runs written as sessions write them)\n",
                    "| runs | samples | code | file (MB) | B/sample |", "| --- | --- | --- | --- | --- |"]
        emu = emulator_run(args.emulator) if 3 in sections else None
        size_rows = [("Fig. 2-5", figs), (f"{seconds:g} s sim run with tracker noise", [noisy]),
                     (f"{emu[1][-1, 0] - emu[1][0, 0]:.0f} s emulator run (hardware path, tracker noise, "
                      f"{emu[2]:.0f} Hz)", [emu[:2]])] \
            if emu is not None else []
        for row, (label, runs) in enumerate(size_rows):
            total = sum(d.shape[0] for _, d in runs)
            for name, cls in stores.items():
                p = str(Path(tmp) / f"size-{row}-{cls.__module__}.db")
                write_runs(cls, p, runs)
                out.append(f"| {label} | {total} | {name} | {file_bytes(p) / 1e6:.1f} | {file_bytes(p) / total:.1f} |")
        out.flush()

        # 4. reads of 10 runs x 60 s
        if 4 in sections or 5 in sections:
            ten = [(list(CHANNELS), fake_run(n, s)) for s in range(10)]
            files: dict = {}
            for name, cls in stores.items():
                files[name] = str(Path(tmp) / f"ten-{cls.__module__}.db")
                files[name + " ids"] = write_runs(cls, files[name], ten)
        if 4 in sections:
            direct = {"today (20a4250)": Old(files["today (20a4250)"]), "new": Store.open_direct(files["new"])}
            direct["today (20a4250)"]._direct = True  # its reads need no writer
            reads: dict[str, list[float]] = {k: [] for k in stores}
            for _ in range(rep + 2):
                for name in stores:
                    s, ids = direct[name], files[name + " ids"]
                    t0 = time.perf_counter()
                    got = [s.samples(i, list(CHANNELS)) for i in ids]
                    reads[name].append((time.perf_counter() - t0) * 1e3)
                    assert sum(g.shape[0] for g in got) == 10 * n
            out += [f"\n### 4. Reads of 10 runs x {seconds:g} s at 1 kHz ({10 * n} samples x 12 channels)\n",
                    "| what | code | median (ms) | min (ms) | repeats |", "| --- | --- | --- | --- | --- |"]
            for name in stores:
                out.append(f"| every sample, store API (`Store.samples`) | {name} | {med(reads[name]):.0f} | "
                           f"{min(reads[name]):.0f} | {len(reads[name])} |")
            out.flush()
        if not sections & {4, 5}:
            return 0
        servers = {"today (20a4250)": Server(files["today (20a4250)"], args.old_tree).__enter__(),
                   "new": Server(files["new"]).__enter__()}
        try:
            if 4 in sections:
                http_ms: dict[str, list[float]] = {k: [] for k in stores}
                for name, srv in servers.items():  # warm up: the default base (2001 points)
                    httpx.get(srv.url + "/api/compare", params={"runs": ",".join(map(str, files[name + " ids"]))},
                              timeout=3000).raise_for_status()
                for _ in range(rep):
                    for name, srv in servers.items():
                        q = ",".join(map(str, files[name + " ids"]))
                        t0 = time.perf_counter()
                        resp = httpx.get(srv.url + "/api/compare", params={"runs": q, "dt": 0.001}, timeout=3000)
                        resp.raise_for_status()
                        http_ms[name].append((time.perf_counter() - t0) * 1e3)
                for name in stores:
                    out.append(f"| `GET /api/compare?dt=0.001` (HTTP) | {name} | {med(http_ms[name]):.0f} | "
                               f"{min(http_ms[name]):.0f} | {len(http_ms[name])} |")
                out.flush()
            # 5. a scripted 200 s run over REST
            body = dict(controller="idapbc", setpoint={"theta": 0.5}, duration=200.0 if not args.quick else 50.0,
                        realtime=False, wait=True)
            rest: dict[str, list[float]] = {k: [] for k in stores}
            for _ in range(rep if 5 in sections else 0):
                for name, srv in servers.items():
                    t0 = time.perf_counter()
                    resp = httpx.post(srv.url + "/api/sessions", json=body, timeout=3000)
                    wall = time.perf_counter() - t0
                    assert resp.status_code == 201 and resp.json()["status"] == "completed", resp.text
                    rid = resp.json()["id"]
                    assert httpx.get(f"{srv.url}/api/runs/{rid}").json()["samples"] == int(body["duration"] * 1000)
                    rest[name].append(body["duration"] / wall)
        finally:
            for srv in servers.values():
                srv.__exit__()
        if 5 in sections:
            out += [f"\n### 5. A scripted {body['duration']:g} s run over REST (`realtime: false, wait: true`), "
                    "stored\n", "| code | x real time (median) | min | max |", "| --- | --- | --- | --- |"]
            for name in stores:
                out.append(f"| {name} | {med(rest[name]):.0f} | {min(rest[name]):.0f} | {max(rest[name]):.0f} |")
    out.append(f"\nload average at the end {os.getloadavg()[0]:.1f}; blocks of {chunks.BLOCK_ROWS} samples, "
               f"codec {chunks.CODEC}")
    out.flush()
    return 0


class Out(list):
    """Lines printed as each table is complete (a long run shows its figures as it goes)."""

    def flush(self) -> None:
        print("\n".join(self), flush=True)
        self.clear()

    def __iadd__(self, lines):  # type: ignore[override]
        self.extend(lines)
        return self


def emulator_run(path: Path | None) -> tuple[list[str], np.ndarray, float]:
    """``(channels, samples, rate)`` of a real emulator run from ``path`` (recorded there first when missing)."""
    if path is None or not path.exists():
        from bench.record_emulator_run import record

        path = path or Path(tempfile.mkdtemp(prefix="softpneu-emu-")) / "emulator_60s.npz"
        print(f"recording a 60 s emulator run into {path}: {record(path, 60.0)}", file=sys.stderr)
    z = np.load(path, allow_pickle=False)
    data = z["run"]
    rate = float(z["rate"]) if "rate" in z.files else 1.0 / float(np.median(np.diff(data[:, 0])))
    return [str(c) for c in z["run_channels"]], data, rate


def noisy_run(seconds: float) -> tuple[list[str], np.ndarray]:
    """A scripted run of the sim rig with tracker and pressure noise (what a tracked rig records)."""
    from softpneu.server.config import ServerConfig
    from softpneu.server.documents import Rows
    from softpneu.server.loop import run_session
    from softpneu.server.rigs import default_rig_kinds
    from softpneu.server.spec import build_spec

    spec = build_spec(dict(controller="idapbc", setpoint={"theta": 0.5}, duration=seconds, realtime=False,
                           sensors=dict(tracker_noise=1e-3, pressure_noise=50.0, seed=1)),
                      default_rig_kinds(ServerConfig()))

    rows: list[np.ndarray] = []

    class Control:
        def stop_reason(self):
            return None

        def take_setpoint(self):
            return None

        def take_commands(self):
            return []

        def wait(self, timeout):
            return False

    run_session(spec, Control(), lambda doc: rows.append(doc.rows) if isinstance(doc, Rows) else None, None)
    return list(spec.channels), np.vstack(rows)


if __name__ == "__main__":
    sys.exit(main())
