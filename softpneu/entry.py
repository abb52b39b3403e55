"""One calling convention for the public entry points: a law by name or as a Controller, a model by preset
name or as Params.

:func:`law_and_model` is called at the top of :func:`softpneu.simulate.simulate`,
:func:`softpneu.linear.linearize` (and :func:`~softpneu.linear.linear_loop`,
:func:`~softpneu.linear.loop_at_command`), :func:`softpneu.stability.check`,
:class:`softpneu.envs.ControllerPolicy` and the experiments' request
(:class:`softpneu.server.experiments.ExperimentIn`), so that each takes either form (docs/python.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .controllers import Controller
from .errors import InputError
from .params import Params, preset

__all__ = ["law_and_model", "LawLike", "ModelLike"]

#: A law: its name (``"idapbc"``) or a :class:`~softpneu.controllers.Controller` (its plant and gains with it).
LawLike = str | Controller
#: A model: a preset's name (``"paper-sim"``) or :class:`~softpneu.params.Params`.
ModelLike = str | Params


def law_and_model(law: LawLike, model: ModelLike | None = None, *, plant: str | None = None,
                  gains: Mapping[str, Any] | None = None,
                  default_model: str = "paper-sim") -> tuple[Controller, Params]:
    """The ``(Controller, Params)`` of an entry point's arguments, whichever form they came in.

    Parameters
    ----------
    law : str or Controller
        A law's name (built on ``plant`` with ``gains``) or a Controller (used as it is; ``gains``, when
        given, override its own).
    model : str or Params, optional
        A preset's name or the parameters; None: ``default_model``.
    plant : {"planar", "spatial"}, optional
        The plant of a law given by name (default planar); with a Controller it must be the Controller's.
    gains : mapping, optional
        Gains by name; missing ones take the law's defaults (or, with a Controller, its own).
    default_model : str
        The preset of ``model=None``.

    Returns
    -------
    (Controller, Params)
        ``InputError`` (a ValueError naming ``controller``, ``plant`` or ``params``) for anything else.
    """
    if isinstance(law, Controller):
        if plant is not None and plant != law.spec.plant:
            raise InputError("plant", f"{plant!r} given, but the controller {law.name!r} is for the "
                                      f"{law.spec.plant} plant")
        ctrl = law if not gains else Controller(law.name, law.spec.plant, {**law.gains, **dict(gains)})
    elif isinstance(law, str):
        ctrl = Controller(law, plant or "planar", gains)
    else:
        raise InputError("controller", f"a law's name or a Controller, got {type(law).__name__}")
    if model is None:
        model = default_model
    if isinstance(model, str):
        params = preset(model)
    elif isinstance(model, Params):
        params = model
    else:
        raise InputError("params", f"a preset's name or Params, got {type(model).__name__}")
    return ctrl, params
