"""The rig side: wire protocol, device emulator, serial rig, tracker, rig configuration, firmware.

:data:`FIRMWARE` is the firmware's source tree (``core/``, ``src/``, ``test/``, build files), shipped
as package data so that an installed wheel carries it, like ``rig.example.toml``
(:data:`softpneu.hardware.rigconfig.EXAMPLE`) and ``protocol_vectors.txt`` (:data:`softpneu.hardware.protocol.VECTORS`).
"""

from importlib.resources import files
from pathlib import Path

#: The firmware sources (docs/hardware.md), wherever the package is installed.
FIRMWARE = Path(str(files(__name__) / "firmware"))
