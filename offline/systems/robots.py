"""Registration of the robot systems (Pinocchio-based; loaded lazily on first use).

The lead wires this in with ``import offline.systems.robots  # noqa: F401`` at the end of
``offline/systems/__init__.py``; importing it does not import pinocchio.
"""

from __future__ import annotations

from offline.systems import System, register


def _biped3() -> System:
    from offline.systems import biped3

    return biped3.SYSTEM


def _kr5() -> System:
    from offline.systems import kr5

    return kr5.SYSTEM


register("biped3", _biped3)
register("kr5", _kr5)
