"""Registration of the robot systems (Pinocchio-based; loaded lazily on first use).

:mod:`offline.systems` imports this module once; importing it does not import pinocchio.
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
