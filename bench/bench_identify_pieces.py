"""The emulator's identification bias taken apart: its own plant pieces on virtual time, one piece at a time.

Drives ``Emulator._advance_to`` and ``Emulator._counts`` (the device's plant, servo and pressure sensor) tick by
tick through the 24 s step test of ``softpneu.server.reproduce_rig.step_test`` at 50 Hz, and fits ``valve_C0``
and ``exhaust_C`` to the readings as ``softpneu identify`` does, adding one piece of the hardware path at a
time (docs/experiments.md, "The emulator's bias: which piece it was"). No real time, no pty: about 30 s.

    python bench/bench_identify_pieces.py
"""
import numpy as np

from softpneu.hardware.emulator import Emulator
from softpneu.identify import fit, replay
from softpneu.params import preset

RATE = 50.0
u1 = np.repeat((0.3, 1.0, 0.6, 0.15), 300)
u = np.stack([u1, np.zeros_like(u1)], 1)
TRUE = preset("prototype")
START = dict(valve_C0=TRUE.valve_C0 * 1.6, exhaust_C=TRUE.exhaust_C * 0.6)

def device(seed, noise=0.0, tare_n=0, jitter=0.0, overrides=None, exact=False):
    e = Emulator(seed=seed, pressure_noise_bar=noise, params_overrides=overrides)
    rng = np.random.default_rng(seed + 100)
    from softpneu import layout as L
    def counts():
        if exact:
            return e.counts_offset + e.counts_per_bar * (e._measure()[L.Y_P1] - 1.0)
        return e._counts()[0]
    tare = np.mean([counts() for _ in range(tare_n)]) if tare_n else e.counts_offset
    P = np.empty(u1.size)
    T = np.empty(u1.size)
    for k in range(u1.size):
        t = k / RATE + (rng.uniform(0, jitter) if jitter else 0.0)
        e._advance_to(t)
        T[k] = t
        P[k] = 1.0 + (counts() - tare) / e.counts_per_bar
        e.logic.servo_us[0] = int(round(750 + 1500 * u1[k]))
    return P, T

def est(P, params=TRUE, uu=u, **kw):
    r = fit(params, "planar", RATE, uu, {"P1": P}, ["valve_C0", "exhaust_C"], initial=START, native=True, **kw)
    return np.array([r.estimate["valve_C0"] / 1.2e-5 - 1, r.estimate["exhaust_C"] / 1.8e-5 - 1]) * 100, r

def show(label, a, b=None):
    d = a if b is None else a - b
    print(f"{label:70s} valve_C0 {d[0]:+.3f} %  exhaust_C {d[1]:+.3f} %")



def tiny(P):
    """A noise floor of 1 microbar: a noise-free channel would get an unbounded weight."""
    return P + np.random.default_rng(0).normal(0, 1e-6, P.size)


def main():
    DEV = dict(device_step=1e-3)
    P0, _ = device(1, exact=True)
    old = np.abs(P0 - replay(TRUE, "planar", u, RATE, native=True)[:, 2]).max()
    new = np.abs(P0 - replay(TRUE, "planar", u, RATE, native=True, device_step=1e-3)[:, 2]).max()
    print(f"max |device - old replay| {old:.2g} bar, |device - new replay| {new:.2g} bar")
    fast = TRUE.replace(servo_slew=1e4)
    Pf, _ = device(1, exact=True, overrides=dict(servo_slew=1e4))
    show("integration alone (servo without slew): old replay, noise-free", est(tiny(Pf), fast)[0])
    show("old replay, noise-free (integration + the servo slewing within the tick)", est(tiny(P0))[0])
    show("new replay (1 ms steps, servo moving within the tick), noise-free", est(tiny(P0), **DEV)[0])
    show("  + quantisation (30000 counts/bar)", est(tiny(device(1)[0]), **DEV)[0])
    show("  one tick misaligned (sample k compared with the replay before command k)",
         est(tiny(P0[1:]), uu=u[:-1], **DEV)[0])
    for seed in (1, 2, 3, 4):
        a = est(device(seed, noise=0.002)[0], **DEV)[0]
        b = est(device(seed, noise=0.002, tare_n=20)[0], **DEV)[0]
        Pj, Tj = device(seed, noise=0.002, tare_n=20, jitter=5e-3)
        c = est(Pj, **DEV)[0]
        d = est(Pj, **DEV, t=Tj - Tj[0])[0]
        show(f"seed {seed}: noise 0.002 bar", a)
        show(f"seed {seed}:   tare of 20 readings moves it by", b, a)
        show(f"seed {seed}:   arrival jitter 0-5 ms, nominal tick times, moves it by", c, b)
        show(f"seed {seed}:   the same with the recorded tick times, moves it by", d, b)


if __name__ == "__main__":
    main()
