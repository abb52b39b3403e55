"""Law files for the tests of the open law set: a good one outside the package, and bad ones."""

from __future__ import annotations

from pathlib import Path

#: A PI (with damping and the exhaust flow fed forward) on theta: not a law of the paper.
PI_THETA = '''
from numba import njit

from softpneu import layout as L
from softpneu.laws import Gain, Law


@njit
def init(y, g, par, cs):
    cs[0] = 0.0


@njit
def step(y, sp, g, par, cs, dt, u, est):
    e = sp[L.SP_THETA] - y[L.Y_THETA]
    cs[0] += e * dt
    v = par[L.EXH_FLOW] + g[0] * e + g[1] * cs[0] - g[2] * y[L.Y_THETA_DOT]
    u[0] = min(max(v, par[L.UMIN]), par[L.UMAX])
    u[1] = 0.0
    est[0] = cs[0]


LAW = Law("pi_theta", plants=("planar",), gains=(Gain("Kp", 2e-3, lo=0.0, hi=1.0, doc="proportional"),
                                                 Gain("Ki", 1e-4, lo=0.0, hi=1.0, doc="integral"),
                                                 Gain("Kd", 5e-4, lo=0.0, hi=1.0, doc="derivative")),
          estimates=("integral",), state=1, command="flow", init=init, step=step, doc="PI on theta")
'''


def variant(old: str, new: str) -> str:
    """:data:`PI_THETA` named ``pi_bad``, with one text replaced (it must be there)."""
    assert old in PI_THETA, old
    return PI_THETA.replace(old, new).replace('Law("pi_theta"', 'Law("pi_bad"')


#: Bad files: (what is wrong, the file's text, the field the error must name).
BAD = {
    "numba": (variant("    cs[0] += e * dt", "    cs[0] += e * undefined_name"), "step"),
    "clash": (variant('Law("pi_theta"', 'Law("pi_bad"').replace('Law("pi_bad"', 'Law("idapbc"'), "name"),
    "bounds": (variant('Gain("Kp", 2e-3,', 'Gain("Kp", 2.0,'), "gains.Kp.default"),
    "signature": (variant("def step(y, sp, g, par, cs, dt, u, est):", "def step(y, sp, g, par, cs, dt, u):"), "step"),
    "estimates": (variant('estimates=("integral",)', "estimates=tuple(f'e{i}' for i in range(9))"), "estimates"),
    "state": (variant("state=1,", "state=9,"), "state"),
    "command": (variant('command="flow"', 'command="torque"'), "command"),
}


def write(tmp: Path, text: str = PI_THETA, name: str = "my_law.py") -> Path:
    p = tmp / name
    p.write_text(text)
    return p
