"""Control laws of the paper behind one interface (:class:`Controller`)."""

from .base import (
                   CONTROLLERS,
                   PLANTS,
                   Controller,
                   ControllerError,
                   ControllerSpec,
                   GainError,
                   GainSpec,
                   controller_names,
                   controller_spec,
)

__all__ = ["CONTROLLERS", "PLANTS", "Controller", "ControllerError", "ControllerSpec", "GainError",
           "GainSpec", "controller_names", "controller_spec"]
