"""Writes tests/data/store_20a4250.db with the run store of commit 20a4250 (the last one-row-per-tick layout).

Run from a checkout of that commit (``git worktree add /tmp/store-old 20a4250``)::

    cd /tmp/store-old && python /path/to/tests/data/make_store_20a4250.py /path/to/tests/data/store_20a4250.db

Runs of several lengths and channel sets, written two at a time interleaved as concurrent sessions
write them; NaN and +-inf values (that layout stored them as NULL); a run left running (so marked
interrupted on the next start); events; a 2-trial experiment. tests/test_store_migration.py converts a
copy and compares every value with what a plain SQLite read of this file gives.
"""

import os
import sys

import numpy as np

sys.path.insert(0, os.getcwd())
from server.store import Store  # noqa: E402  (the old tree's module)

BASE = ["t", "theta", "gamma", "theta_ref", "gamma_ref", "P1", "P2", "u1", "u2"]


def rows(n, chans, seed):
    rng = np.random.default_rng(seed)
    d = np.cumsum(rng.normal(scale=1e-3, size=(n, len(chans))), axis=0)
    d[:, 0] = np.arange(n) * 1e-3
    return d


def main(path):
    if os.path.exists(path):
        os.remove(path)
    store = Store(path)
    store.start()
    exp = store.create_experiment(name="two trials", plan={"steps": [{"at": 0.0, "theta": 0.4}]},
                                  controllers=[{"controller": "pid", "gains": {"kp": 1.0}}], rig="sim", trials=2)
    specs = [("idapbc", BASE + ["delta0_hat", "delta_e_hat", "zeta"], 1200),
             ("pid", BASE + ["integral_theta"], 800),
             ("backstepping", BASE, 1),
             ("openloop", BASE, 0),
             ("pid", BASE + ["integral_theta"], 400),
             ("pid", BASE + ["integral_theta"], 900)]
    ids = []
    for i, (ctl, chans, n) in enumerate(specs):
        extra = dict(experiment_id=exp, trial=i - 4) if i >= 4 else {}
        rid = store.create_run(controller=ctl, plant="planar", channels=chans, rate=1000.0, duration=n / 1000,
                               realtime=0, gains={"kp": 0.5 + i}, setpoint={"theta": 0.4, "gamma": 0.0},
                               tags=["fixture", ctl], notes=f"run {i}", **extra)
        ids.append((rid, chans, rows(n, chans, i)))
    ids[0][2][10, 1] = np.nan
    ids[0][2][11, 2] = np.inf
    ids[0][2][12, 5] = -np.inf
    for pair in range(0, len(ids), 2):
        for k in range(0, 1200, 100):
            for rid, chans, data in ids[pair:pair + 2]:
                if k < data.shape[0]:
                    store.add_samples(rid, chans, data[k:k + 100])
    for rid, _, _ in ids:
        store.add_event(rid, 0.0, "start", {"rate": 1000.0})
        store.add_event(rid, 0.5, "setpoint", {"theta": 0.4, "gamma": 0.0})
    for rid, _, data in ids[:3] + ids[4:]:
        store.finish_run(rid, "completed", metrics={"theta_iae": 0.1 * rid, "theta_settling_time": float("inf")},
                         ticks=data.shape[0])
    store.finish_experiment(exp, "completed")
    store.barrier()
    store.stop()  # run ids[3] stays 'running': interrupted on the next start


if __name__ == "__main__":
    main(sys.argv[1])
