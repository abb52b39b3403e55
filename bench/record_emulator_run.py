"""Record a real 60 s emulator run (the hardware path: the device emulator on a pty, its tracker stream with
tracker and pressure noise at their defaults) through a real server, and save its stored samples as ``.npz``.

``python bench/record_emulator_run.py OUT.npz [--seconds 60]``: the run is made by a uvicorn server on a
loopback port (``POST /api/sessions`` with ``rig: emulator``, in real time), read back from its store, and
saved as ``run`` (the samples) and ``run_channels`` (their names): the input of ``bench_store.py --emulator``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from livesupport import running_server  # noqa: E402

from softpneu.server.rigs import emulators  # noqa: E402
from softpneu.server.store import Store  # noqa: E402


def record(out: Path, seconds: float) -> dict:
    with tempfile.TemporaryDirectory() as d:
        db = str(Path(d) / "emu.db")
        try:
            # a generous watchdog: on a loaded machine a real-time run may stall for longer than the rig's 250 ms
            with running_server(db, emulator_watchdog_ms=5000) as port, httpx.Client(base_url=f"http://127.0.0.1:{port}",
                                                          timeout=seconds + 300) as http:
                r = http.post("/api/sessions", json={"rig": "emulator", "preset": "prototype", "controller": "pid",
                                                     "gains": {"Kp": 20.0, "Kd": 2.0, "Ki": 10.0},
                                                     "setpoint": {"theta": 0.06}, "duration": seconds, "wait": True})
                if r.status_code != 201:
                    raise SystemExit(f"the emulator run was refused: {r.status_code} {r.text}")
                run = r.json()
        finally:
            emulators.stop_all()
        store = Store.open_direct(db)
        row = store.get_run(run["id"])
        data = store.samples(run["id"], row["channels"])
        np.savez_compressed(out, run=data, run_channels=np.array(row["channels"]), rate=float(row["rate"]))
        return dict(id=run["id"], status=run["status"], error=run["error"], samples=data.shape[0],
                    channels=row["channels"], skipped=run.get("skipped"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="record a real emulator run's stored samples as .npz")
    ap.add_argument("out", type=Path)
    ap.add_argument("--seconds", type=float, default=60.0)
    a = ap.parse_args(argv)
    print(record(a.out, a.seconds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
