"""Cold starts with an empty cache (issue 19): the first ``simulate``, a first scripted session, a first user law.

    python bench/cold_start.py simulate [--repeats 3]   # softpneu simulate --controller idapbc --duration 2
    python bench/cold_start.py serve [--repeats 3]      # softpneu serve, then a 5 s idapbc session, wait: true
    python bench/cold_start.py law [--repeats 3]        # a user law's first run (example 04's), two readings

Each repeat gets a fresh, empty ``NUMBA_CACHE_DIR`` and ``SOFTPNEU_KERNEL_DIR``. ``simulate`` runs
under ``/usr/bin/time -v`` (wall, user + system CPU). ``serve`` starts the server, posts the session as
soon as the server answers, and reports the seconds from the server's start to the session's answer
(and from its first HTTP answer), with the server process's CPU seconds by then. Each row also has
the machine's load average: on a shared machine the wall times say more about the neighbours than the
CPU times do.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def fresh_env(tmp: Path) -> dict[str, str]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "numba"), SOFTPNEU_KERNEL_DIR=str(tmp / "kernels"))
    return env


def load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def _timed(args: list[str], tmp: Path) -> dict:
    """``softpneu ARGS`` under ``/usr/bin/time -v`` with the caches under ``tmp``: rc, wall and CPU seconds."""
    la = load()
    cmd = ["/usr/bin/time", "-v", sys.executable, "-m", "softpneu.cli", *args]
    p = subprocess.run(cmd, env=fresh_env(tmp), capture_output=True, text=True, cwd=tmp)
    info = {}
    for line in p.stderr.splitlines():
        k, _, v = line.strip().rpartition(": ")
        info[k] = v
    wall = info.get("Elapsed (wall clock) time (h:mm:ss or m:ss)", "0:0")
    parts = [float(x) for x in wall.split(":")]
    secs = sum(v * 60 ** i for i, v in enumerate(reversed(parts)))
    cpu = float(info.get("User time (seconds)", 0)) + float(info.get("System time (seconds)", 0))
    return dict(rc=p.returncode, wall=secs, cpu=cpu, load_before=la, load_after=load())


def one_simulate() -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="softpneu-cold-"))
    try:
        return _timed(["simulate", "--controller", "idapbc", "--duration", "2"], tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


LAW_FILE = Path(__file__).resolve().parent.parent / "examples" / "04_own_law" / "lqi.py"


def one_law(run: int) -> dict:
    """A user law's first run (example 04's LQI law, in a file of a new name): with every cache empty, and
    with the package's shared pieces compiled first by an idapbc run (only the law's own copy new)."""
    tmp = Path(tempfile.mkdtemp(prefix="softpneu-cold-"))
    try:
        law = tmp / f"lqi_{run}.py"
        shutil.copy(LAW_FILE, law)
        args = ["simulate", "--law-file", str(law), "--controller", "lqi", "--duration", "2", "--setpoint", "0.15"]
        cold = _timed(args, tmp)
        shutil.rmtree(tmp / "numba", ignore_errors=True)
        shutil.rmtree(tmp / "kernels", ignore_errors=True)
        _timed(["simulate", "--controller", "idapbc", "--duration", "2"], tmp)
        own = _timed(args, tmp)
        return dict(rc=max(cold["rc"], own["rc"]), cold_wall=cold["wall"], cold_cpu=cold["cpu"],
                    law_only_wall=own["wall"], law_only_cpu=own["cpu"], load_before=cold["load_before"],
                    load_after=own["load_after"])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _cpu_of(pid: int) -> float:
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    tck = os.sysconf("SC_CLK_TCK")
    return (int(f[11]) + int(f[12]) + int(f[13]) + int(f[14])) / tck  # utime stime cutime cstime


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one_serve(duration: float = 5.0) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="softpneu-cold-"))
    port = _port()
    la = load()
    t0 = time.perf_counter()
    srv = subprocess.Popen([sys.executable, "-m", "softpneu.cli", "serve", "--port", str(port), "--db",
                            str(tmp / "runs.sqlite"), "--log-level", "warning"], env=fresh_env(tmp), cwd=tmp,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        base = f"http://127.0.0.1:{port}"
        while True:
            try:
                urllib.request.urlopen(base + "/api/controllers", timeout=5).read()
                break
            except OSError:
                if srv.poll() is not None or time.perf_counter() - t0 > 300:
                    raise RuntimeError("the server did not start") from None
                time.sleep(0.05)
        up = time.perf_counter() - t0
        body = json.dumps(dict(controller="idapbc", setpoint=dict(theta=0.5), duration=duration, realtime=False,
                               wait=True)).encode()
        req = urllib.request.Request(base + "/api/sessions", data=body, headers={"Content-Type": "application/json"})
        ans = json.loads(urllib.request.urlopen(req, timeout=600).read())
        done = time.perf_counter() - t0
        return dict(status=ans.get("status"), up=up, answered=done, after_up=done - up, cpu=_cpu_of(srv.pid),
                    load_before=la, load_after=load())
    finally:
        srv.terminate()
        try:
            srv.wait(20)
        except subprocess.TimeoutExpired:
            srv.kill()
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("simulate", "serve", "law"))
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    for i in range(a.repeats):
        r = one_simulate() if a.what == "simulate" else one_serve() if a.what == "serve" else one_law(i + 1)
        print(json.dumps(dict(run=i + 1, what=a.what, **{k: round(v, 2) if isinstance(v, float) else v
                                                          for k, v in r.items()})), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
