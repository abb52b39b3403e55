"""Compile cost of the loop per law and plant shape, from an empty numba cache (issue 19).

    python bench/bench_compile.py            # a fresh NUMBA_CACHE_DIR in a temporary folder

Each row runs one ``simulate`` tick of a law on a shape in this process and reports the CPU time
it took (``time.process_time``; wall time on a shared machine says more about the neighbours).
The rows run in order, so a row pays only what the rows above did not compile already: the first
row of a shape pays the shared pieces (the measurement, the actuator, the shape's generated
integrator step), the others their law and its tick. The last rows: a second process with the
cache the first one left (everything loaded, nothing compiled).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

CASES = [("idapbc", "planar"), ("backstepping", "planar"), ("pid", "planar"), ("smc", "planar"),
         ("regulator", "planar"), ("openloop", "planar"), ("idapbc", "spatial"), ("pid", "spatial"),
         ("smc", "spatial"), ("openloop", "spatial")]


def child() -> None:
    t0 = time.process_time()
    from softpneu.controllers import Controller
    from softpneu.params import preset
    from softpneu.simulate import simulate

    print(f"| (imports) | - | {time.process_time() - t0:.2f} |", flush=True)
    for name, plant in CASES:
        p = preset("paper-sim")
        c = Controller(name, plant)
        sp = (0.3, 0.1 if plant == "spatial" else 0.0)
        if name == "openloop":
            c = Controller(name, plant, {"u1": 1e-5})
        t = time.process_time()
        simulate(p, c, sp, 0.002, check=False)
        print(f"| {name} | {plant} | {time.process_time() - t:.2f} |", flush=True)


if __name__ == "__main__":
    if sys.argv[1:] == ["child"]:
        child()
        raise SystemExit(0)
    cache = tempfile.mkdtemp(prefix="softpneu-compile-")
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    env.pop("SOFTPNEU_KERNEL_DIR", None)
    print("| law | plant | CPU s, empty cache |\n|---|---|---|", flush=True)
    subprocess.run([sys.executable, __file__, "child"], env=env, check=True)
    print("\nthe same in a second process (the cache filled):\n\n| law | plant | CPU s |\n|---|---|---|", flush=True)
    subprocess.run([sys.executable, __file__, "child"], env=env, check=True)
