"""Gymnasium environments on the simulator and on every rig (optional extra ``gym``).

``import softpneu.envs`` registers the ids (their entry points are strings: nothing heavy is
imported until ``gymnasium.make``):

- ``softpneu/Planar-v0``: the planar plant (one chamber), :class:`~softpneu.envs.simenv.PneuEnv`;
- ``softpneu/Spatial-v0``: the spatial plant (two chambers, (48));
- ``softpneu/Rig-v0``: the same task on the device emulator or the serial rig, in real time, every
  episode stored as a run (``server/rigenv.py``: the rig's I/O does not live in the science core).

``make_vector(num_envs, **options)`` gives the vector environment over the batch kernel. See
``docs/envs.md`` for the options, the observation, the action and the reward.
"""

from __future__ import annotations

import gymnasium as gym

__all__ = ["register_envs", "ControllerPolicy", "PneuEnv", "PneuVectorEnv", "make_vector", "IDS"]

IDS = ("softpneu/Planar-v0", "softpneu/Spatial-v0", "softpneu/Rig-v0")


def register_envs() -> None:
    """Register the softpneu ids with gymnasium (idempotent)."""
    entries = {
        "softpneu/Planar-v0": ("softpneu.envs.simenv:PneuEnv", {"plant": "planar"}),
        "softpneu/Spatial-v0": ("softpneu.envs.simenv:PneuEnv", {"plant": "spatial"}),
        "softpneu/Rig-v0": ("softpneu.server.rigenv:RigEnv", {}),
    }
    for env_id, (entry, kwargs) in entries.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, kwargs=kwargs,
                         vector_entry_point="softpneu.envs.vector:PneuVectorEnv" if kwargs else None,
                         disable_env_checker=False)


register_envs()

from .policy import ControllerPolicy  # noqa: E402 - after the registration, which needs nothing of these
from .simenv import PneuEnv  # noqa: E402
from .vector import PneuVectorEnv, make_vector  # noqa: E402
