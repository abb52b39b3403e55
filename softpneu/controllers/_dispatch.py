"""Compiled dispatch from a controller id to its law, shared by every closed loop."""

from __future__ import annotations

from ..jit import kernel
from . import backstepping, idapbc, idapbc3d, openloop, pid, regulator, smc

IDAPBC, BACKSTEPPING, PID, SMC, REGULATOR, IDAPBC3D, OPENLOOP = range(7)


@kernel
def ctrl_init(cid, y, g, par, cs):
    for i in range(cs.shape[0]):
        cs[i] = 0.0
    if cid == IDAPBC:
        idapbc.init(y, g, par, cs)
    elif cid == BACKSTEPPING:
        backstepping.init(y, g, par, cs)
    elif cid == PID:
        pid.init(y, g, par, cs)
    elif cid == SMC:
        smc.init(y, g, par, cs)
    elif cid == REGULATOR:
        regulator.init(y, g, par, cs)
    elif cid == OPENLOOP:
        openloop.init(y, g, par, cs)
    else:
        idapbc3d.init(y, g, par, cs)


@kernel
def ctrl_step(cid, y, sp, g, par, cs, dt, u, est):
    if cid == IDAPBC:
        idapbc.step(y, sp, g, par, cs, dt, u, est)
    elif cid == BACKSTEPPING:
        backstepping.step(y, sp, g, par, cs, dt, u, est)
    elif cid == PID:
        pid.step(y, sp, g, par, cs, dt, u, est)
    elif cid == SMC:
        smc.step(y, sp, g, par, cs, dt, u, est)
    elif cid == REGULATOR:
        regulator.step(y, sp, g, par, cs, dt, u, est)
    elif cid == OPENLOOP:
        openloop.step(y, sp, g, par, cs, dt, u, est)
    else:
        idapbc3d.step(y, sp, g, par, cs, dt, u, est)
